"""Small array helpers shared by the algorithms and the artifacts."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["group_rows", "true_runs", "counting_order", "csr_neighbours", "overlapping_boxes"]


def group_rows(ids: np.ndarray, n: int) -> list[np.ndarray]:
    """Row indices of each id 0..n-1, each in row order (one sort, not one mask per id)."""
    ids = np.asarray(ids)
    order = np.argsort(ids, kind="stable")
    bounds = np.searchsorted(ids[order], np.arange(n + 1))
    return [order[bounds[i] : bounds[i + 1]] for i in range(n)]


def true_runs(mask: np.ndarray) -> list[np.ndarray]:
    """The indices of each run of consecutive True entries of ``mask``, in order."""
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return []
    return np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)


@njit(cache=True, nogil=True)
def counting_order(keys, src):  # pragma: no cover - compiled
    """``src`` (row indices) reordered stably by ``keys[src]`` (small non-negative integers): one
    counting sort, O(N + max key) where a comparison sort is O(N log N)."""
    start = np.zeros(keys.max() + 2 if len(keys) else 1, np.int64)
    for i in range(len(keys)):
        start[keys[i] + 1] += 1
    for k in range(1, len(start)):
        start[k] += start[k - 1]
    dst = np.empty(len(src), np.int64)
    for j in src:
        dst[start[keys[j]]] = j
        start[keys[j]] += 1
    return dst


@njit(cache=True, nogil=True)
def csr_neighbours(pairs, n):  # pragma: no cover - compiled
    """(start, neighbours) of an undirected graph given as (M, 2) index pairs over ``n`` nodes:
    node ``i``'s neighbours are ``neighbours[start[i]:start[i + 1]]`` (each pair counted both ways)."""
    start = np.zeros(n + 1, np.int64)
    for m in range(len(pairs)):
        start[pairs[m, 0] + 1] += 1
        start[pairs[m, 1] + 1] += 1
    for k in range(n):
        start[k + 1] += start[k]
    fill = start[:-1].copy()
    nbr = np.empty(2 * len(pairs), np.int64)
    for m in range(len(pairs)):
        a, b = pairs[m, 0], pairs[m, 1]
        nbr[fill[a]] = b
        fill[a] += 1
        nbr[fill[b]] = a
        fill[b] += 1
    return start, nbr


@njit(cache=True, nogil=True)
def overlapping_boxes(lo, hi):  # pragma: no cover - compiled
    """Index pairs ``(i, j)``, ``i < j``, of the axis-aligned boxes ``[lo[i], hi[i]]`` (N, 2) that
    overlap or touch: sort by the boxes' left edges and sweep, each box meeting only those that
    start before it ends (O(N log N + pairs))."""
    order = np.argsort(lo[:, 0])
    n = len(order)
    counts = 0
    pairs = np.empty((0, 2), np.int64)
    for pass_ in range(2):
        if pass_ == 1:
            pairs = np.empty((counts, 2), np.int64)
            counts = 0
        for a in range(n):
            i = order[a]
            for b in range(a + 1, n):
                j = order[b]
                if lo[j, 0] > hi[i, 0]:
                    break
                if lo[j, 1] <= hi[i, 1] and lo[i, 1] <= hi[j, 1]:
                    if pass_ == 1:
                        pairs[counts, 0] = min(i, j)
                        pairs[counts, 1] = max(i, j)
                    counts += 1
    return pairs
