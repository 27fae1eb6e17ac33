"""Detected curbs against HD-map ground truth (paper §IV), and stronger metrics.

Definitions (distances in metres, in the ground plane's UTM coordinates, 3D unless noted):

* **Chamfer distance** (the paper's equation 4), between a detection set ``S1`` and ground-truth
  samples ``S2`` (the HD-map polylines sampled every ``sample_m``):
  ``CD = mean_{x in S1} min_{y in S2} |x - y|^2 + mean_{y in S2} min_{x in S1} |x - y|^2`` (m^2).
  Each term is a mean over its set, so a constant 0.1 m offset gives 0.01 + 0.01 = 0.02 m^2.
* **automatic association** (the paper's): each cluster goes to the ground-truth segment that
  minimises its Chamfer distance, the segment's term running over the part of it the cluster
  stands for (between the cluster's first and last nearest samples, within 2 m of it).  The
  segments are the HD map's *kerb lines* (:func:`curbkit.algorithms.ground_truth.curb_runs`
  with ``split_lowered=False``: lines that touch end to end,
  dropped sections included): map suppliers cut curbs into pieces of bounded length (the
  built-in map every 120 m) and at driveways, pieces nothing in the geometry tells apart, and a
  cluster running along two such pieces would otherwise be charged the squared distance of
  half its points to the other piece (on the default drive one 208 m cluster along five pieces
  scored 860 m^2 and made the mean over clusters 10 m^2).  A cluster with no map curb within
  ``near_m`` (a false detection) scores the mean squared distance of its points to the map.
* **reference ground truth**: the HD-map curb length within ``reference_m`` (12 m, the
  association stage's range limit) of the driven trajectory, in the ground plane: the curb the
  sensors could reach.  Recall, completeness, Chamfer's ground-truth term and the per-range
  recall count its samples only; ``completeness_all`` is the same over the whole map.
* **normalized L2** (the paper's manual association): every detection is assigned to its nearest
  ground-truth segment (known ids) within ``assign_m``; per segment the L2 norm of the
  point-to-polyline distances divided by the square root of their number, i.e. the RMS distance
  ``sqrt(sum d_i^2 / N)`` (m); reported as the point-weighted mean over segments (= the RMS over
  all assigned points) and per segment.  (The paper fits a polynomial to each segment's map points
  and samples it; the built-in map is an exact polyline, used as is.)
* **precision@t / recall@t / F1@t** for t in ``tolerances``: the fraction of detected points within
  t of a ground-truth curb, the fraction of ground-truth samples within t of a detection.
* **completeness**: the fraction of the reference ground-truth curb *length* within 0.3 m of a
  detection; **correctness**: the fraction of detections within 0.3 m.
* **lateral error**: the ground-plane distances of detections assigned to a curb (within
  ``assign_m``) to it: mean, median, 95th percentile; **height error**: how far above or below
  the curb's nearest point (in the ground plane) they lie, median and p95; **distance**: the 3-D
  distance, median and p95 (lateral and height together: what ``lateral_*`` measured before
  evaluation version 8).  Height and lateral error are reported apart because they have different causes: the
  curb's top edge is found across the band from the lidar's step, its height from the top's
  points, and both inherit the GNSS/INS pose error (the built-in drive's is RTK-like: 2 cm
  horizontal, 3 cm vertical, correlated over tens of seconds, so it shifts whole curbs).
* **recall per range bin**: ground-truth samples binned by their distance to the nearest vehicle
  position (0-5, 5-10, 10-20 m), recall@0.3 m per bin.
* **curbs found** against the ground truth's segment count.
* **curve metrics** (``curve_*``): the same point metrics for the filters' curves (the Delaunay
  medial axes, the RANSAC polynomials, the clusters' principal paths without a filter) sampled
  every 0.1 m: the map a user exports (``curbs.geojson``), not the points behind it.

Nearest-neighbour queries use ``scipy.spatial.cKDTree`` (one thread: the pipeline runs its
branches in parallel processes, and a thread pool per small query cost more than the query); point-to-polyline
distances are exact (:class:`curbkit.algorithms.ground_truth.CurbIndex`).
"""

from __future__ import annotations

import functools
import hashlib
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from curbkit.algorithms.ground_truth import CurbIndex, curb_runs
from curbkit.geometry.polyline import cumulative_length
from curbkit.io.hdmap import CurbLine

__all__ = [
    "sample_curbs",
    "sample_polylines",
    "chamfer",
    "nn_distances",
    "evaluate_points",
    "normalized_l2",
    "assign_automatic",
    "ClusteringCache",
    "reference_mask",
    "MapReference",
    "RANGE_BINS",
    "REFERENCE_M",
]

RANGE_BINS = ((0.0, 5.0), (5.0, 10.0), (10.0, 20.0))
REFERENCE_M = 12.0  # the association stage's range limit (AssociationConfig.max_range_m)


def sample_curbs(curbs: list[CurbLine], sample_m: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points every ``sample_m`` along every curb, the index of their curb, and the length each
    stands for."""
    pts, ids, w = [], [], []
    for i, c in enumerate(curbs):
        p = c.points_utm
        s = cumulative_length(p)
        q = np.arange(0.0, s[-1], sample_m) if s[-1] > 0 else np.zeros(1)
        pts.append(np.column_stack([np.interp(q, s, p[:, k]) for k in range(3)]))
        ids.append(np.full(len(q), i))
        w.append(np.full(len(q), s[-1] / max(len(q), 1)))
    if not pts:
        return np.zeros((0, 3)), np.zeros(0, int), np.zeros(0)
    return np.concatenate(pts), np.concatenate(ids), np.concatenate(w)


def sample_polylines(lines: list[np.ndarray], sample_m: float = 0.1) -> np.ndarray:
    """Points every ``sample_m`` along each (M, 3) polyline (a closed one repeats its first vertex)."""
    out = [sample_curbs([CurbLine("", np.asarray(p, dtype=np.float64), {})], sample_m)[0] for p in lines if len(p) >= 2]
    out += [np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in lines if len(p) == 1]
    return np.concatenate(out) if out else np.zeros((0, 3))


def _stats(x: np.ndarray, name: str, mean: bool = False) -> dict:
    nan = float("nan")
    out = {f"{name}_median_m": float(np.median(x)) if len(x) else nan}
    out[f"{name}_p95_m"] = float(np.percentile(x, 95)) if len(x) else nan
    if mean:
        out[f"{name}_mean_m"] = float(x.mean()) if len(x) else nan
    return out


def _position_errors(
    detections: np.ndarray, ground: CurbIndex | None, d3: np.ndarray, assign_m: float, ground_nearest=None
) -> dict:
    """Where the detections assigned to a curb (within ``assign_m``) lie off it: across it in the
    ground plane (``lateral``, ``ground``: the map's ground-plane index, ``ground_nearest`` its
    answer for the detections when the caller has it), above or below its nearest point there
    (``height``, absolute), and both together (``distance``, 3-D)."""
    if len(detections) == 0:
        lat = dz = d3
    else:
        lat, _, foot_z = ground_nearest if ground_nearest is not None else ground.nearest(detections)
        dz = np.abs(np.asarray(detections, dtype=np.float64)[:, 2] - foot_z)
    near = lat <= assign_m
    return {
        **_stats(lat[near], "lateral", mean=True),
        **_stats(dz[near], "height"),
        **_stats(d3[d3 <= assign_m], "distance"),
    }


class MapReference:
    """The map's side of every metric, computed once for a map and a trajectory: the main job scores
    48 combinations against the same map, and rebuilding these for each was most of the evaluation's
    time (the results are the same bits).

    ``samples``, ``seg_of``, ``w``: :func:`sample_curbs` every ``sample_m``; ``route_m``: each
    sample's ground-plane distance to the nearest trajectory position (None without a trajectory);
    ``keep``: the reference samples (within ``reference_m`` of it; all without a trajectory or a
    reference range); ``index`` / ``ground``: the exact nearest-segment indices (3-D, ground plane);
    the kerb lines' samples and k-d trees for :func:`assign_automatic`, each built when first asked for."""

    def __init__(
        self,
        curbs: list[CurbLine],
        trajectory: np.ndarray | None = None,
        reference_m: float | None = REFERENCE_M,
        sample_m: float = 0.1,
    ) -> None:
        self.curbs, self.reference_m, self.sample_m = curbs, reference_m, sample_m
        self.trajectory = None if trajectory is None else np.asarray(trajectory)
        self.samples, self.seg_of, self.w = sample_curbs(curbs, sample_m)
        self.route_m = None
        if self.trajectory is not None and len(self.samples):
            self.route_m = nn_distances(self.samples[:, :2], self.trajectory[:, :2])
        self.keep = np.ones(len(self.samples), bool)
        if self.route_m is not None and reference_m is not None:
            self.keep = self.route_m <= reference_m
        self._lines: dict[int, tuple] = {}

    @cached_property
    def index(self) -> CurbIndex | None:
        return CurbIndex(self.curbs) if self.curbs else None

    @cached_property
    def ground(self) -> CurbIndex | None:
        return CurbIndex(self.curbs, ground_plane=True) if self.curbs else None

    @cached_property
    def tree(self) -> cKDTree | None:
        return cKDTree(self.samples) if len(self.samples) else None

    @cached_property
    def kerb_line_of(self) -> np.ndarray:
        """Each sample's kerb line (:func:`curbkit.algorithms.ground_truth.curb_runs`, dropped sections included)."""
        return curb_runs(self.curbs, split_lowered=False)[self.seg_of] if len(self.seg_of) else self.seg_of

    @cached_property
    def order(self) -> np.ndarray:
        """Each sample's number along its map segment."""
        if not len(self.seg_of):
            return np.zeros(0, int)
        first = np.searchsorted(self.seg_of, np.arange(len(self.curbs)))
        return np.arange(len(self.seg_of)) - first[self.seg_of]

    def line(self, g: int) -> tuple:
        """Kerb line ``g``: its samples' indices, their k-d tree, their points, map segments and
        numbers along those."""
        if g not in self._lines:
            mine = np.flatnonzero(self.kerb_line_of == g)
            truth = self.samples[mine]
            self._lines[g] = (mine, cKDTree(truth), truth, self.seg_of[mine], self.order[mine])
        return self._lines[g]

    def nearest(self, detections: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``CurbIndex(curbs).query(detections)``, empty for no detections."""
        if not len(detections) or self.index is None:
            return np.zeros(0), np.zeros(0, int)
        return self.index.query(detections)


def reference_mask(
    samples: np.ndarray, trajectory: np.ndarray | None, reference_m: float | None = REFERENCE_M
) -> np.ndarray:
    """The ground-truth samples within ``reference_m`` of the trajectory in the ground plane
    (all when either is None)."""
    if trajectory is None or reference_m is None or len(samples) == 0:
        return np.ones(len(samples), bool)
    return nn_distances(samples[:, :2], np.asarray(trajectory)[:, :2]) <= reference_m


def nn_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from every point of ``a`` to its nearest point of ``b`` (inf when b is empty)."""
    return _query(_centred_tree(b), a)


def chamfer(detections: np.ndarray, truth: np.ndarray) -> float:
    """The paper's equation 4 with each term a mean over its set (m^2); inf if either set is empty."""
    if len(detections) == 0 or len(truth) == 0:
        return float("inf")
    return float(np.mean(nn_distances(detections, truth) ** 2) + np.mean(nn_distances(truth, detections) ** 2))


def normalized_l2(detections: np.ndarray, curbs: list[CurbLine], assign_m: float = 1.0, nearest=None) -> dict:
    """The manual segment-wise association: each detection to its nearest ground-truth segment
    within ``assign_m``; per segment RMS distance; overall RMS over all assigned points.
    ``nearest``: ``CurbIndex(curbs).query(detections)`` when the caller has it already."""
    if len(detections) == 0 or not curbs:
        return {"normalized_l2_m": float("nan"), "assigned": 0, "per_segment": {}}
    d, k = nearest if nearest is not None else CurbIndex(curbs).query(detections)
    ok = d <= assign_m
    per = {}
    for seg in np.unique(k[ok]):
        m = ok & (k == seg)
        per[curbs[seg].id] = {"points": int(m.sum()), "normalized_l2_m": float(np.sqrt(np.mean(d[m] ** 2)))}
    return {
        "normalized_l2_m": float(np.sqrt(np.mean(d[ok] ** 2))) if ok.any() else float("nan"),
        "assigned": int(ok.sum()),
        "per_segment": per,
    }


class ClusteringCache:
    """What the evaluations of one clustering share (the main job scores each three times: no
    filter, Delaunay, RANSAC; the filters keep subsets of the clusters' points):

    * what :func:`assign_automatic` computes from a cluster's extent points alone (the unfiltered
      clusters are every evaluation's extents), keyed by the points' bytes;
    * the map's nearest-segment answers per detection (:meth:`nearest`), keyed by the points' ids
      (their candidate rows) and checked against their coordinates, so a filter's inliers read the
      answers the unfiltered evaluation computed for them.

    Each answer is a function of its own points and the map reference only, so a shared cache
    gives the numbers of none; one that sees other points only misses.  Hold one per clustering
    (it keeps every extent's k-d tree and the answers of its first evaluation)."""

    def __init__(self) -> None:
        self._extents: dict[tuple, _Extent] = {}
        self._answers: dict[tuple, tuple] = {}

    def nearest(self, ref: MapReference, points: np.ndarray, ids: np.ndarray | None, ground: bool = False) -> tuple:
        """``ref.nearest(points)`` (3-D, (distance, curb)) or with ``ground``
        ``ref.ground.nearest(points)`` ((distance, curb, height)), per point; ``ids``: an integer id
        per point (unique), None to compute without the cache.  The first call for a map and kind
        keeps its answers; later calls take theirs for the points with a kept id and the same
        coordinates and compute the rest."""
        index = ref.ground if ground else ref.index
        query = index.nearest if ground else index.query
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        key = (id(ref), ground)
        if ids is None or not len(pts):
            return query(pts)
        ids = np.asarray(ids, dtype=np.int64)
        if key not in self._answers:
            order = np.argsort(ids, kind="stable")
            answers = query(pts)
            self._answers[key] = (ref, ids[order], pts[order], tuple(a[order] for a in answers))
            return answers
        owner, kept_ids, kept_pts, kept = self._answers[key]
        if owner is not ref:  # another map reference that got the id of a freed one: start again
            del self._answers[key]
            return self.nearest(ref, pts, ids, ground)
        pos = np.minimum(np.searchsorted(kept_ids, ids), len(kept_ids) - 1)
        hit = (kept_ids[pos] == ids) & np.all(kept_pts[pos] == pts, axis=1)
        out = tuple(a[pos] for a in kept)
        if not hit.all():
            fresh = query(pts[~hit])
            for o, f in zip(out, fresh):
                o[~hit] = f
        return out

    def extent(self, points: np.ndarray, ref: MapReference, window_m: float) -> _Extent:
        pts = np.ascontiguousarray(points, dtype=np.float64)
        key = (hashlib.blake2b(pts.tobytes(), digest_size=16).digest(), pts.shape, id(ref), window_m)
        if key not in self._extents:
            self._extents[key] = _Extent(pts, ref, window_m)
        return self._extents[key]


class _Extent:
    """A cluster's extent points ``ext`` against the kerb lines of ``ref`` (:func:`assign_automatic`):
    their k-d tree and, per line, the part of it they stand for with each of its samples' distance
    to them."""

    def __init__(self, ext: np.ndarray, ref: MapReference, window_m: float) -> None:
        self.points, self.ref, self.window_m = ext, ref, window_m
        self.tree = _centred_tree(ext)
        self._parts: dict[int, tuple] = {}

    def part(self, g: int) -> tuple:
        """``(line, within, d_within)`` for kerb line ``g``: ``ref.line(g)``, its samples on the
        stretch of each map segment between the first and the last one nearest to an extent point
        (within ``window_m``), their distances to the extent; ``within`` None when no sample is
        within ``window_m``."""
        if g not in self._parts:
            line = self.ref.line(g)
            _, t_tree, truth, seg_m, ord_m = line
            d_e, j = t_tree.query(self.points)
            hit = j[d_e <= self.window_m]
            if not len(hit):
                self._parts[g] = (line, None, None)
            else:
                lo = np.full(len(self.ref.curbs), np.iinfo(np.int64).max)
                hi = np.full(len(self.ref.curbs), -1)
                np.minimum.at(lo, seg_m[hit], ord_m[hit])
                np.maximum.at(hi, seg_m[hit], ord_m[hit])
                within = truth[(ord_m >= lo[seg_m]) & (ord_m <= hi[seg_m])]
                self._parts[g] = (line, within, _query(self.tree, within))
        return self._parts[g]


def assign_automatic(
    cluster_points: list[np.ndarray],
    curbs: list[CurbLine],
    sample_m: float = 0.1,
    near_m: float = 5.0,
    window_m: float = 2.0,
    extent_points: list[np.ndarray] | None = None,
    reference: MapReference | None = None,
    cache: ClusteringCache | None = None,
) -> list[tuple[int, float]]:
    """The automatic segment-wise association: each cluster to the ground-truth kerb line (see
    the module docstring) that minimises its Chamfer distance (those with a sample within
    ``near_m`` of the cluster are tried); returns (kerb-line index of
    :func:`curbkit.algorithms.ground_truth.curb_runs` with ``split_lowered=False``, or -1 with the mean squared
    distance to the map when none is near, Chamfer distance) per cluster.

    A kerb line is usually longer than the cluster that saw part of it, so its term of equation 4
    runs over the part the cluster stands for: on each of the line's map segments, the samples
    between the first and the last one nearest to a cluster point (gaps inside the cluster's
    extent count, the curb beyond its ends does not), within ``window_m`` of the cluster.
    ``extent_points`` (one per cluster, e.g. the clusters before filtering) set that part instead
    of the points scored, so a filter that drops a stretch of a curb is charged for the map it no
    longer covers.  ``reference``: ``MapReference(curbs, sample_m=sample_m)`` (any trajectory) when
    the caller has it; ``cache``: a :class:`ClusteringCache` shared with other evaluations of the
    same extents (the same numbers)."""
    ref = reference if reference is not None and reference.sample_m == sample_m else None
    ref = ref or MapReference(curbs, None, None, sample_m)
    cache = cache if cache is not None else ClusteringCache()
    out = []
    for i, p in enumerate(cluster_points):
        if ref.tree is None or len(p) == 0:
            out.append((-1, float("inf")))
            continue
        p = np.asarray(p, dtype=np.float64)
        ext = p if extent_points is None else np.asarray(extent_points[i], dtype=np.float64).reshape(-1, 3)
        extent = cache.extent(ext, ref, window_m)
        near = ref.tree.query_ball_point(p[:: max(1, len(p) // 200)], near_m)
        hits = [np.asarray(x, int) for x in near]
        cand = np.unique(ref.kerb_line_of[np.concatenate(hits)]) if hits else np.zeros(0, int)
        best = (-1, float("inf"))
        own = (
            (lambda t=extent.tree: t)
            if ext is p or np.array_equal(ext, p)
            else functools.cache(lambda p=p: _centred_tree(p))
        )
        for g in cand:
            cd = _line_chamfer(p, extent.part(int(g)), own, window_m)
            if cd < best[1]:
                best = (int(g), cd)
        if best[0] < 0:  # no curb near: a false detection, scored by its distance to the map
            best = (-1, float(np.mean(ref.index.query(p)[0] ** 2)))
        out.append(best)
    return out


def _line_chamfer(p: np.ndarray, part: tuple, own, window_m: float) -> float:
    """Equation 4 between a cluster's points ``p`` and the part of one kerb line that the cluster
    stands for (``part``: :meth:`_Extent.part`); ``own``: a function giving the :func:`_centred_tree`
    of ``p`` (built when first needed); inf when no part of the line is within ``window_m`` of the extent."""
    (_, t_tree, _, _, _), within, d_ext = part
    if within is None:
        return float("inf")
    local = d_ext <= window_m
    if not local.any():
        return float("inf")
    d_p = t_tree.query(p)[0]
    d_t = _query(own(), within)
    return float(np.mean(d_p**2) + np.mean(d_t[local] ** 2))


def _centred_tree(b: np.ndarray) -> tuple[np.ndarray, cKDTree] | None:
    """The k-d tree of ``b`` about its mean (UTM-sized numbers lose bits), to query many times."""
    if len(b) == 0:
        return None
    origin = b.mean(0)
    return origin, cKDTree(b - origin)


def _query(tree: tuple[np.ndarray, cKDTree] | None, a: np.ndarray) -> np.ndarray:
    """Distance from every point of ``a`` to its nearest point of the ``b`` of ``tree``
    (:func:`_centred_tree`; inf when b is empty): :func:`nn_distances` with the tree built once."""
    if tree is None:
        return np.full(len(a), np.inf)
    if len(a) == 0:
        return np.zeros(0)
    return tree[1].query(a - tree[0])[0]


def _precision_recall(d_det: np.ndarray, d_gt: np.ndarray, tolerances, pr_tolerances) -> dict:
    """precision / recall / F1 at each of ``tolerances``, and with ``pr_tolerances`` the ``pr_curve``."""
    out = {}
    for t in tolerances:
        p = float(np.mean(d_det <= t)) if len(d_det) else float("nan")
        r = float(np.mean(d_gt <= t)) if len(d_gt) else float("nan")
        out[f"precision@{t:g}"] = p
        out[f"recall@{t:g}"] = r
        out[f"f1@{t:g}"] = float(2 * p * r / (p + r)) if (p + r) > 0 else 0.0
    if pr_tolerances is not None:
        out["pr_curve"] = {
            "tolerance_m": [float(t) for t in pr_tolerances],
            "precision": [float(np.mean(d_det <= t)) if len(d_det) else float("nan") for t in pr_tolerances],
            "recall": [float(np.mean(d_gt <= t)) if len(d_gt) else float("nan") for t in pr_tolerances],
        }
    return out


def evaluate_points(
    detections: np.ndarray,
    curbs: list[CurbLine],
    trajectory: np.ndarray | None = None,
    reference_m: float | None = REFERENCE_M,
    tolerances=(0.1, 0.2, 0.3),
    sample_m: float = 0.1,
    assign_m: float = 1.0,
    cover_m: float = 0.3,
    pr_tolerances=None,
    nearest=None,
    reference: MapReference | None = None,
    ground_nearest=None,
) -> dict:
    """Every point-set metric of the module docstring for one detection set; with
    ``pr_tolerances`` also ``pr_curve``: precision and recall at each of them; ``nearest``:
    ``CurbIndex(curbs).query(detections)`` and ``ground_nearest``: ``CurbIndex(curbs,
    ground_plane=True).nearest(detections)`` when the caller has them (the map's nearest-segment
    queries are most of the evaluation's time); ``reference``: ``MapReference(curbs, trajectory,
    reference_m, sample_m)`` when the caller scores several detection sets against one map.

    The reference ground truth is the curb within ``reference_m`` of ``trajectory`` (the whole
    map when either is None); ``completeness_all`` is over the whole map regardless."""
    detections = np.asarray(detections, dtype=np.float64).reshape(-1, 3)
    ref = reference if reference is not None else MapReference(curbs, trajectory, reference_m, sample_m)
    d_all = nn_distances(ref.samples, detections)
    w = ref.w
    out = {"completeness_all": float((w * (d_all <= cover_m)).sum() / max(w.sum(), 1e-9))}
    samples, w, d_gt = ref.samples[ref.keep], w[ref.keep], d_all[ref.keep]
    nearest = nearest if nearest is not None else ref.nearest(detections)
    d_det = nearest[0]
    out.update(
        {
            "detections": int(len(detections)),
            "truth_samples": int(len(samples)),
            "truth_length_m": float(w.sum()),
            "chamfer_m2": float(np.mean(d_det**2) + np.mean(d_gt**2)) if len(d_det) and len(d_gt) else float("inf"),
        }
    )
    out.update(_precision_recall(d_det, d_gt, tolerances, pr_tolerances))
    out["completeness"] = float((w * (d_gt <= cover_m)).sum() / max(w.sum(), 1e-9))
    out["correctness"] = float(np.mean(d_det <= cover_m)) if len(d_det) else float("nan")
    out.update(_position_errors(detections, ref.ground, d_det, assign_m, ground_nearest))
    l2 = normalized_l2(detections, curbs, assign_m, nearest=nearest)
    out.update({k: v for k, v in l2.items() if k != "per_segment"})
    if ref.route_m is not None and len(samples):
        rng = ref.route_m[ref.keep]
        for lo, hi in RANGE_BINS:
            m = (rng >= lo) & (rng < hi)
            out[f"recall@{cover_m:g}_range_{lo:g}-{hi:g}m"] = (
                float(np.mean(d_gt[m] <= cover_m)) if m.any() else float("nan")
            )
    return out
