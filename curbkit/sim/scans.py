"""Constructed lidar sweeps of a street with known curbs: the detector's test bench.

``street_scan(...)`` casts the rays of a spinning lidar (``channels`` lasers between
``elevation_deg``, ``columns`` firings per turn, at ``height_m`` over the road) analytically into a
straight street: a road (z = 0, crowned by ``crown``), two curbs at ``y = +-half_width_m`` stepping up
``curb_m`` to sidewalks that slope up by ``sidewalk_slope``, building walls at ``y = +-wall_m``,
parked cars (boxes) and a grass verge with bumps (rough, not curb).  Returns the points in the
sensor-centred, z-up frame (the sensor at ``(0, 0, height_m)``), the ring of every point and the
ground truth: ``on_curb`` (within ``curb_band_m`` of a curb's top edge).
"""

from __future__ import annotations

import numpy as np

__all__ = ["street_scan", "curb_band_candidates"]


def _planes(o, d, half, curb, crown, slope, wall):
    """Ray parameter t of every surface hit (inf where missed), per surface kind."""
    ox, oy, oz = o
    dy, dz = d[:, 1], d[:, 2]
    out = {}
    with np.errstate(divide="ignore", invalid="ignore"):
        # road: z = -crown * y^2 (a gentle crown), solved to first order by one refinement
        t = -oz / dz
        y = oy + t * dy
        t = (-crown * y**2 - oz) / dz
        y = oy + t * dy
        out["road"] = np.where((t > 0) & (np.abs(y) <= half), t, np.inf)
        # sidewalks: z = edge + curb + slope * (|y| - half) for half < |y| < wall, where edge is the
        # road's height at the curb (the crown's drop)
        edge = -crown * half**2
        for side in (1.0, -1.0):
            # oz + t dz = edge + curb + slope (side (oy + t dy) - half)
            t = (edge + curb - slope * half + slope * side * oy - oz) / (dz - slope * side * dy)
            y = oy + t * dy
            ok = (t > 0) & (side * y > half) & (side * y < wall)
            out[f"sidewalk{side:+.0f}"] = np.where(ok, t, np.inf)
            # curb face: y = side * half, edge <= z <= edge + curb
            t = (side * half - oy) / dy
            z = oz + t * dz
            out[f"face{side:+.0f}"] = np.where((t > 0) & (z >= edge - 0.02) & (z <= edge + curb), t, np.inf)
            # wall: y = side * wall
            t = (side * wall - oy) / dy
            z = oz + t * dz
            out[f"wall{side:+.0f}"] = np.where((t > 0) & (z >= 0) & (z <= 8.0), t, np.inf)
    return out


def _box(o, d, lo, hi):
    """Ray parameter of the entry into an axis-aligned box (inf where missed)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.where((tmax >= np.maximum(tmin, 0)) & (tmin > 0), tmin, np.inf)


def street_scan(
    channels: int = 32,
    columns: int = 1024,
    elevation_deg=(-25.0, 15.0),
    height_m: float = 2.0,
    half_width_m: float = 4.0,
    curb_m: float = 0.12,
    crown: float = 0.0025,
    sidewalk_slope: float = 0.02,
    wall_m: float = 9.0,
    cars=((6.0, 12.0, 1.5), (-14.0, -9.0, -1.5)),
    range_noise_m: float = 0.01,
    curb_band_m: float = 0.2,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (N, 3), rings (N,), on_curb (N,)); see the module docstring.  ``cars``: (x from, x to,
    side) of parked cars (2 m long boxes 1.8 m wide, 1.5 m high, their outer side at the curb)."""
    rng = np.random.default_rng(seed)
    el = np.radians(np.linspace(elevation_deg[0], elevation_deg[1], channels))
    az = 2 * np.pi * np.arange(columns) / columns
    E, A = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    ring = np.repeat(np.arange(channels, dtype=np.int32), columns)
    o = np.array([0.0, 0.0, height_m])
    hits = _planes(o, d, half_width_m, curb_m, crown, sidewalk_slope, wall_m)
    for k, (x0, x1, side) in enumerate(cars):
        y_out = np.sign(side) * (half_width_m - 0.2)
        y_in = y_out - np.sign(side) * 1.8
        lo = np.array([x0, min(y_in, y_out), 0.15])
        hi = np.array([x1, max(y_in, y_out), 1.5])
        hits[f"car{k}"] = _box(o, d, lo, hi)
    t = np.min(np.stack(list(hits.values())), axis=0)
    ok = np.isfinite(t) & (t < 80.0)
    t = t[ok] + rng.normal(0, range_noise_m, ok.sum())
    pts = o + t[:, None] * d[ok]
    pts[:, 2] -= height_m  # the sensor at the origin, z up
    edge_z = curb_m - crown * half_width_m**2 - height_m  # the curb's top edge, sensor at the origin
    on_curb = (np.abs(np.abs(pts[:, 1]) - half_width_m) <= curb_band_m) & (np.abs(pts[:, 2] - edge_z) <= 0.2)
    return pts, ring[ok], on_curb


def curb_band_candidates(
    channels: int = 32,
    columns: int = 1024,
    band_m: float = 1.0,
    below_m: float = 0.2,
    above_m: float = 0.5,
    truth_m: float = 0.25,
    max_range_m: float = 30.0,
    bend_radius_m: float | None = None,
    seed: int = 0,
    **street,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Real-like curb candidates from one constructed sweep, as a user without a curb detector has
    them: every return within ``band_m`` of a curb's top edge (ground plane) and between
    ``below_m`` under and ``above_m`` over the road at the curb, within ``max_range_m`` of the
    sensor; the true curb points are those within ``truth_m`` of the edge.  ``street``: the
    keywords of :func:`street_scan` (crown, sidewalk slope, curb height, parked cars, ...);
    ``bend_radius_m`` bends the straight street into an arc of that radius (a curved curb).

    One ``(points (N, 3), on_curb (N,), edge (M, 3))`` per curb (the two sides of the street),
    ``edge`` the curb's top edge as a polyline; points in the sensor-centred, z-up frame."""
    pts, _, _ = street_scan(channels=channels, columns=columns, seed=seed, **street)
    half = street.get("half_width_m", 4.0)
    height = street.get("height_m", 2.0)
    edge_z = street.get("curb_m", 0.12) - street.get("crown", 0.0025) * half**2 - height
    road_z = -street.get("crown", 0.0025) * half**2 - height  # the road at the curb
    x = np.linspace(-max_range_m, max_range_m, int(2 * max_range_m / 0.5) + 1)
    out = []
    for side in (1.0, -1.0):
        lateral = side * pts[:, 1] - half  # + behind the curb (sidewalk), - in front (road)
        keep = (
            (np.abs(lateral) <= band_m)
            & (pts[:, 2] >= road_z - below_m)
            & (pts[:, 2] <= road_z + above_m)
            & (np.hypot(pts[:, 0], pts[:, 1]) <= max_range_m)
        )
        p = pts[keep]
        on = np.abs(lateral[keep]) <= truth_m
        edge = np.c_[x, np.full_like(x, side * half), np.full_like(x, edge_z)]
        if bend_radius_m:
            p, edge = _bend(p, bend_radius_m), _bend(edge, bend_radius_m)
        out.append((p, on, edge))
    return out


def _bend(p: np.ndarray, radius: float) -> np.ndarray:
    """The street bent into an arc: x along it becomes the angle x / radius around (0, radius), y
    the distance inward from the arc, z unchanged (lengths along y = 0 kept)."""
    a, r = p[:, 0] / radius, radius - p[:, 1]
    return np.c_[r * np.sin(a), radius - r * np.cos(a), p[:, 2]]
