"""Distances between detected points and HD-map curb polylines.

Exact point-to-polyline distances (:class:`curbkit.geometry.nearest.SegmentIndex`: every
segment whose bounding box could hold a nearer point is checked).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from curbkit.algorithms.association import pixels, project
from curbkit.classes import CURB
from curbkit.geometry.nearest import SegmentIndex
from curbkit.geometry.polyline import segment_lengths
from curbkit.geometry.transforms import invert, transform_points
from curbkit.io.hdmap import CurbLine

__all__ = [
    "CurbIndex",
    "fraction_within",
    "curb_samples",
    "visible_curb_samples",
    "covered",
    "candidate_quality",
    "RANGE_BINS_M",
    "range_scores",
    "curb_runs",
    "ground_truth_segments",
    "clustering_scores",
]


@dataclass
class CurbIndex:
    """Nearest-curb queries against a set of polylines (UTM, float64); ``ground_plane``: distances
    in the ground plane (x, y), the nearest point's height still from the polyline."""

    curbs: list[CurbLine]
    ground_plane: bool = False

    def __post_init__(self) -> None:
        a = np.concatenate([c.points_utm[:-1] for c in self.curbs])
        b = np.concatenate([c.points_utm[1:] for c in self.curbs])
        self._z, self._dz = a[:, 2].copy(), b[:, 2] - a[:, 2]
        self._origin = a.mean(0)  # queries relative to the map's middle: UTM-sized numbers lose bits
        if self.ground_plane:
            a, b, self._origin = a[:, :2], b[:, :2], self._origin[:2]
        self._index = SegmentIndex(a - self._origin, b - self._origin)
        self._seg_curb = np.concatenate([np.full(len(c.points_utm) - 1, i) for i, c in enumerate(self.curbs)])

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (m) from each point to the nearest curb and that curb's index."""
        d, c, _ = self.nearest(points)
        return d, c

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance (m) from each point to the nearest curb, that curb's index, and the height of
        the nearest point on it."""
        points = np.asarray(points, dtype=np.float64)
        if len(points) == 0:
            return np.zeros(0), np.zeros(0, int), np.zeros(0)
        d, seg, t = self._index.query(points[:, : len(self._origin)] - self._origin)
        return d, self._seg_curb[seg], self._z[seg] + t * self._dz[seg]


def fraction_within(distances: np.ndarray, tol: float) -> float:
    return float(np.mean(distances <= tol)) if len(distances) else float("nan")


def curb_samples(curbs: list[CurbLine]) -> tuple[np.ndarray, np.ndarray]:
    """The curb polylines' vertices (0.5 m apart in the HD map) and the length each stands for."""
    pts, w = [], []
    for c in curbs:
        p = c.points_utm
        pts.append(p[:-1])
        w.append(segment_lengths(p))
    return np.concatenate(pts), np.concatenate(w)


def visible_curb_samples(
    drive,
    samples: np.ndarray,
    max_route_dist_m: float = 20.0,
    tol_px: int = 2,
    step: int = 1,
    stop: int | None = None,
) -> np.ndarray:
    """Which curb samples a camera sees: within ``max_route_dist_m`` of the trajectory, and at
    some frame (of the first ``stop``, all by default) projected into a camera image onto (within
    ``tol_px`` of) a ground-truth curb pixel, so hidden curbs (behind parked cars, outside the
    view) do not count."""

    traj = drive.poses.T_world_base[:, :3, 3]
    near = cKDTree(traj[:, :2]).query(samples[:, :2])[0] <= max_route_dist_m
    seen = np.zeros(len(samples), bool)
    kernel = np.ones((2 * tol_px + 1, 2 * tol_px + 1), np.uint8)
    for frame in drive.frames(stop=stop, step=step):
        p_base = transform_points(invert(drive.poses.at(frame.stamp)), samples)
        for name, im in frame.images.items():
            if im.labels is None:
                raise ValueError(f"camera {name}: visibility needs ground-truth label images")
            cam = drive.rig.cameras[name]
            uv, _, ok = project(p_base, cam.T_base_sensor, cam.model)
            idx = np.flatnonzero(ok & ~seen)
            if len(idx) == 0:
                continue
            curb = cv2.dilate((im.labels == CURB).astype(np.uint8), kernel)
            iu, iv = pixels(uv[idx], curb.shape)
            seen[idx[curb[iv, iu] > 0]] = True
    return near & seen


def covered(samples: np.ndarray, points: np.ndarray, tol: float = 0.3) -> np.ndarray:
    """Samples with a point within ``tol``."""
    if len(points) == 0:
        return np.zeros(len(samples), bool)
    return cKDTree(points).query(samples, distance_upper_bound=tol)[0] <= tol


def candidate_quality(
    points_utm: np.ndarray, curbs: list[CurbLine], visible: np.ndarray | None = None, tol: float = 0.3
) -> dict:
    """Precision-like and coverage-like figures of curb candidates against the HD map.

    ``within``: fraction of the points within ``tol`` of a ground-truth curb.  ``coverage``:
    fraction of the curb length (of the samples marked ``visible``, all when None) that has a
    point within ``tol``."""
    d, _ = CurbIndex(curbs).query(points_utm)
    samples, length = curb_samples(curbs)
    vis = np.ones(len(samples), bool) if visible is None else visible
    cov = covered(samples[vis], points_utm, tol)
    return {
        "points": int(len(points_utm)),
        "within": fraction_within(d, tol),
        "coverage": float((length[vis] * cov).sum() / max(length[vis].sum(), 1e-9)),
        "visible_length_m": float(length[vis].sum()),
        "median_dist_m": float(np.median(d)) if len(d) else np.nan,
    }


#: range bins (m) of :func:`range_scores`
RANGE_BINS_M = ((0.0, 5.0), (5.0, 10.0), (10.0, 20.0), (20.0, 40.0))


def range_scores(
    points_utm: np.ndarray,
    point_range_m: np.ndarray,
    curbs: list[CurbLine],
    trajectory: np.ndarray,
    tol: float = 0.2,
    bins=RANGE_BINS_M,
) -> list[dict]:
    """Precision and recall of curb points against the HD map, per range bin.

    Precision in a bin: of the points whose range from their sensor (``point_range_m``) lies in
    it, the share within ``tol`` of a map curb.  Recall in a bin: of the map's curb length whose
    distance from the ``trajectory`` (the vehicle's path, (T, 2|3)) lies in it, the share with a
    point within ``tol``.  One dict per bin (``lo_m``, ``hi_m``, ``points``, ``precision``,
    ``curb_length_m``, ``recall``; NaN where a bin is empty); a last one for everything up to the
    largest bin's end."""
    points_utm = np.asarray(points_utm, dtype=np.float64).reshape(-1, 3)
    point_range_m = np.asarray(point_range_m, dtype=np.float64)
    d = CurbIndex(curbs).query(points_utm)[0] if len(points_utm) else np.zeros(0)
    samples, length = curb_samples(curbs)
    traj = np.asarray(trajectory, dtype=np.float64)[:, :2]
    route_d = cKDTree(traj).query(samples[:, :2])[0]
    hit = covered(samples, points_utm, tol)
    out = []
    for lo, hi in (*bins, (bins[0][0], bins[-1][1])):
        pm = (point_range_m >= lo) & (point_range_m < hi)
        cm = (route_d >= lo) & (route_d < hi)
        out.append(
            {
                "lo_m": float(lo),
                "hi_m": float(hi),
                "points": int(pm.sum()),
                "precision": fraction_within(d[pm], tol),
                "curb_length_m": float(length[cm].sum()),
                "recall": float((length[cm] * hit[cm]).sum() / length[cm].sum()) if cm.any() else float("nan"),
            }
        )
    return out


def curb_runs(curbs: list[CurbLine], tol: float = 1e-3, split_lowered: bool = True) -> np.ndarray:
    """Group id per ground-truth segment: segments that share an end point (within ``tol``) and
    the same ``lowered`` flag are one run of curb (``split_lowered=False``: whatever their flags,
    one kerb line with its dropped sections).  Map suppliers cap segment lengths (the built-in HD
    map at 120 m); nothing in sensor data tells such pieces apart, so clustering is scored
    against the runs, and the raw segment count is reported beside them."""
    parent = list(range(len(curbs)))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    ends = np.array([[c.points_utm[0], c.points_utm[-1]] for c in curbs]).reshape(-1, 3) if curbs else np.zeros((0, 3))
    low = [bool(c.properties.get("lowered", False)) for c in curbs]
    for i, j in cKDTree(ends).query_pairs(tol) if len(ends) else []:
        a, b = i // 2, j // 2
        if a != b and (low[a] == low[b] or not split_lowered):
            parent[find(a)] = find(b)
    return np.unique([find(i) for i in range(len(curbs))], return_inverse=True)[1].ravel()


def ground_truth_segments(
    points_utm: np.ndarray, curbs: list[CurbLine], tol: float = 0.5, runs: bool = False
) -> np.ndarray:
    """Index of the nearest ground-truth curb segment of every point (of its run, :func:`curb_runs`,
    when ``runs``), -1 beyond ``tol`` metres."""
    d, k = CurbIndex(curbs).query(points_utm)
    if runs:
        k = curb_runs(curbs)[k] if len(k) else k
    return np.where(d <= tol, k, -1)


def clustering_scores(labels: np.ndarray, segment: np.ndarray, min_segment_points: int = 30) -> dict:
    """How well clusters (``labels``, -1 = noise) recover ground-truth segments (``segment``,
    -1 = not near any curb), per point.

    * ``purity`` of a cluster: the fraction of its points that belong to its majority segment
      (points near no curb count as a segment of their own, so a cluster of clutter is pure
      clutter); mean over clusters, and point-weighted.
    * ``completeness`` of a segment: the fraction of its points in its majority cluster (noise
      never counts); mean over the segments with at least ``min_segment_points`` points (the
      ones the drive observed), and point-weighted.
    * ``curbs_found`` against ``segments_observed``."""
    labels = np.asarray(labels)
    segment = np.asarray(segment)
    clusters = np.unique(labels[labels >= 0])
    seg_ids, seg_counts = np.unique(segment[segment >= 0], return_counts=True)
    observed = seg_ids[seg_counts >= min_segment_points]
    pur, pur_w = [], []
    for c in clusters:
        s = segment[labels == c]
        counts = np.unique(s, return_counts=True)[1]
        pur.append(counts.max() / len(s))
        pur_w.append(len(s))
    comp, comp_w = [], []
    for g in observed:
        lab = labels[segment == g]
        inside = lab[lab >= 0]
        best = np.unique(inside, return_counts=True)[1].max() if len(inside) else 0
        comp.append(best / len(lab))
        comp_w.append(len(lab))
    wavg = lambda v, w: float(np.average(v, weights=w)) if len(v) else float("nan")  # noqa: E731
    return {
        "curbs_found": int(len(clusters)),
        "segments_observed": int(len(observed)),
        "count_ratio": float(len(clusters) / max(len(observed), 1)),
        "purity": float(np.mean(pur)) if pur else float("nan"),
        "purity_weighted": wavg(pur, pur_w),
        "completeness": float(np.mean(comp)) if comp else float("nan"),
        "completeness_weighted": wavg(comp, comp_w),
        "noise_fraction": float(np.mean(labels < 0)),
    }
