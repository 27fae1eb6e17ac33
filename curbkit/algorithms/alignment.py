"""Is the HD map where the detections say it is? A 2-D rigid fit of detected curb points to the map.

Public HD maps have been off by up to a lane width; scored against a shifted map, every curb looks
wrong by the shift. :func:`map_alignment` estimates the offset and yaw that carry the detected curb
points (candidates or filtered points, UTM) onto the map's curbs: a trimmed point-to-point ICP in
the ground plane against the map sampled every 0.1 m, with the match radius starting at 5 m (a lane
and a half, so a map off by a lane width is still caught) and shrinking to three times the median
residual (at least 0.3 m). Only the matched fraction moves the estimate (clutter off the curbs
drops out). The map is called **shifted** when the fit moves it by more than ``offset_m`` (0.3 m)
or turns it by more than ``yaw_deg`` (0.3 deg) and the median residual improves by at least a
third. Along a single straight curb the along-track offset is unobservable: the estimate stays
near zero in that direction, which errs on the side of not warning.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["MapAlignment", "map_alignment"]


@dataclass(frozen=True)
class MapAlignment:
    """The map-to-detections fit: apply ``(offset_m, yaw_deg)`` about ``center`` to the detections
    to land them on the map (so the map sits at minus that from where the detections say)."""

    offset_m: tuple[float, float]
    yaw_deg: float
    center: tuple[float, float]
    median_before_m: float
    median_after_m: float
    matched: int
    points: int
    shifted: bool

    def to_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @property
    def message(self) -> str:
        dx, dy = self.offset_m
        state = "looks SHIFTED" if self.shifted else "agrees"
        return (
            f"HD map {state}: detections fit it after a shift of ({dx:+.2f}, {dy:+.2f}) m and a turn of "
            f"{self.yaw_deg:+.2f} deg; median distance {self.median_before_m:.2f} -> {self.median_after_m:.2f} m "
            f"({self.matched} of {self.points} points matched)"
        )


def map_alignment(
    points_xy: np.ndarray,
    map_xy: np.ndarray,
    offset_m: float = 0.3,
    yaw_deg: float = 0.3,
    start_radius_m: float = 5.0,
    iterations: int = 40,
) -> MapAlignment:
    """Fit detections ``points_xy (N, 2)`` to the map samples ``map_xy (M, 2)`` (module docstring)."""
    p = np.asarray(points_xy, dtype=np.float64)[:, :2]
    tree = cKDTree(np.asarray(map_xy, dtype=np.float64)[:, :2])
    center = p.mean(axis=0) if len(p) else np.zeros(2)
    q = p - center
    R, t = np.eye(2), np.zeros(2)
    d0, _ = tree.query(p, distance_upper_bound=start_radius_m)
    before = float(np.median(d0[np.isfinite(d0)])) if np.isfinite(d0).any() else float("inf")
    radius = start_radius_m
    matched = np.zeros(len(p), bool)
    for _ in range(iterations):
        moved = q @ R.T + t
        d, j = tree.query(moved + center, distance_upper_bound=radius)
        matched = np.isfinite(d)
        if matched.sum() < 10:
            break
        a, b = q[matched], tree.data[j[matched]] - center
        ca, cb = a.mean(axis=0), b.mean(axis=0)
        U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
        R_new = (U @ Vt).T
        if np.linalg.det(R_new) < 0:  # a reflection: flip the weakest axis
            Vt[-1] *= -1
            R_new = (U @ Vt).T
        t_new = cb - ca @ R_new.T
        step = np.abs(t_new - t).max() + np.abs(R_new - R).max()
        R, t = R_new, t_new
        radius = max(0.3, min(radius, 3.0 * float(np.median(d[matched]))))
        if step < 1e-6:
            break
    d1, _ = tree.query(q @ R.T + t + center, distance_upper_bound=start_radius_m)
    after = float(np.median(d1[np.isfinite(d1)])) if np.isfinite(d1).any() else float("inf")
    yaw = float(np.degrees(np.arctan2(R[1, 0], R[0, 0])))
    shift = float(np.hypot(*t))
    shifted = bool((shift > offset_m or abs(yaw) > yaw_deg) and after <= before * (2.0 / 3.0))
    return MapAlignment(
        offset_m=(float(t[0]), float(t[1])),
        yaw_deg=yaw,
        center=(float(center[0]), float(center[1])),
        median_before_m=before,
        median_after_m=after,
        matched=int(matched.sum()),
        points=len(p),
        shifted=shifted,
    )
