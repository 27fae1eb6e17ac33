"""Curbs from the lidar geometry alone: a training-free detector for spinning lidars.

``detect_curb_points(points, rings=None, **params) -> (N,) bool`` marks the returns that lie on a
curb in one sweep (or a few merged), ``detect_curbs`` gives the whole :class:`LidarCurbs` result
(mask, per-point score, height above ground, status).  ``points`` are (N, 3) in a z-up frame (the
vehicle's base frame, or a level sensor's own); ``rings`` is the laser index per point when the
sensor reports it, else it is derived from the elevation angle seen from ``origin`` (the sensor's
position in that frame).

The steps (after CurbScan's sliding-window height and smoothness features and the ring-based
curb literature; every threshold is a field of :class:`LidarCurbParams`):

1. **Ground**: a polar grid around ``origin`` (``sector_deg`` x ``bin_m`` cells); per cell the
   lowest return, where at least ``ground_points`` returns lie within ``ground_tol_m`` of it (else
   the cell has no ground: sky, clutter), then per sector a running minimum over ``ground_window_m`` of range and a
   median across neighbouring sectors, so slopes, crowned roads and ramps follow the cell while a
   parked car's roof never becomes ground.  Height above ground ``h = z - ground(cell)``; only
   returns with ``h`` in ``[-max_below_m, max_above_m]`` can be curb.
2. **Ring features**: within each ring, in azimuth order, the returns ``gap_m``..``window_m`` (arc
   length, ground plane) before and after a point: the step between the sides' mean heights, the
   sides' roughness (standard deviation of z) and the window's top above ground.  A curb
   point has a step of ``min_step_m``..``max_step_m``, smooth sides (``max_rough_m``: grass and
   bushes are rough) and nothing higher than ``max_above_m`` in its window nor, in the ground plane,
   within a ``high_cell_m`` grid cell of it (the foot of a wall, a car or a pole is a step along the
   ring too, but other rings hit the same place higher up).
   The sides leave out the middle because a ring that meets a curb at a grazing angle runs down its
   face over most of a metre (measured on the constructed street: with sides touching the point,
   those crossings read a 4 cm step and were lost).
3. **Edge localisation**: a run of consecutive step points along a ring is one crossing of an
   edge; only the points within ``keep_m`` of the run's point on the face (nearest mid-height
   between the two sides) are kept, and a run that never reaches mid-height (a ring running beside
   the curb on the road, its window reaching up onto the sidewalk) is dropped.
4. **Continuity across rings**: a kept point needs ``min_neighbors`` kept points of *other* rings
   within ``link_m`` (a curb is a line crossed by many rings; a lone step is clutter).
5. **The first edge outward**: per ``edge_sector_deg`` of azimuth around the sensor only the
   detections within ``behind_m`` of the nearest one are kept: the road's boundary is the first
   step out from the vehicle (the sidewalk's far edge, a wall's foot lie behind it).  On the
   constructed streets this lifts precision from 0.93-0.97 to 0.97-1.00 for 16-128 beams at the
   same crossing recall (128 beams: 0.99 -> 0.95); on the ci drive from 0.66 to 0.73.

Bad input never raises deep inside: an empty sweep, non-finite points, a sweep with no ground or no
ring structure give an all-False mask with ``status`` saying why.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

import numpy as np
from scipy.ndimage import binary_dilation, median_filter, minimum_filter1d
from scipy.spatial import cKDTree

__all__ = ["LidarCurbParams", "LidarCurbs", "detect_curbs", "detect_curb_points", "rings_from_elevation"]


@dataclass(frozen=True)
class LidarCurbParams:
    """The detector's parameters (metres, degrees)."""

    sector_deg: float = 2.0  # ground grid: azimuth sector
    bin_m: float = 1.0  # ground grid: range bin
    ground_window_m: float = 3.0  # per sector: running minimum over this much range
    ground_tol_m: float = 0.05  # a ground cell has at least ``ground_points`` returns this close to its lowest
    ground_points: int = 3
    max_below_m: float = 0.25  # curb candidates: height above ground at least -this
    max_above_m: float = 0.45  # ... at most this; a window reaching higher is a car, wall or pole
    window_m: float = 1.0  # ring features: the window's half length (arc length along the ring) ...
    gap_m: float = 0.5  # ... less this much around the point: the two sides compared
    min_side_points: int = 2  # points needed on each side for a feature
    min_step_m: float = 0.05  # a curb's height step: at least ...
    max_step_m: float = 0.30  # ... at most
    max_rough_m: float = 0.03  # each side's z standard deviation at most (grass, bushes, clutter are rough)
    keep_m: float = 0.15  # edge localisation: keep points within this of the run's point on the face ...
    face_tol: float = 0.3  # ... which lies within this (x the step) of mid-height between the two sides
    high_cell_m: float = 0.25  # no high return (> max_above_m) in the same or a neighbouring cell of this size
    edge_sector_deg: float = 1.0  # first edge outward: per azimuth sector of this width (0: off) only ...
    behind_m: float = 0.4  # ... the detections within this of the nearest one
    link_m: float = 2.0  # continuity: neighbours of other rings within this (16-beam rings meet a curb metres apart)
    min_neighbors: int = 1  # ... at least this many
    min_range_m: float = 2.0  # returns nearer than this (the vehicle itself) are ignored
    max_range_m: float = 60.0
    ring_gap_deg: float = 0.12  # rings from elevation: a gap this wide between elevations separates rings


@dataclass
class LidarCurbs:
    """The detector's result for every input point."""

    mask: np.ndarray  # (N,) bool: on a curb
    score: np.ndarray  # (N,) float32 in [0, 1]: curb evidence (0 where no feature)
    height_m: np.ndarray  # (N,) float32: height above the estimated ground (NaN where none)
    rings: np.ndarray  # (N,) int32: the ring of each point (-1: none)
    status: str = "ok"
    counts: dict = field(default_factory=dict)
    step_m: np.ndarray | None = None  # (N,) float32: the ring-wise height step at each point (NaN: no feature)


def _params(params: LidarCurbParams | None, overrides: dict) -> LidarCurbParams:
    base = params or LidarCurbParams()
    unknown = set(overrides) - {f.name for f in fields(LidarCurbParams)}
    if unknown:
        raise TypeError(f"detect_curbs: unknown parameter(s) {sorted(unknown)}; known: {sorted(asdict(base))}")
    return LidarCurbParams(**{**asdict(base), **overrides}) if overrides else base


def rings_from_elevation(points: np.ndarray, origin=(0.0, 0.0, 0.0), gap_deg: float = 0.12) -> np.ndarray:
    """Ring index per point from its elevation angle seen from ``origin``: elevations sorted, a new
    ring wherever consecutive distinct elevations are more than ``gap_deg`` apart."""
    q = np.asarray(points, dtype=np.float64) - np.asarray(origin, dtype=np.float64)
    el = np.degrees(np.arctan2(q[:, 2], np.hypot(q[:, 0], q[:, 1])))
    order = np.argsort(el, kind="stable")
    starts = np.concatenate([[False], np.diff(el[order]) > gap_deg])
    rings = np.empty(len(q), np.int32)
    rings[order] = np.cumsum(starts)
    return rings


def _ground(xy: np.ndarray, z: np.ndarray, r: np.ndarray, p: LidarCurbParams) -> np.ndarray:
    """Ground height under every point (NaN where its sector has no ground), from the polar grid."""
    n_sec = max(1, int(round(360.0 / p.sector_deg)))
    n_bin = max(1, int(np.ceil(p.max_range_m / p.bin_m)))
    sec = ((np.degrees(np.arctan2(xy[:, 1], xy[:, 0])) + 180.0) / (360.0 / n_sec)).astype(np.int64) % n_sec
    rbin = np.minimum((r / p.bin_m).astype(np.int64), n_bin - 1)
    cell = sec * n_bin + rbin
    order = _sort_small_ints(cell)
    sorted_cell = cell[order]
    start = np.flatnonzero(np.concatenate([[True], sorted_cell[1:] != sorted_cell[:-1]]))
    grid = np.full(n_sec * n_bin, np.inf)
    grid[sorted_cell[start]] = np.minimum.reduceat(z[order], start)  # the lowest return of each cell
    near = z - grid[cell] <= p.ground_tol_m  # a cell is ground where a few returns lie on its lowest level
    grid[np.bincount(cell[near], minlength=n_sec * n_bin) < p.ground_points] = np.inf
    grid = grid.reshape(n_sec, n_bin)
    window = max(1, int(round(p.ground_window_m / p.bin_m)))
    grid = minimum_filter1d(grid, 2 * window + 1, axis=1, mode="nearest")  # cars' roofs are not ground
    grid = np.where(np.isfinite(grid), grid, np.nan)
    smooth = median_filter(
        np.nan_to_num(grid, nan=np.nanmedian(grid) if np.isfinite(grid).any() else 0.0), size=(3, 1), mode="wrap"
    )
    grid = np.where(np.isfinite(grid), np.minimum(grid, smooth + 0.05), np.nan)
    return grid.reshape(-1)[cell]


def _sort_small_ints(keys: np.ndarray) -> np.ndarray:
    """Stable argsort of non-negative integer keys; radix passes of 16 bits (numpy sorts 16-bit
    integers by radix), O(N) where a comparison sort is O(N log N)."""
    keys = np.asarray(keys, dtype=np.int64)
    order = np.argsort((keys & 0xFFFF).astype(np.uint16), kind="stable")
    shift = 16
    while (keys >> shift).any():
        order = order[np.argsort(((keys[order] >> shift) & 0xFFFF).astype(np.uint16), kind="stable")]
        shift += 16
    return order


def _ring_order(rings: np.ndarray, az: np.ndarray) -> np.ndarray:
    """Points sorted by ring, then azimuth (in 2^16 bins of the turn)."""
    azbin = ((az + np.pi) * (65535 / (2 * np.pi))).astype(np.int64)
    return _sort_small_ints(rings.astype(np.int64) * 65536 + azbin)


def _cumulative(values: np.ndarray) -> np.ndarray:
    """Prefix sums with a leading 0: the sum of ``values[a:b]`` is ``c[b] - c[a]``."""
    c = np.empty(len(values) + 1)
    c[0] = 0.0
    np.cumsum(values, out=c[1:])
    return c


def _side(sums: tuple, a: np.ndarray, b: np.ndarray):
    """Per window side ``[a, b)``: mean z and its standard deviation, from prefix sums of z, z^2."""
    cz, czz = (c[b] - c[a] for c in sums)
    n = np.maximum(b - a, 1)
    mz = cz / n
    return mz, np.sqrt(np.maximum(czz / n - mz**2, 0.0))


def _features(s: np.ndarray, z: np.ndarray, high: np.ndarray, p: LidarCurbParams):
    """Per point (in ring order; ``s`` arc length made increasing across rings): the step between
    the two sides of its window (arc length ``gap_m``..``window_m`` before and after it: a ring
    that meets a curb at a grazing angle runs down the face over most of a metre, so the face
    itself is left out), the sides' larger roughness, and whether the window stays low."""
    lo_out = np.searchsorted(s, s - p.window_m, side="left")
    lo_in = np.searchsorted(s, s - p.gap_m, side="right")
    hi_in = np.searchsorted(s, s + p.gap_m, side="left")
    hi_out = np.searchsorted(s, s + p.window_m, side="right")
    sums = (_cumulative(z), _cumulative(z * z))
    ml, rl = _side(sums, lo_out, lo_in)
    mr, rr = _side(sums, hi_in, hi_out)
    c_high = _cumulative(high)
    low = c_high[hi_out] == c_high[lo_out]
    ok = (lo_in - lo_out >= p.min_side_points) & (hi_out - hi_in >= p.min_side_points)
    return np.where(ok, np.abs(mr - ml), 0.0), (ml + mr) / 2, np.maximum(rl, rr), low


def _localise(cand: np.ndarray, off: np.ndarray, s: np.ndarray, ring: np.ndarray, p: LidarCurbParams) -> np.ndarray:
    """In every run of consecutive candidates along a ring, the points within ``keep_m`` of the
    run's point on the face: the one nearest mid-height between the two sides (``off``: its height
    off mid-height, relative to the step); a run without a point within ``face_tol`` of mid-height
    never climbed the step (a ring running beside a curb on the road) and is dropped."""
    if not cand.any():
        return np.zeros_like(cand)
    prev = np.concatenate([[False], cand[:-1]])
    new_ring = np.concatenate([[True], ring[1:] != ring[:-1]])
    ids = (np.cumsum(cand & (~prev | new_ring)) - 1)[cand]
    order = np.lexsort((off[cand], ids))
    first = order[np.concatenate([[True], ids[order][1:] != ids[order][:-1]])]
    best_s, best_off = np.empty(ids.max() + 1), np.empty(ids.max() + 1)
    best_s[ids[first]], best_off[ids[first]] = s[cand][first], off[cand][first]
    out = np.zeros_like(cand)
    out[cand] = (np.abs(s[cand] - best_s[ids]) <= p.keep_m) & (best_off[ids] <= p.face_tol)
    return out


def _beside_high(xy: np.ndarray, xy_high: np.ndarray, cell_m: float) -> np.ndarray:
    """Points with a high return (a wall, a car, a pole) in their ``cell_m`` grid cell or one next to
    it, in the ground plane: the foot of a vertical surface is a step along the ring too, but other
    rings hit the same place higher up."""
    if not len(xy_high) or not len(xy):
        return np.zeros(len(xy), bool)
    lo = xy_high.min(0) - cell_m
    shape = ((xy_high.max(0) - lo) / cell_m).astype(np.int64) + 3
    grid = np.zeros(shape, bool)
    ij = ((xy_high - lo) / cell_m).astype(np.int64)
    grid[ij[:, 0], ij[:, 1]] = True
    grid = binary_dilation(grid, np.ones((3, 3), bool))
    ij = np.floor((xy - lo) / cell_m).astype(np.int64)
    inside = (ij >= 0).all(1) & (ij < shape).all(1)
    out = np.zeros(len(xy), bool)
    out[inside] = grid[ij[inside, 0], ij[inside, 1]]
    return out


def _first_edge(xy: np.ndarray, sector_deg: float, behind_m: float) -> np.ndarray:
    """Per azimuth sector around the sensor, the detections within ``behind_m`` of the nearest one
    (``sector_deg`` 0: all): the road's boundary is the first edge outward."""
    if sector_deg <= 0 or not len(xy):
        return np.ones(len(xy), bool)
    r = np.hypot(xy[:, 0], xy[:, 1])
    sec = ((np.degrees(np.arctan2(xy[:, 1], xy[:, 0])) + 180.0) // sector_deg).astype(np.int64)
    nearest = np.full(sec.max() + 1, np.inf)
    np.minimum.at(nearest, sec, r)
    return r <= nearest[sec] + behind_m


def _continuity(xy: np.ndarray, ring: np.ndarray, p: LidarCurbParams) -> np.ndarray:
    """Points with at least ``min_neighbors`` others of another ring within ``link_m``."""
    if len(xy) < 2:
        return np.zeros(len(xy), bool)
    pairs = cKDTree(xy).query_pairs(p.link_m, output_type="ndarray")
    pairs = pairs[ring[pairs[:, 0]] != ring[pairs[:, 1]]]
    n = np.bincount(pairs.ravel(), minlength=len(xy))
    return n >= p.min_neighbors


def _empty(n: int, rings: np.ndarray, status: str, counts: dict | None = None) -> LidarCurbs:
    return LidarCurbs(
        np.zeros(n, bool), np.zeros(n, np.float32), np.full(n, np.nan, np.float32), rings, status, counts or {}
    )


def detect_curbs(
    points: np.ndarray,
    rings: np.ndarray | None = None,
    origin=(0.0, 0.0, 0.0),
    params: LidarCurbParams | None = None,
    **overrides,
) -> LidarCurbs:
    """The detector (module docstring) on one sweep or a few merged; ``overrides``: fields of
    :class:`LidarCurbParams`."""
    p = _params(params, overrides)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"detect_curbs: points must be (N, 3), got shape {pts.shape}")
    n = len(pts)
    ring = np.full(n, -1, np.int32)
    finite = np.isfinite(pts).all(axis=1)
    q = pts - np.asarray(origin, dtype=np.float64)
    r = np.hypot(q[:, 0], q[:, 1])
    use = finite & (r >= p.min_range_m) & (r <= p.max_range_m)
    if rings is not None:
        rings = np.asarray(rings)
        if rings.shape != (n,):
            raise ValueError(f"detect_curbs: rings must be ({n},), got shape {rings.shape}")
        ring[use] = rings[use].astype(np.int32)
    elif use.any():
        ring[use] = rings_from_elevation(pts[use], origin, p.ring_gap_deg)
    counts = {"points": n, "nonfinite": int((~finite).sum()), "in_range": int(use.sum())}
    if use.sum() < 10:
        return _empty(n, ring, "empty sweep" if n == 0 else "too few finite points in range", counts)
    idx = np.flatnonzero(use)
    ground = _ground(q[idx, :2], q[idx, 2], r[idx], p)
    h = q[idx, 2] - ground
    if not np.isfinite(ground).any():
        return _empty(n, ring, "no ground found", counts)
    return _detect(idx, q, h, ring, n, p, counts)


def _detect(idx, q, h, ring, n, p: LidarCurbParams, counts: dict) -> LidarCurbs:
    """Steps 2-4 on the points ``idx`` in range, with their height above ground ``h``."""
    az = np.arctan2(q[idx, 1], q[idx, 0])
    order = _ring_order(ring[idx], az)
    o = idx[order]
    rg, z, hh = ring[o], q[o, 2], h[order]
    seg = np.hypot(np.diff(q[o, 0]), np.diff(q[o, 1]))
    seg[rg[1:] != rg[:-1]] = 1e3  # windows never reach across rings
    s = np.concatenate([[0.0], np.cumsum(seg)])
    band = np.isfinite(hh) & (hh >= -p.max_below_m) & (hh <= p.max_above_m)
    step, mid, rough, low = _features(s, z, np.isfinite(hh) & (hh > p.max_above_m), p)
    cand = band & low & (step >= p.min_step_m) & (step <= p.max_step_m) & (rough <= p.max_rough_m)
    high = np.isfinite(hh) & (hh > p.max_above_m)
    cand[cand] = ~_beside_high(q[o[cand], :2], q[o[high], :2], p.high_cell_m)
    off = (z - mid) / np.maximum(step, 1e-6)  # on the face: near 0; the top level: +0.5; the road: -0.5
    kept = _localise(cand, np.abs(off), s, rg, p) & (off <= p.face_tol)  # the top level behind the edge is no curb
    kept[kept] = _continuity(q[o[kept], :2], rg[kept], p)
    kept[kept] = _first_edge(q[o[kept], :2], p.edge_sector_deg, p.behind_m)
    mask = np.zeros(n, bool)
    mask[o[kept]] = True
    score = np.zeros(n, np.float32)
    score[o] = np.where(cand, np.clip(step / p.max_step_m, 0, 1) * np.clip(1 - rough / p.max_rough_m, 0, 1), 0)
    height = np.full(n, np.nan, np.float32)
    height[o] = hh
    steps = np.full(n, np.nan, np.float32)
    steps[o] = np.where(band & (step > 0), step, np.nan)
    counts.update({"ground_band": int(band.sum()), "step_candidates": int(cand.sum()), "curb": int(mask.sum())})
    return LidarCurbs(mask, score, height, ring, "ok", counts, steps)


def detect_curb_points(points: np.ndarray, rings: np.ndarray | None = None, **params) -> np.ndarray:
    """(N,) bool: the returns on a curb (see :func:`detect_curbs`; ``params``: ``origin`` and the
    fields of :class:`LidarCurbParams`)."""
    return detect_curbs(points, rings, **params).mask
