"""The Delaunay filter's per-vertex passes, compiled (numba): the neighbourhoods of an axis's
vertices, the centring shift, the step split and the curb top's height, and exact distances
from points to a polyline.

The filter used to run these as Python loops over the axis's vertices, one ``cKDTree``
ball query, one median or least-squares split per vertex (394 ms per 10k points of a
constructed curb before issue 19, 1.4 s after its pieces and step line landed).  Here each is
one pass over a grid of the points (cells as wide as the search radius: a vertex's
neighbours lie in its cell and the 8 around it), so no Python list of neighbours is ever
built.  The arithmetic is the same as the loops' (the same medians, linear-interpolation
quantiles and prefix-sum split), so results agree with them to rounding (tested in
``tests/test_filters.py``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "cell_grid",
    "ball_csr",
    "center_shifts",
    "step_windows",
    "step_split",
    "top_heights",
    "polyline_distances",
]


def cell_grid(xy: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Points ``xy`` (N, 2) binned into square cells of ``cell`` metres: (order, start, lo, nx,
    ny), the points of cell (i, j) being ``order[start[i * ny + j]:start[i * ny + j + 1]]``."""
    xy = np.ascontiguousarray(xy, dtype=np.float64)
    lo = xy.min(0) if len(xy) else np.zeros(2)
    ij = np.floor((xy - lo) / cell).astype(np.int64)
    nx, ny = (ij.max(0) + 1) if len(xy) else (1, 1)
    key = ij[:, 0] * ny + ij[:, 1]
    order = np.argsort(key, kind="stable")
    start = np.searchsorted(key[order], np.arange(nx * ny + 1))
    return order, start, lo, int(nx), int(ny)


def ball_csr(queries: np.ndarray, xy: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(indptr, indices): the points of ``xy`` within ``radius`` (ground plane) of each query,
    query ``i``'s at ``indices[indptr[i]:indptr[i + 1]]`` (in cell order, not sorted)."""
    order, start, lo, nx, ny = cell_grid(xy, radius)
    q = np.ascontiguousarray(queries[:, :2], dtype=np.float64)
    return _ball_csr(q, np.ascontiguousarray(xy[:, :2], dtype=np.float64), order, start, lo, nx, ny, radius)


@njit(cache=True, nogil=True)
def _ball_csr(q, xy, order, start, lo, nx, ny, r):  # pragma: no cover - compiled
    counts = np.zeros(len(q) + 1, np.int64)
    for pass_ in range(2):
        if pass_ == 1:
            for i in range(len(q)):
                counts[i + 1] += counts[i]
            indices = np.empty(counts[-1], np.int64)
            fill = counts[:-1].copy()
        for i in range(len(q)):
            ci = int(np.floor((q[i, 0] - lo[0]) / r))
            cj = int(np.floor((q[i, 1] - lo[1]) / r))
            for a in range(max(ci - 1, 0), min(ci + 2, nx)):
                for b in range(max(cj - 1, 0), min(cj + 2, ny)):
                    c = a * ny + b
                    for k in range(start[c], start[c + 1]):
                        j = order[k]
                        dx, dy = xy[j, 0] - q[i, 0], xy[j, 1] - q[i, 1]
                        if dx * dx + dy * dy <= r * r:
                            if pass_ == 0:
                                counts[i + 1] += 1
                            else:
                                indices[fill[i]] = j
                                fill[i] += 1
    return counts, indices


@njit(cache=True, nogil=True)
def _quantile(v, q):  # pragma: no cover - compiled
    """numpy's default (linear) quantile of a 1-D array."""
    s = np.sort(v)
    pos = q * (len(s) - 1)
    lo = int(np.floor(pos))
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


@njit(cache=True, nogil=True)
def center_shifts(axis_xy, tangent, normal, xy, indptr, indices, radius):  # pragma: no cover - compiled
    """Per axis vertex, the median offset along ``normal`` of its ball's points within
    ``radius / 4`` of the line across the axis there (0 with fewer than 5 in the ball or the slab)."""
    shift = np.zeros(len(axis_xy))
    buf = np.empty(indptr[-1] - indptr[0] if len(indptr) else 0)
    for i in range(len(axis_xy)):
        a, b = indptr[i], indptr[i + 1]
        if b - a < 5:
            continue
        n = 0
        for k in range(a, b):
            j = indices[k]
            dx, dy = xy[j, 0] - axis_xy[i, 0], xy[j, 1] - axis_xy[i, 1]
            if abs(dx * tangent[i, 0] + dy * tangent[i, 1]) <= radius / 4:
                buf[n] = dx * normal[i, 0] + dy * normal[i, 1]
                n += 1
        if n >= 5:
            shift[i] = np.median(buf[:n])
    return shift


@njit(cache=True, nogil=True)
def step_split(lat, z, min_step, min_fit, min_side_m):  # pragma: no cover - compiled
    """The lateral position of the best two-level split of the heights ``z`` over ``lat`` (NaN
    where the levels differ by less than ``min_step``, explain less than ``min_fit`` of the
    variance, or either level spans less than ``min_side_m`` across: points on the face alone,
    a lidar detector's candidates, have no ground to split); at least 3 points on either side."""
    n = len(z)
    if n < 6:
        return np.nan
    o = np.argsort(lat)
    ls, zs = lat[o], z[o]
    c1 = np.cumsum(zs)
    c2 = np.cumsum(zs * zs)
    best, kb = np.inf, -1
    for k in range(3, n - 2):  # the split before point k: [0, k) and [k, n)
        sl = c1[k - 1]
        sr = c1[-1] - sl
        sse = c2[-1] - sl * sl / k - sr * sr / (n - k)
        if sse < best:
            best, kb = sse, k
    var = c2[-1] - c1[-1] ** 2 / n
    sl = c1[kb - 1]
    step = (c1[-1] - sl) / (n - kb) - sl / kb
    if abs(step) < min_step or var <= 0 or 1 - best / var < min_fit:
        return np.nan
    if ls[kb - 1] - ls[0] < min_side_m or ls[-1] - ls[kb] < min_side_m:
        return np.nan
    return 0.5 * (ls[kb - 1] + ls[kb])


@njit(cache=True, nogil=True)
def step_windows(
    axis_xy, tangent, normal, pts, indptr, indices, along_m, search_m, top_m, min_step, min_fit, side_m
):  # pragma: no cover - compiled
    """Per axis vertex, its window (the ball's points within ``along_m`` along and ``search_m``
    across the axis, less those ``top_m`` above the window's lowest tenth: car bodies; at least
    10 points at each step, else no window) and the window's step split (:func:`step_split`).
    Returns (shift, wstart, lat, z): vertex ``i``'s window is ``lat[wstart[i]:wstart[i + 1]]``
    (empty: no window) with its heights ``z``; shift NaN where no step was found."""
    m = len(axis_xy)
    shift = np.full(m, np.nan)
    wstart = np.zeros(m + 1, np.int64)
    lat = np.empty(indptr[-1] if len(indptr) else 0)
    z = np.empty(len(lat))
    for i in range(m):
        a, b = indptr[i], indptr[i + 1]
        o = wstart[i]
        wstart[i + 1] = o
        if b - a < 10:
            continue
        n = 0
        for k in range(a, b):
            j = indices[k]
            dx, dy = pts[j, 0] - axis_xy[i, 0], pts[j, 1] - axis_xy[i, 1]
            li = dx * normal[i, 0] + dy * normal[i, 1]
            if abs(dx * tangent[i, 0] + dy * tangent[i, 1]) <= along_m and abs(li) <= search_m:
                lat[o + n] = li
                z[o + n] = pts[j, 2]
                n += 1
        if n < 10:
            continue
        floor = _quantile(z[o : o + n], 0.1)
        kept = 0
        for k in range(o, o + n):  # no car bodies
            if z[k] - floor <= top_m:
                lat[o + kept] = lat[k]
                z[o + kept] = z[k]
                kept += 1
        if kept >= 10:
            wstart[i + 1] = o + kept
            shift[i] = step_split(lat[o : o + kept], z[o : o + kept], min_step, min_fit, side_m)
    return shift, wstart, lat, z


@njit(cache=True, nogil=True)
def top_heights(wstart, lat, z, shift, gap_m):  # pragma: no cover - compiled
    """Per window (NaN: none), the height of the curb's top at the line ``shift`` across the
    axis: the higher of the median heights more than ``gap_m`` before and behind it, the median
    height where one side has fewer than 5 points."""
    top = np.full(len(wstart) - 1, np.nan)
    for i in range(len(top)):
        a, b = wstart[i], wstart[i + 1]
        if b == a:
            continue
        w = z[a:b]
        d = lat[a:b] - shift[i]
        before, behind = w[d < -gap_m], w[d > gap_m]
        if len(before) < 5 or len(behind) < 5:
            top[i] = np.median(w)
        else:
            top[i] = max(np.median(before), np.median(behind))
    return top


def polyline_distances(points: np.ndarray, line: np.ndarray, block: int = 16) -> np.ndarray:
    """Exact distance from every point (N, d) to the polyline ``line`` (M, d), d = 2 or 3."""
    p = np.ascontiguousarray(points, dtype=np.float64)
    v = np.ascontiguousarray(line, dtype=np.float64)
    if len(v) == 1:
        return np.linalg.norm(p - v[0], axis=1)
    lo, hi = np.minimum(v[:-1], v[1:]), np.maximum(v[:-1], v[1:])
    starts = np.arange(0, len(lo), block)
    blo, bhi = np.minimum.reduceat(lo, starts), np.maximum.reduceat(hi, starts)
    # points in grid order: each starts from its predecessor's nearest segment, a tight bound
    order = cell_grid(p[:, :2], 1.0)[0] if len(p) else np.zeros(0, np.int64)
    return _polyline_distances(p, v, lo, hi, blo, bhi, block, order)


@njit(cache=True, nogil=True)
def _box_gap2(x, lo, hi):  # pragma: no cover - compiled
    """Squared distance from point ``x`` to the box [lo, hi]."""
    g = 0.0
    for k in range(len(x)):
        e = lo[k] - x[k]
        if e < 0:
            e = x[k] - hi[k]
        if e > 0:
            g += e * e
    return g


@njit(cache=True, nogil=True)
def _segment_d2(x, v, s):  # pragma: no cover - compiled
    """Squared distance from point ``x`` to segment ``s`` of polyline ``v``."""
    ab, ap = 0.0, 0.0
    for k in range(len(x)):
        ab += (v[s + 1, k] - v[s, k]) ** 2
        ap += (x[k] - v[s, k]) * (v[s + 1, k] - v[s, k])
    t = min(max(ap / max(ab, 1e-12), 0.0), 1.0)
    dd = 0.0
    for k in range(len(x)):
        e = x[k] - (v[s, k] + t * (v[s + 1, k] - v[s, k]))
        dd += e * e
    return dd


@njit(cache=True, nogil=True)
def _polyline_distances(p, v, lo, hi, blo, bhi, block, order):  # pragma: no cover - compiled
    """Per point (visited in ``order``), the best over the segments, skipping each block of
    ``block`` segments, then each segment, whose bounding box is already farther than the best so
    far (which starts at the previous point's nearest segment)."""
    m = len(v) - 1
    out = np.empty(len(p))
    last = 0
    for i in order:
        x = p[i]
        best = _segment_d2(x, v, last)
        for bi in range(len(blo)):
            if _box_gap2(x, blo[bi], bhi[bi]) >= best:
                continue
            for s in range(bi * block, min((bi + 1) * block, m)):
                if _box_gap2(x, lo[s], hi[s]) >= best:
                    continue
                dd = _segment_d2(x, v, s)
                if dd < best:
                    best, last = dd, s
        out[i] = np.sqrt(best)
    return out
