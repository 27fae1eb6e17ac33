"""Outlier removal on one curb cluster: Delaunay filtering (the medial axis) and RANSAC
polynomial fitting (paper §III-C.2, §III-C.3).

``delaunay_filter(points)``: tetrahedralize the cluster (``scipy.spatial.Delaunay``, Qhull), compute
every tetrahedron's circumscribed sphere at once (centre = Voronoi vertex, from the linear
system ``2 (p_i - p_0) . c = |p_i|^2 - |p_0|^2`` of the paper's equation 3), drop the tetrahedra
whose circumradius is large (they span gaps and outliers), join the circumcentres of kept
tetrahedra that share a face (the Voronoi subgraph), take the shortest path through it between
the curb's two ends as the medial axis (``scipy.sparse.csgraph``), and keep the points close to
it (exact point-to-segment distances).  Thresholds are relative to the data by default:

* circumradius: ``radius_factor`` times the median circumradius (``radius_m`` sets metres);
* distance to the axis: within ``keep_m`` (0.15 m, the band RANSAC keeps too, so the two
  filters differ only in the curve they fit); ``keep_m=None`` uses the data-relative
  ``median + keep_mads * 1.4826 * MAD`` of the points' distances, at least ``min_keep_m``,
  which on the wide bands of far curbs kept points 0.3-0.5 m off (precision@0.2 0.75
  against 0.92 on the default drive).

**Band test.** A cluster with fewer than ``min_inside`` (0.4) of its points within the keep
band of its axes is no curb line (on the built-in drive: 2-3 m wide blobs of candidates at
lowered crossings, where the segmentation marks the whole ramp); it is rejected whole, with a
status saying so.  On the default drive (model semantics, DBSCAN) it rejects 10 of 95 curbs
(10k of 540k points) and lowers the normalized L2 from 0.140 to 0.130 m.  ``ransac_filter`` has the
same switch, off by default (the paper's RANSAC): there its inlier fraction also fails on curbs
the polynomial cannot follow (corners, rings), so it drops 13 curbs and completeness falls from
0.73 to 0.64.

**Pieces.** One path cannot describe a cluster that branches (a curb and the corner of a side
street joined at a junction) or whose far, sparsely sampled stretch triangulates into slivers
over the radius threshold (a lidar ring crosses a far curb in a short, nearly straight run of
points); the points more than ``piece_gap_m`` from every axis so far are grouped, and the
largest group longer than ``piece_min_m`` gets an axis of its own (the same procedure on its
points, so with its own median radius), kept when at least ``piece_min_inside`` of the points
within ``piece_gap_m`` of it (less those earlier axes keep) lie within the keep band (a thin
band: a curb, not a scatter of outliers); up to ``max_pieces`` axes per cluster.

The two ends are those of the longest shortest path through the subgraph's largest connected
piece (a double sweep), so a curb turning through 90 degrees runs from leg to leg.  A closed
curb (an island ring, found by :func:`curbkit.algorithms.clustering.principal_path`) has no ends: its axis
is a loop, the shortest path from a node to the node farthest from it and back the other way
round.  Flat clouds (coplanar points) are triangulated in their plane (triangles and
circumcircles), duplicates are merged, and fewer than ``d + 2`` distinct points give a
result with ``status`` saying so and every point kept.  The shortest path cuts the inside of bends, so each axis vertex is
then moved across the axis to the median of the points within ``center_m`` of it.  Above
``max_points`` distinct points the
axis comes from a random subset of that size (every point is still scored against it), so
the cost grows about linearly.

``ransac_filter(points)``: in the cluster's principal-axis frame, ``sklearn``'s
``RANSACRegressor`` fits the lateral offset as a polynomial of the along-axis coordinate, the
degree (1..5) chosen by a penalised criterion on the truncated residuals; inliers are the points
within ``residual_m`` metres of the curve (an absolute threshold, as in the paper).  It cannot describe a curb that folds back on
itself in that frame (an island ring, a U-turn): the notebook shows it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import Delaunay, QhullError, cKDTree

#: bumped whenever the filters' results change, so stages computed with an older version rerun
ALGORITHM_VERSION = 6

__all__ = ["ALGORITHM_VERSION", "FilterResult", "delaunay_filter", "ransac_filter", "circumspheres", "polyline_distance", "FILTERS",
           "FilterError"]


class FilterError(ValueError):
    pass


@dataclass
class FilterResult:
    """``inliers`` (N,) bool, ``axis`` (M, 3) polyline, ``closed`` loop or not, ``status`` ("ok" or
    why the input could not be filtered), method-specific ``diagnostics``, and ``pieces``: further
    (open) axis polylines of the same cluster (Delaunay filtering of a branching curb)."""

    inliers: np.ndarray
    axis: np.ndarray
    closed: bool = False
    status: str = "ok"
    diagnostics: dict = field(default_factory=dict)
    pieces: list = field(default_factory=list)  # further axis polylines (open), e.g. a branch at a junction


def circumspheres(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres and radii of the circumscribed spheres of simplices ``vertices`` (S, d+1, d), all at
    once: ``2 (p_i - p_0) . c = |p_i|^2 - |p_0|^2``, i = 1..d.  Degenerate simplices get radius inf."""
    p0 = vertices[:, :1, :]
    A = 2.0 * (vertices[:, 1:, :] - p0)
    b = (vertices[:, 1:, :] ** 2).sum(-1) - (p0 ** 2).sum(-1)
    det = np.linalg.det(A)
    scale = np.abs(A).max(axis=(1, 2)) ** A.shape[1] + 1e-300
    ok = np.abs(det) > 1e-12 * scale
    centres = np.full((len(vertices), vertices.shape[2]), np.nan)
    if ok.any():
        centres[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
    radii = np.where(ok, np.linalg.norm(centres - vertices[:, 0, :], axis=1), np.inf)
    return centres, radii


def polyline_distance(points: np.ndarray, line: np.ndarray, closed: bool = False) -> np.ndarray:
    """Exact distance from every point to a polyline (point-to-segment)."""
    from curbkit.io.hdmap import CurbLine
    from curbkit.algorithms.ground_truth import CurbIndex

    line = np.asarray(line, dtype=np.float64)
    if closed and len(line) > 2 and np.linalg.norm(line[0] - line[-1]) > 0:
        line = np.vstack([line, line[:1]])
    if len(line) < 2:
        return np.linalg.norm(points - line[:1], axis=1) if len(line) else np.full(len(points), np.inf)
    pts3 = np.column_stack([points, np.zeros(len(points))]) if points.shape[1] == 2 else points
    line3 = np.column_stack([line, np.zeros(len(line))]) if line.shape[1] == 2 else line
    step = max(float(np.median(np.linalg.norm(np.diff(line3, axis=0), axis=1))), 0.05)
    return CurbIndex([CurbLine("axis", line3)], step=step).query(pts3)[0]


def _check_points(points) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise FilterError(f"points: expected an (N, 3) array, got shape {points.shape}")
    if not np.isfinite(points).all():
        raise FilterError("points: contains NaN or infinite coordinates")
    return points


def _robust_keep(d: np.ndarray, keep_mads: float, min_keep: float, iterations: int = 4) -> float:
    """``median + keep_mads * 1.4826 * MAD`` of the distances, recomputed on the points inside the
    previous threshold a few times, so a large outlier fraction does not widen it."""
    sel = d
    thr = np.inf
    for _ in range(iterations):
        med = float(np.median(sel))
        mad = float(np.median(np.abs(sel - med)))
        thr = max(med + keep_mads * 1.4826 * mad, min_keep)
        inside = d[d <= thr]
        if len(inside) == len(sel) or len(inside) < 3:
            break
        sel = inside
    return thr


def _band_test(inliers: np.ndarray, min_inside: float, thr: float, curve: str) -> tuple[np.ndarray, str]:
    """(inliers, "ok"), or no inliers and why when fewer than ``min_inside`` of the points lie in
    the band: a blob, not a curb line."""
    if inliers.mean() >= min_inside:
        return inliers, "ok"
    return np.zeros(len(inliers), bool), f"not a thin band ({inliers.mean():.0%} within {thr:g} m of the {curve})"


def _pca_line(points: np.ndarray) -> np.ndarray:
    c = points.mean(0)
    u = np.linalg.svd(points - c, full_matrices=False)[2][0]
    t = (points - c) @ u
    return c + np.outer([t.min(), t.max()], u)


def _bridged(g, pos: np.ndarray, min_share: float = 0.02):
    """The graph's larger connected pieces (at least ``min_share`` of the nodes, and the largest),
    joined by their shortest links (a minimum spanning tree over the pieces): a gap in a thin
    curb's triangulation (simplices over the radius threshold) does not cut its axis short.
    Returns the graph with the bridges and the nodes of the joined pieces."""
    from scipy.sparse.csgraph import minimum_spanning_tree

    ncomp, comp = connected_components(g, directed=False)
    sizes = np.bincount(comp)
    big = np.flatnonzero((sizes >= max(3, min_share * len(comp))) | (sizes == sizes.max()))
    nodes = np.flatnonzero(np.isin(comp, big))
    if len(big) == 1:
        return g, nodes
    trees = {c: cKDTree(pos[comp == c]) for c in big}
    members = {c: np.flatnonzero(comp == c) for c in big}
    k = len(big)
    dist = np.zeros((k, k))
    link = {}
    for i in range(k):
        for j in range(i + 1, k):
            d, idx = trees[big[j]].query(pos[members[big[i]]])
            a = int(np.argmin(d))
            dist[i, j] = d[a] + 1e-9
            link[i, j] = (int(members[big[i]][a]), int(members[big[j]][idx[a]]), float(d[a]) + 1e-9)
    mst = minimum_spanning_tree(dist).tocoo()
    rows, cols, vals = [], [], []
    for i, j in zip(mst.row, mst.col):
        a, b, w = link[min(i, j), max(i, j)]
        rows += [a]
        cols += [b]
        vals += [w]
    bridges = coo_matrix((vals, (rows, cols)), shape=g.shape)
    return (g + bridges).tocsr(), nodes


def _center(axis: np.ndarray, points: np.ndarray, radius: float, closed: bool, iterations: int = 2) -> np.ndarray:
    """Shift every axis vertex across the axis to the median lateral offset of the points within
    ``radius`` of it and ``radius / 4`` of the line across the axis there (xy), smoothed along it."""
    from scipy.ndimage import uniform_filter1d

    axis = axis.copy()
    if len(axis) < 3:
        return axis
    tree = cKDTree(points[:, :2])
    for _ in range(iterations):
        t = np.gradient(axis[:, :2], axis=0)
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
        nrm = np.column_stack([-t[:, 1], t[:, 0]])
        shift = np.zeros(len(axis))
        for i, idx in enumerate(tree.query_ball_point(axis[:, :2], radius)):
            if len(idx) < 5:
                continue
            d = points[idx, :2] - axis[i, :2]
            across = np.abs(d @ t[i]) <= radius / 4  # a thin slab across the axis: no bias at bends or ends
            if across.sum() >= 5:
                shift[i] = np.median(d[across] @ nrm[i])
        k = max(3, int(round(radius / max(np.median(np.linalg.norm(np.diff(axis[:, :2], axis=0), axis=1)), 1e-3))))
        shift = uniform_filter1d(shift, k, mode="wrap" if closed else "nearest")
        axis[:, :2] += nrm * shift[:, None]
    return axis


def _gap_closes(path_xy: np.ndarray, max_gap_m: float = 3.0, ratio: float = 0.15) -> bool:
    """A path whose ends come back near each other (a ring seen with a gap)."""
    length = float(np.linalg.norm(np.diff(path_xy, axis=0), axis=1).sum())
    gap = float(np.linalg.norm(path_xy[0] - path_xy[-1]))
    return gap <= max_gap_m and gap <= ratio * length


def _resample_index(line: np.ndarray, step: float) -> np.ndarray:
    """Indices of polyline vertices at least ``step`` apart along it (first and last kept)."""
    if len(line) < 3 or step <= 0:
        return np.arange(len(line))
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    idx = np.unique(np.searchsorted(s, np.arange(0.0, s[-1], step)))
    return np.unique(np.append(idx, len(line) - 1))


def _shortest(graph, a: int, b: int) -> list[int]:
    _, pred = dijkstra(graph, directed=False, indices=a, return_predecessors=True)
    if pred[b] < 0 and a != b:
        return []
    path = [b]
    while path[-1] != a:
        path.append(int(pred[path[-1]]))
    return path[::-1]


def delaunay_filter(points: np.ndarray, radius_factor: float = 3.0, radius_m: float | None = None,
                    keep_mads: float = 3.0, min_keep_m: float = 0.05, keep_m: float | None = 0.15,
                    closed: bool | None = None, space: str = "xy", bridge_share: float = 0.02,
                    corridor_factor: float = 5.0, smooth: int = 9, axis_step_m: float = 0.1,
                    max_points: int = 30000, center_m: float = 1.0, min_corridor_m: float = 1.0,
                    max_pieces: int = 4, piece_gap_m: float = 1.0, piece_min_m: float = 3.0,
                    piece_min_inside: float = 0.6, min_inside: float = 0.4) -> FilterResult:
    """Delaunay filtering of one curb cluster (see the module docstring).  ``closed``: None
    decides from the Voronoi subgraph (a second path round the other side, or ends that meet);
    True is a hint (a ring found by the clustering stage), False never closes the axis.
    Up to ``max_pieces`` axes per cluster (see "pieces" in the module docstring)."""
    points = _check_points(points)
    n = len(points)
    centre = points.mean(0) if n else np.zeros(3)
    local = points - centre  # UTM-sized coordinates would cost Qhull its precision
    uniq, inv = np.unique(np.round(local, 6), axis=0, return_inverse=True)
    inv = inv.ravel()
    opts = dict(radius_factor=radius_factor, radius_m=radius_m, space=space, bridge_share=bridge_share,
                corridor_factor=corridor_factor, smooth=smooth, axis_step_m=axis_step_m, max_points=max_points,
                center_m=center_m, min_corridor_m=min_corridor_m)
    axis_local, is_closed, status, diag = _medial_axis(uniq, closed, **opts)
    if axis_local is None:
        return FilterResult(np.ones(n, bool), _pca_line(points) if n >= 2 else points.copy(), status=status,
                            diagnostics=diag)
    dims = slice(0, 2) if space == "xy" else slice(0, 3)
    d_uniq = polyline_distance(uniq[:, dims], axis_local[:, dims], closed=is_closed)
    keep_thr = keep_m if keep_m is not None else _robust_keep(d_uniq[inv], keep_mads, min_keep_m)
    pieces = [axis_local]
    # parts of the cluster the first axis does not reach (a branch at a junction, a far stretch
    # the first triangulation left out): each gets an axis of its own if it is a thin band
    tried = np.zeros(len(uniq), bool)
    for _ in range(max_pieces - 1):
        rest = np.flatnonzero((d_uniq > piece_gap_m) & ~tried)
        if len(rest) < 30:
            break
        group = rest[_largest_group(uniq[rest, :2], piece_gap_m)]
        tried[group] = True
        extent = np.ptp(uniq[group, :2], axis=0).max()
        if extent < piece_min_m:
            continue
        ax, _, st, _ = _medial_axis(uniq[group], False, **opts)
        if ax is None:
            continue
        d_piece = polyline_distance(uniq[:, dims], ax[:, dims])
        near = (d_piece <= piece_gap_m) & (d_uniq > keep_thr)  # its neighbourhood, less what earlier axes keep
        if not near.any() or np.mean(d_piece[near] <= keep_thr) < piece_min_inside:
            continue  # a scatter of outliers, not a curb
        pieces.append(ax)
        d_uniq = np.minimum(d_uniq, d_piece)
    inliers, status = _band_test(d_uniq[inv] <= keep_thr, min_inside, keep_thr, "axis")
    diag.update({"keep_threshold": keep_thr, "distances": d_uniq[inv], "centre": centre,
                 "coords_origin": centre + diag["coords_offset"],
                 "pieces": [pc + centre for pc in pieces]})
    return FilterResult(inliers, axis_local + centre, closed=bool(is_closed), diagnostics=diag,
                        pieces=[pc + centre for pc in pieces[1:]], status=status)


def _largest_group(xy: np.ndarray, link_m: float) -> np.ndarray:
    """Indices of the largest group of points chained by links of at most ``link_m`` (on 0.25 m
    voxel centroids, so the cost stays low on dense clouds)."""
    keys = np.floor((xy - xy.min(0)) / 0.25).astype(np.int64)
    _, cell, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    cell = cell.ravel()
    cent = np.zeros((len(counts), 2))
    np.add.at(cent, cell, xy)
    cent /= counts[:, None]
    pairs = cKDTree(cent).query_pairs(link_m, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(cent), len(cent)))
    _, comp = connected_components(g, directed=False)
    weight = np.bincount(comp, weights=counts)
    return np.flatnonzero(comp[cell] == int(np.argmax(weight)))


def _medial_axis(uniq: np.ndarray, closed: bool | None, radius_factor: float, radius_m: float | None, space: str,
                 bridge_share: float, corridor_factor: float, smooth: int, axis_step_m: float, max_points: int,
                 center_m: float, min_corridor_m: float):
    """The medial axis of distinct points ``uniq`` (local coordinates): (axis, closed, status,
    diagnostics); axis None when the points cannot give one (status says why)."""
    # flat clouds: triangulate in their plane
    if len(uniq) >= 3:
        _, sv, vt = np.linalg.svd(uniq - uniq.mean(0), full_matrices=False)
    else:
        sv, vt = np.zeros(3), np.eye(3)
    dim = 3 if space == "xyz" and len(uniq) >= 5 and sv[2] > 1e-6 * max(sv[0], 1e-12) else 2
    if space == "xy":
        vt = np.eye(3)
    if dim == 2 and len(uniq) >= 4 and sv[1] <= 1e-6 * max(sv[0], 1e-12):
        return None, False, "collinear", {}
    if len(uniq) < dim + 2:
        return None, False, "too_few_points", {}
    full = uniq
    if len(uniq) > max_points:  # the axis from a random subset; every point is still scored against it
        uniq = uniq[np.sort(np.random.default_rng(0).choice(len(uniq), max_points, replace=False))]
    coords = uniq if dim == 3 else (uniq - uniq.mean(0)) @ vt[:2].T
    if space == "xy":
        coords = uniq[:, :2] - uniq[:, :2].mean(0)
    try:
        tri = Delaunay(coords)
    except QhullError as e:
        return None, False, f"qhull failed: {str(e).splitlines()[0]}", {}
    simplices = tri.simplices
    cc, radii = circumspheres(coords[simplices])
    finite = np.isfinite(radii)
    thr = radius_m if radius_m is not None else radius_factor * float(np.median(radii[finite])) if finite.any() else 0.0
    keep = finite & (radii <= thr)
    kept = np.flatnonzero(keep)
    if len(kept) < 2:
        return None, False, "no simplices under the radius threshold", {"radii": radii, "radius_threshold": thr}
    # Voronoi subgraph: kept simplices that share a face
    nb = tri.neighbors[kept]
    src = np.repeat(kept, nb.shape[1])
    dst = nb.ravel()
    m = (dst >= 0) & keep[np.maximum(dst, 0)] & (src < dst)
    src, dst = src[m], dst[m]
    index = np.full(len(simplices), -1)
    index[kept] = np.arange(len(kept))
    a, b = index[src], index[dst]
    w = np.linalg.norm(cc[src] - cc[dst], axis=1) + 1e-12
    g = coo_matrix((w, (a, b)), shape=(len(kept), len(kept))).tocsr()
    g, nodes = _bridged(g, cc[kept], min_share=bridge_share)
    sub = g[nodes][:, nodes]
    pos_cc = cc[kept[nodes]]
    d0 = dijkstra(sub, directed=False, indices=0)
    s = int(np.argmax(np.where(np.isfinite(d0), d0, -1)))
    ds = dijkstra(sub, directed=False, indices=s)
    t = int(np.argmax(np.where(np.isfinite(ds), ds, -1)))
    path = _shortest(sub, s, t)
    loop = False
    if closed is not False and len(path) > 2:
        # a ring: with a corridor round the first path removed (but the ends kept), t is still
        # reached from s the other way round, far from the first path
        corridor = max(corridor_factor * thr, min_corridor_m)  # wider than a kerb's double strand
        near_path = cKDTree(pos_cc[path]).query(pos_cc, distance_upper_bound=corridor)[0] <= corridor
        near_ends = cKDTree(pos_cc[[s, t]]).query(pos_cc, distance_upper_bound=corridor)[0] <= corridor
        keep_idx = np.flatnonzero(~near_path | near_ends)
        sub2 = sub[keep_idx][:, keep_idx]
        pos = {v: i for i, v in enumerate(keep_idx)}
        back = [int(keep_idx[i]) for i in _shortest(sub2, pos[t], pos[s])]
        if len(back) > 2:
            # the other half of a ring runs well outside the corridor and is about as densely
            # triangulated as the first; a detour through sparse outliers is not
            apart = cKDTree(pos_cc[path]).query(pos_cc[back])[0].max()
            loop = bool(closed) or (apart > 2 * corridor and len(back) >= 0.3 * len(path))
            if loop:
                path = path + back[1:-1]
        elif closed or (closed is None and _gap_closes(pos_cc[path])):
            loop = True  # a ring with a gap: the path runs round it, the loop closes across the gap
    centres = cc[kept[nodes[path]]]
    if smooth > 1 and len(centres) > smooth:  # the Voronoi path zigzags across the band
        from scipy.ndimage import uniform_filter1d

        centres = uniform_filter1d(centres, smooth, axis=0, mode="wrap" if loop else "nearest")
    keep_nodes = _resample_index(centres[:, :2], axis_step_m)
    centres = centres[keep_nodes]
    path = [path[i] for i in keep_nodes]
    if space == "xy":  # heights of the axis: the mean of each triangle's corners
        zc = uniq[simplices[kept[nodes[path]]], 2].mean(1)
        axis_local = np.column_stack([centres + uniq[:, :2].mean(0), zc])
    else:
        axis_local = centres if dim == 3 else centres @ vt[:2] + uniq.mean(0)
    if center_m > 0:  # the shortest path cuts the inside of bends: move it to the band's middle
        axis_local = _center(axis_local, full, center_m, loop)
    origin = np.array([*uniq[:, :2].mean(0), 0.0]) if space == "xy" else np.zeros(3)
    diag = {"dim": dim, "simplices": simplices, "coords": coords, "radii": radii, "radius_threshold": thr,
            "kept": kept, "circumcentres": cc, "edges": np.column_stack([src, dst]), "component_nodes": kept[nodes],
            "plane": vt, "coords_offset": origin}
    return axis_local, loop, "ok", diag


def ransac_filter(points: np.ndarray, degree: int | None = None, max_degree: int = 5, residual_m: float = 0.15,
                  samples: int = 200, seed: int = 0, max_trials: int = 100, fit_points: int = 1500,
                  min_inside: float = 0.0) -> FilterResult:
    """RANSAC polynomial filtering of one curb cluster (see the module docstring).  ``degree``
    None chooses 1..``max_degree`` per cluster: the smallest of ``n ln(mean truncated squared
    residual) + k ln n`` (a BIC on residuals capped at the threshold)."""
    from sklearn.linear_model import LinearRegression, RANSACRegressor

    points = _check_points(points)
    n = len(points)
    if n < 4:
        return FilterResult(np.ones(n, bool), _pca_line(points) if n >= 2 else points.copy(), status="too_few_points")
    centre = points.mean(0)
    q = points - centre
    _, sv, vt = np.linalg.svd(q[:, :2], full_matrices=False)
    u, v = vt[0], vt[1]
    x, y = q[:, :2] @ u, q[:, :2] @ v
    if sv[0] < 1e-9:
        return FilterResult(np.ones(n, bool), points[:1].copy(), status="collinear")
    thr = float(residual_m)
    # the consensus search runs on at most ``fit_points`` points; residuals are then taken for all
    sub = np.random.default_rng(seed).choice(n, fit_points, replace=False) if n > fit_points else np.arange(n)
    best = None
    scale = max(float(np.abs(x).max()), 1e-9)  # powers of x / scale stay in [-1, 1]
    powers = lambda xx, deg: np.column_stack([(xx / scale) ** k for k in range(1, deg + 1)])  # noqa: E731
    for deg in ([degree] if degree else range(1, max_degree + 1)):
        if n < deg + 2:
            break
        F = powers(x, deg)
        try:
            r = RANSACRegressor(LinearRegression(), residual_threshold=thr, random_state=seed, max_trials=max_trials,
                                min_samples=deg + 1).fit(F[sub], y[sub])
        except ValueError:  # no consensus set found for this degree
            continue
        res = np.abs(y - r.predict(F))
        score = n * np.log(np.mean(np.minimum(res, thr) ** 2) + 1e-12) + (deg + 1) * np.log(n)
        if best is None or score < best[0]:
            best = (score, deg, r, res)
    if best is None:
        return FilterResult(np.ones(n, bool), _pca_line(points), status="ransac found no consensus")
    _, deg, r, res = best
    inliers = res <= thr
    xs = np.linspace(x[inliers].min(), x[inliers].max(), samples)
    ys = r.predict(powers(xs, deg))
    zfit = np.polyfit(x[inliers], q[inliers, 2], 1) if inliers.sum() >= 2 else np.array([0.0, 0.0])
    axis = np.column_stack([xs[:, None] * u + ys[:, None] * v, np.polyval(zfit, xs)]) + centre
    inliers, status = _band_test(inliers, min_inside, thr, "curve")
    return FilterResult(inliers, axis, status=status, diagnostics={"degree": deg, "residual_threshold": thr,
                                                                  "residuals": res, "frame_u": u, "frame_v": v})


FILTERS = {"delaunay": delaunay_filter, "ransac": ransac_filter}
