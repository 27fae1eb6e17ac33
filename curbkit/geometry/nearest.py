"""Neighbourhood and nearest-segment queries, compiled (numba).

* :func:`cell_grid` / :func:`ball_csr`: the points within a radius of each query, from a grid of
  cells as wide as the radius (a query's neighbours lie in its cell and the 8 around it), as
  one CSR array: no Python list per query, as ``cKDTree.query_ball_point`` returns;
  :func:`count_within`: only how many.
* :class:`SegmentIndex`: the exact nearest segment of a set of segments (an HD map's curbs, a
  filter's axis) for every query point.  The best so far starts at the previous query's nearest
  segment (queries run in grid order, so neighbours follow each other).  Within one grid cell
  (``cell_m``: 2 m for an HD map, four segments' length for a filter's axis) of it, the cells that
  disk touches list every segment that could be nearer; farther out, consecutive segments are
  grouped in blocks of 16 and blocks in super-blocks of 16, each with its bounding box, and a
  query visits a box only while it is nearer than the best.  An ``upper_bound`` starts the best
  there: a point farther from every segment costs one disk of cells.  This replaced a k-d
  tree over segment samples with exact re-checks (``CurbIndex`` before issue 19), which spent
  most of the evaluation stage's time.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["cell_grid", "grid_order", "ball_csr", "count_within", "SegmentIndex"]


def cell_grid(xy: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Points ``xy`` (N, 2) binned into square cells of ``cell`` metres: (order, start, lo, nx,
    ny), the points of cell (i, j) being ``order[start[i * ny + j]:start[i * ny + j + 1]]``."""
    xy = np.ascontiguousarray(xy[:, :2], dtype=np.float64)
    lo = xy.min(0) if len(xy) else np.zeros(2)
    ij = np.floor((xy - lo) / cell).astype(np.int64)
    nx, ny = (ij.max(0) + 1) if len(xy) else (1, 1)
    order, start = _bins(ij[:, 0] * ny + ij[:, 1], nx * ny)
    return order, start, lo, int(nx), int(ny)


def _bins(keys: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(order, start): the items sorted by their bin ``keys`` (stable), bin ``k``'s being
    ``order[start[k]:start[k + 1]]``, for bins 0..n-1."""
    order = np.argsort(keys, kind="stable")
    return order, np.searchsorted(keys[order], np.arange(n + 1))


def grid_order(xy: np.ndarray, cell: float = 1.0) -> np.ndarray:
    """The points' indices ordered cell by cell (``cell`` metres, row-major): near points near in
    the order."""
    xy = np.asarray(xy, dtype=np.float64)[:, :2]
    if len(xy) == 0:
        return np.zeros(0, np.int64)
    ij = np.floor((xy - xy.min(0)) / cell).astype(np.int64)
    return np.argsort(ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1], kind="stable")


def ball_csr(queries: np.ndarray, xy: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(indptr, indices): the points of ``xy`` within ``radius`` (ground plane) of each query,
    query ``i``'s at ``indices[indptr[i]:indptr[i + 1]]`` (in cell order, not sorted)."""
    order, start, lo, nx, ny = cell_grid(xy, radius)
    q = np.ascontiguousarray(queries[:, :2], dtype=np.float64)
    return _ball_csr(q, np.ascontiguousarray(xy[:, :2], dtype=np.float64), order, start, lo, nx, ny, radius)


def count_within(queries: np.ndarray, xy: np.ndarray, radius: float) -> np.ndarray:
    """(M,) i8: how many points of ``xy`` lie within ``radius`` (ground plane) of each query."""
    if not len(xy) or not len(queries):
        return np.zeros(len(queries), np.int64)
    return np.diff(ball_csr(queries, xy, radius)[0]).astype(np.int64)


@njit(cache=True, nogil=True)
def _ball_csr(q, xy, order, start, lo, nx, ny, r):  # pragma: no cover - compiled
    counts = np.zeros(len(q) + 1, np.int64)
    indices = np.zeros(0, np.int64)
    fill = counts[:-1].copy()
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


class SegmentIndex:
    """Exact nearest-segment queries against segments ``a[k] -> b[k]`` (M, d), d = 2 or 3; grid
    cells of ``cell_m`` (at least; an HD map's long segments: 2 m, a filter's 0.1 m axis: finer)."""

    def __init__(self, a: np.ndarray, b: np.ndarray, block: int = 16, cell_m: float = 2.0) -> None:
        self.a = np.ascontiguousarray(a, dtype=np.float64)
        self.b = np.ascontiguousarray(b, dtype=np.float64)
        if self.a.shape != self.b.shape or self.a.ndim != 2 or len(self.a) == 0:
            raise ValueError(f"segments: expected two equal (M, d) arrays, M > 0, got {self.a.shape}, {self.b.shape}")
        self.block = block
        lo, hi = np.minimum(self.a, self.b), np.maximum(self.a, self.b)
        starts = np.arange(0, len(lo), block)
        blo, bhi = np.minimum.reduceat(lo, starts), np.maximum.reduceat(hi, starts)
        sstarts = np.arange(0, len(blo), block)
        self._boxes = (lo, hi, blo, bhi, np.minimum.reduceat(blo, sstarts), np.maximum.reduceat(bhi, sstarts))
        self._grid = _segment_grid(lo[:, :2], hi[:, :2], cell_m)

    def query(self, points: np.ndarray, upper_bound: float = np.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(distance, segment, t) per point: the nearest segment, the distance to it and where its
        nearest point lies on it (0 at ``a``, 1 at ``b``).  Points with no segment nearer than
        ``upper_bound`` get distance inf, segment -1 and t nan (as ``cKDTree.query``'s
        ``distance_upper_bound``: far points cost a few cells, not a scan)."""
        p = np.ascontiguousarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != self.a.shape[1]:
            raise ValueError(f"points: expected (N, {self.a.shape[1]}), got {p.shape}")
        if not upper_bound > 0:
            raise ValueError(f"upper_bound: expected > 0, got {upper_bound!r}")
        ub2 = float(upper_bound) ** 2 if upper_bound < 1e150 else np.inf  # no overflow of the square
        d2, seg, t = _nearest(p, self.a, self.b, *self._boxes, self.block, *self._grid, grid_order(p), ub2)
        return np.sqrt(d2), seg, t


def _segment_grid(lo: np.ndarray, hi: np.ndarray, cell_m: float = 2.0, max_cells: int = 4_000_000):
    """Every segment listed under each grid cell its bounding box overlaps (ground plane): (origin,
    cell size, nx, ny, start, segments), the segments of cell (i, j) being
    ``segments[start[i * ny + j]:start[i * ny + j + 1]]``.  Cells of ``cell_m`` (an HD map's: 2 m),
    coarser where the map's extent would need more than ``max_cells``."""
    origin = lo.min(0)
    extent = np.maximum(hi.max(0) - origin, 1e-9)
    cell = max(cell_m, float(np.sqrt(extent[0] * extent[1] / max_cells)))
    n = np.floor(extent / cell).astype(np.int64) + 1
    i0, i1 = np.floor((lo - origin) / cell).astype(np.int64), np.floor((hi - origin) / cell).astype(np.int64)
    span = (i1 - i0 + 1).prod(1)
    seg = np.repeat(np.arange(len(lo)), span)
    k = np.arange(len(seg)) - np.repeat(np.cumsum(span) - span, span)  # position within each segment's cells
    w = np.repeat(i1[:, 1] - i0[:, 1] + 1, span)
    keys = (np.repeat(i0[:, 0], span) + k // w) * n[1] + np.repeat(i0[:, 1], span) + k % w
    order, start = _bins(keys, int(n[0] * n[1]))
    return origin, cell, int(n[0]), int(n[1]), start, seg[order]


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
def _segment_d2(x, a, b, s):  # pragma: no cover - compiled
    """(squared distance, t) from point ``x`` to segment ``a[s] -> b[s]``."""
    ab, ap = 0.0, 0.0
    for k in range(len(x)):
        ab += (b[s, k] - a[s, k]) ** 2
        ap += (x[k] - a[s, k]) * (b[s, k] - a[s, k])
    t = min(max(ap / max(ab, 1e-12), 0.0), 1.0)
    dd = 0.0
    for k in range(len(x)):
        e = x[k] - (a[s, k] + t * (b[s, k] - a[s, k]))
        dd += e * e
    return dd, t


@njit(cache=True, nogil=True)
def _try(x, a, b, lo, hi, s, best, bt, bs):  # pragma: no cover - compiled
    """(best, t, segment) after trying segment ``s``: skipped when its box is farther than ``best``,
    taken when nearer (ties: the lower index)."""
    if _box_gap2(x, lo[s], hi[s]) > best:
        return best, bt, bs
    dd, t = _segment_d2(x, a, b, s)
    if dd < best or (dd == best and s < bs):
        return dd, t, s
    return best, bt, bs


@njit(cache=True, nogil=True)
def _nearest(
    p, a, b, lo, hi, blo, bhi, slo, shi, block, g0, gc, gnx, gny, gstart, gseg, order, ub2
):  # pragma: no cover - compiled
    """Per point (visited in ``order``), the nearest segment (ties: the lower segment index).  The
    best so far starts at the previous point's nearest segment (or at the squared upper bound
    ``ub2``, where that is nearer: no segment, distance inf, if none is nearer than it).  Within
    one grid cell of it, the grid cells the disk of that radius overlaps hold every segment that
    could be nearer; farther out, super-blocks, blocks and segments whose boxes are farther than
    the best are skipped."""
    m = len(a)
    d2 = np.empty(len(p))
    seg = np.empty(len(p), np.int64)
    tt = np.empty(len(p))
    last = 0
    for i in order:
        x = p[i]
        best, bt = _segment_d2(x, a, b, last)
        bs = last
        if ub2 < np.inf and not best < ub2:  # unbounded: as before, non-finite points included
            best, bt, bs = ub2, np.nan, -1
        r = np.sqrt(best)
        if r <= gc:
            cx0 = min(max(int(np.floor((x[0] - r - g0[0]) / gc)), 0), gnx - 1)
            cx1 = min(max(int(np.floor((x[0] + r - g0[0]) / gc)), 0), gnx - 1)
            cy0 = min(max(int(np.floor((x[1] - r - g0[1]) / gc)), 0), gny - 1)
            cy1 = min(max(int(np.floor((x[1] + r - g0[1]) / gc)), 0), gny - 1)
            for cx in range(cx0, cx1 + 1):
                for cy in range(cy0, cy1 + 1):
                    c = cx * gny + cy
                    for k in range(gstart[c], gstart[c + 1]):
                        best, bt, bs = _try(x, a, b, lo, hi, gseg[k], best, bt, bs)
            d2[i], seg[i], tt[i] = (best, bs, bt) if bs >= 0 else (np.inf, -1, np.nan)
            last = bs if bs >= 0 else last
            continue
        for si in range(len(slo)):
            if _box_gap2(x, slo[si], shi[si]) > best:
                continue
            for bi in range(si * block, min((si + 1) * block, len(blo))):
                if _box_gap2(x, blo[bi], bhi[bi]) > best:
                    continue
                for s in range(bi * block, min((bi + 1) * block, m)):
                    best, bt, bs = _try(x, a, b, lo, hi, s, best, bt, bs)
        d2[i], seg[i], tt[i] = (best, bs, bt) if bs >= 0 else (np.inf, -1, np.nan)
        last = bs if bs >= 0 else last
    return d2, seg, tt
