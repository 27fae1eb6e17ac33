"""The low-level point-set, polyline and graph helpers, on constructed geometry with known answers."""

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from shapely.geometry import LinearRing, LineString, Point, Polygon

from curbkit.geometry.polyline import (
    clip_to_corridor,
    cumulative_length,
    double_sweep,
    inside_polygon,
    normals,
    pca_frame,
    polyline_length,
    remove_loops,
    resample,
    segment_lengths,
    self_crossings,
    shortest_path,
    trim_hooks,
    voxel_grid,
)

UTM = np.array([650_000.0, 6_565_000.0, 30.0])


def _graph(edges, n):
    a, b, w = np.array(edges, dtype=float).T
    return coo_matrix((w, (a.astype(int), b.astype(int))), shape=(n, n)).tocsr()


def test_voxel_grid_centroids_cells_and_counts():
    pts = np.array([[0.1, 0.1, 0.0], [0.3, 0.1, 0.0], [1.2, 0.0, 0.0], [1.4, 0.4, 0.0], [1.3, 0.2, 0.0]]) + UTM
    cent, cell, counts = voxel_grid(pts, 0.5)  # grid corner at the minimum: cells x in [0.1, 0.6), [1.1, 1.6)
    assert len(cent) == 2 and sorted(counts) == [2, 3] and cell.shape == (5,)
    assert cell[0] == cell[1] != cell[2] == cell[3] == cell[4]
    np.testing.assert_allclose(cent[cell[0]], UTM + [0.2, 0.1, 0.0], atol=1e-9)
    np.testing.assert_allclose(cent[cell[2]], UTM + [1.3, 0.2, 0.0], atol=1e-9)
    np.testing.assert_allclose(voxel_grid(pts, 0.5, relative=False)[0], cent, atol=1e-6)  # same up to rounding
    rnd = np.random.default_rng(0).uniform(0, 2, (5000, 3))
    cent, cell, counts = voxel_grid(rnd, 0.5)
    assert len(cent) <= 64 and counts.sum() == 5000 and np.all(np.abs(cent[cell] - rnd) <= 0.5 * np.sqrt(3))


def test_voxel_grid_without_cells():
    pts = np.arange(6.0).reshape(2, 3)
    cent, cell, counts = voxel_grid(pts, 0.0)
    assert np.array_equal(cent, pts) and list(cell) == [0, 1] and list(counts) == [1, 1]
    assert voxel_grid(np.zeros((0, 3)), 0.5)[0].shape == (0, 3)


def test_pca_frame_of_a_line_and_a_plane():
    rng = np.random.default_rng(1)
    d = np.array([3.0, 4.0, 0.0]) / 5
    t = rng.uniform(-10, 10, 500)
    pts = UTM + np.outer(t, d) + rng.normal(0, 0.01, (500, 3))
    centre, sv, vt = pca_frame(pts)
    np.testing.assert_allclose(centre, pts.mean(0))
    assert abs(abs(vt[0] @ d) - 1) < 1e-6 and sv[0] > 100 * sv[1] and sv[1] >= sv[2]
    np.testing.assert_allclose(vt @ vt.T, np.eye(3), atol=1e-12)
    square = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 2.0], [0.0, -2.0]])  # axes y (longer) then x
    centre, sv, vt = pca_frame(square, centre=np.zeros(2))
    np.testing.assert_allclose(np.abs(vt), [[0, 1], [1, 0]], atol=1e-12)
    np.testing.assert_allclose(sv, [np.sqrt(8), np.sqrt(2)])
    assert np.allclose(pca_frame(square + 5, centre=np.zeros(2))[0], 0)  # the centre given is used as is


def test_arc_length_of_known_polylines():
    tri = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [3.0, 4.0, 12.0]])
    np.testing.assert_allclose(segment_lengths(tri), [5.0, 12.0])
    np.testing.assert_allclose(cumulative_length(tri), [0.0, 5.0, 17.0])
    assert polyline_length(tri) == 17.0
    a = np.linspace(0, 2 * np.pi, 2001)
    circle = np.column_stack([2 * np.cos(a), 2 * np.sin(a)])
    assert polyline_length(circle) == pytest.approx(4 * np.pi, rel=1e-6)
    assert cumulative_length(circle)[-1] == pytest.approx(polyline_length(circle), rel=1e-12)
    assert polyline_length(tri[:1]) == 0.0 and list(cumulative_length(tri[:1])) == [0.0]


def test_shortest_path_and_its_absence():
    # 0-1-2-3 in a chain (weights 1) and a shortcut 0-3 of weight 5; node 4 unconnected
    g = _graph([(0, 1, 1), (1, 2, 1), (2, 3, 1), (0, 3, 5)], 5)
    assert shortest_path(g, 0, 3) == [0, 1, 2, 3] and shortest_path(g, 3, 0) == [3, 2, 1, 0]
    assert shortest_path(g, 2, 2) == [2] and shortest_path(g, 0, 4) == []


def test_double_sweep_finds_a_trees_diameter():
    # a tree: a branch 0-1-2-3 (weights 1, 2, 5), a twig 1-4 (weight 1), a spur 2-5 (weight 4);
    # its one longest path is 3-2-5 (9), the node farthest from 0 is 3
    g = _graph([(0, 1, 1), (1, 2, 2), (2, 3, 5), (1, 4, 1), (2, 5, 4)], 6)
    assert double_sweep(g) == ([3, 2, 5], 9.0)
    assert double_sweep(g, start=5) == ([3, 2, 5], 9.0)  # from the spur's end: 3 is the farthest too
    g = _graph([(0, 1, 2.5)], 3)  # node 2 unreachable: ignored
    assert double_sweep(g) == ([1, 0], 2.5)


def _flat(xy) -> np.ndarray:
    xy = np.asarray(xy, dtype=np.float64)
    return np.column_stack([xy, np.linspace(0.0, 1.0, len(xy))])


def test_self_crossings_finds_a_loop_and_nothing_on_a_simple_line():
    x = np.linspace(0, 10, 101)
    assert len(self_crossings(_flat(np.column_stack([x, np.sin(x)])))[0]) == 0
    # along x to 5, a loop up and back down across the line, then on along x
    loop = np.vstack([np.column_stack([x[:51], 0 * x[:51]]), [[5.5, 0.5], [5.0, 1.0], [4.5, 0.5], [4.8, -0.5]]])
    line = _flat(np.vstack([loop, np.column_stack([x[55:], np.full(46, -0.5)])]))
    pairs, at, _, _ = self_crossings(line)
    assert len(pairs) == 1
    np.testing.assert_allclose(at[0], [4.65, 0.0], atol=1e-9)
    assert LineString(line[:, :2]).is_simple is False


def test_remove_loops_cuts_the_loop_at_the_crossing_and_keeps_heights():
    x = np.linspace(0, 10, 101)
    loop = np.vstack([np.column_stack([x[:51], 0 * x[:51]]), [[5.5, 0.5], [5.0, 1.0], [4.5, 0.5], [4.8, -0.5]]])
    line = _flat(np.vstack([loop, np.column_stack([x[55:], np.full(46, -0.5)])]))
    out = remove_loops(line)
    assert LineString(out[:, :2]).is_simple
    assert len(out) < len(line)
    np.testing.assert_allclose(out[0], line[0])
    np.testing.assert_allclose(out[-1], line[-1])
    k = np.flatnonzero(np.isclose(out[:, 0], 4.65) & np.isclose(out[:, 1], 0.0))
    assert len(k) == 1 and line[46, 2] < out[k[0], 2] < line[47, 2]  # height interpolated on the segment
    simple = _flat(np.column_stack([x, np.sin(x)]))
    np.testing.assert_array_equal(remove_loops(simple), simple)


def test_remove_loops_on_a_ring_keeps_the_ring_and_drops_the_fold():
    th = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    ring = np.column_stack([5 * np.cos(th), 3 * np.sin(th)])
    # a 1 m fold outwards that crosses back over the ring
    fold = [ring[50] + [0.6, 0.8], ring[46] + [0.0, 0.3], ring[46] + [0.2, -0.4]]
    folded = _flat(np.vstack([ring[:51], fold, ring[51:]]))
    assert not LinearRing(folded[:, :2]).is_simple
    out = remove_loops(folded, closed=True)
    assert LinearRing(out[:, :2]).is_simple
    assert LinearRing(out[:, :2]).length < LinearRing(folded[:, :2]).length
    assert abs(LinearRing(out[:, :2]).length - LinearRing(ring).length) < 1.0  # the fold cut out, its dent left


def test_trim_hooks_cuts_a_fold_back_but_not_a_corner():
    x = np.linspace(0, 10, 101)
    hooked = _flat(np.vstack([np.column_stack([x, 0 * x]), [[10.0, 0.3], [9.8, 0.35]]]))
    out = trim_hooks(hooked)
    np.testing.assert_allclose(out[-1, :2], [10.0, 0.0])
    np.testing.assert_allclose(trim_hooks(hooked[::-1])[0, :2], [10.0, 0.0])  # the start too
    # a corner of 3 m radius at the end: a curb, kept whole
    th = np.linspace(0, np.pi / 2, 30)
    corner = _flat(np.vstack([np.column_stack([x, 0 * x]), np.column_stack([10 + 3 * np.sin(th), 3 - 3 * np.cos(th)])]))
    np.testing.assert_array_equal(trim_hooks(corner), corner)
    short = hooked[-12:]  # shorter than the end and the body: left as it is
    np.testing.assert_array_equal(trim_hooks(short), short)


def test_remove_loops_keeps_the_long_way_round():
    # an open near-circle whose ends run past each other: the tails go, the 60 m loop stays
    th = np.linspace(0, 2 * np.pi + 0.2, 60)
    circle = _flat(np.column_stack([10 * np.cos(th), 10 * np.sin(th)]))
    out = remove_loops(circle)
    assert LineString(out[:, :2]).is_simple and polyline_length(out[:, :2]) > 55
    # a ring on coarse segments: the lengths are measured to the crossing, so the small lobe goes
    ring = _flat([[0, 0.2], [10, -2], [10, 2], [0, -0.2], [-0.2, 0]])
    kept = remove_loops(ring, closed=True)
    assert LinearRing(kept[:, :2]).is_simple and LinearRing(kept[:, :2]).length > 20
    # a ring given with its first vertex repeated is the same ring
    square = _flat([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]])
    np.testing.assert_array_equal(remove_loops(square, closed=True)[:, :2], square[:4, :2])
    # a curve with a loop at every turn (a prolate trochoid, 9 loops): every one removed
    t = np.linspace(0, 20 * np.pi, 2000)
    trochoid = _flat(np.column_stack([0.5 * t + 2 * np.cos(t), 2 * np.sin(t)]))
    assert len(self_crossings(trochoid)[0]) == 9
    assert LineString(remove_loops(trochoid)[:, :2]).is_simple


def test_trim_hooks_on_a_coarse_line():
    coarse = _flat([[0, 0], [3, 0], [6, 0], [6.5, 0], [6.5, 0.5], [6.2, 0.5]])
    np.testing.assert_allclose(trim_hooks(coarse)[-1, :2], [6.5, 0.0])


def test_normals_of_a_ring_point_inwards_at_every_vertex_and_resample_keeps_the_end():
    t = np.linspace(0, 2 * np.pi, 13)[:-1]  # counter-clockwise, first vertex not repeated
    ring = np.column_stack([np.cos(t), np.sin(t)]) * 5.0
    n = normals(ring, closed=True)
    assert np.allclose(n, -ring / 5.0, atol=1e-9)  # the left of a counter-clockwise circle is its centre
    line = np.array([[0.0, 0.0, 1.0], [1.2, 0.0, 2.2]])
    r = resample(line, 0.5)
    assert np.allclose(r[:, 0], [0.0, 0.5, 1.0, 1.2]) and np.allclose(r[:, 2], [1.0, 1.5, 2.0, 2.2])


def test_clip_to_corridor_keeps_what_the_path_passed():
    path = np.column_stack([np.linspace(0, 100, 2001), np.zeros(2001), np.zeros(2001)])  # along x
    inside = np.array([[10.0, 5.0, 0.1], [60.0, 5.0, 0.1]])
    out = np.array([[-50.0, 5.0, 0.0], [150.0, 5.0, 0.0]])  # leaves the corridor at both ends
    zigzag = np.array([[20.0, 5.0, 0.0], [30.0, 20.0, 0.0], [40.0, 5.0, 0.0]])  # out and back in
    (a,), (b,), c = clip_to_corridor([inside, out, zigzag], path, radius=8.0)
    assert a is inside
    reach = np.sqrt(8.0**2 - 5.0**2)  # past the path's ends, 5 m aside
    assert abs(b[0, 0] + reach) < 0.15 and abs(b[-1, 0] - 100.0 - reach) < 0.15  # cut where it leaves the radius
    assert len(c) == 2 and all((np.abs(p[:, 1]) <= 8.0 + 1e-9).all() for p in c)
    t = np.linspace(0, 2 * np.pi, 200)
    ring = np.column_stack([100 - 10 * np.cos(t), 10 * np.sin(t), np.zeros_like(t)])  # first vertex (90, 0): inside
    ring[-1] = ring[0]
    pieces = clip_to_corridor([ring], path, radius=8.0)[0]
    assert len(pieces) == 1  # the arc within 8 m of the path runs across the ring's seam: one piece
    assert abs(polyline_length(pieces[0]) - 20 * np.arcsin(0.8)) < 0.3  # |y| <= 8 on the radius-10 ring
    assert clip_to_corridor([], path, 8.0) == []


def test_inside_polygon_is_the_even_odd_rule():
    """Against shapely on a simple polygon (a star, edges split into blocks smaller than the
    outline), and the even-odd answer where an outline crosses itself (a bow tie's two halves are
    inside, a doubled square's inside is not)."""
    rng = np.random.default_rng(0)
    a = np.linspace(0, 2 * np.pi, 41)[:-1]
    star = np.column_stack([np.cos(a), np.sin(a)]) * np.where(np.arange(40) % 2, 0.4, 1.0)[:, None]
    xy = rng.uniform(-1.2, 1.2, (3000, 2))
    want = np.array([Polygon(star).contains(Point(p)) for p in xy])
    np.testing.assert_array_equal(inside_polygon(xy, star, block=7), want)
    bow = np.array([[0.0, 0.0], [2.0, 2.0], [2.0, 0.0], [0.0, 2.0]])
    assert inside_polygon(np.array([[0.3, 1.0], [1.7, 1.0], [1.0, 0.3]]), bow).tolist() == [True, True, False]
    twice = np.vstack([[[0, 0], [1, 0], [1, 1], [0, 1]]] * 2).astype(float)
    assert not inside_polygon(np.array([[0.5, 0.5]]), twice)[0]
