"""Clustering backends, the curb tracker, the height split and the clustering stage."""

import numpy as np
import pytest

from curbkit.algorithms.clustering import (
    METHODS,
    BirchParams,
    ClusterConfig,
    ClusteringError,
    CurbTracker,
    DbscanParams,
    OpticsParams,
    boundary_points,
    cluster,
    principal_path,
    split_by_height,
)
from curbkit.algorithms.ground_truth import clustering_scores
from curbkit.sim.shapes import curb_line, frames_along, sample_curb
from curbkit.stages.clustering import CurbClusters, CurbClustersError, run_cluster, track

UTM = np.array([650_000.0, 6_565_000.0, 30.0])


def _track(clouds: list[np.ndarray], **kw) -> tuple[np.ndarray, list, CurbTracker]:
    pts = np.concatenate(clouds)
    frame = np.concatenate([np.full(len(c), i) for i, c in enumerate(clouds)])
    labels, curbs, tr, _ = track(pts, frame, ClusterConfig(**kw))
    return labels, curbs, tr


def _frames(points: np.ndarray, s: np.ndarray, **kw) -> list[np.ndarray]:
    return [points[i] for i in frames_along(s, **kw) if len(i)]


@pytest.mark.parametrize("method", sorted(METHODS))
def test_methods_return_labels_of_the_right_length(method):
    a, _, _ = sample_curb(curb_line("straight", 10.0), density=60, rng=0)
    b, _, _ = sample_curb(curb_line("straight", 10.0, origin=(0, 8, 0)), density=60, rng=1)
    pts = np.concatenate([a, b]) + UTM
    lab = cluster(pts, method)
    assert lab.shape == (len(pts),) and lab.dtype == np.int64
    assert lab.min() >= -1
    # the two lines are two clusters, each one label
    assert len(np.unique(lab[: len(a)][lab[: len(a)] >= 0])) == 1
    assert len(np.unique(lab[len(a) :][lab[len(a) :] >= 0])) == 1
    assert lab[0] != lab[-1] and (lab >= 0).mean() > 0.95


def test_cluster_small_and_bad_input():
    assert cluster(np.zeros((0, 3))).shape == (0,)
    few = np.random.default_rng(0).normal(size=(3, 3)) * 0.01
    assert (cluster(few, min_points=8) == -1).all()  # fewer points than a cluster needs: all noise
    with pytest.raises(ClusteringError, match="'dbscan': expected DbscanParams parameters, got OpticsParams"):
        cluster(few, "dbscan", OpticsParams())
    with pytest.raises(ClusteringError, match="expected DbscanParams parameters, got dict"):
        cluster(few, "dbscan", {"eps": 1.0})
    with pytest.raises(ClusteringError, match="expected one of"):
        cluster(few, "kmeans")
    with pytest.raises(ClusteringError, match="NaN"):
        cluster(np.full((5, 3), np.nan))


def test_typed_parameters_reach_the_backend():
    """Two lines 1.5 m apart end to end: one cluster with eps 2 m, two with the default 1 m."""
    a, _, _ = sample_curb(curb_line("straight", 10.0), density=60, rng=0)
    b, _, _ = sample_curb(curb_line("straight", 10.0, origin=(11.5, 0, 0)), density=60, rng=1)
    pts = np.concatenate([a, b]) + UTM
    assert cluster(pts).max() == 1 and cluster(pts, "dbscan", DbscanParams(eps=2.0)).max() == 0
    assert (cluster(pts, voxel_m=0.1, min_points=10_000) == -1).all()  # the shared parameters too
    cfg = ClusterConfig(method="birch", birch=BirchParams(distance_threshold=2.0))
    assert CurbTracker(cfg).params == BirchParams(distance_threshold=2.0) == cfg.method_params()
    assert ClusterConfig().method_params() == DbscanParams()
    with pytest.raises(ClusteringError, match="expected one of"):
        CurbTracker(ClusterConfig(method="kmeans"))  # fails when built, before any frame


def test_parallel_curbs_8m_apart_stay_two():
    a, _, sa = sample_curb(curb_line("straight", 60.0), density=80, rng=0)
    b, _, sb = sample_curb(curb_line("straight", 60.0, origin=(0, 8, 0), heading=np.pi), density=80, rng=1)
    fa, fb = frames_along(sa), frames_along(60 - sb)
    clouds = [np.concatenate([a[i], b[j]]) + UTM for i, j in zip(fa, fb)]
    labels, curbs, _ = _track(clouds)
    assert len(curbs) == 2


def test_one_curb_over_twenty_overlapping_frames_is_one():
    pts, _, s = sample_curb(curb_line("straight", 80.0), density=80, rng=2)
    clouds = _frames(pts + UTM, s)
    assert len(clouds) >= 20
    labels, curbs, _ = _track(clouds)
    assert len(curbs) == 1 and (labels >= 0).mean() > 0.98


def test_island_is_its_own_closed_curb():
    ring, _, sr = sample_curb(curb_line("ring", radius=9.0, origin=(20, 7, 0)), density=80, rng=3)
    road, _, s = sample_curb(curb_line("straight", 45.0), density=80, rng=4)
    clouds = [np.concatenate([road[i], ring]) + UTM for i in frames_along(s)]
    labels, curbs, _ = _track(clouds)
    assert len(curbs) == 2
    ring_curb = np.bincount(labels[-len(ring) :][labels[-len(ring) :] >= 0]).argmax()
    assert curbs[ring_curb].closed and not curbs[1 - ring_curb].closed


def test_corner_stays_one_curb_and_the_papers_rule_breaks_it():
    pts, _, s = sample_curb(curb_line("corner", 30.0), density=80, rng=5)
    # two views that meet at the corner without overlapping: the first sees up to the end of
    # the arc, the second the leg beyond it, 0.5 m further on
    corner_end = 15.0 + 3.0 * np.pi / 2
    clouds = [pts[s <= corner_end] + UTM, pts[s >= corner_end + 0.5] + UTM]
    labels, curbs, _ = _track(clouds, gap_m=0.0)
    assert len(curbs) == 1
    labels, curbs, _ = _track(clouds, rule="paper", gap_m=0.0)
    assert len(curbs) == 2  # furthest-from-centroid points sit at the far ends of both views


def test_corner_over_frames_is_one_curb():
    pts, _, s = sample_curb(curb_line("corner", 40.0), density=80, rng=6)
    labels, curbs, _ = _track(_frames(pts + UTM, s))
    assert len(curbs) == 1


def test_boundary_points_of_an_l_shape():
    from curbkit.sim.shapes import arc_length

    line = curb_line("corner", 30.0)
    line = line[arc_length(line) <= 15.0 + 3.0 * np.pi / 2 + 3.0]  # a long leg, the arc, a short leg
    ends = boundary_points(line)
    assert len(ends) == 2
    d = np.linalg.norm(ends[:, None, :2] - line[None, [0, -1], :2], axis=2).min(1)
    assert (d < 0.6).all()  # the two ends of the L, not two points at one end
    paper = boundary_points(line, rule="paper")
    assert np.linalg.norm(paper[0, :2] - paper[1, :2]) < 1.0  # the paper's rule: both at one end


def test_principal_path_closed_and_open():
    ring, _, _ = sample_curb(curb_line("ring", radius=8.0), density=60, rng=7)
    assert principal_path(ring).closed
    line, _, _ = sample_curb(curb_line("curve", radius=15.0), density=60, rng=8)
    p = principal_path(line)
    assert not p.closed and abs(p.length - 15 * np.pi / 2) < 2.0


def test_principal_path_runs_across_the_gaps_the_tracker_joins():
    pts, _, s = sample_curb(curb_line("straight", 30.0), density=60, rng=3)
    pts = pts[(s < 11.0) | (s > 15.0)]  # a 4 m gap: the tracker joins it (gap_m 6), the path's links (1.5 m) do not
    assert principal_path(pts).length < 20.0  # one side only: the other's points project onto its end
    assert abs(principal_path(pts, bridge_m=7.0).length - 30.0) < 1.0
    far = np.vstack([pts, pts + [100.0, 0.0, 0.0]])  # and never across a gap wider than bridge_m
    assert principal_path(far, bridge_m=7.0).length < 31.0


def test_empty_frames_and_tiny_frames():
    pts, _, s = sample_curb(curb_line("straight", 30.0), density=80, rng=9)
    clouds = _frames(pts + UTM, s)
    clouds.insert(2, np.zeros((0, 3)))
    clouds.insert(4, pts[:3] + UTM)  # fewer points than min_samples
    labels, curbs, _ = _track(clouds)
    assert len(curbs) == 1
    tr = CurbTracker()
    assert tr.update(np.zeros((0, 3)), np.zeros(0, int), 0) == []
    assert tr.finalize(np.zeros((0, 3)))[1] == []


def test_height_split_finds_a_lowered_section():
    line = curb_line("straight", 50.0)
    pts, _, s = sample_curb(line, density=150, lowered=[(20.0, 24.0)], rng=10)
    run, runs = split_by_height(pts + UTM)
    assert [r["lowered"] for r in runs] == [False, True, False]
    low = run == 1
    assert abs(s[low].min() - 20.0) < 0.7 and abs(s[low].max() - 24.0) < 0.7
    assert all(0.08 < r["height_m"] < 0.16 for r in runs if not r["lowered"])
    flat, _, _ = sample_curb(line, density=150, height_m=0.0, rng=11)
    assert len(split_by_height(flat)[1]) == 1  # nothing to split on: one piece


def test_forwards_and_backwards_agree():
    a, _, sa = sample_curb(curb_line("corner", 40.0), density=60, rng=12)
    b, _, _ = sample_curb(curb_line("ring", radius=6.0, origin=(10, 12, 0)), density=60, rng=13)
    pts = np.concatenate([a, b]) + UTM
    frame = np.concatenate([np.digitize(sa, np.arange(0, 60, 4.0)), np.full(len(b), 3)])
    n_fwd = len(track(pts, frame)[1])
    n_bwd = len(track(pts, frame, reverse=True)[1])
    assert n_fwd == n_bwd == 2


def test_clustering_scores_on_known_labels():
    seg = np.array([0, 0, 0, 0, 1, 1, 1, 1, -1, -1])
    perfect = np.array([0, 0, 0, 0, 1, 1, 1, 1, -1, -1])
    r = clustering_scores(perfect, seg, min_segment_points=1)
    assert r["purity"] == 1 and r["completeness"] == 1 and r["curbs_found"] == 2 == r["segments_observed"]
    merged = np.array([0, 0, 0, 0, 0, 0, 0, 0, -1, -1])
    r = clustering_scores(merged, seg, min_segment_points=1)
    assert r["purity"] == 0.5 and r["completeness"] == 1
    split = np.array([0, 0, 1, 1, 2, 2, 2, 2, -1, -1])
    r = clustering_scores(split, seg, min_segment_points=1)
    assert r["purity"] == 1 and r["completeness"] == 0.75


def test_stage_on_the_ci_drive(ci_candidates, tmp_path):
    path = run_cluster(ClusterConfig(), ci_candidates, tmp_path / "cl", progress=False)
    c = CurbClusters.load(path)
    assert len(c) >= 5 and c.points_utm.dtype == np.float64
    assert (np.bincount(c.curb, minlength=len(c)) == c.curbs["points"]).all()
    assert c.curbs["closed"].sum() >= 1  # the ci route's splitter island
    mtime = path.stat().st_mtime_ns
    assert run_cluster(ClusterConfig(), ci_candidates, tmp_path / "cl", progress=False) == path
    assert path.stat().st_mtime_ns == mtime  # finished: skipped


def test_curbs_file_errors(tmp_path):
    with pytest.raises(CurbClustersError, match="not found"):
        CurbClusters.load(tmp_path / "nope.npz")
    np.savez(tmp_path / "bad.npz", points_utm=np.zeros((2, 3)))
    with pytest.raises(CurbClustersError, match="missing field"):
        CurbClusters.load(tmp_path / "bad.npz")


@pytest.mark.parametrize("min_samples, max_eps, method", [(5, 1.0, "dbscan"), (5, np.inf, "xi"), (10, 0.5, "dbscan")])
def test_compiled_optics_matches_scikit_learn(min_samples, max_eps, method):
    """The compiled OPTICS gives scikit-learn's ordering, reachability, core distances,
    predecessors and labels, on blobs, clutter and a thin curb-like band (3-D voxel centroids)."""
    from sklearn.cluster import OPTICS

    from curbkit.algorithms.optics import optics_labels, optics_ordering

    rng = np.random.default_rng(min_samples)
    s = rng.uniform(0, 20, 400)
    band = np.c_[s, 0.05 * rng.normal(size=400) + 0.02 * s, 0.1 * rng.normal(size=400)]
    blobs = np.r_[rng.normal(size=(200, 3)) * 0.3 + [5, 4, 0], rng.normal(size=(150, 3)) * 0.4 + [12, -3, 0]]
    x = np.r_[band, blobs, rng.uniform(-5, 25, (80, 3))]
    eps = 0.4 if method == "dbscan" else None
    ref = OPTICS(min_samples=min_samples, max_eps=max_eps, cluster_method=method, eps=eps).fit(x)
    ordering, reach, core, pred = optics_ordering(x, min_samples, max_eps)
    assert np.array_equal(ordering, ref.ordering_)
    assert np.allclose(reach, ref.reachability_, equal_nan=True) and np.allclose(core, ref.core_distances_)
    assert np.array_equal(pred, ref.predecessor_)
    assert np.array_equal(optics_labels(x, min_samples, max_eps, method, eps), ref.labels_)
    assert len(np.unique(ref.labels_)) > 2  # the case has clusters to find
    assert optics_labels(np.zeros((0, 3)), min_samples, max_eps).shape == (0,)
