"""Evaluation metrics on constructed cases with known answers."""

import numpy as np
import pytest

from curbkit.evaluate import assign_automatic, chamfer, evaluate_points, normalized_l2, sample_curbs
from curbkit.io.hdmap import CurbLine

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
    assert m["completeness"] == pytest.approx(1.0) and m["chamfer_m2"] == pytest.approx(2 * 0.15 ** 2, rel=1e-6)
    half = det[: len(det) // 2]
    assert evaluate_points(half, [gt])["completeness"] == pytest.approx(0.5, abs=0.03)


def test_normalized_l2_per_segment_and_assignment_radius():
    a, b = _line(0.0, name="a"), _line(8.0, name="b")
    det = np.vstack([sample_curbs([a])[0] + [0, 0.2, 0], sample_curbs([b])[0] + [0, -0.1, 0],
                     UTM + [10.0, 4.0, 0.0]])  # one point 4 m from both: not assigned
    r = normalized_l2(det, [a, b], assign_m=1.0)
    assert r["per_segment"]["a"]["normalized_l2_m"] == pytest.approx(0.2)
    assert r["per_segment"]["b"]["normalized_l2_m"] == pytest.approx(0.1)
    assert r["assigned"] == len(det) - 1


def test_automatic_association_picks_the_right_segment():
    a, b = _line(0.0, name="a"), _line(8.0, name="b")
    clusters = [sample_curbs([b])[0][::3] + [0, 0.05, 0], sample_curbs([a])[0][::2]]
    got = assign_automatic(clusters, [a, b])
    assert [g for g, _ in got] == [1, 0]
    assert got[1][1] == pytest.approx(0.5 * 0.1 ** 2, rel=1e-3)  # every other sample 0.1 m from the kept ones
