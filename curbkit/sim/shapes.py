"""Constructed curbs with known geometry, for tests and the clustering / filtering experiments.

``curb_line(kind)`` gives a ground-truth polyline (straight, curve, corner, island ring);
``sample_curb(line, ...)`` draws lidar-like curb candidates around it: points spread across
the curb band, road side at the road's height, sidewalk side one curb height up (lowered
where asked), lateral and vertical noise, and a fraction of outliers scattered around the band.
``frames_along(points, s, ...)`` splits a cloud into the overlapping views of a passing vehicle.
"""

from __future__ import annotations

import numpy as np

from curbkit.geometry.polyline import cumulative_length

__all__ = ["curb_line", "sample_curb", "frames_along", "arc_length"]


def arc_length(line: np.ndarray) -> np.ndarray:
    """Arc length in the ground plane at every vertex, 0 at the first."""
    return cumulative_length(line[:, :2])


def curb_line(
    kind: str = "straight",
    length: float = 40.0,
    radius: float = 15.0,
    step: float = 0.25,
    origin=(0.0, 0.0, 0.0),
    heading: float = 0.0,
) -> np.ndarray:
    """(M, 3) polyline: ``straight`` (``length``), ``curve`` (a quarter circle of ``radius``),
    ``corner`` (two legs of ``length / 2`` joined by a 90-degree arc of radius 3 m, as at a street
    corner), ``ring`` (a closed island outline, an ellipse with semi-axes ``radius`` and
    ``radius / 3``; last point = first), rotated by ``heading`` and moved to ``origin``."""
    if kind == "straight":
        t = np.arange(0.0, length + 1e-9, step)
        xy = np.column_stack([t, np.zeros_like(t)])
    elif kind == "curve":
        a = np.arange(0.0, np.pi / 2 + 1e-9, step / radius)
        xy = np.column_stack([radius * np.sin(a), radius * (1 - np.cos(a))])
    elif kind == "corner":
        leg, r = length / 2, 3.0
        t = np.arange(0.0, leg, step)
        a = np.arange(0.0, np.pi / 2, step / r)
        first = np.column_stack([t, np.zeros_like(t)])
        arc = np.column_stack([leg + r * np.sin(a), r * (1 - np.cos(a))])
        second = np.column_stack([np.full_like(t, leg + r), r + t])
        xy = np.concatenate([first, arc, second])
    elif kind == "ring":
        n = max(16, int(2 * np.pi * radius / step))
        a = np.linspace(0.0, 2 * np.pi, n + 1)
        xy = np.column_stack([radius * np.cos(a), radius / 3 * np.sin(a)])
    else:
        raise ValueError(f"curb kind {kind!r}: expected straight, curve, corner or ring")
    c, s = np.cos(heading), np.sin(heading)
    xy = xy @ np.array([[c, s], [-s, c]])
    return np.column_stack([xy, np.zeros(len(xy))]) + np.asarray(origin, dtype=np.float64)


def sample_curb(
    line: np.ndarray,
    density: float = 200.0,
    band_m: float = 0.3,
    height_m: float = 0.12,
    lateral_noise: float = 0.02,
    z_noise: float = 0.01,
    outlier_fraction: float = 0.0,
    outlier_spread_m: float = 1.5,
    lowered: list[tuple[float, float]] = (),
    lowered_m: float = 0.02,
    rng: np.random.Generator | int | None = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidates around a curb polyline: ``density`` points per metre, uniformly across
    ``±band_m`` of the curb line; z = line's z on the road side (right of the direction of the
    line) and ``height_m`` higher on the sidewalk side (``lowered_m`` inside the arc-length
    intervals ``lowered``); Gaussian lateral and vertical noise.  ``outlier_fraction`` of the
    returned points are outliers, uniform within ``outlier_spread_m`` of the band but at least
    ``0.5`` m from the line, with z up to 1 m off.  Returns (points, is_outlier, arc length s)."""
    rng = np.random.default_rng(rng)
    s_line = arc_length(line)
    total = s_line[-1]
    n = max(1, int(round(density * total)))
    s = rng.uniform(0, total, n)
    p = np.column_stack([np.interp(s, s_line, line[:, k]) for k in range(3)])
    t = np.column_stack([np.interp(s, s_line, np.gradient(line[:, k])) for k in range(2)])
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    normal = np.column_stack([-t[:, 1], t[:, 0]])  # left of the line = sidewalk
    lat = rng.uniform(-band_m, band_m, n)
    h = np.full(n, height_m)
    for a, b in lowered:
        h[(s >= a) & (s <= b)] = lowered_m
    z = p[:, 2] + np.where(lat > 0, h, 0.0) + rng.normal(0, z_noise, n)
    xy = p[:, :2] + normal * (lat + rng.normal(0, lateral_noise, n))[:, None]
    pts = np.column_stack([xy, z])
    m = int(round(outlier_fraction * n / max(1e-9, 1 - outlier_fraction))) if outlier_fraction > 0 else 0
    if m:
        so = rng.uniform(0, total, m)
        po = np.column_stack([np.interp(so, s_line, line[:, k]) for k in range(3)])
        to = np.column_stack([np.interp(so, s_line, np.gradient(line[:, k])) for k in range(2)])
        to /= np.maximum(np.linalg.norm(to, axis=1, keepdims=True), 1e-12)
        no = np.column_stack([-to[:, 1], to[:, 0]])
        off = rng.uniform(0.5, band_m + outlier_spread_m, m) * rng.choice([-1, 1], m)
        out = np.column_stack([po[:, :2] + no * off[:, None], po[:, 2] + rng.uniform(-0.3, 1.0, m)])
        pts = np.concatenate([pts, out])
        s = np.concatenate([s, so])
    is_out = np.zeros(len(pts), bool)
    is_out[n:] = True
    return pts, is_out, s


def frames_along(
    s: np.ndarray, step_m: float = 4.0, behind_m: float = 3.0, ahead_m: float = 12.0, total: float | None = None
) -> list[np.ndarray]:
    """Indices of the points a vehicle passing along the curb sees at each frame: arc length
    within ``[v - behind_m, v + ahead_m]`` of its position ``v``, which advances ``step_m``."""
    total = float(s.max()) if total is None else total
    return [np.flatnonzero((s >= v - behind_m) & (s <= v + ahead_m)) for v in np.arange(0.0, total + step_m, step_m)]
