"""The filters' compiled passes and fast paths agree with plain references."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from curbkit.algorithms.filter_kernels import step_split, step_windows
from curbkit.algorithms.filtering import (
    RansacParams,
    _ransac_consensus,
    circumspheres,
    polyline_distance,
    ransac_filter,
)
from curbkit.geometry.nearest import SegmentIndex, ball_csr
from curbkit.geometry.polyline import unique_rows, voxel_grid


def _segment_distances(points, line):
    """Brute force: every point against every segment."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(np.einsum("nmk,mk->nm", points[:, None] - a, ab) / np.maximum((ab**2).sum(1), 1e-12), 0, 1)
    foot = a + t[..., None] * ab
    return np.linalg.norm(points[:, None] - foot, axis=2).min(1)


@pytest.mark.parametrize("dim", [2, 3])
def test_polyline_distances_are_exact(dim):
    rng = np.random.default_rng(dim)
    line = np.cumsum(rng.normal(0, 1, (300, dim)), axis=0)
    line[150] += 25.0  # one long excursion: two long segments
    pts = line[rng.integers(0, 300, 2000)] + rng.normal(0, 3, (2000, dim))
    np.testing.assert_allclose(polyline_distance(pts, line), _segment_distances(pts, line), atol=1e-9)


@pytest.mark.parametrize("cell_m", [2.0, 0.25])
def test_distances_under_an_upper_bound_are_exact_and_the_rest_inf(cell_m):
    rng = np.random.default_rng(3)
    line = np.cumsum(rng.normal(0, 0.1, (400, 2)), axis=0)
    pts = line[rng.integers(0, 400, 3000)] + rng.normal(0, 1.5, (3000, 2))
    want = _segment_distances(pts, line)
    index = SegmentIndex(line[:-1], line[1:], cell_m=cell_m)
    np.testing.assert_allclose(index.query(pts)[0], want, atol=1e-9)
    d, seg, t = index.query(pts, upper_bound=1.0)
    near = want < 1.0 - 1e-9
    np.testing.assert_allclose(d[near], want[near], atol=1e-9)
    far = want > 1.0 + 1e-9
    assert far.any() and np.isinf(d[far]).all() and (seg[far] == -1).all() and np.isnan(t[far]).all()
    np.testing.assert_allclose(polyline_distance(pts, line, upper_bound=1.0)[near], want[near], atol=1e-9)
    with pytest.raises(ValueError, match="upper_bound"):
        index.query(pts, upper_bound=0.0)
    assert np.array_equal(index.query(pts, upper_bound=1e200)[0], index.query(pts)[0])  # no overflow
    odd = np.array([[np.nan, 0.0]])
    assert np.isnan(index.query(odd)[0][0]) and np.isinf(index.query(odd, upper_bound=1.0)[0][0])


def test_ball_csr_finds_the_kd_tree_neighbours():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-20, 20, (3000, 2)) * [1, 0.2]
    q = rng.uniform(-25, 25, (200, 2))
    indptr, idx = ball_csr(q, xy, 1.3)
    for i, ball in enumerate(cKDTree(xy).query_ball_point(q, 1.3)):
        assert sorted(idx[indptr[i] : indptr[i + 1]]) == sorted(ball)


def _split_reference(lat, z, min_step, min_fit, side):
    """Every split tried in turn, as the filter's loop did before it was compiled."""
    o = np.argsort(lat)
    lat, z = lat[o], z[o]
    n = len(z)
    sse = [((z[:k] - z[:k].mean()) ** 2).sum() + ((z[k:] - z[k:].mean()) ** 2).sum() for k in range(3, n - 2)]
    kb = 3 + int(np.argmin(sse))
    step = z[kb:].mean() - z[:kb].mean()
    var = ((z - z.mean()) ** 2).sum()
    if abs(step) < min_step or 1 - min(sse) / var < min_fit:
        return np.nan
    if lat[kb - 1] - lat[0] < side or lat[-1] - lat[kb] < side:
        return np.nan
    return 0.5 * (lat[kb - 1] + lat[kb])


def test_step_split_finds_the_best_two_level_split():
    rng = np.random.default_rng(1)
    for trial in range(50):
        n = int(rng.integers(40, 200))
        lat = rng.uniform(-1, 1, n)
        face = rng.uniform(-0.5, 0.5)
        z = np.where(lat > face, 0.12, 0.0) * (trial % 5 != 0) + rng.normal(0, 0.01, n)
        got = step_split(lat, z, 0.04, 0.4, 0.05)
        want = _split_reference(lat, z, 0.04, 0.4, 0.05)
        assert (np.isnan(got) and np.isnan(want)) or got == pytest.approx(want, abs=1e-12)
        if trial % 5 != 0:
            assert abs(got - face) < 0.1  # the face is found
    assert np.isnan(step_split(lat[:5], z[:5], 0.04, 0.4, 0.05))  # too few points to split


def test_step_windows_leave_car_bodies_out():
    rng = np.random.default_rng(2)
    n = 4000
    pts = np.column_stack([rng.uniform(0, 10, n), rng.uniform(-1, 1, n), np.zeros(n)])
    pts[:, 2] = np.where(pts[:, 1] > 0.2, 0.12, 0.0)  # a curb face at y = 0.2
    car = pts[:, 1] < -0.6
    pts[car, 2] = 1.0  # a car body on the road side
    axis = np.column_stack([np.linspace(1, 9, 9), np.zeros(9)])
    t, nrm = np.tile([1.0, 0.0], (9, 1)), np.tile([0.0, 1.0], (9, 1))
    indptr, idx = ball_csr(axis, pts[:, :2], 1.25)
    shift, wstart, lat, z = step_windows(axis, t, nrm, pts, indptr, idx, 0.75, 1.0, 0.35, 0.1, 0.04, 0.4, 0.05)
    np.testing.assert_allclose(shift, 0.2, atol=0.02)
    assert np.all(z[: wstart[-1]] < 0.5)  # the car body's points are in no window
    assert np.all(lat[: wstart[-1]] > -0.55)  # nor what lies under its side


def test_step_windows_are_as_short_as_their_points_allow():
    """With ``window_points``, a window reaches only as far along as its that many nearest points
    (but ``along_min_m`` at least), and still finds the face (here at y = 0.2 for x < 5, at y = -0.2
    beyond); where the points are sparse it keeps ``along_m``."""
    rng = np.random.default_rng(4)
    n = 3000  # 150 a square metre: 100 within 0.33 m along
    pts = np.column_stack([rng.uniform(0, 10, n), rng.uniform(-1, 1, n), np.zeros(n)])
    face = np.where(pts[:, 0] < 5, 0.2, -0.2)
    pts[:, 2] = np.where(pts[:, 1] > face, 0.12, 0.0)
    axis = np.column_stack([np.linspace(1, 9, 33), np.zeros(33)])
    t, nrm = np.tile([1.0, 0.0], (33, 1)), np.tile([0.0, 1.0], (33, 1))
    indptr, idx = ball_csr(axis, pts[:, :2], 1.25)
    args = (axis, t, nrm, pts, indptr, idx, 0.75, 1.0, 0.35, 0.1, 0.04, 0.4, 0.05)
    fixed = step_windows(*args)
    short, wstart, _, _ = step_windows(*args, 0.15, 100)
    sizes = np.diff(wstart)
    assert sizes.max() <= 110 and sizes.min() >= 100  # the 100 nearest along (ties aside)
    clear = np.abs(axis[:, 0] - 5) > 0.3  # windows that do not straddle the face's jump
    np.testing.assert_allclose(short[clear], np.where(axis[clear, 0] < 5, 0.2, -0.2), atol=0.05)
    assert np.all(np.diff(fixed[1]) > 250)  # the full windows hold all within 0.75 m
    sparse = pts[rng.uniform(size=n) < 0.1]  # 30 points a metre: fewer than 100 in a window
    indptr, idx = ball_csr(axis, sparse[:, :2], 1.25)
    a = step_windows(axis, t, nrm, sparse, indptr, idx, 0.75, 1.0, 0.35, 0.1, 0.04, 0.4, 0.05)
    b = step_windows(axis, t, nrm, sparse, indptr, idx, 0.75, 1.0, 0.35, 0.1, 0.04, 0.4, 0.05, 0.15, 100)
    np.testing.assert_array_equal(a[1], b[1])


def test_step_windows_leave_a_cars_low_end_out():
    """A car's end from 0.25 m in front of the curb outwards, from 0.18 m over the road up: under
    ``top_m`` its low part is a higher level than the road's, and the split lands on the car unless
    the points within ``body_m`` across of its higher ones leave too (the road under it is hidden)."""
    rng = np.random.default_rng(5)
    n = 4000
    pts = np.column_stack([rng.uniform(0, 10, n), rng.uniform(-1, 1, n), np.zeros(n)])
    pts[:, 2] = np.where(pts[:, 1] > 0.2, 0.12, 0.0)  # the curb face at y = 0.2
    end = np.column_stack([rng.uniform(0, 10, 3000), rng.uniform(-1.0, -0.05, 3000), rng.uniform(0.18, 0.9, 3000)])
    pts = np.concatenate([pts[pts[:, 1] > -0.05], end])
    axis = np.column_stack([np.linspace(1, 9, 9), np.zeros(9)])
    t, nrm = np.tile([1.0, 0.0], (9, 1)), np.tile([0.0, 1.0], (9, 1))
    indptr, idx = ball_csr(axis, pts[:, :2], 1.25)
    got = {b: step_windows(axis, t, nrm, pts, indptr, idx, 0.75, 1.0, 0.35, b, 0.04, 0.4, 0.05)[0] for b in (0.1, 0.0)}
    np.testing.assert_allclose(got[0.1], 0.2, atol=0.02)
    np.testing.assert_allclose(got[0.0], -0.05, atol=0.02)  # without it: on the car's end


def test_ransac_consensus_is_scikit_learns():
    from sklearn.linear_model import LinearRegression, RANSACRegressor

    rng = np.random.default_rng(3)
    for deg in (1, 2, 4):
        x = rng.uniform(-1, 1, 800)
        y = 0.3 * x**2 - 0.2 * x + rng.normal(0, 0.03, 800)
        out = rng.random(800) < 0.3
        y[out] += rng.uniform(0.5, 2, out.sum())
        F = np.column_stack([x**k for k in range(1, deg + 1)])
        ref = RANSACRegressor(
            LinearRegression(), residual_threshold=0.1, random_state=7, max_trials=100, min_samples=deg + 1
        ).fit(F, y)
        intercept, coef = _ransac_consensus(F, y, 0.1, 100, 7)
        np.testing.assert_allclose(coef, ref.estimator_.coef_, rtol=1e-9, atol=1e-12)
        assert intercept == pytest.approx(ref.estimator_.intercept_, abs=1e-12)


def test_ransac_filter_keeps_the_curve_and_rejects_the_scatter():
    rng = np.random.default_rng(4)
    x = rng.uniform(0, 30, 3000)
    pts = np.column_stack([x, 0.01 * x**2, np.zeros_like(x)])
    out = rng.random(3000) < 0.25
    pts[out, 1] += rng.choice([-1, 1], out.sum()) * rng.uniform(0.5, 2, out.sum())
    r = ransac_filter(pts + [650_000.0, 6_565_000.0, 30.0], RansacParams())
    assert r.inliers[~out].mean() > 0.97 and r.inliers[out].mean() < 0.05


def test_unique_rows_and_voxels_match_numpy():
    rng = np.random.default_rng(5)
    a = np.round(rng.normal(0, 1, (5000, 3)), 1)
    u, inv, cnt = unique_rows(a)
    ru, rinv, rcnt = np.unique(a, axis=0, return_inverse=True, return_counts=True)
    np.testing.assert_array_equal(u, ru)
    np.testing.assert_array_equal(inv, rinv.ravel())
    np.testing.assert_array_equal(cnt, rcnt)
    cent, cell, counts = voxel_grid(a, 0.5)
    for c in (0, len(counts) // 2, len(counts) - 1):
        np.testing.assert_allclose(cent[c], a[cell == c].mean(0), atol=1e-12)
    assert counts.sum() == len(a)


def test_circumcircles_of_triangles():
    rng = np.random.default_rng(6)
    tri = rng.normal(0, 1, (1000, 3, 2))
    tri[0] = [[0, 0], [1, 1], [2, 2]]  # collinear: no circle
    cc, r = circumspheres(tri)
    assert np.isinf(r[0]) and np.isnan(cc[0]).all()
    d = np.linalg.norm(tri[1:] - cc[1:, None], axis=2)
    np.testing.assert_allclose(d, np.repeat(r[1:, None], 3, 1), rtol=1e-9)


def test_segment_index_finds_the_nearest_curb_and_its_height():
    from curbkit.algorithms.ground_truth import CurbIndex
    from curbkit.io.hdmap import CurbLine

    rng = np.random.default_rng(7)
    curbs = []
    for i in range(30):
        xy = np.cumsum(rng.normal(0, 1, (60, 2)), 0) + rng.uniform(-40, 40, 2)
        curbs.append(CurbLine(f"c{i}", np.column_stack([xy, rng.normal(0, 0.1, 60)]) + [650_000.0, 6_565_000.0, 30.0]))
    on = np.concatenate([c.points_utm for c in curbs])
    pts = on + rng.normal(0, 2, on.shape)
    want = np.stack([_segment_distances(pts, c.points_utm) for c in curbs], 1)
    d, curb, _ = CurbIndex(curbs).nearest(pts)
    np.testing.assert_allclose(d, want.min(1), atol=1e-9)
    assert np.mean(curb == want.argmin(1)) > 0.999  # ties only where two curbs are equally near
    flat = np.stack([_segment_distances(pts[:, :2], c.points_utm[:, :2]) for c in curbs], 1)
    np.testing.assert_allclose(CurbIndex(curbs, ground_plane=True).query(pts)[0], flat.min(1), atol=1e-9)
    above = on + [0.0, 0.0, 5.0]  # straight above a vertex: the ground-plane foot is the vertex
    d0, _, z = CurbIndex(curbs, ground_plane=True).nearest(above)
    np.testing.assert_allclose(d0, 0.0, atol=1e-9)
    np.testing.assert_allclose(z, on[:, 2], atol=1e-9)
    with pytest.raises(ValueError, match="points: expected"):
        SegmentIndex(np.zeros((3, 2)), np.ones((3, 2))).query(np.zeros((4, 3)))


def test_step_windows_leave_what_lies_under_a_body_on_either_side():
    """One column of a body's higher points: the low points within ``body_m`` across of it leave
    the window on both sides of it, those beyond stay."""
    rng = np.random.default_rng(6)
    road = np.column_stack([rng.uniform(0, 10, 3000), rng.uniform(-1, 1, 3000), np.zeros(3000)])
    column = np.column_stack([rng.uniform(0, 10, 500), np.full(500, -0.5), rng.uniform(0.8, 1.2, 500)])
    low = np.column_stack([rng.uniform(0, 10, 400), np.repeat([-0.58, -0.42, -0.7, -0.3], 100), np.full(400, 0.25)])
    pts = np.concatenate([road, column, low])
    axis = np.column_stack([np.linspace(1, 9, 9), np.zeros(9)])
    t, nrm = np.tile([1.0, 0.0], (9, 1)), np.tile([0.0, 1.0], (9, 1))
    indptr, idx = ball_csr(axis, pts[:, :2], 1.25)
    _, wstart, lat, z = step_windows(axis, t, nrm, pts, indptr, idx, 0.75, 1.0, 0.35, 0.1, 0.04, 0.4, 0.05)
    kept_low = lat[: wstart[-1]][z[: wstart[-1]] > 0.2]
    assert len(kept_low) and not np.any(np.isclose(kept_low, -0.58) | np.isclose(kept_low, -0.42))
    assert np.any(np.isclose(kept_low, -0.7)) and np.any(np.isclose(kept_low, -0.3))
