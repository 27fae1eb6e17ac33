"""OPTICS (Ankerst et al. 1999) compiled: the same ordering as ``sklearn.cluster.OPTICS``, in
O(N log N) where scikit-learn's is O(N^2).

scikit-learn's ``_compute_optics_graph`` picks each next point with an ``argmin`` over every
unprocessed point's reachability and runs its neighbourhood update in Python, one point at a time:
60 s for the candidates of one short drive.  Here the neighbourhoods come from one
``cKDTree.query_pairs`` (as CSR arrays, :func:`curbkit.geometry.arrays.csr_neighbours`) and the
ordering from a binary heap of (reachability, index) with lazy deletion, compiled with numba.  The
rules are scikit-learn's: core distance = distance to the ``min_samples``-th nearest point (itself
included), infinite beyond ``max_eps``; the next point is the unprocessed one of least reachability,
ties to the lowest index, and with none reachable the lowest unprocessed index; reachability =
max(distance, core distance of the point that reached it), improved only when strictly smaller.
Distances are computed here in float64 rather than by ``pairwise_distances``, so an exact tie
between two reachabilities can break the other way (last-bit differences);
``tests/test_clustering.py`` checks the labels against scikit-learn's.  The clusters are then
extracted with scikit-learn's own ``cluster_optics_dbscan`` / ``cluster_optics_xi``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from curbkit.geometry.arrays import csr_neighbours

__all__ = ["optics_ordering", "optics_labels"]


def optics_ordering(x: np.ndarray, min_samples: int, max_eps: float = np.inf):
    """(ordering, reachability, core_distances, predecessor) of the points ``x`` (N, D), as the
    attributes of ``sklearn.cluster.OPTICS`` (``ordering_``, ``reachability_``, ...)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    n = len(x)
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0, np.int64)
    if not np.isfinite(max_eps):
        max_eps = float(np.linalg.norm(x.max(0) - x.min(0))) + 1.0  # every pair is a neighbour
    tree = cKDTree(x)
    k = min(min_samples, n)
    dist, _ = tree.query(x, k=k)
    core = (dist[:, -1] if dist.ndim == 2 else dist).astype(np.float64)
    if k < min_samples:
        core = np.full(n, np.inf)
    core[core > max_eps] = np.inf
    start, nbr = csr_neighbours(tree.query_pairs(max_eps, output_type="ndarray").astype(np.int64), n)
    return _order(x, core, start, nbr)


@njit(cache=True, nogil=True)
def _order(x, core, start, nbr):  # pragma: no cover - compiled
    n = len(x)
    reach = np.full(n, np.inf)
    pred = np.full(n, -1, np.int64)
    done = np.zeros(n, np.bool_)
    ordering = np.empty(n, np.int64)
    heap_r = np.empty(len(nbr) + n)
    heap_i = np.empty(len(nbr) + n, np.int64)
    size = 0
    lowest = 0  # the lowest index not processed yet
    for step in range(n):
        point = -1
        while size:
            r, i = heap_r[0], heap_i[0]
            size = _pop(heap_r, heap_i, size)
            if not done[i] and r == reach[i]:
                point = i
                break
        if point < 0:  # nothing reachable: the lowest unprocessed index (its reachability stays inf)
            while done[lowest]:
                lowest += 1
            point = lowest
        done[point] = True
        ordering[step] = point
        if not math.isfinite(core[point]):
            continue
        for m in range(start[point], start[point + 1]):
            j = nbr[m]
            if done[j]:
                continue
            d = 0.0
            for c in range(x.shape[1]):
                d += (x[point, c] - x[j, c]) ** 2
            rd = max(math.sqrt(d), core[point])
            if rd < reach[j]:
                reach[j] = rd
                pred[j] = point
                size = _push(heap_r, heap_i, size, rd, j)
    return ordering, reach, core, pred


@njit(cache=True, nogil=True)
def _less(ra, ia, rb, ib):  # pragma: no cover - compiled
    return ra < rb or (ra == rb and ia < ib)


@njit(cache=True, nogil=True)
def _push(hr, hi, size, r, i):  # pragma: no cover - compiled
    k = size
    hr[k], hi[k] = r, i
    while k > 0:
        parent = (k - 1) // 2
        if not _less(hr[k], hi[k], hr[parent], hi[parent]):
            break
        hr[k], hr[parent] = hr[parent], hr[k]
        hi[k], hi[parent] = hi[parent], hi[k]
        k = parent
    return size + 1


@njit(cache=True, nogil=True)
def _pop(hr, hi, size):  # pragma: no cover - compiled
    size -= 1
    hr[0], hi[0] = hr[size], hi[size]
    k = 0
    while True:
        a, b, best = 2 * k + 1, 2 * k + 2, k
        if a < size and _less(hr[a], hi[a], hr[best], hi[best]):
            best = a
        if b < size and _less(hr[b], hi[b], hr[best], hi[best]):
            best = b
        if best == k:
            return size
        hr[k], hr[best] = hr[best], hr[k]
        hi[k], hi[best] = hi[best], hi[k]
        k = best


def optics_labels(
    x: np.ndarray,
    min_samples: int,
    max_eps: float = np.inf,
    cluster_method: str = "dbscan",
    eps: float | None = None,
    xi: float = 0.05,
) -> np.ndarray:
    """Cluster labels (-1 noise) as ``sklearn.cluster.OPTICS(min_samples, max_eps, cluster_method,
    eps, xi).fit_predict(x)`` gives them."""
    from sklearn.cluster import cluster_optics_dbscan, cluster_optics_xi

    ordering, reach, core, pred = optics_ordering(x, min_samples, max_eps)
    if cluster_method == "dbscan":
        return cluster_optics_dbscan(
            reachability=reach, core_distances=core, ordering=ordering, eps=max_eps if eps is None else eps
        )
    if cluster_method == "xi":
        labels, _ = cluster_optics_xi(
            reachability=reach, predecessor=pred, ordering=ordering, min_samples=min_samples, xi=xi
        )
        return labels
    raise ValueError(f"OPTICS cluster_method {cluster_method!r}: expected 'dbscan' or 'xi'")
