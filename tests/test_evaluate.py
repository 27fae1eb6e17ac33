"""Evaluation metrics on constructed cases with known answers."""

import json

import numpy as np
import pytest

from curbkit.algorithms.evaluation import assign_automatic, chamfer, evaluate_points, normalized_l2, sample_curbs
from curbkit.io.hdmap import CurbLine
from curbkit.stages.evaluation import GroundTruth, ring_curves, within_range

UTM = np.array([650_000.0, 6_565_000.0, 30.0])


def _line(y=0.0, length=20.0, name="a"):
    x = np.arange(0.0, length + 1e-9, 0.5)
    return CurbLine(name, np.column_stack([x, np.full_like(x, y), np.zeros_like(x)]) + UTM)


def test_identical_sets_give_zero_and_offset_gives_known_chamfer():
    gt = _line()
    samples, _, _ = sample_curbs([gt], 0.1)
    assert chamfer(samples, samples) == 0.0
    shifted = samples + [0.0, 0.1, 0.0]
    assert chamfer(shifted, samples) == pytest.approx(0.02, abs=1e-9)
    assert chamfer(np.zeros((0, 3)), samples) == float("inf")


def test_point_metrics_on_a_known_offset():
    gt = _line()
    samples, _, _ = sample_curbs([gt], 0.1)
    det = samples + [0.0, 0.15, 0.0]
    m = evaluate_points(det, [gt])
    assert m["precision@0.1"] == 0 and m["precision@0.2"] == 1 and m["recall@0.2"] == 1
    assert m["lateral_median_m"] == pytest.approx(0.15) and m["normalized_l2_m"] == pytest.approx(0.15)
    assert m["completeness"] == pytest.approx(1.0) and m["chamfer_m2"] == pytest.approx(2 * 0.15**2, rel=1e-6)
    half = det[: len(det) // 2]
    assert evaluate_points(half, [gt])["completeness"] == pytest.approx(0.5, abs=0.03)


def test_lateral_height_and_distance_are_reported_apart():
    """3 cm across and 4 cm up: lateral 0.03 (ground plane), height 0.04, distance 0.05 (3-D); on a
    sloping curb the height is taken against the curb's height at the nearest point."""
    gt = _line()
    gt = CurbLine(gt.id, gt.points_utm + np.outer(gt.points_utm[:, 0] - gt.points_utm[0, 0], [0, 0, 0.02]), {})
    samples, _, _ = sample_curbs([gt], 0.1)
    m = evaluate_points(samples + [0.0, 0.03, 0.04], [gt])
    assert m["lateral_median_m"] == pytest.approx(0.03, abs=1e-6) and m["lateral_p95_m"] == pytest.approx(
        0.03, abs=1e-6
    )
    assert m["height_median_m"] == pytest.approx(0.04, abs=1e-6) and m["height_p95_m"] == pytest.approx(0.04, abs=1e-6)
    assert m["distance_median_m"] == pytest.approx(0.05, abs=2e-4)


def test_normalized_l2_per_segment_and_assignment_radius():
    a, b = _line(0.0, name="a"), _line(8.0, name="b")
    det = np.vstack(
        [sample_curbs([a])[0] + [0, 0.2, 0], sample_curbs([b])[0] + [0, -0.1, 0], UTM + [10.0, 4.0, 0.0]]
    )  # one point 4 m from both: not assigned
    r = normalized_l2(det, [a, b], assign_m=1.0)
    assert r["per_segment"]["a"]["normalized_l2_m"] == pytest.approx(0.2)
    assert r["per_segment"]["b"]["normalized_l2_m"] == pytest.approx(0.1)
    assert r["assigned"] == len(det) - 1


def test_automatic_association_picks_the_right_segment():
    a, b = _line(0.0, name="a"), _line(8.0, name="b")
    clusters = [sample_curbs([b])[0][::3] + [0, 0.05, 0], sample_curbs([a])[0][::2]]
    got = assign_automatic(clusters, [a, b])
    assert [g for g, _ in got] == [1, 0]
    assert got[1][1] == pytest.approx(0.5 * 0.1**2, rel=1e-2)  # every other sample 0.1 m from the kept ones


def test_automatic_association_joins_touching_pieces_into_kerb_lines():
    """A map cut into pieces (as suppliers cut curbs, here at a driveway): a cluster along the
    whole kerb is compared with the line of touching pieces, not charged for the half off one
    piece; a cluster far from every curb scores its mean squared distance to the map."""
    x = np.arange(0.0, 20.0 + 1e-9, 0.5)
    line = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]) + UTM
    a, b = CurbLine("a", line[:21]), CurbLine("b", line[20:], {"lowered": True})  # share the vertex at x = 10
    cluster = sample_curbs([CurbLine("all", line)], 0.1)[0] + [0, 0.1, 0]
    ((run, cd),) = assign_automatic([cluster], [a, b])
    assert run == 0 and cd == pytest.approx(0.02, rel=0.05)
    far = CurbLine("c", line + [0, 30.0, 0])  # not touching: a line of its own
    assert assign_automatic([cluster + [0, 30.0, 0]], [a, b, far])[0][0] == 1
    ((g, cd),) = assign_automatic([cluster[:50] + [0, 8.0, 0]], [a, b])
    assert g == -1 and cd == pytest.approx(8.1**2, rel=1e-3)
    # a cluster along the first quarter is compared with that quarter, not the curb beyond its end;
    # a gap inside its extent counts
    part = cluster[:50]
    assert assign_automatic([part], [a, b])[0][1] == pytest.approx(0.02, rel=0.05)
    holed = np.vstack([part[:10], part[40:]])
    assert assign_automatic([holed], [a, b])[0][1] > 0.1


def test_reference_is_the_curb_within_range_of_the_trajectory():
    near, far = _line(0.0, name="near"), _line(30.0, name="far")
    traj = np.column_stack([np.arange(0.0, 20.0, 1.0), np.full(20, -5.0), np.zeros(20)]) + UTM
    det = sample_curbs([near])[0]
    m = evaluate_points(det, [near, far], trajectory=traj, reference_m=12.0)
    assert m["completeness"] == pytest.approx(1.0) and m["completeness_all"] == pytest.approx(0.5, abs=0.02)
    assert m["truth_length_m"] == pytest.approx(20.0, abs=0.2)
    assert evaluate_points(det, [near, far])["completeness"] == pytest.approx(0.5, abs=0.02)  # no trajectory: all


def test_a_shared_map_reference_gives_the_same_scores():
    """One MapReference serves every detection set of a run: the same numbers as building it each
    time, also after it scored others (the kerb lines' trees are built once and kept)."""
    from curbkit.algorithms.evaluation import ClusteringCache, MapReference

    rng = np.random.default_rng(3)
    curbs = [_line(0.0, 30.0, "a"), _line(0.0, 30.0, "b"), _line(6.0, 40.0, "c")]
    curbs[1] = CurbLine("b", curbs[1].points_utm + [30.0, 0.0, 0.0])  # touches "a": one kerb line
    traj = np.column_stack([np.arange(0.0, 60.0, 1.0), np.full(60, 3.0), np.zeros(60)]) + UTM
    ref = MapReference(curbs, traj, 8.0)
    for _ in range(3):
        clusters = [
            rng.normal(0, 0.05, (200, 3))
            + UTM
            + [rng.uniform(0, 50), 0.0, 0.0]
            + np.c_[np.linspace(0, 8, 200), 0 * np.ones((200, 2))],
            rng.normal(0, 0.1, (50, 3)) + UTM + [5.0, 6.0, 0.0],
            rng.normal(0, 0.1, (30, 3)) + UTM + [5.0, 30.0, 0.0],  # far from the map
        ]
        pts = np.concatenate(clusters)
        a = evaluate_points(pts, curbs, traj, 8.0, pr_tolerances=(0.1, 0.2))
        b = evaluate_points(pts, curbs, traj, 8.0, pr_tolerances=(0.1, 0.2), reference=ref)
        assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)  # NaN where either has NaN
        assert assign_automatic(clusters, curbs) == assign_automatic(clusters, curbs, reference=ref)
        ext = [c[::2] for c in clusters]
        assert assign_automatic(clusters, curbs, extent_points=ext) == assign_automatic(
            clusters, curbs, extent_points=ext, reference=ref
        )
        # one ClusteringCache for the evaluations of one clustering (no filter, then filtered subsets of
        # it): the numbers of evaluating each alone; a cluster that is its own extent, and a cache
        # shared with other clusters, too
        cache = ClusteringCache()
        for points in (clusters, [c[::3] for c in clusters], [c[5:] for c in clusters]):
            alone = assign_automatic(points, curbs, extent_points=clusters, reference=ref)
            assert assign_automatic(points, curbs, extent_points=clusters, reference=ref, cache=cache) == alone
        assert assign_automatic(ext, curbs, reference=ref, cache=cache) == assign_automatic(ext, curbs)
        assert len(cache._extents) == 2 * len(clusters)  # each cluster's extent, and each of ext's, built once
        # the map's answers per detection: a subset (a filter's inliers) read from the first call's,
        # a point with a kept id but other coordinates, and a new id, computed
        pts = np.concatenate(clusters)
        ids = np.arange(len(pts)) + 1000
        answers = cache.nearest(ref, pts, ids, ground=True)
        moved = pts[::3].copy()
        moved[::2] += 0.37
        sub_ids = ids[::3].copy()
        sub_ids[-1] = 1
        for got, want in zip(cache.nearest(ref, moved, sub_ids, ground=True), ref.ground.nearest(moved)):
            assert np.array_equal(got, want)
        assert all(np.array_equal(a, b) for a, b in zip(answers, ref.ground.nearest(pts)))
        assert all(
            np.array_equal(a, b) for a, b in zip(cache.nearest(ref, pts[5:9], ids[5:9]), ref.index.query(pts[5:9]))
        )
    assert ref._lines  # the kerb lines were built once and reused
    # a cache outliving a map reference: another map's reference (Python may give it the freed
    # one's id) gets its own answers
    cache, pts = ClusteringCache(), np.concatenate(clusters)
    for shift in (0.0, 0.5, 1.0, 1.5):
        other = MapReference([CurbLine(c.id, c.points_utm + [0.0, shift, 0.0]) for c in curbs], traj, 8.0)
        got = cache.nearest(other, pts, np.arange(len(pts)))
        assert all(np.array_equal(a, b) for a, b in zip(got, other.index.query(pts)))
        del other


def test_a_ring_piece_stays_closed_when_the_range_cuts_its_axis_away():
    """A filter's further piece that is a ring (an island beside the curb) is exported closed, even
    where the range round the path takes the curb's axis away and the ring comes first; a ring the
    range cuts open is none."""
    a = np.linspace(0, 2 * np.pi, 40)
    ring = np.column_stack([5 * np.cos(a), 2 * np.sin(a), np.zeros(40)])
    ring[-1] = ring[0]
    far_axis = np.column_stack([np.linspace(0, 30, 30), np.full(30, 100.0), np.zeros(30)])
    curves = [[far_axis, ring], [ring.copy() + [18.0, 0, 0]]]
    rings = ring_curves(curves, np.array([False, True]))
    path = np.column_stack([np.linspace(-10, 10, 50), np.full(50, -4.0), np.zeros(50)])  # past the first ring only
    cut = within_range(curves, GroundTruth([], path, 12.0))
    assert len(cut[0]) == 1 and any(cut[0][0] is c for c in rings[0])  # the ring, first now, still closed
    assert cut[1] and not any(c is r for c in cut[1] for r in rings[1])  # the second ring, cut open by the range
