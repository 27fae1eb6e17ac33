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
   sides' roughness (standard deviation of z), their slopes (least-squares lines of z along the
   ring) and the window's top above ground.  A curb point has a step of ``min_step_m``..
   ``max_step_m`` between the means and at least ``min_step_m`` between the two sides' lines
   extrapolated to the point, smooth sides (``max_rough_m``: grass and bushes are rough), level
   sides (``max_side_slope``: a driveway ramp or a curb cut's flare rises 10-15 cm over a metre or
   two, which the means read as a step but the lines, meeting at the point, do not), and nothing
   higher than ``max_above_m`` in its window nor, in the ground plane,
   within a ``high_cell_m`` grid cell of it (the foot of a wall, a car or a pole is a step along the
   ring too, but other rings hit the same place higher up).
   The sides leave out the middle because a ring that meets a curb at a grazing angle runs down its
   face over most of a metre (measured on the constructed street: with sides touching the point,
   those crossings read a 4 cm step and were lost).  The slope and extrapolated-step tests were
   chosen on the constructed streets (a 10 % ramp without a curb: 985 -> 18 detections at 128
   beams; precision 0.96-1.00 -> 0.99-1.00 at the same crossing recall) and the ci drive
   (precision@0.2 0.737 -> 0.787); on the default drive (held out) they take precision@0.2 from
   0.890 to 0.937 (the false positives were blobs behind lowered curbs, where the sidewalk ramps
   down) at recall 0.714 -> 0.684 of the map's curb length within 20 m of the route.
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

**Speed**: the per-point passes are compiled with numba (``cache=True``: compiled once per machine,
about 11 s, then loaded in 0.5 s): the ground grid and ring order are counting passes (no sort), the
ring windows four pointers that only move forward over prefix sums, the high-return test and the
continuity test grids.  One 64-beam sweep of 96,740 points takes 8-9 ms on one core, 0.11x the plain
height-range baseline's time and 0.18x the NumPy version this replaced (47 ms), with identical detections
(``benchmarks/bench_lidar.py``).

Bad input never raises deep inside: an empty sweep, non-finite points, a sweep with no ground or no
ring structure give an all-False mask with ``status`` saying why.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

import numpy as np
from numba import njit

from curbkit.geometry.arrays import counting_order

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
    max_side_slope: float = 0.15  # each side's slope dz/ds along the ring at most (ramps, driveway flares slope)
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
    """Ring index per point from its elevation angle seen from ``origin``: a new ring wherever
    consecutive occupied elevations (in bins of 0.005 degrees: a counting pass, no sort) lie more
    than ``gap_deg`` apart; -1 for non-finite points."""
    pts = np.ascontiguousarray(points, dtype=np.float64)
    use, r, _, _ = _polar(pts, np.asarray(origin, dtype=np.float64), 0.0, np.inf)
    return _elevation_rings(pts, use, np.asarray(origin, dtype=np.float64), r, gap_deg)


@njit(cache=True, nogil=True, fastmath=True)
def _atan2(y, x):  # pragma: no cover - compiled
    """atan2 to 4e-8 rad (a minimax polynomial on [0, 1], octants by symmetry): 4x libm's."""
    ax, ay = abs(x), abs(y)
    hi, lo = max(ax, ay), min(ax, ay)
    if hi == 0.0:
        return 0.0
    t = lo / hi
    t2 = t * t
    a = -0.0040540580
    for c in (0.0218612288, -0.0559098861, 0.0964200441, -0.1390853351, 0.1994653599, -0.3332985605, 0.9999993329):
        a = a * t2 + c
    a *= t
    if ay > ax:
        a = math.pi / 2 - a
    if x < 0:
        a = math.pi - a
    return -a if y < 0 else a


@njit(cache=True, nogil=True)
def _polar(pts, origin, min_r, max_r):  # pragma: no cover - compiled
    """Per point: in range (finite, ``min_r`` <= range <= ``max_r``), ground-plane range and azimuth
    about ``origin``; and the number of non-finite points."""
    n = len(pts)
    use = np.zeros(n, np.bool_)
    r = np.full(n, np.nan)
    az = np.full(n, np.nan)
    nonfinite = 0
    for i in range(n):
        x, y, z = pts[i, 0] - origin[0], pts[i, 1] - origin[1], pts[i, 2] - origin[2]
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            nonfinite += 1
            continue
        r[i] = math.sqrt(x * x + y * y)
        az[i] = _atan2(y, x)
        use[i] = min_r <= r[i] <= max_r
    return use, r, az, nonfinite


@njit(cache=True, nogil=True)
def _elevation_rings(pts, use, origin, r, gap_deg):  # pragma: no cover - compiled
    res = 0.005
    n_bins = int(180.0 / res) + 2
    b = np.full(len(pts), -1, np.int64)
    occupied = np.zeros(n_bins, np.bool_)
    for i in range(len(pts)):
        if use[i]:
            b[i] = int((math.degrees(_atan2(pts[i, 2] - origin[2], r[i])) + 90.0) / res)
            occupied[b[i]] = True
    ring_of_bin = np.full(n_bins, -1, np.int64)
    ring, last = -1, -(10**9)
    for k in range(n_bins):
        if occupied[k]:
            if ring < 0 or (k - last) * res > gap_deg:
                ring += 1
            ring_of_bin[k] = ring
            last = k
    rings = np.full(len(pts), -1, np.int32)
    for i in range(len(pts)):
        if b[i] >= 0:
            rings[i] = ring_of_bin[b[i]]
    return rings


def _ground(az: np.ndarray, r: np.ndarray, z: np.ndarray, p: LidarCurbParams) -> np.ndarray:
    """Ground height under every point (NaN where its cell has no ground), from the polar grid
    (``az`` azimuth in radians, ``r`` range in the ground plane; NaN: not in range)."""
    n_sec = max(1, int(round(360.0 / p.sector_deg)))
    n_bin = max(1, int(np.ceil(p.max_range_m / p.bin_m)))
    cell, grid = _cell_ground(az, r, z, n_sec, n_bin, p.bin_m, p.ground_tol_m, p.ground_points)
    window = max(1, int(round(p.ground_window_m / p.bin_m)))
    return np.append(_smooth_ground(grid.reshape(n_sec, n_bin), window), np.nan)[cell]  # cell -1: the NaN


@njit(cache=True, nogil=True)
def _smooth_ground(grid, window):  # pragma: no cover - compiled
    """The cells' ground: per sector the running minimum over ``window`` bins either side (a parked
    car's roof never becomes ground), then at most 5 cm above the median of the sector and its two
    neighbours (empty cells counted at the median of all); NaN where a cell has no ground."""
    n_sec, n_bin = grid.shape
    low = np.full((n_sec, n_bin), np.nan)
    for i in range(n_sec):
        for b in range(n_bin):
            m = np.inf
            for k in range(max(b - window, 0), min(b + window + 1, n_bin)):
                m = min(m, grid[i, k])
            if m < np.inf:
                low[i, b] = m
    finite = low.ravel()[np.isfinite(low.ravel())]
    fill = np.median(finite) if len(finite) else 0.0
    out = np.full((n_sec * n_bin), np.nan)
    for i in range(n_sec):
        for b in range(n_bin):
            if not np.isfinite(low[i, b]):
                continue
            a, c, e = low[(i - 1) % n_sec, b], low[i, b], low[(i + 1) % n_sec, b]
            a, e = (a if np.isfinite(a) else fill), (e if np.isfinite(e) else fill)
            med = max(min(a, c), min(max(a, c), e))
            out[i * n_bin + b] = min(c, med + 0.05)
    return out


@njit(cache=True, nogil=True)
def _cell_ground(az, r, z, n_sec, n_bin, bin_m, tol, min_points):  # pragma: no cover - compiled
    """Each point's cell (-1: not in range) and per cell the lowest return, where at least
    ``min_points`` returns lie within ``tol`` of it (else +inf: the cell has no ground)."""
    n = len(z)
    cell = np.full(n, -1, np.int64)
    grid = np.full(n_sec * n_bin, np.inf)
    for i in range(n):
        if math.isfinite(r[i]):
            sec = int((math.degrees(az[i]) + 180.0) / (360.0 / n_sec)) % n_sec
            cell[i] = sec * n_bin + min(int(r[i] / bin_m), n_bin - 1)
            grid[cell[i]] = min(grid[cell[i]], z[i])
    count = np.zeros(n_sec * n_bin, np.int64)
    for i in range(n):
        if cell[i] >= 0 and z[i] - grid[cell[i]] <= tol:
            count[cell[i]] += 1
    for k in range(n_sec * n_bin):
        if count[k] < min_points:
            grid[k] = np.inf
    return cell, grid


def _ring_order(rings: np.ndarray, az: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The points ``idx`` sorted by ring, then azimuth (in 2^16 bins of the turn); stable."""
    ring = rings[idx].astype(np.int64)
    ring -= ring.min()
    if ring.max() > 1 << 20:  # sparse laser ids: numbered densely first
        ring = np.unique(ring, return_inverse=True)[1].astype(np.int64)
    return _counting_order(ring, az, idx)


@njit(cache=True, nogil=True)
def _counting_order(ring, az, idx):  # pragma: no cover - compiled
    """``idx`` in stable order by (``ring``, azimuth bin): two counting sorts, O(N + keys) where a
    comparison sort is O(N log N)."""
    azbin = np.empty(len(idx), np.int64)
    for i in range(len(idx)):
        azbin[i] = int((az[idx[i]] + np.pi) * (65535 / (2 * np.pi)))
    order = counting_order(ring, counting_order(azbin, np.arange(len(idx))))
    return idx[order]


@njit(cache=True, nogil=True)
def _ring_features(pts, origin, o, h, ring, p):  # pragma: no cover - compiled
    """Per point in ring order (``o``): the arc length ``s`` (increasing across rings, which a 1 km
    jump keeps apart), then over the window's two sides (arc length ``gap_m``..``window_m`` before
    and after the point, found with four pointers that only move forward) the step between the
    sides' mean heights, their mid-height and the larger side's z standard deviation; and whether
    the point is a step candidate: in the height band, a step of ``min_step_m``..``max_step_m``,
    smooth sides, no high return (``h`` above ``max_above_m``) in the window.  ``p``: the
    parameters as a tuple (see :func:`_kernel_params`)."""
    window, gap, min_side, band_lo, band_hi, min_step, max_step, max_rough, max_slope = p
    n = len(o)
    hh = np.empty(n)
    for i in range(n):
        hh[i] = h[o[i]]
    s, cz, czz, cs, css, csz, ch = _ring_sums(pts, origin, o, ring, hh > band_hi)
    step = np.zeros(n)
    steps = np.full(len(pts), np.nan, np.float32)  # per input point: the step where in the band
    mid = np.full(n, np.nan)
    rough = np.full(n, np.nan)
    cand = np.zeros(n, np.bool_)
    a = b = c = d = 0
    for i in range(n):
        while s[a] < s[i] - window:
            a += 1
        while b < n and s[b] <= s[i] - gap:
            b += 1
        while c < n and s[c] < s[i] + gap:
            c += 1
        while d < n and s[d] <= s[i] + window:
            d += 1
        if b - a < min_side or d - c < min_side:
            continue
        nl, nr = b - a, d - c
        ml, mr = (cz[b] - cz[a]) / nl, (cz[d] - cz[c]) / nr
        step[i] = abs(mr - ml)
        if band_lo <= hh[i] <= band_hi and step[i] > 0:
            steps[o[i]] = step[i]
        if not (band_lo <= hh[i] <= band_hi and min_step <= step[i] <= max_step and ch[d] == ch[a]):
            continue
        mid[i] = (ml + mr) / 2
        rough[i] = max(
            math.sqrt(max((czz[b] - czz[a]) / nl - ml * ml, 0.0)), math.sqrt(max((czz[d] - czz[c]) / nr - mr * mr, 0.0))
        )
        bl = _slope(cs[b] - cs[a], css[b] - css[a], cz[b] - cz[a], csz[b] - csz[a], nl)
        br = _slope(cs[d] - cs[c], css[d] - css[c], cz[d] - cz[c], csz[d] - csz[c], nr)
        si = cs[i + 1] - cs[i]  # this point's arc length from its ring's start
        # the step at the point: the two sides' lines extrapolated to it (a ramp's sides meet there)
        at = abs((mr + br * (si - (cs[d] - cs[c]) / nr)) - (ml + bl * (si - (cs[b] - cs[a]) / nl)))
        cand[i] = rough[i] <= max_rough and max(abs(bl), abs(br)) <= max_slope and at >= min_step
    return s, step, mid, rough, cand, steps


@njit(cache=True, nogil=True)
def _ring_sums(pts, origin, o, ring, high):  # pragma: no cover - compiled
    """In ring order (``o``): the arc length ``s`` (a 1 km jump between rings) and prefix sums of
    z, z^2, the ``high`` returns and, for the sides' slopes, of the arc length from the ring's
    start sl, sl^2 and sl * z (small numbers: no cancellation)."""
    n = len(o)
    s = np.empty(n)
    cz, czz, cs, css, csz = np.zeros(n + 1), np.zeros(n + 1), np.zeros(n + 1), np.zeros(n + 1), np.zeros(n + 1)
    ch = np.zeros(n + 1, np.int64)
    sl = 0.0
    for i in range(n):
        k = o[i]
        z = pts[k, 2] - origin[2]
        if i == 0 or ring[k] != ring[o[i - 1]]:
            s[i] = 0.0 if i == 0 else s[i - 1] + 1e3
            sl = 0.0
        else:
            j = o[i - 1]
            ds = math.sqrt((pts[k, 0] - pts[j, 0]) ** 2 + (pts[k, 1] - pts[j, 1]) ** 2)
            s[i] = s[i - 1] + ds
            sl += ds
        cz[i + 1] = cz[i] + z
        czz[i + 1] = czz[i] + z * z
        cs[i + 1] = cs[i] + sl
        css[i + 1] = css[i] + sl * sl
        csz[i + 1] = csz[i] + sl * z
        ch[i + 1] = ch[i] + high[i]
    return s, cz, czz, cs, css, csz, ch


@njit(cache=True, nogil=True)
def _slope(sum_s, sum_ss, sum_z, sum_sz, n):  # pragma: no cover - compiled
    """Least-squares slope dz/ds of one window side from its sums (0 where its points coincide)."""
    var = sum_ss / n - (sum_s / n) ** 2
    return (sum_sz / n - sum_s * sum_z / n**2) / var if var > 1e-9 else 0.0


def _kernel_params(p: LidarCurbParams) -> tuple:
    return (
        p.window_m,
        p.gap_m,
        p.min_side_points,
        -p.max_below_m,
        p.max_above_m,
        p.min_step_m,
        p.max_step_m,
        p.max_rough_m,
        p.max_side_slope,
    )


@njit(cache=True, nogil=True)
def _localise(pos, off, s, ring, keep_m, face_tol):  # pragma: no cover - compiled
    """Of the candidates (``pos``: their places in ring order, ``off``: their height off
    mid-height relative to the step, ``s`` arc length), in every run of consecutive candidates along
    a ring the points within ``keep_m`` of the run's point on the face: the one nearest mid-height
    between the two sides; a run without a point within ``face_tol`` of mid-height never climbed
    the step (a ring running beside a curb on the road) and is dropped."""
    n = len(pos)
    out = np.zeros(n, np.bool_)
    start = 0
    while start < n:
        end = start + 1
        while end < n and pos[end] == pos[end - 1] + 1 and ring[end] == ring[end - 1]:
            end += 1
        best = start
        for k in range(start + 1, end):
            if off[k] < off[best]:
                best = k
        if off[best] <= face_tol:
            for k in range(start, end):
                out[k] = abs(s[k] - s[best]) <= keep_m
        start = end
    return out


@njit(cache=True, nogil=True)
def _beside_high(pts, cand, h, high_m, cell_m):  # pragma: no cover - compiled
    """Of the points ``cand``, those with a high return (``h`` above ``high_m``: a wall, a car, a pole)
    in their ``cell_m`` grid cell or one next to it, in the ground plane: the foot of a vertical
    surface is a step along the ring too, but other rings hit the same place higher up."""
    out = np.zeros(len(cand), np.bool_)
    lo_x = lo_y = np.inf
    hi_x = hi_y = -np.inf
    for k in range(len(pts)):
        if h[k] > high_m:
            lo_x, hi_x = min(lo_x, pts[k, 0]), max(hi_x, pts[k, 0])
            lo_y, hi_y = min(lo_y, pts[k, 1]), max(hi_y, pts[k, 1])
    if not len(cand) or lo_x > hi_x:
        return out
    lo_x, lo_y = lo_x - cell_m, lo_y - cell_m
    nx, ny = int((hi_x - lo_x) / cell_m) + 3, int((hi_y - lo_y) / cell_m) + 3
    grid = np.zeros((nx, ny), np.bool_)
    for k in range(len(pts)):  # every high return marks its cell and the eight around it
        if h[k] > high_m:
            i, j = int((pts[k, 0] - lo_x) / cell_m), int((pts[k, 1] - lo_y) / cell_m)
            for di in range(-1, 2):
                for dj in range(-1, 2):
                    grid[i + di, j + dj] = True
    for m in range(len(cand)):
        k = cand[m]
        i, j = math.floor((pts[k, 0] - lo_x) / cell_m), math.floor((pts[k, 1] - lo_y) / cell_m)
        if 0 <= i < nx and 0 <= j < ny:
            out[m] = grid[i, j]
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


@njit(cache=True, nogil=True)
def _continuity(xy, ring, link_m, min_neighbors):  # pragma: no cover - compiled
    """Points with at least ``min_neighbors`` others of another ring within ``link_m``: a grid of
    ``link_m`` cells, each point against the 3 x 3 cells around its own."""
    n = len(xy)
    out = np.zeros(n, np.bool_)
    if n < 2:
        return out
    lo_x, lo_y = xy[:, 0].min(), xy[:, 1].min()
    nx = int((xy[:, 0].max() - lo_x) / link_m) + 1
    ny = int((xy[:, 1].max() - lo_y) / link_m) + 1
    cx = ((xy[:, 0] - lo_x) / link_m).astype(np.int64)
    cy = ((xy[:, 1] - lo_y) / link_m).astype(np.int64)
    members = counting_order(cx * ny + cy, np.arange(n))
    start = np.zeros(nx * ny + 1, np.int64)
    for k in range(n):
        start[cx[k] * ny + cy[k] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    r2 = link_m * link_m
    for k in range(n):
        found = 0
        for i in range(max(cx[k] - 1, 0), min(cx[k] + 2, nx)):
            for j in range(max(cy[k] - 1, 0), min(cy[k] + 2, ny)):
                for m in members[start[i * ny + j] : start[i * ny + j + 1]]:
                    if ring[m] != ring[k] and (xy[m, 0] - xy[k, 0]) ** 2 + (xy[m, 1] - xy[k, 1]) ** 2 <= r2:
                        found += 1
                if found >= min_neighbors:
                    break
            if found >= min_neighbors:
                break
        out[k] = found >= min_neighbors
    return out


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
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"detect_curbs: points must be (N, 3), got shape {pts.shape}")
    n = len(pts)
    origin = np.asarray(origin, dtype=np.float64).reshape(3)
    use, r, az, nonfinite = _polar(pts, origin, p.min_range_m, p.max_range_m)
    if rings is not None:
        rings = np.asarray(rings)
        if rings.shape != (n,):
            raise ValueError(f"detect_curbs: rings must be ({n},), got shape {rings.shape}")
        ring = np.where(use, rings, -1).astype(np.int32)
    else:
        ring = _elevation_rings(pts, use, origin, r, p.ring_gap_deg)
    idx = np.flatnonzero(use)
    counts = {"points": n, "nonfinite": nonfinite, "in_range": len(idx)}
    if len(idx) < 10:
        return _empty(n, ring, "empty sweep" if n == 0 else "too few finite points in range", counts)
    r[~use] = np.nan
    h = pts[:, 2] - origin[2] - _ground(az, r, pts[:, 2] - origin[2], p)
    if not np.isfinite(h).any():
        return _empty(n, ring, "no ground found", counts)
    return _detect(pts, origin, idx, az, h, ring, p, counts)


def _detect(pts, origin, idx, az, h, ring, p: LidarCurbParams, counts: dict) -> LidarCurbs:
    """Steps 2-5 on the points ``idx`` in range, with every point's azimuth ``az`` and height above
    ground ``h`` (NaN: none)."""
    n = len(pts)
    o = _ring_order(ring, az, idx)
    s, step, mid, rough, cand, steps = _ring_features(pts, origin, o, h, ring, _kernel_params(p))
    pos = np.flatnonzero(cand)
    pos = pos[~_beside_high(pts, o[pos], h, p.max_above_m, p.high_cell_m)]
    off = (pts[o[pos], 2] - origin[2] - mid[pos]) / np.maximum(step[pos], 1e-6)  # face ~0, top +0.5, road -0.5
    on_face = _localise(pos, np.abs(off), s[pos], ring[o[pos]], p.keep_m, p.face_tol)
    kept = pos[on_face & (off <= p.face_tol)]  # the top level behind the edge is no curb
    xy = pts[o[kept], :2] - origin[:2]
    near = _continuity(xy, ring[o[kept]], p.link_m, p.min_neighbors)
    kept = kept[near][_first_edge(xy[near], p.edge_sector_deg, p.behind_m)]
    mask = np.zeros(n, bool)
    mask[o[kept]] = True
    score = np.zeros(n, np.float32)
    score[o[pos]] = np.clip(step[pos] / p.max_step_m, 0, 1) * np.clip(1 - rough[pos] / p.max_rough_m, 0, 1)
    band = np.count_nonzero((h >= -p.max_below_m) & (h <= p.max_above_m))
    counts.update({"ground_band": band, "step_candidates": len(pos), "curb": int(mask.sum())})
    return LidarCurbs(mask, score, h.astype(np.float32), ring, "ok", counts, steps)


def detect_curb_points(points: np.ndarray, rings: np.ndarray | None = None, **params) -> np.ndarray:
    """(N,) bool: the returns on a curb (see :func:`detect_curbs`; ``params``: ``origin`` and the
    fields of :class:`LidarCurbParams`)."""
    return detect_curbs(points, rings, **params).mask
