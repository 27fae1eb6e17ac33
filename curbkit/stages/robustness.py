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
from scipy.spatial import cKDTree
from tqdm.auto import tqdm

from curbkit.algorithms.filtering import FILTERS, DelaunayParams, FilterMethod, polyline_distance
from curbkit.sim.scans import curb_band_candidates
from curbkit.sim.shapes import curb_line, sample_curb

__all__ = [
    "METHODS",
    "DELAUNAY_BEFORE",
    "filter_robustness",
    "REAL_LIKE_STREETS",
    "real_like_robustness",
    "summarise_real_like",
]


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


def _with_axis(method: FilterMethod, params=None):
    """A filter of FILTERS as a method here, with its default parameters (or ``params``): ``points ->
    (inliers, (axis, closed, further axes))``."""

    def run(points):
        r = method.function(points, params if params is not None else method.params())
        return r.inliers, (r.axis, r.closed, r.pieces)

    return run


#: the Delaunay filter as it was before issue 14 (v6): no step line, no extension over sparse ends
#: (so no wide-band fallback), every distinct point triangulated
DELAUNAY_BEFORE = DelaunayParams(step_search_m=0.0, extend_m=0.0, mesh_voxel_m=0.0)

METHODS = {
    **{name: _with_axis(m) for name, m in FILTERS.items()},
    "delaunay_before": _with_axis(FILTERS["delaunay"], DELAUNAY_BEFORE),
    "open3d_statistical": _open3d_statistical,
    "open3d_radius": _open3d_radius,
}


def filter_robustness(
    shapes=("straight", "curve", "corner", "ring"),
    noises=(0.0, 0.025, 0.05, 0.075, 0.1),
    outliers=(0.0, 0.1, 0.2, 0.3, 0.4),
    methods=("delaunay", "ransac", "open3d_statistical", "open3d_radius"),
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
                ax, closed, _ = axis
                if len(ax) >= 2:
                    d1 = polyline_distance(ax[:, :2], line[:, :2]).mean()  # lateral: the axis runs at mid-height
                    d2 = polyline_distance(line[:, :2], ax[:, :2], closed=closed).mean()
                    row["axis_error_m"] = float((d1 + d2) / 2)
            rows.append(row)
    return rows


#: the streets of :func:`real_like_robustness`: (crown, sidewalk slope, curb height, sensor height)
REAL_LIKE_STREETS = ((0.0025, 0.02, 0.12, 1.9), (0.0015, 0.01, 0.08, 2.1), (0.0035, 0.03, 0.18, 2.3))


def real_like_robustness(
    channels=(16, 32, 64, 128),
    bends=(None, 30.0, 80.0),
    streets=REAL_LIKE_STREETS,
    methods=("none", "open3d_statistical", "ransac", "delaunay_before", "delaunay"),
    seed: int = 0,
    progress: bool = True,
) -> list[dict]:
    """The filters on real-like candidates (:func:`curbkit.sim.scans.curb_band_candidates`: single
    constructed sweeps, every return within 1 m of a curb's edge and -0.2..+0.5 m of the road,
    20-50 % of them curb; crowned roads, sloping sidewalks, parked cars; straight and bent
    streets; 16 to 128 beams).  One row per curb and method: precision and recall of the kept
    points against the true curb (within 0.25 m of the edge), F1, whether the filter emptied the
    curb, and the axis error (mean of both directed mean xy distances between the axis and the
    edge, where the filter gives an axis)."""
    rows = []
    grid = [(c, b, k) for c in channels for b in bends for k in range(len(streets))]
    for c, bend, k in tqdm(grid, desc="real-like candidates", disable=not progress):
        crown, slope, curb, height = streets[k]
        curbs = curb_band_candidates(
            channels=c,
            columns=1024 if c < 128 else 2048,
            bend_radius_m=bend,
            seed=seed + k,
            crown=crown,
            sidewalk_slope=slope,
            curb_m=curb,
            height_m=height,
        )
        for side, (pts, on, edge) in enumerate(curbs):
            for m in methods:
                keep, axis = (np.ones(len(pts), bool), None) if m == "none" else METHODS[m](pts)
                tp = int((keep & on).sum())
                precision, recall = tp / max(int(keep.sum()), 1), tp / max(int(on.sum()), 1)
                row = {
                    "channels": c,
                    "bend_m": bend or 0.0,
                    "street": k,
                    "side": side,
                    "method": m,
                    "points": len(pts),
                    "curb_share": float(on.mean()),
                    "precision": float(precision),
                    "recall": float(recall),
                    "f1": float(2 * precision * recall / max(precision + recall, 1e-12)),
                    "emptied": bool(not keep.any()),
                    "axis_error_m": float("nan"),
                }
                if axis is not None and len(axis[0]) >= 2:
                    axes = [a[:, :2] for a in (axis[0], *axis[2]) if len(a) >= 2]
                    d = (
                        np.mean(np.concatenate([polyline_distance(a, edge[:, :2]) for a in axes]))
                        + _edge_to_axes(edge[:, :2], axes, pts)
                    ) / 2
                    row["axis_error_m"] = float(d)
                rows.append(row)
    return rows


def _edge_to_axes(edge: np.ndarray, axes: list[np.ndarray], pts: np.ndarray) -> float:
    """Mean distance from the part of the edge the candidates cover (within 1 m of one) to the
    nearest of the axes."""
    near = cKDTree(pts[:, :2]).query(edge)[0] <= 1.0
    if not near.any():
        return float("nan")
    return float(np.min([polyline_distance(edge[near], a) for a in axes], axis=0).mean())


def summarise_real_like(rows: list[dict]) -> list[dict]:
    """Per method: mean precision, recall, F1 and axis error over the curbs, and curbs emptied."""
    out = []
    for m in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == m]
        axis = [r["axis_error_m"] for r in mine if np.isfinite(r["axis_error_m"])]
        out.append(
            {
                "method": m,
                "curbs": len(mine),
                "precision": float(np.mean([r["precision"] for r in mine])),
                "recall": float(np.mean([r["recall"] for r in mine])),
                "f1": float(np.mean([r["f1"] for r in mine])),
                "emptied": int(sum(r["emptied"] for r in mine)),
                "axis_error_m": float(np.mean(axis)) if axis else float("nan"),
            }
        )
    return out
