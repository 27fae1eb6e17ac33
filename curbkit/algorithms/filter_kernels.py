"""The Delaunay filter's per-vertex passes, compiled (numba): the centring shift, the step split
and the curb top's height, over the neighbourhoods of an axis's vertices
(:func:`curbkit.geometry.nearest.ball_csr`).

The filter used to run these as Python loops over the axis's vertices, one ``cKDTree``
ball query, one median or least-squares split per vertex (394 ms per 10k points of a
constructed curb before issue 19, 1.4 s after its pieces and step line landed).  Here each is
one pass over the neighbourhoods as one CSR array, so no Python list of neighbours is ever
built.  The arithmetic is the same as the loops' (the same medians, linear-interpolation
quantiles and prefix-sum split), so results agree with them to rounding (tested in
``tests/test_filters.py``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["center_shifts", "step_windows", "step_split", "top_heights"]


@njit(cache=True, nogil=True)
def _quantile(v, q):  # pragma: no cover - compiled
    """The linear-interpolation quantile of a 1-D array (numpy's default method, to rounding): the
    two order statistics it blends, found by one partition, not a sort."""
    pos = q * (len(v) - 1)
    lo = int(np.floor(pos))
    s = np.partition(v, lo)
    a = s[lo]
    if lo + 1 >= len(s):
        return a
    b = s[lo + 1 :].min()  # the (lo + 1)-th smallest
    return a + (b - a) * (pos - lo)


@njit(cache=True, nogil=True)
def _kth(v, k):  # pragma: no cover - compiled
    """The ``k``-th smallest value of a 1-D array (0-based)."""
    return np.partition(v, k)[k]


@njit(cache=True, nogil=True)
def _offsets(p, origin, tangent, normal):  # pragma: no cover - compiled
    """(along, across): point ``p``'s offsets from ``origin`` along ``tangent`` and ``normal`` (xy)."""
    dx, dy = p[0] - origin[0], p[1] - origin[1]
    return dx * tangent[0] + dy * tangent[1], dx * normal[0] + dy * normal[1]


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
            along, across = _offsets(xy[indices[k]], axis_xy[i], tangent[i], normal[i])
            if abs(along) <= radius / 4:
                buf[n] = across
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
def _without_bodies(lat, z, alg, o, n, top_m, body_m):  # pragma: no cover - compiled
    """Compact the window ``[o, o + n)`` of ``lat``, ``z``, ``alg`` in place to the points at most
    ``top_m`` over its lowest tenth and not within ``body_m`` across of one that is higher (car
    bodies and what lies under their sides); returns how many are left."""
    floor = _quantile(z[o : o + n], 0.1)
    tall = np.empty(n)  # where bodies stand, across the axis
    nt = 0
    for k in range(o, o + n):
        if z[k] - floor > top_m:
            tall[nt] = lat[k]
            nt += 1
    tall = np.sort(tall[:nt])
    kept = 0
    for k in range(o, o + n):
        if z[k] - floor > top_m:
            continue
        if body_m > 0 and nt > 0:
            q = np.searchsorted(tall, lat[k])
            if (q < nt and tall[q] - lat[k] <= body_m) or (q > 0 and lat[k] - tall[q - 1] <= body_m):
                continue
        lat[o + kept] = lat[k]
        z[o + kept] = z[k]
        alg[o + kept] = alg[k]
        kept += 1
    return kept


@njit(cache=True, nogil=True)
def _nearest_along(lat, z, alg, o, n, along_min_m, window_points):  # pragma: no cover - compiled
    """Compact the window ``[o, o + n)`` in place to the points no farther along (``alg``) than its
    ``window_points``-th nearest, or ``along_min_m``; returns how many are left."""
    reach = max(along_min_m, _kth(alg[o : o + n].copy(), window_points - 1))
    kept = 0
    for k in range(o, o + n):
        if alg[k] <= reach:
            lat[o + kept] = lat[k]
            z[o + kept] = z[k]
            kept += 1
    return kept


@njit(cache=True, nogil=True)
def step_windows(
    axis_xy,
    tangent,
    normal,
    pts,
    indptr,
    indices,
    along_m,
    search_m,
    top_m,
    body_m,
    min_step,
    min_fit,
    side_m,
    along_min_m=0.0,
    window_points=0,
):  # pragma: no cover - compiled
    """Per axis vertex, its window (the ball's points within ``along_m`` along and ``search_m``
    across the axis, less those ``top_m`` above the window's lowest tenth: car bodies; less those
    within ``body_m`` across of one of them: a body's lower part, such as the end of a car parked at
    the curb, which reaches down to 0.18 m over the road 0.25 m from the curb and would be the higher
    level of a split; a curb's top that passes ``top_m`` with its noise, about 0.3 m high, loses its
    windows to it; with ``window_points`` > 0, of what is left only as far along as its
    ``window_points`` nearest reach, but at least ``along_min_m``: where the points are dense the
    window is short, and a step that moves along the curb is split where it is; at least 10 points
    at each step, else no window) and the window's step split (:func:`step_split`).
    Returns (shift, wstart, lat, z): vertex ``i``'s window is ``lat[wstart[i]:wstart[i + 1]]``
    (empty: no window) with its heights ``z``; shift NaN where no step was found."""
    m = len(axis_xy)
    shift = np.full(m, np.nan)
    wstart = np.zeros(m + 1, np.int64)
    lat = np.empty(indptr[-1] if len(indptr) else 0)
    z = np.empty(len(lat))
    alg = np.empty(len(lat))  # |along|
    for i in range(m):
        a, b = indptr[i], indptr[i + 1]
        o = wstart[i]
        wstart[i + 1] = o
        if b - a < 10:
            continue
        n = 0
        for k in range(a, b):
            j = indices[k]
            along, li = _offsets(pts[j], axis_xy[i], tangent[i], normal[i])
            if abs(along) <= along_m and abs(li) <= search_m:
                lat[o + n] = li
                z[o + n] = pts[j, 2]
                alg[o + n] = abs(along)
                n += 1
        if n < 10:
            continue
        kept = _without_bodies(lat, z, alg, o, n, top_m, body_m)
        if window_points > 0 and kept > window_points:
            kept = _nearest_along(lat, z, alg, o, kept, along_min_m, window_points)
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
