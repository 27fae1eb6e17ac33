"""Low-level helpers on point sets, polylines and graphs (pure numpy / scipy), shared by the
clustering, filtering and evaluation algorithms.

* :func:`voxel_grid`: centroids of the occupied cells of a regular grid, and each point's cell;
* :func:`pca_frame`: centre, singular values and principal axes of a point set;
* :func:`segment_lengths`, :func:`cumulative_length`, :func:`polyline_length`: arc length;
* :func:`shortest_path`, :func:`double_sweep`: shortest paths through a weighted sparse graph
  (undirected), the double sweep giving the longest shortest path from a start node's farthest
  node (exact on a tree: its diameter).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import dijkstra

__all__ = [
    "voxel_grid",
    "pca_frame",
    "segment_lengths",
    "cumulative_length",
    "polyline_length",
    "shortest_path",
    "double_sweep",
]


def voxel_grid(points: np.ndarray, size: float, relative: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroids of the occupied ``size`` cells (grid corner at the points' minimum), each point's cell, and
    the points per cell.

    ``relative`` sums the coordinates relative to the grid corner (more precise far from the origin);
    False sums them as given (the two differ in the last bits).  ``size <= 0`` or no points: every point
    is its own cell."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0 or size <= 0:
        return points.copy(), np.arange(len(points)), np.ones(len(points), np.int64)
    origin = points.min(0)
    keys = np.floor((points - origin) / size).astype(np.int64)
    _, cell, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    cell = cell.ravel()
    sums = np.zeros((len(counts), points.shape[1]))
    if relative:
        np.add.at(sums, cell, points - origin)
        return sums / counts[:, None] + origin, cell, counts
    np.add.at(sums, cell, points)
    return sums / counts[:, None], cell, counts


def pca_frame(points: np.ndarray, centre: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centre, singular values, principal axes as rows, strongest first) of ``points`` about ``centre``
    (default their mean)."""
    points = np.asarray(points, dtype=np.float64)
    centre = points.mean(0) if centre is None else np.asarray(centre, dtype=np.float64)
    _, sv, vt = np.linalg.svd(points - centre, full_matrices=False)
    return centre, sv, vt


def segment_lengths(line: np.ndarray) -> np.ndarray:
    """Length of every segment of a polyline (M - 1,)."""
    return np.linalg.norm(np.diff(np.asarray(line, dtype=np.float64), axis=0), axis=1)


def cumulative_length(line: np.ndarray) -> np.ndarray:
    """Arc length at every vertex of a polyline (M,), 0 at the first."""
    return np.concatenate([[0.0], np.cumsum(segment_lengths(line))])


def polyline_length(line: np.ndarray) -> float:
    """Total length of a polyline: the sum of its segments (0 for fewer than two vertices)."""
    return float(segment_lengths(line).sum())


def _walk(pred: np.ndarray, a: int, b: int) -> list[int]:
    """The nodes from ``a`` to ``b`` along the predecessors of a search from ``a`` ([] if b is unreached)."""
    if pred[b] < 0 and a != b:
        return []
    path = [b]
    while path[-1] != a:
        path.append(int(pred[path[-1]]))
    return path[::-1]


def shortest_path(graph, a: int, b: int) -> list[int]:
    """The nodes of the shortest path from ``a`` to ``b`` through an undirected sparse graph ([] if none)."""
    _, pred = dijkstra(graph, directed=False, indices=a, return_predecessors=True)
    return _walk(pred, a, b)


def double_sweep(graph, start: int = 0) -> tuple[list[int], float]:
    """The shortest path between the node ``s`` farthest from ``start`` and the node farthest from
    ``s`` (nodes from s), and its length; unreachable nodes are ignored."""
    d0 = dijkstra(graph, directed=False, indices=start)
    s = int(np.argmax(np.where(np.isfinite(d0), d0, -1)))
    ds, pred = dijkstra(graph, directed=False, indices=s, return_predecessors=True)
    t = int(np.argmax(np.where(np.isfinite(ds), ds, -1)))
    return _walk(pred, s, t), float(ds[t])
