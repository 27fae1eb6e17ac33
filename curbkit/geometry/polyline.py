"""Low-level helpers on point sets, polylines and graphs (pure numpy / scipy), shared by the
clustering, filtering and evaluation algorithms.

* :func:`voxel_grid`: centroids of the occupied cells of a regular grid, and each point's cell;
* :func:`pca_frame`: centre, singular values and principal axes of a point set;
* :func:`segment_lengths`, :func:`cumulative_length`, :func:`polyline_length`: arc length;
  :func:`resample`: points every so many metres along a line; :func:`normals`: unit normals;
* :func:`self_crossings`, :func:`remove_loops`, :func:`trim_hooks`, :func:`trim_kinks`: a simple
  curve from one that crosses itself, folds back or kinks away at its ends;
  :func:`distinct_vertices`: without repeated vertices; :func:`clip_to_corridor`: the stretches
  of lines within a distance of a path;
* :func:`shortest_path`, :func:`double_sweep`: shortest paths through a weighted sparse graph
  (undirected), the double sweep giving the longest shortest path from a start node's farthest
  node (exact on a tree: its diameter).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from curbkit.geometry.arrays import overlapping_boxes, true_runs

__all__ = [
    "voxel_grid",
    "unique_rows",
    "pca_frame",
    "segment_lengths",
    "cumulative_length",
    "polyline_length",
    "resample",
    "normals",
    "self_crossings",
    "remove_loops",
    "distinct_vertices",
    "clip_to_corridor",
    "is_ring",
    "inside_polygon",
    "trim_hooks",
    "trim_kinks",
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
    _, cell, counts = unique_rows(keys)
    rel = points - origin if relative else points
    sums = np.column_stack([np.bincount(cell, rel[:, k], len(counts)) for k in range(points.shape[1])])
    return sums / counts[:, None] + (origin if relative else 0.0), cell, counts


def unique_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``np.unique(a, axis=0, return_inverse=True, return_counts=True)`` (the same rows in the same
    lexicographic order), by one ``lexsort`` of the columns: several times faster than
    ``np.unique``'s sort of rows as structured records."""
    a = np.asarray(a)
    if len(a) == 0:
        return a.copy(), np.zeros(0, np.int64), np.zeros(0, np.int64)
    order = np.lexsort(a.T[::-1])
    s = a[order]
    new = np.ones(len(a), bool)
    new[1:] = np.any(s[1:] != s[:-1], axis=1)
    inverse = np.empty(len(a), np.int64)
    inverse[order] = np.cumsum(new) - 1
    return s[new], inverse, np.diff(np.append(np.flatnonzero(new), len(a)))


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


def resample(line: np.ndarray, step: float) -> np.ndarray:
    """The line with a vertex every ``step`` metres (in xy) from its first, plus its last; every
    column (z, ...) interpolated.  A line shorter than ``step``: its two ends."""
    line = np.asarray(line, dtype=np.float64)
    s = cumulative_length(line[:, :2])
    if s[-1] < step:
        return line[[0, -1]]
    q = np.arange(0.0, s[-1], step)
    q = np.append(q, s[-1]) if s[-1] - q[-1] > 1e-6 else q
    return np.column_stack([np.interp(q, s, line[:, k]) for k in range(line.shape[1])])


def normals(xy: np.ndarray, closed: bool = False) -> np.ndarray:
    """Unit normals (to the left) at the vertices of a line, from central differences; ``closed``:
    a ring without its first vertex repeated, whose ends are neighbours."""
    xy = np.asarray(xy, dtype=np.float64)[:, :2]
    t = np.gradient(np.vstack([xy[-1:], xy, xy[:1]]), axis=0)[1:-1] if closed else np.gradient(xy, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9)
    return np.stack([-t[:, 1], t[:, 0]], 1)


def distinct_vertices(line: np.ndarray, closed: bool = False) -> np.ndarray:
    """The line without consecutive repeated vertices (and, closed, without a last vertex repeating the first)."""
    keep = np.ones(len(line), bool)
    keep[1:] = np.any(np.diff(line[:, :2], axis=0) != 0, axis=1)
    line = line[keep]
    if closed and len(line) > 1 and np.array_equal(line[0, :2], line[-1, :2]):
        line = line[:-1]
    return line


def is_ring(line: np.ndarray, tol_m: float = 1e-6) -> bool:
    """Whether a polyline closes on itself: more than three vertices, the last within ``tol_m`` of
    the first in the ground plane (an absolute tolerance: ``np.allclose``'s relative one is metres
    at UTM coordinates, and made every curve with ends 6 m apart a ring)."""
    line = np.asarray(line)
    return len(line) > 3 and bool(np.all(np.abs(line[-1, :2] - line[0, :2]) <= tol_m))


def inside_polygon(xy: np.ndarray, polygon: np.ndarray, block: int = 256) -> np.ndarray:
    """(N,) bool: whether each point ``xy`` (N, 2+) lies inside ``polygon`` (M, 2+; closed implicitly)
    by the even-odd rule, so a self-crossing outline or one with repeated vertices gives an answer
    too (edges taken ``block`` at a time: memory N x block)."""
    xy, poly = np.asarray(xy, dtype=np.float64), np.asarray(polygon, dtype=np.float64)
    a, b = poly[:, :2], np.roll(poly[:, :2], -1, axis=0)
    x, y = xy[:, :1], xy[:, 1:2]
    inside = np.zeros(len(xy), bool)
    for lo in range(0, len(poly), block):
        xa, ya = a[lo : lo + block, 0], a[lo : lo + block, 1]
        xb, yb = b[lo : lo + block, 0], b[lo : lo + block, 1]
        spans = (ya > y) != (yb > y)
        x_cross = xa + (y - ya) * (xb - xa) / np.where(yb == ya, 1.0, yb - ya)
        inside ^= (np.sum(spans & (x < x_cross), axis=1) % 2).astype(bool)
    return inside


def clip_to_corridor(
    lines: list[np.ndarray], path: np.ndarray, radius: float, step: float = 0.1
) -> list[list[np.ndarray]]:
    """Per line (M, >= 2), its stretches within ``radius`` of the points ``path`` (ground plane; a
    trajectory sampled densely).  A line wholly inside comes back as it is; one that leaves the
    corridor is resampled every ``step`` and cut where it does (a ring, first vertex = last, cut
    open there too, its stretch across the seam one piece).  Stretches of one vertex are dropped."""
    if not len(lines):
        return []
    tree = cKDTree(np.asarray(path, dtype=np.float64)[:, :2])
    out = []
    for given in lines:
        line = np.asarray(given, dtype=np.float64)
        if len(line) < 2 or (tree.query(line[:, :2])[0] <= radius).all():
            out.append([given] if len(line) >= 2 else [])  # the very object: wholly inside
            continue
        dense = resample(line, step)
        inside = tree.query(dense[:, :2])[0] <= radius
        runs = true_runs(inside)
        ring = is_ring(line)
        if ring and len(runs) > 1 and inside[0] and inside[-1]:  # the run across the seam
            runs = [np.concatenate([runs[-1], runs[0][1:]]), *runs[1:-1]]
        out.append([dense[r] for r in runs if len(r) >= 2])
    return out


def self_crossings(line: np.ndarray, closed: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where a polyline crosses itself in the ground plane: segment pairs ``(i, j)``, ``i < j``, not
    neighbours (segment ``k`` runs from vertex ``k`` to ``k + 1``; a closed line's last segment
    returns to vertex 0), their crossing points (K, 2) and the positions on segments ``i`` and
    ``j`` (K,), 0..1.  Candidate pairs are the segments whose bounding boxes overlap (a sweep
    over the boxes sorted by their left edges), so the cost grows with the number of vertices,
    not its square, and one long segment does not widen every search.  Give the line without repeated
    vertices (:func:`remove_loops` removes them)."""
    xy = np.asarray(line, dtype=np.float64)[:, :2]
    if closed and len(xy) > 2:
        xy = np.vstack([xy, xy[:1]])
    n = len(xy) - 1
    empty = (np.zeros((0, 2), np.int64), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    if n < 3:
        return empty
    a, d = xy[:-1], np.diff(xy, axis=0)
    pairs = overlapping_boxes(np.minimum(xy[:-1], xy[1:]), np.maximum(xy[:-1], xy[1:]))
    if len(pairs) == 0:
        return empty
    i, j = pairs[:, 0], pairs[:, 1]
    ends_meet = closed or bool(np.array_equal(xy[0], xy[-1]))  # the first and last segments share a vertex
    apart = (j - i > 1) & ~(ends_meet & (i == 0) & (j == n - 1))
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
    i, j, t, u = i[hit][order], j[hit][order], t[hit][order], u[hit][order]
    return np.column_stack([i, j]), a[i] + t[:, None] * r[hit][order], t, u


def remove_loops(line: np.ndarray, closed: bool = False) -> np.ndarray:
    """The polyline with every loop it makes by crossing itself cut out at the crossing, the
    shorter way round (lengths measured to the crossing itself): on an open line either the
    stretch between the two visits or the two tails beyond them (a line whose ends run past each
    other keeps its loop, first and last vertex at the crossing); on a closed one whichever of
    the two rings is shorter.  The crossing becomes a vertex, its height interpolated on the first
    segment.  Repeated vertices are dropped first; a line that does not cross itself is returned
    as it is otherwise."""
    line = distinct_vertices(np.asarray(line, dtype=np.float64), closed)
    for _ in range(len(line)):  # every pass removes at least one vertex
        pairs, at, t, u = self_crossings(line, closed)
        if len(pairs) == 0:
            break
        ring = np.vstack([line, line[:1]]) if closed else line
        s, seg = cumulative_length(ring), segment_lengths(ring)
        i, j = pairs[:, 0], pairs[:, 1]
        inner = (1 - t) * seg[i] + (s[j] - s[i + 1]) + u * seg[j]
        other = s[-1] - inner if closed else s[i] + t * seg[i] + (s[-1] - s[j + 1]) + (1 - u) * seg[j]
        k = int(np.argmin(np.minimum(inner, other)))
        ik, jk = pairs[k]
        cross = line[ik] + t[k] * (ring[ik + 1] - line[ik])
        cross[:2] = at[k]
        if inner[k] <= other[k]:  # cut out the stretch between the two visits, and every other such
            line = _cut_inner(line, ring, pairs, at, t, np.flatnonzero(inner <= other), np.minimum(inner, other))
        elif closed:  # the other way round is the loop: keep the stretch between the visits
            line = np.vstack([cross[None], line[ik + 1 : jk + 1]])
        else:  # the ends ran past each other: drop the tails, keep the loop from crossing to crossing
            line = np.vstack([cross[None], line[ik + 1 : jk + 1], cross[None]])
        line = distinct_vertices(line, closed)
    return line


def _cut_inner(line, ring, pairs, at, t, inner, length) -> np.ndarray:
    """``line`` with the stretches between the two visits of crossings ``inner`` cut out, in one
    pass: the shortest loop first, then each next-shortest whose segments lie wholly outside the
    stretches already cut (the crossings of a tangled axis are mostly small disjoint loops, and
    cutting one leaves the others' segments as they were)."""
    taken: list[int] = []
    for k in inner[np.argsort(length[inner], kind="stable")]:
        i, j = pairs[k]
        if all(i > pairs[c, 1] or j < pairs[c, 0] for c in taken):
            taken.append(int(k))
    parts, last = [], 0
    for k in sorted(taken, key=lambda c: pairs[c, 0]):
        i, j = pairs[k]
        cross = line[i] + t[k] * (ring[i + 1] - line[i])
        cross[:2] = at[k]
        parts += [line[last : i + 1], cross[None]]
        last = j + 1
    return np.vstack([*parts, line[last:]])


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
    # the chord over [end_m, end_m + body_m] from the end, its ends interpolated (coarse lines too)
    at = s[-1] - np.array([end_m + body_m, end_m])
    chord = np.array([np.interp(at, s, line[:, k]) for k in (0, 1)]).T
    chord = chord[1] - chord[0]
    if np.linalg.norm(chord) < 1e-6:
        return line
    seg = np.diff(line[:, :2], axis=0)
    length = np.linalg.norm(seg, axis=1)
    cos_max = np.cos(np.radians(max_turn_deg))
    turned = (from_end[:-1] < end_m) & (length > 1e-9) & (seg @ chord < cos_max * length * np.linalg.norm(chord))
    return line[: int(np.flatnonzero(turned)[0]) + 1] if turned.any() else line


def trim_kinks(
    line: np.ndarray, end_m: float = 2.5, before_m: float = 1.5, after_m: float = 1.0, max_turn_deg: float = 30.0
) -> np.ndarray:
    """An open polyline without the kinked stretches at its ends: from each end, what lies beyond
    the innermost point within ``end_m`` of it where the line turns by more than ``max_turn_deg``
    between the chord over the ``before_m`` before the point and the one over the ``after_m``
    after it.  This is a local turn, unlike :func:`trim_hooks`' turn against the body: a curb's
    corner arc of radius R turns by about (before + after) / (2 R) there (8 degrees at R = 8 m, 24
    at 3 m), while a single drive's curve that bends off the curb where its evidence runs out
    (a driveway ramp, a parked car, the band's end) kinks by 30-90 degrees over a metre or two.
    Lines shorter than ``end_m + before_m`` are returned as they are."""
    line = np.asarray(line, dtype=np.float64)
    args = (end_m, before_m, after_m, max_turn_deg)
    return _cut_kink(_cut_kink(line, *args)[::-1], *args)[::-1]


def _cut_kink(line: np.ndarray, end_m: float, before_m: float, after_m: float, max_turn_deg: float) -> np.ndarray:
    """:func:`trim_kinks` at the last vertex only."""
    s = cumulative_length(line[:, :2])
    if len(line) < 3 or s[-1] <= end_m + before_m:
        return line
    at = np.flatnonzero((s[-1] - s <= end_m) & (s - s[0] >= before_m) & (s[-1] - s >= min(after_m, end_m) / 2))
    if not len(at):
        return line

    def xy(q):
        return np.column_stack([np.interp(q, s, line[:, 0]), np.interp(q, s, line[:, 1])])

    p, a, b = line[at, :2], xy(s[at] - before_m), xy(np.minimum(s[at] + after_m, s[-1]))
    u, v = p - a, b - p
    cos = (u * v).sum(1) / np.maximum(np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1), 1e-12)
    kinked = np.flatnonzero(cos < np.cos(np.radians(max_turn_deg)))
    return line[: at[kinked[0]] + 1] if len(kinked) else line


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
