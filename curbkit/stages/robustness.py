"""Robustness of the outlier filters on constructed curbs (the paper's future work: how stable is
the medial axis under noise?), for notebook 04 and the benchmarks.

``filter_robustness`` draws curbs of each shape (``curbkit.sim.shapes``) at every lateral noise
level and outlier fraction, runs every method with its defaults (no per-case tuning; the filters of
``curbkit.algorithms.filtering.FILTERS`` with their parameters' defaults) and
reports per run: inlier precision (kept points that are curb) and recall (curb points kept),
and for the filters that produce an axis, the axis error (mean of both directed mean xy distances
between the axis and the true curb line, metres).  Open3D's ``remove_statistical_outlier`` and
``remove_radius_outlier`` are the further baselines (inliers only, no axis).
"""

from __future__ import annotations

import numpy as np
from tqdm.auto import tqdm

from curbkit.algorithms.filtering import FILTERS, FilterMethod, polyline_distance
from curbkit.sim.shapes import curb_line, sample_curb

__all__ = ["METHODS", "filter_robustness"]


def _open3d_statistical(points):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points - points.mean(0)))
    _, idx = pcd.remove_statistical_outlier(nb_neighbors=20, std_ratio=2.0)
    keep = np.zeros(len(points), bool)
    keep[np.asarray(idx, int)] = True
    return keep, None


def _open3d_radius(points, radius=0.15, nb_points=8):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points - points.mean(0)))
    _, idx = pcd.remove_radius_outlier(nb_points=nb_points, radius=radius)
    keep = np.zeros(len(points), bool)
    keep[np.asarray(idx, int)] = True
    return keep, None


def _with_axis(method: FilterMethod):
    """A filter of FILTERS as a method here, with its default parameters: ``points -> (inliers, (axis, closed))``."""

    def run(points):
        r = method.function(points, method.params())
        return r.inliers, (r.axis, r.closed)

    return run


METHODS = {
    **{name: _with_axis(m) for name, m in FILTERS.items()},
    "open3d_statistical": _open3d_statistical,
    "open3d_radius": _open3d_radius,
}


def filter_robustness(
    shapes=("straight", "curve", "corner", "ring"),
    noises=(0.0, 0.025, 0.05, 0.075, 0.1),
    outliers=(0.0, 0.1, 0.2, 0.3, 0.4),
    methods=tuple(METHODS),
    density: float = 60.0,
    seed: int = 0,
    progress: bool = True,
) -> list[dict]:
    """One row per shape, noise level, outlier fraction and method (see the module docstring)."""
    rows = []
    grid = [(s, n, o) for s in shapes for n in noises for o in outliers]
    for k, (shape, noise, frac) in enumerate(tqdm(grid, desc="filter robustness", disable=not progress)):
        line = curb_line(shape, 40.0, radius=12.0)
        pts, out, _ = sample_curb(
            line, density=density, band_m=0.05, lateral_noise=noise, outlier_fraction=frac, rng=seed + k
        )
        for m in methods:
            keep, axis = METHODS[m](pts)
            tp = (keep & ~out).sum()
            row = {
                "shape": shape,
                "noise_m": noise,
                "outliers": frac,
                "method": m,
                "precision": float(tp / max(keep.sum(), 1)),
                "recall": float(tp / max((~out).sum(), 1)),
                "axis_error_m": float("nan"),
            }
            if axis is not None:
                ax, closed = axis
                if len(ax) >= 2:
                    d1 = polyline_distance(ax[:, :2], line[:, :2]).mean()  # lateral: the axis runs at mid-height
                    d2 = polyline_distance(line[:, :2], ax[:, :2], closed=closed).mean()
                    row["axis_error_m"] = float((d1 + d2) / 2)
            rows.append(row)
    return rows
