"""Low-level helpers on point sets, polylines and graphs (pure numpy / scipy), shared by the
clustering, filtering and evaluation algorithms.

* :func:`voxel_grid`: centroids of the occupied cells of a regular grid, and each point's cell;
* :func:`pca_frame`: centre, singular values and principal axes of a point set;
* :func:`segment_lengths`, :func:`cumulative_length`, :func:`polyline_length`: arc length;
* :func:`self_crossings`, :func:`remove_loops`, :func:`trim_hooks`: a simple curve from one that
  crosses itself or folds back at its ends;
* :func:`shortest_path`, :func:`double_sweep`: shortest paths through a weighted sparse graph
  (undirected), the double sweep giving the longest shortest path from a start node's farthest
  node (exact on a tree: its diameter).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

__all__ = [
    "voxel_grid",
    "pca_frame",
    "segment_lengths",
    "cumulative_length",
    "polyline_length",
    "self_crossings",
    "remove_loops",
    "trim_hooks",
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


def self_crossings(line: np.ndarray, closed: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where a polyline crosses itself in the ground plane: segment pairs ``(i, j)``, ``i < j``, not
    neighbours (segment ``k`` runs from vertex ``k`` to ``k + 1``; a closed line's last segment
    returns to vertex 0), their crossing points (K, 2) and the position on segment ``i`` (K,).
    Candidate pairs come from a k-d tree over the segments' midpoints, so the cost grows with the
    number of vertices, not its square."""
    xy = np.asarray(line, dtype=np.float64)[:, :2]
    if closed and len(xy) > 2:
        xy = np.vstack([xy, xy[:1]])
    n = len(xy) - 1
    empty = (np.zeros((0, 2), np.int64), np.zeros((0, 2)), np.zeros(0))
    if n < 3:
        return empty
    a, d = xy[:-1], np.diff(xy, axis=0)
    half = np.linalg.norm(d, axis=1).max() / 2
    pairs = cKDTree(a + d / 2).query_pairs(2 * half + 1e-9, output_type="ndarray")
    if len(pairs) == 0:
        return empty
    pairs = np.sort(pairs, axis=1)
    i, j = pairs[:, 0], pairs[:, 1]
    apart = (j - i > 1) & ~(closed & (i == 0) & (j == n - 1))
    i, j = i[apart], j[apart]
    r, q = d[i], d[j]
    w = a[j] - a[i]
    den = r[:, 0] * q[:, 1] - r[:, 1] * q[:, 0]
    ok = np.abs(den) > 1e-12
    den = np.where(ok, den, 1.0)
    t = (w[:, 0] * q[:, 1] - w[:, 1] * q[:, 0]) / den
    u = (w[:, 0] * r[:, 1] - w[:, 1] * r[:, 0]) / den
    hit = ok & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    order = np.lexsort((j[hit], i[hit]))
    i, j, t = i[hit][order], j[hit][order], t[hit][order]
    return np.column_stack([i, j]), a[i] + t[:, None] * r[hit][order], t


def remove_loops(line: np.ndarray, closed: bool = False, max_iterations: int = 100) -> np.ndarray:
    """The polyline with every loop it makes by crossing itself cut out at the crossing (the
    shorter way round: for an open line the stretch between the two visits, for a closed one
    whichever of the two rings is shorter).  The crossing becomes a vertex; its height is
    interpolated on the first segment.  A line that does not cross itself is returned as it is."""
    line = np.asarray(line, dtype=np.float64)
    for _ in range(max_iterations):
        pairs, at, t = self_crossings(line, closed)
        if len(pairs) == 0:
            break
        s = cumulative_length(np.vstack([line, line[:1]]) if closed else line)
        inner = s[pairs[:, 1]] - s[pairs[:, 0] + 1]
        outer = s[-1] - inner if closed else np.full(len(inner), np.inf)
        k = int(np.argmin(np.minimum(inner, outer)))
        i, j = pairs[k]
        cross = line[i] + t[k] * (line[(i + 1) % len(line)] - line[i])
        cross[:2] = at[k]
        if inner[k] <= outer[k]:  # cut out the stretch between the two visits
            line = np.vstack([line[: i + 1], cross[None], line[j + 1 :]])
        else:  # a ring whose other way round is the loop: keep the stretch between the visits
            line = np.vstack([cross[None], line[i + 1 : j + 1]])
    return line


def trim_hooks(line: np.ndarray, end_m: float = 1.0, body_m: float = 2.0, max_turn_deg: float = 60.0) -> np.ndarray:
    """An open polyline with the hooks at its ends cut off: from each end, the vertices within
    ``end_m`` of it beyond the innermost segment that turns more than ``max_turn_deg`` from the
    line's direction just before (the chord over the next ``body_m``).  A curb corner turns far
    less over a metre (a 3 m radius: about 40 degrees from that chord at the end); a fold back
    of the axis at an end (the medial axis running into the band's corner, an end vertex shifted
    across by its neighbours) turns 90-180.  Lines shorter than ``end_m + body_m`` are returned
    as they are."""
    line = np.asarray(line, dtype=np.float64)
    return _trim_end(_trim_end(line, end_m, body_m, max_turn_deg)[::-1], end_m, body_m, max_turn_deg)[::-1]


def _trim_end(line: np.ndarray, end_m: float, body_m: float, max_turn_deg: float) -> np.ndarray:
    """:func:`trim_hooks` at the last vertex only."""
    s = cumulative_length(line[:, :2])
    if len(line) < 3 or s[-1] <= end_m + body_m:
        return line
    from_end = s[-1] - s
    body = line[(from_end >= end_m) & (from_end <= end_m + body_m), :2]
    chord = body[-1] - body[0] if len(body) >= 2 else np.zeros(2)
    if np.linalg.norm(chord) < 1e-6:
        return line
    seg = np.diff(line[:, :2], axis=0)
    length = np.linalg.norm(seg, axis=1)
    turned = (
        (from_end[:-1] < end_m)
        & (length > 1e-9)
        & (seg @ chord < np.cos(np.radians(max_turn_deg)) * length * np.linalg.norm(chord))
    )
    return line[: int(np.flatnonzero(turned)[0]) + 1] if turned.any() else line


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
