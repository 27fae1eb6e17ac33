"""Spatial clustering of curb candidates and the frame-to-frame curb tracker (paper §III-C.1).

Single clouds: ``cluster(points, method="dbscan", params=None) -> labels`` (int, -1 = noise)
with the scikit-learn backends of :data:`METHODS` (``dbscan``, ``optics``, ``agglomerative``,
``birch``), each with its frozen parameter dataclass (:class:`DbscanParams`, :class:`OpticsParams`,
:class:`AgglomerativeParams`, :class:`BirchParams`; None = the defaults).  Every parameter is in
metres; each method's defaults are its pick of one search on a training drive (default preset,
seed 1, ``model`` candidates; :mod:`curbkit.stages.tuning`, ``benchmarks/search_clustering.py``).
Clouds are voxel-downsampled to ``voxel_m`` first (the candidates of one frame are far denser than a
curb's geometry needs), clustered on the voxel centroids, and the labels are spread back to every
point; clusters of fewer than ``min_points`` voxels become noise.  :class:`ClusterConfig` holds ``method``,
``voxel_m``, ``min_points``, one field per method with its parameters, and the tracker's fields.

The tracker (:class:`CurbTracker`) clusters each frame's candidates in UTM and joins a new
cluster to earlier ones when one's *boundary points* lie within ``merge_m`` of the other's
points.  The paper takes as boundary points the points furthest from the centroid; they
collapse onto one end of a cluster that bends through 90 degrees at a corner, so here the
boundary points are the two ends of the cluster's *principal path* (the longest path through
the minimum spanning tree of its voxel centroids, :func:`principal_path`), with the paper's
rule kept as ``rule="paper"`` for comparison.  The relation is symmetric and tested between
every pair of clusters that come near each other, so the curbs (connected components of it)
do not depend on the order of the frames.

Curbs touch where a curb is lowered (driveways, crossings): map makers split them there, and
so does :func:`split_by_height`: the step height across the curb is estimated along each
curb's principal path from the candidates themselves (road side against sidewalk side), and
runs of high and lowered curb become curbs of their own.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from scipy.ndimage import convolve1d, median_filter
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from curbkit.algorithms.optics import optics_labels
from curbkit.config import check_ranges
from curbkit.errors import CurbkitError
from curbkit.geometry.arrays import group_rows
from curbkit.geometry.polyline import cumulative_length, double_sweep, pca_frame, voxel_grid

#: bumped whenever the tracker's results change, so stages computed with an older version rerun
ALGORITHM_VERSION = 5

__all__ = [
    "ClusterConfig",
    "DbscanParams",
    "OpticsParams",
    "AgglomerativeParams",
    "BirchParams",
    "ClusterMethod",
    "ALGORITHM_VERSION",
    "METHODS",
    "VOXEL_M",
    "MIN_POINTS",
    "cluster",
    "principal_path",
    "path_bridge_m",
    "Path1D",
    "boundary_points",
    "reaches",
    "split_by_height",
    "CurbTracker",
    "TrackedCurb",
    "ClusteringError",
]

log = logging.getLogger(__name__)


class ClusteringError(CurbkitError, ValueError):
    pass


#: parameters every method shares: the downsampling cell (m, 0 disables), the smallest cluster (voxels)
VOXEL_M = 0.1
MIN_POINTS = 8


@dataclass(frozen=True)
class DbscanParams:
    """``sklearn.cluster.DBSCAN`` on the voxel centroids (defaults: the clustering search's pick,
    :mod:`curbkit.stages.tuning`)."""

    eps: float = 1.5  # neighbourhood radius (m)
    min_samples: int = 10  # neighbours of a core point (count)

    def __post_init__(self) -> None:
        check_ranges(self, eps="> 0", min_samples="> 0")


@dataclass(frozen=True)
class OpticsParams:
    """OPTICS on the voxel centroids (``sklearn.cluster.OPTICS``'s parameters and results, compiled;
    defaults: the clustering search's pick: its xi extraction cut curbs where their density changes)."""

    min_samples: int = 5  # neighbours of a core point (count)
    max_eps: float = 1.0  # the largest neighbourhood searched (m)
    eps: float = 1.0  # cluster_method dbscan: the reachability cut (m)
    cluster_method: str = "dbscan"  # dbscan | xi
    xi: float = 0.05  # cluster_method xi: the steepness of a cluster boundary

    def __post_init__(self) -> None:
        check_ranges(
            self, min_samples="> 1", max_eps="> 0", eps="> 0", cluster_method="one of dbscan|xi", xi="in (0, 1)"
        )


@dataclass(frozen=True)
class AgglomerativeParams:
    """``sklearn.cluster.AgglomerativeClustering`` with a distance threshold (no cluster count;
    defaults: the clustering search's pick)."""

    distance_threshold: float = 1.5  # clusters further apart than this stay apart (m; ward: the merge cost)
    linkage: str = "single"  # single | complete | average | ward

    def __post_init__(self) -> None:
        check_ranges(self, distance_threshold="> 0", linkage="one of single|complete|average|ward")


@dataclass(frozen=True)
class BirchParams:
    """``sklearn.cluster.Birch`` subclusters joined by single linkage (defaults: the clustering
    search's pick)."""

    threshold: float = 0.1  # subcluster radius of the CF tree (m)
    distance_threshold: float = 1.5  # subclusters within this join (m)

    def __post_init__(self) -> None:
        check_ranges(self, threshold="> 0", distance_threshold="> 0")


@dataclass(frozen=True)
class ClusterConfig:
    """Clustering and frame-to-frame curb association (issue 5, ``curbkit.algorithms.clustering``).
    Defaults tuned on the default drive with oracle semantics (notebook 03).  One field per
    method holds its parameters; ``method`` picks the one used (:meth:`method_params`)."""

    method: str = "dbscan"  # dbscan | optics | agglomerative | birch
    voxel_m: float = VOXEL_M  # clouds are downsampled to centroids of cells this size first (m, 0 disables)
    min_points: int = MIN_POINTS  # clusters of fewer voxels are noise
    dbscan: DbscanParams = DbscanParams()
    optics: OpticsParams = OpticsParams()
    agglomerative: AgglomerativeParams = AgglomerativeParams()
    birch: BirchParams = BirchParams()
    merge_m: float = 2.0  # boundary point of one cluster within this of the other's points: one curb
    gap_m: float = 6.0  # ends facing each other across a gap up to this long: one curb (0 disables)
    lateral_m: float = 2.0  # ... when each end lies within this of the other's outward line
    rule: str = "ends"  # boundary points: ends (principal path) | paper (furthest from the centroid)
    split_height: bool = True  # split curbs into runs of high and lowered curb
    low_m: float = 0.06  # step height below which (and below 0.6x the curb around it) a curb is lowered
    min_curb_points: int = 60  # smaller curbs are noise

    def __post_init__(self) -> None:
        check_ranges(
            self,
            voxel_m=">= 0",
            min_points="> 0",
            merge_m=">= 0",
            gap_m=">= 0",
            lateral_m=">= 0",
            rule="one of ends|paper",
            low_m=">= 0",
            min_curb_points="> 0",
        )

    def method_params(self):
        """The parameters of the chosen method (ClusteringError for an unknown method)."""
        return _resolve(self.method, getattr(self, self.method, None))[1]


# ----------------------------------------------------------------------------- single clouds
def _dbscan(x, p: DbscanParams):
    """DBSCAN labels of the voxel centroids."""
    from sklearn.cluster import DBSCAN

    return DBSCAN(eps=p.eps, min_samples=p.min_samples).fit_predict(x)


def _optics(x, p: OpticsParams):
    """OPTICS labels of the voxel centroids: :mod:`curbkit.algorithms.optics`, scikit-learn's
    ordering and cluster extraction compiled (O(N log N) where ``sklearn.cluster.OPTICS`` is O(N^2))."""
    return optics_labels(
        x, p.min_samples, p.max_eps, p.cluster_method, p.eps if p.cluster_method == "dbscan" else None, p.xi
    )


def _agglomerative(x, p: AgglomerativeParams):
    """Agglomerative labels of the voxel centroids (one cluster for fewer than two)."""
    from sklearn.cluster import AgglomerativeClustering

    if len(x) < 2:
        return np.zeros(len(x), int)
    return AgglomerativeClustering(
        n_clusters=None, distance_threshold=p.distance_threshold, linkage=p.linkage
    ).fit_predict(x)


def _birch(x, p: BirchParams):
    """BIRCH's CF-tree summarises the cloud into subclusters of radius ``threshold``; the global
    step joins subclusters by single linkage within ``distance_threshold`` (no fixed count)."""
    from sklearn.cluster import AgglomerativeClustering, Birch

    sub = Birch(threshold=p.threshold, n_clusters=None, compute_labels=False).fit(x)  # labels: predict, below
    centers = sub.subcluster_centers_
    if len(centers) < 2:
        return np.zeros(len(x), int)
    glob = AgglomerativeClustering(
        n_clusters=None, distance_threshold=p.distance_threshold, linkage="single"
    ).fit_predict(centers)
    return glob[sub.predict(x)]


class ClusterMethod(NamedTuple):
    """One backend of :data:`METHODS`: its function ``(points, params) -> labels`` and its parameters' dataclass."""

    function: Callable[..., np.ndarray]
    params: type


#: name (a config's ``method`` string) -> (function, params class); defaults from the clustering search
METHODS = {
    "dbscan": ClusterMethod(_dbscan, DbscanParams),
    "optics": ClusterMethod(_optics, OpticsParams),
    "agglomerative": ClusterMethod(_agglomerative, AgglomerativeParams),
    "birch": ClusterMethod(_birch, BirchParams),
}


def _resolve(method: str, params) -> tuple[Callable[..., np.ndarray], object]:
    """(function, params) of a method, ``params`` None giving its defaults; ClusteringError for an
    unknown method or parameters of another method's type."""
    if method not in METHODS:
        raise ClusteringError(f"clustering method {method!r}: expected one of {sorted(METHODS)}")
    fn, cls = METHODS[method]
    if params is None:
        return fn, cls()
    if not isinstance(params, cls):
        raise ClusteringError(
            f"clustering method {method!r}: expected {cls.__name__} parameters, got {type(params).__name__}"
        )
    return fn, params


def cluster(
    points: np.ndarray, method: str = "dbscan", params=None, voxel_m: float = VOXEL_M, min_points: int = MIN_POINTS
) -> np.ndarray:
    """Cluster labels (int64, -1 = noise) of an (N, 2|3) cloud in metres.

    ``params``: the method's parameters (its dataclass of :data:`METHODS`; None = the defaults);
    ``voxel_m``: downsampling cell (0 disables); ``min_points``: clusters with fewer voxels become
    noise.  Labels are numbered 0.. by decreasing cluster size."""
    fn, params = _resolve(method, params)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise ClusteringError(f"points: expected an (N, 2) or (N, 3) array, got shape {points.shape}")
    if not np.isfinite(points).all():
        raise ClusteringError("points: contains NaN or infinite coordinates")
    n = len(points)
    if n == 0:
        return np.zeros(0, np.int64)
    centre = points.mean(0)  # UTM-sized coordinates lose precision in the backends' float math
    vox, inv, _ = voxel_grid(points - centre, voxel_m)
    if len(vox) < max(min_points, 1):
        return np.full(n, -1, np.int64)
    lab = np.asarray(fn(vox, params), dtype=np.int64)
    lab = _relabel(lab, min_points)
    return lab[inv]


def _relabel(lab: np.ndarray, min_points: int) -> np.ndarray:
    """Clusters smaller than ``min_points`` to -1, the rest numbered by decreasing size."""
    out = np.full(len(lab), -1, np.int64)
    ok = lab >= 0
    if not ok.any():
        return out
    ids, inv, counts = np.unique(lab[ok], return_inverse=True, return_counts=True)
    order = np.argsort(-counts, kind="stable")
    rank = np.empty(len(ids), np.int64)
    rank[order] = np.arange(len(ids))
    new = rank[inv.ravel()]
    new[counts[inv.ravel()] < min_points] = -1
    keep = np.unique(new[new >= 0])
    remap = np.full(len(ids), -1, np.int64)
    remap[keep] = np.arange(len(keep))
    out[ok] = np.where(new >= 0, remap[np.maximum(new, 0)], -1)
    return out


# ----------------------------------------------------------------------------- principal path
@dataclass
class Path1D:
    """An ordered polyline through a cluster: ``nodes`` (M, 3), arc length ``s`` (M,), and
    whether the cluster is a closed ring (an island)."""

    nodes: np.ndarray
    s: np.ndarray
    closed: bool

    @property
    def length(self) -> float:
        return float(self.s[-1]) if len(self.s) else 0.0

    @property
    def ends(self) -> np.ndarray:
        return self.nodes[[0, -1]]

    def locate(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length, signed lateral offset (left of the direction of travel > 0) and the index of
        the nearest node, for every point."""
        j = cKDTree(self.nodes[:, :2]).query(points[:, :2])[1]
        t = np.gradient(self.nodes[:, :2], axis=0) if len(self.nodes) > 1 else np.array([[1.0, 0.0]])
        t = t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
        d = points[:, :2] - self.nodes[j, :2]
        along = np.einsum("ij,ij->i", d, t[j])
        lateral = t[j, 0] * d[:, 1] - t[j, 1] * d[:, 0]
        return self.s[j] + along, lateral, j


def principal_path(
    points: np.ndarray, node_m: float = 0.5, link_m: float = 1.5, smooth: int = 5, bridge_m: float = 0.0
) -> Path1D:
    """The longest path through the minimum spanning tree of the cluster's ``node_m`` voxel
    centroids (edges up to ``link_m``; on a tree the double sweep finds it exactly), smoothed
    by a moving average over ``smooth`` nodes.  For a ring the tree drops one link and the
    path runs round it: the ring is ``closed`` when its two ends are within ``link_m`` of each
    other and the path is long compared with that gap (islands).

    The tree spans the largest connected piece of the nodes; with ``bridge_m`` > ``link_m``,
    pieces are first joined across gaps up to ``bridge_m`` (a tracked curb the tracker joined
    across gaps, :class:`CurbTracker`), so the path runs along all of it rather than one piece."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return Path1D(np.zeros((0, 3)), np.zeros(0), False)
    nodes, _, _ = voxel_grid(points, node_m)
    if len(nodes) == 1:
        return Path1D(nodes, np.zeros(1), False)
    pairs = cKDTree(nodes).query_pairs(link_m, output_type="ndarray")
    if len(pairs) == 0:  # isolated nodes: fall back to the principal axis
        centre, _, vt = pca_frame(nodes)
        return _make_path(nodes[np.argsort((nodes - centre) @ vt[0])], False)
    if bridge_m > link_m:
        pairs = _bridging_pairs(nodes, pairs, bridge_m)
    g, nodes = _largest_component(nodes, pairs)
    path, length = double_sweep(minimum_spanning_tree(g))
    p = nodes[path]
    gap = np.linalg.norm(p[0] - p[-1])
    closed = bool(gap <= link_m and length > 6 * link_m)
    if smooth > 1 and len(p) >= smooth:
        p = convolve1d(p, np.ones(smooth) / smooth, axis=0, mode="wrap" if closed else "nearest")
    return _make_path(p, closed)


def path_bridge_m(gap_m: float, merge_m: float) -> float:
    """The gaps a tracked curb's principal path is joined across (``principal_path(bridge_m=...)``):
    those the tracker joins curbs over (:class:`ClusterConfig` ``gap_m``, ``merge_m``), and a metre."""
    return max(gap_m, merge_m) + 1.0


def _bridging_pairs(nodes: np.ndarray, pairs: np.ndarray, bridge_m: float) -> np.ndarray:
    """``pairs`` (the links within a piece) plus every pair of nodes of two different pieces that
    lie within ``bridge_m`` of each other (the spanning tree takes the shortest)."""
    n = len(nodes)
    _, comp = connected_components(
        coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)), directed=False
    )
    if comp.max() == 0:
        return pairs
    far = cKDTree(nodes).query_pairs(bridge_m, output_type="ndarray")
    return np.vstack([pairs, far[comp[far[:, 0]] != comp[far[:, 1]]]])


def _largest_component(nodes: np.ndarray, pairs: np.ndarray):
    """The graph of the node pairs (weighted by their distance) and its nodes, cut to its largest
    connected component (the rest project onto the path through it)."""
    n = len(nodes)
    w = np.linalg.norm(nodes[pairs[:, 0]] - nodes[pairs[:, 1]], axis=1) + 1e-9
    g = coo_matrix((w, (pairs[:, 0], pairs[:, 1])), shape=(n, n)).tocsr()
    ncomp, comp = connected_components(g, directed=False)
    if ncomp == 1:
        return g, nodes
    keep = np.flatnonzero(comp == np.argmax(np.bincount(comp)))
    return g[keep][:, keep], nodes[keep]


def _make_path(p: np.ndarray, closed: bool) -> Path1D:
    """A Path1D through the nodes ``p``, in order."""
    return Path1D(p, cumulative_length(p), closed)


def boundary_points(points: np.ndarray, rule: str = "ends", k: int = 2, **path_kw) -> np.ndarray:
    """A cluster's boundary points: ``ends`` = the two ends of its principal path (one point
    per end; none for a closed ring, which has no ends), ``paper`` = the ``k`` points furthest
    from its centroid (the paper's rule)."""
    return _boundary(np.asarray(points, dtype=np.float64), rule, k, **path_kw)[0]


def _boundary(points: np.ndarray, rule: str, k: int = 2, tangent_m: float = 1.0, **path_kw):
    """Boundary points and, for ``ends``, the outward unit direction (xy) of the path at each."""
    dim = points.shape[1] if points.ndim == 2 else 3
    if len(points) == 0:
        return np.zeros((0, dim)), np.zeros((0, 2))
    if rule == "paper":
        d = np.linalg.norm(points - points.mean(0), axis=1)
        return points[np.argsort(-d)[:k]], np.zeros((0, 2))
    if rule != "ends":
        raise ClusteringError(f"boundary rule {rule!r}: expected 'ends' or 'paper'")
    path = principal_path(points, **path_kw)
    if path.closed:
        return np.zeros((0, dim)), np.zeros((0, 2))
    idx = cKDTree(points).query(path.ends)[1]  # the nearest real point to each end of the path
    if len(path.nodes) < 2 or path.length < 1e-6:
        return points[np.unique(idx)], np.zeros((0, 2))
    j0 = min(np.searchsorted(path.s, tangent_m), len(path.s) - 1)
    j1 = max(np.searchsorted(path.s, path.length - tangent_m) - 1, 0)
    dirs = np.array([path.nodes[0, :2] - path.nodes[j0, :2], path.nodes[-1, :2] - path.nodes[j1, :2]])
    dirs /= np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-12)
    return points[idx], dirs


def _continues(a_ends, a_dirs, b_ends, b_dirs, gap_m: float, lateral_m: float) -> bool:
    """An end of a and an end of b face each other across a gap of at most ``gap_m``, each within
    ``lateral_m`` of the other's outward line (a curb seen in patches, frame after frame)."""
    if len(a_dirs) == 0 or len(b_dirs) == 0:
        return False
    for ea, da in zip(a_ends, a_dirs):
        for eb, db in zip(b_ends, b_dirs):
            v = eb[:2] - ea[:2]
            dist = np.linalg.norm(v)
            if dist > gap_m:
                continue
            if dist < 1e-9:
                return True
            ok_a = v @ da > 0 and abs(da[0] * v[1] - da[1] * v[0]) <= lateral_m
            ok_b = -v @ db > 0 and abs(db[0] * v[1] - db[1] * v[0]) <= lateral_m
            if ok_a and ok_b:
                return True
    return False


def reaches(
    a_points: np.ndarray,
    a_boundary: np.ndarray,
    b_points: np.ndarray,
    b_boundary: np.ndarray,
    merge_m: float,
    rule: str = "ends",
    a_tree: cKDTree | None = None,
    b_tree: cKDTree | None = None,
    overlap_m: float = 0.5,
) -> bool:
    """Whether two clusters belong to one curb by proximity (symmetric in a and b).

    ``ends``: a boundary point of either lies within ``merge_m`` of the other's points (so
    overlapping and end-to-end clusters join); a closed ring (no ends) joins a cluster that
    comes within ``overlap_m`` of it.  ``paper``: a boundary point of one lies within
    ``merge_m`` of a boundary point of the other."""
    if rule == "paper":
        if len(a_boundary) == 0 or len(b_boundary) == 0:
            return False
        return bool(cKDTree(a_boundary).query(b_boundary, distance_upper_bound=merge_m)[0].min() <= merge_m)
    a_tree = a_tree or cKDTree(a_points)
    b_tree = b_tree or cKDTree(b_points)
    if len(a_boundary) and b_tree.query(a_boundary, distance_upper_bound=merge_m)[0].min() <= merge_m:
        return True
    if len(b_boundary) and a_tree.query(b_boundary, distance_upper_bound=merge_m)[0].min() <= merge_m:
        return True
    if len(a_boundary) == 0 or len(b_boundary) == 0:  # a closed ring has no ends: the same ring seen again
        small, big = (a_points, b_tree) if len(a_points) <= len(b_points) else (b_points, a_tree)
        return bool(big.query(small, distance_upper_bound=overlap_m)[0].min() <= overlap_m)
    return False


# ----------------------------------------------------------------------------- height split
def height_profile(
    points: np.ndarray,
    path: Path1D,
    window_m: float = 1.0,
    min_side: int = 4,
    clip_m: float = 0.4,
    offsets_m: tuple[float, ...] = (-0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3),
    face_m: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Step height across the curb at every path node: least squares ``z = a + b ds + c side``
    over the points within ``window_m`` along the path, ``side`` = left of a line parallel to the
    path at lateral offset ``delta`` (the curb face need not be where the path runs: each node
    takes the ``delta`` of ``offsets_m`` with the largest step), so neither the road's grade along
    the curb nor the path's place in the candidate band reads as a step.  Returns (c, nearest
    node per point); c is NaN where either side has fewer than ``min_side`` points."""
    s, lat, node = path.locate(points)
    m = len(path.nodes)
    z = points[:, 2]
    # coarse robust z reference per node: points far off it (cars, poles) are left out
    zmed = np.array(
        [np.median(z[rows]) if len(rows) else np.nan for rows in group_rows(node, m)]
    )  # m is small: one node per 0.5 m
    zmed = _fill_nan(zmed)
    idx = np.flatnonzero(np.abs(z - zmed[node]) <= clip_m)
    spacing = max(np.median(np.diff(path.s)) if m > 1 else 1.0, 1e-3)
    reach = int(np.ceil(window_m / spacing))
    # every (point, node) pair within the window, once
    ii, tg, ds = [], [], []
    for off in range(-reach, reach + 1):
        t = node[idx] + off
        v = (t >= 0) & (t < m)
        d = s[idx[v]] - path.s[t[v]]
        inside = np.abs(d) <= window_m
        ii.append(idx[v][inside]), tg.append(t[v][inside]), ds.append(d[inside])
    ii, tg, ds = np.concatenate(ii), np.concatenate(tg), np.concatenate(ds)
    best = np.full(m, np.nan)
    deltas = np.asarray(offsets_m, dtype=np.float64)
    sums = _profile_sums(tg.astype(np.int64), ds, z[ii], lat[ii], deltas, float(face_m), m)
    for k in range(len(deltas)):
        # points on the curb face itself (within face_m of the step line) sit between the two levels
        n0, s_d, s_dd, s_z, s_dz, n1, s_1d, s_1z = sums[k]
        # normal equations of z = a + b ds + c side, per node
        A = np.stack([np.stack([n0, s_d, n1], -1), np.stack([s_d, s_dd, s_1d], -1), np.stack([n1, s_1d, n1], -1)], -2)
        rhs = np.stack([s_z, s_dz, s_1z], -1)
        good = (np.minimum(n1, n0 - n1) >= min_side) & (np.abs(np.linalg.det(A)) > 1e-9)
        if not good.any():
            continue
        c = np.linalg.solve(A[good], rhs[good][..., None])[..., 0][:, 2]
        cur = best[good]
        better = ~np.isfinite(cur) | (np.abs(c) > np.abs(cur))
        cur[better] = c[better]
        best[good] = cur
    return best, node


@njit(cache=True, nogil=True)
def _profile_sums(tg, ds, zz, lat, deltas, face_m, m):  # pragma: no cover - compiled
    """Per step-line offset ``deltas[k]`` and node, the sums of :func:`height_profile`'s normal
    equations over the (point, node) pairs off the curb face: count, ds, ds^2, z, ds z over both
    sides, count, ds, z over the upper side; in pair order, as ``np.bincount`` adds them (the same
    bits), in one pass instead of a masked copy of every pair array per offset."""
    out = np.zeros((len(deltas), 8, m))
    for k in range(len(deltas)):
        d = deltas[k]
        for i in range(len(tg)):
            if abs(lat[i] - d) > face_m:
                t, a, b = tg[i], ds[i], zz[i]
                out[k, 0, t] += 1.0
                out[k, 1, t] += a
                out[k, 2, t] += a * a
                out[k, 3, t] += b
                out[k, 4, t] += a * b
                if lat[i] > d:
                    out[k, 5, t] += 1.0
                    out[k, 6, t] += a
                    out[k, 7, t] += b
    return out


def _fill_nan(x: np.ndarray) -> np.ndarray:
    ok = np.isfinite(x)
    if not ok.any():
        return np.zeros_like(x)
    i = np.arange(len(x))
    return np.interp(i, i[ok], x[ok])


def split_by_height(
    points: np.ndarray,
    low_m: float = 0.06,
    min_run_m: float = 2.0,
    filter_m: float = 2.0,
    baseline_m: float = 20.0,
    dip: float = 0.6,
    min_base_m: float = 0.04,
    path: Path1D | None = None,
    **path_kw,
) -> tuple[np.ndarray, list[dict]]:
    """Split one curb into runs of high and lowered curb.

    Returns a run index per point and per run ``{"lowered", "height_m", "length_m"}``.  The step
    profile of :func:`height_profile` is oriented by its dominant sign over ``baseline_m`` round
    each node (the sidewalk stays on one side of a curb), median-filtered over ``filter_m``; a
    node is lowered where the step is under ``low_m`` and under ``dip`` times the median step over
    ``baseline_m`` around it (which must itself be a curb, at least ``min_base_m``); runs shorter
    than ``min_run_m`` join their neighbours.  A curb whose step cannot be measured anywhere (or a
    flat cloud) stays in one piece."""
    points = np.asarray(points, dtype=np.float64)
    path = path or principal_path(points, **path_kw)
    if len(path.nodes) < 3:
        return np.zeros(len(points), np.int64), [{"lowered": False, "height_m": float("nan"), "length_m": path.length}]
    c, node = height_profile(points, path)
    if not np.isfinite(c).any():
        return np.zeros(len(points), np.int64), [{"lowered": False, "height_m": float("nan"), "length_m": path.length}]
    spacing = max(np.median(np.diff(path.s)), 1e-3)
    width = max(1, int(round(filter_m / spacing)) | 1)
    mode = "wrap" if path.closed else "nearest"
    # oriented by the sign that dominates over baseline_m round each node (the sidewalk stays on one
    # side of a curb, but a path bridged across a gap may run along the next piece the other way)
    c = _fill_nan(c)
    local = np.sign(median_filter(c, size=max(width, int(round(baseline_m / spacing)) | 1), mode=mode))
    h = c * np.where(local == 0, np.sign(np.median(c)) or 1.0, local)
    h = median_filter(h, size=width, mode=mode)
    # a lowered section is a dip against the curb around it, not only a small reading: the step
    # estimate's scale varies with how the candidates spread over the kerb face
    base = median_filter(h, size=max(width, int(round(baseline_m / spacing)) | 1), mode=mode)
    # no dip without a curb around it; a step the other way (-0.15 m over 2 m on the ci drive) is no
    # lowered curb either
    mag = np.abs(h)
    low = (mag < low_m) & (mag < dip * base) & (base >= min_base_m)
    # runs; the shortest run under min_run_m joins its neighbours, until none is left
    while True:
        starts = np.flatnonzero(np.diff(np.concatenate([[-1], low.astype(int)])) != 0)
        if len(starts) < 2:
            break
        ends = np.append(starts[1:], len(low))
        lengths = path.s[ends - 1] - path.s[starts] + spacing
        k = int(np.argmin(lengths))
        if lengths[k] >= min_run_m:
            break
        low[starts[k] : ends[k]] = ~low[starts[k]]
    run = np.concatenate([[0], np.cumsum(low[1:] != low[:-1])])
    if path.closed and run[-1] > 0 and low[0] == low[-1]:
        run[run == run[-1]] = 0  # a ring's first and last runs are one
        run = np.unique(run, return_inverse=True)[1].ravel()
    runs = []
    for r in range(run.max() + 1):
        sel = run == r
        runs.append(
            {
                "lowered": bool(low[sel][0]),
                "height_m": float(np.median(mag[sel])),
                "length_m": float(sel.sum() * spacing),
            }
        )
    return run[node], runs


# ----------------------------------------------------------------------------- tracker
@dataclass
class TrackedCurb:
    id: int
    points: np.ndarray  # indices into the tracker's input rows
    members: list[int]  # the frame clusters it is made of
    first_frame: int
    last_frame: int
    closed: bool = False
    lowered: bool = False
    height_m: float = float("nan")


@dataclass
class _Cluster:
    frame: int
    rows: np.ndarray  # rows of the input
    vox: np.ndarray  # its voxel centroids (UTM)
    boundary: np.ndarray
    dirs: np.ndarray  # outward directions at the boundary points (rule "ends")
    lo: np.ndarray
    hi: np.ndarray
    tree: cKDTree | None = None


@dataclass
class CurbTracker:
    """Frame-by-frame clustering and association of curb candidates in UTM.

    ``update(points, rows, frame)`` clusters one frame's candidates and joins each new cluster
    to every earlier cluster it reaches (:func:`reaches`); curbs are the connected components
    (union-find), and a new cluster that reaches two curbs merges them (an ``event``).
    ``finalize()`` returns the curbs, split by curb height unless ``config.split_height`` is False."""

    config: ClusterConfig = ClusterConfig()

    def __post_init__(self) -> None:
        self.params = self.config.method_params()  # fails early on a bad method or parameters
        self.clusters: list[_Cluster] = []
        self._parent: list[int] = []
        self.events: list[dict] = []
        self.labels_by_frame: dict[int, np.ndarray] = {}

    def _find(self, i: int) -> int:
        while self._parent[i] != i:
            self._parent[i] = self._parent[self._parent[i]]
            i = self._parent[i]
        return i

    def update(self, points: np.ndarray, rows: np.ndarray, frame: int) -> list[int]:
        """Cluster one frame; returns the curb (root cluster) id of each new cluster."""
        points = np.asarray(points, dtype=np.float64)
        rows = np.asarray(rows)
        if len(points) == 0:
            return []
        cfg = self.config
        lab = cluster(points, cfg.method, self.params, voxel_m=cfg.voxel_m, min_points=cfg.min_points)
        out = []
        lo_all = np.array([c.lo for c in self.clusters]).reshape(-1, 3)
        hi_all = np.array([c.hi for c in self.clusters]).reshape(-1, 3)
        for k in range(lab.max() + 1):
            sel = lab == k
            p = points[sel]
            vox = voxel_grid(p, max(cfg.voxel_m, 0.2))[0]
            bnd, dirs = _boundary(vox, cfg.rule)
            pad = max(cfg.merge_m, cfg.gap_m if cfg.rule == "ends" else 0.0)
            c = _Cluster(frame, rows[sel], vox, bnd, dirs, vox.min(0) - pad, vox.max(0) + pad)
            i = len(self.clusters)
            self.clusters.append(c)
            self._parent.append(i)
            near = (
                np.flatnonzero(np.all(lo_all[:, :2] <= c.hi[:2], 1) & np.all(hi_all[:, :2] >= c.lo[:2], 1))
                if len(lo_all)
                else np.zeros(0, int)
            )
            c.tree = cKDTree(vox)
            roots = set()
            for j in near:
                o = self.clusters[j]
                if reaches(vox, bnd, o.vox, o.boundary, cfg.merge_m, cfg.rule, c.tree, o.tree) or (
                    cfg.gap_m > 0 and _continues(bnd, dirs, o.boundary, o.dirs, cfg.gap_m, cfg.lateral_m)
                ):
                    roots.add(self._find(j))
            for r in sorted(roots):
                ri = self._find(i)
                if ri != r:
                    if len(roots) > 1:
                        self.events.append({"frame": frame, "kind": "merge", "curbs": sorted(roots)})
                    self._parent[max(ri, r)] = min(ri, r)
            out.append(self._find(i))
        self.labels_by_frame[frame] = lab
        return out

    def finalize(self, points_all: np.ndarray) -> tuple[np.ndarray, list[TrackedCurb]]:
        """Curb id per input row (-1 = noise) and the curbs; ``points_all`` are the rows' points."""
        cfg = self.config
        labels = np.full(len(points_all), -1, np.int64)
        groups: dict[int, list[int]] = {}
        for i in range(len(self.clusters)):
            groups.setdefault(self._find(i), []).append(i)
        curbs: list[TrackedCurb] = []
        bridge = path_bridge_m(cfg.gap_m, cfg.merge_m)  # each path runs along every piece the tracker joined
        for root in sorted(groups):
            members = groups[root]
            rows = np.unique(np.concatenate([self.clusters[m].rows for m in members]))
            frames = [self.clusters[m].frame for m in members]
            pts = points_all[rows]
            path = principal_path(pts, bridge_m=bridge)
            if cfg.split_height and len(rows) >= cfg.min_curb_points:
                run, runs = split_by_height(pts, low_m=cfg.low_m, path=path)
            else:
                run, runs = np.zeros(len(rows), np.int64), [{"lowered": False, "height_m": float("nan")}]
            for r, info in enumerate(runs):
                sel = rows[run == r]
                if len(sel) < cfg.min_curb_points:
                    continue
                cid = len(curbs)
                labels[sel] = cid
                curbs.append(
                    TrackedCurb(
                        cid,
                        sel,
                        members,
                        min(frames),
                        max(frames),
                        closed=path.closed and len(runs) == 1,
                        lowered=info["lowered"],
                        height_m=info["height_m"],
                    )
                )
        return labels, curbs
