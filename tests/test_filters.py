"""Delaunay (medial axis) and RANSAC filtering of curb clusters, and the filtering stage."""

import numpy as np
import pytest

from curbkit.algorithms import filtering
from curbkit.algorithms.filtering import (
    FILTERS,
    DelaunayParams,
    FilterError,
    RansacParams,
    circumspheres,
    delaunay_filter,
    polyline_distance,
    ransac_filter,
)
from curbkit.geometry.polyline import is_ring, polyline_length, resample
from curbkit.sim.shapes import curb_line, sample_curb

UTM = np.array([650_000.0, 6_565_000.0, 30.0])


def _curb(kind, noise=0.05, outliers=0.2, seed=0, **kw):
    line = curb_line(kind, 40.0, radius=12.0)
    pts, out, s = sample_curb(
        line, density=100, band_m=0.05, lateral_noise=noise, outlier_fraction=outliers, rng=seed, **kw
    )
    return pts + UTM, out, line + UTM


@pytest.mark.parametrize("kind", ["straight", "curve", "corner", "ring"])
def test_delaunay_keeps_the_curb_and_rejects_outliers(kind):
    """The issue's check, with one set of parameters: 5 cm noise, 20 % outliers."""
    pts, out, line = _curb(kind)
    r = delaunay_filter(pts)
    assert r.status == "ok"
    assert r.inliers[~out].mean() >= 0.85
    assert (~r.inliers[out]).mean() >= 0.90
    # the axis follows the curb
    assert np.percentile(polyline_distance(r.axis, line), 90) < 0.15
    assert r.closed == (kind == "ring")


@pytest.mark.parametrize("kind", ["straight", "curve"])
def test_ransac_on_shapes_a_polynomial_describes(kind):
    pts, out, _ = _curb(kind)
    r = ransac_filter(pts)
    assert r.inliers[~out].mean() >= 0.85 and (~r.inliers[out]).mean() >= 0.90
    assert 1 <= r.diagnostics["degree"] <= 5


def test_ransac_fails_on_an_island_where_delaunay_does_not():
    pts, out, _ = _curb("ring")
    assert ransac_filter(pts).inliers[~out].mean() < 0.6  # a ring is no function in any frame
    assert delaunay_filter(pts).inliers[~out].mean() > 0.9


def test_quarter_circle_axis_follows_the_curve():
    pts, _, line = _curb("curve", outliers=0.0)
    r = delaunay_filter(pts)
    d = polyline_distance(r.axis, line)
    assert np.max(d) < 0.2
    # covers the arc from end to end
    assert np.linalg.norm(r.axis[0, :2] - line[0, :2]) < 1.0 or np.linalg.norm(r.axis[0, :2] - line[-1, :2]) < 1.0


def test_circumspheres_exact():
    rng = np.random.default_rng(0)
    c = rng.normal(size=(50, 3))
    r = rng.uniform(0.5, 2, 50)
    dirs = rng.normal(size=(50, 4, 3))
    dirs /= np.linalg.norm(dirs, axis=2, keepdims=True)
    cc, rr_ = circumspheres(c[:, None, :] + r[:, None, None] * dirs)
    np.testing.assert_allclose(cc, c, atol=1e-9)
    np.testing.assert_allclose(rr_, r, atol=1e-9)
    flat = np.zeros((1, 4, 3))
    flat[0, :, :2] = rng.normal(size=(4, 2))  # coplanar: no sphere
    assert np.isinf(circumspheres(flat)[1][0])


@pytest.mark.parametrize("seed", [3, 4])
def test_invariance_under_rigid_transform(seed):
    """The same curb in another frame gives the same curb.  The mesh's cells lie in the cloud's
    principal axes, which a rotated cloud gets to rounding, so a few points at cell borders change
    cell and the axis moves by centimetres: with a fifth of outliers 0.6-0.9 % of the points change
    side of the band (filter version 17 rejected seed 3's corner in both frames, trivially equal)."""
    pts, out, _ = _curb("corner", seed=seed)
    r0 = delaunay_filter(pts - UTM)
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    shift = np.array([512_345.678, 7_001_234.5, 120.0])
    r1 = delaunay_filter((pts - UTM) @ R.T + shift)
    assert r0.status == r1.status == "ok"
    assert (r0.inliers != r1.inliers).mean() < 0.015
    assert polyline_distance(((r1.axis - shift) @ R)[:, :2], r0.axis[:, :2]).max() < 0.15
    moved = (pts - UTM) @ R.T + shift
    r2 = ransac_filter(moved)
    assert (ransac_filter(pts - UTM).inliers != r2.inliers).mean() < 0.01


def test_degenerate_inputs():
    assert delaunay_filter(np.zeros((0, 3))).status == "too_few_points"
    r = delaunay_filter(UTM + np.random.default_rng(0).normal(size=(3, 3)))
    assert r.status == "too_few_points" and r.inliers.all()
    line = UTM + np.outer(np.linspace(0, 10, 50), [1.0, 0.5, 0.0])
    assert delaunay_filter(line).status == "collinear"
    dup = np.repeat(_curb("straight", outliers=0.0)[0][:200], 3, axis=0)  # every point three times
    r = delaunay_filter(dup)
    assert r.status == "ok" and r.inliers.reshape(-1, 3).all(1).sum() == r.inliers.reshape(-1, 3).any(1).sum()
    flat = _curb("straight", outliers=0.1)[0]
    flat[:, 2] = UTM[2]  # coplanar points: triangulated in their plane
    assert delaunay_filter(flat, DelaunayParams(space="xyz")).status == "ok"
    assert ransac_filter(np.zeros((2, 3))).status == "too_few_points"
    with pytest.raises(FilterError, match=r"\(N, 3\)"):
        delaunay_filter(np.zeros((5, 2)))
    with pytest.raises(FilterError, match="NaN"):
        ransac_filter(np.full((9, 3), np.nan))


def test_stage_filters_every_curb(ci_candidates, tmp_path):
    from curbkit.algorithms.clustering import ClusterConfig
    from curbkit.stages.clustering import CurbClusters, run_cluster
    from curbkit.stages.filtering import FilterConfig, FilteredCurbs, run_filter

    curbs = run_cluster(ClusterConfig(), ci_candidates, tmp_path / "cl", progress=False)
    n = len(CurbClusters.load(curbs))
    for method in ("delaunay", "ransac"):
        f = FilteredCurbs.load(run_filter(FilterConfig(method=method), curbs, tmp_path / method, progress=False))
        assert len(f) == n and set(np.unique(f.curb)) <= set(range(n))
        assert (f.curbs["points_kept"] <= f.curbs["points_in"]).all()
        assert 0.5 < f.curbs["points_kept"].sum() / f.curbs["points_in"].sum() < 1.0
        assert all(len(f.axis(i)) >= 2 for i in range(n))


def test_a_blob_is_no_curb_line():
    """Candidates spread over a 3 x 2.5 m patch (a lowered crossing marked whole) fail the band
    test and are rejected whole; a curb with 20 % outliers passes it."""
    rng = np.random.default_rng(0)
    blob = np.column_stack([rng.uniform(0, 3, 3000), rng.uniform(0, 2.5, 3000), rng.normal(0, 0.02, 3000)]) + UTM
    r = delaunay_filter(blob)
    assert r.status.startswith("not a thin band") and not r.inliers.any()
    pts, _, _ = _curb("straight")
    assert delaunay_filter(pts).status == "ok"
    assert ransac_filter(blob).status == "ok"
    assert ransac_filter(blob, RansacParams(min_inside=0.4)).status.startswith("not a thin")


def test_typed_parameters_and_the_registry():
    assert FILTERS["delaunay"] == (delaunay_filter, DelaunayParams) and FILTERS["ransac"].params is RansacParams
    pts, out, _ = _curb("ring")
    assert delaunay_filter(pts).closed and not delaunay_filter(pts, closed=False).closed  # the ring hint
    wide = delaunay_filter(pts, DelaunayParams(keep_m=0.5))
    assert wide.diagnostics["keep_threshold"] == 0.5 and wide.inliers.sum() > delaunay_filter(pts).inliers.sum()
    assert ransac_filter(pts, RansacParams(degree=1)).diagnostics["degree"] == 1
    with pytest.raises(FilterError, match="expected DelaunayParams, got RansacParams"):
        delaunay_filter(pts, RansacParams())
    with pytest.raises(FilterError, match="expected RansacParams, got dict"):
        ransac_filter(pts, {"residual_m": 0.1})
    with pytest.raises(TypeError):
        delaunay_filter(pts, None, True)  # closed is keyword-only: a hint, not a parameter


def test_filter_config_on_the_command_line(ci_candidates, tmp_path, capsys):
    """``curbkit filter --filter-config YAML``: overrides of FilterConfig; a typo is named."""
    from curbkit.algorithms.clustering import ClusterConfig
    from curbkit.cli import main
    from curbkit.stages.clustering import run_cluster
    from curbkit.stages.filtering import FilteredCurbs

    curbs = run_cluster(ClusterConfig(), ci_candidates, tmp_path / "cl", progress=False)
    yml = tmp_path / "filter.yaml"
    yml.write_text("method: ransac\nransac: {residual_m: 0.1}\n")
    assert main(["filter", str(curbs), "--filter-config", str(yml), "--out", str(tmp_path / "f"), "--no-progress"]) == 0
    meta = FilteredCurbs.load(tmp_path / "f" / "filtered.npz").meta
    assert meta["method"] == "ransac" and meta["params"]["residual_m"] == 0.1
    assert meta["config"]["ransac"]["residual_m"] == 0.1 and meta["config"]["delaunay"]["keep_m"] == 0.15
    yml.write_text("ransac: {residual: 0.1}\n")
    assert main(["filter", str(curbs), "--filter-config", str(yml), "--out", str(tmp_path / "x")]) == 2
    assert "unknown key 'ransac.residual' (did you mean 'residual_m'?)" in capsys.readouterr().err


def test_no_axis_is_drawn_across_ground_no_sensor_saw():
    """One cluster of two curbs 100 m apart (a tracker fooled by a loop): each gets an axis of its
    own, and no axis spans more than ``max_bridge_m`` without points (seed 6 drew a 300 m chord)."""
    a, _, _ = sample_curb(curb_line("straight", 20.0), density=100, band_m=0.05, rng=4)
    b, _, _ = sample_curb(curb_line("straight", 15.0, origin=(100.0, 40.0, 0.0)), density=100, band_m=0.05, rng=5)
    pts = np.vstack([a, b]) + UTM
    r = delaunay_filter(pts)
    lines = [r.axis, *r.pieces]
    longest = max(np.linalg.norm(np.diff(ln[:, :2], axis=0), axis=1).max() for ln in lines)
    assert longest <= DelaunayParams().max_bridge_m
    assert r.inliers[: len(a)].mean() > 0.8 and r.inliers[len(a) :].mean() > 0.8
    assert len(lines) == 2


def _sparse_bend(seed, share=0.1):
    """A quarter circle sampled densely (150 points per metre, 0.6 m band) except its middle
    third, where ``share`` of the points are left (a far stretch the cameras saw less often)."""
    line = curb_line("curve", 40.0, radius=12.0)
    pts, _, s = sample_curb(line, density=150, band_m=0.3, lateral_noise=0.03, rng=seed)
    mid = (s > s.max() / 3) & (s < 2 * s.max() / 3)
    keep = ~mid | (np.random.default_rng(seed + 100).random(len(s)) < share)
    return pts[keep] + UTM, line + UTM


@pytest.mark.parametrize("seed", range(4))
def test_the_axis_follows_a_sparse_stretch_of_a_dense_curb(seed):
    """The mesh over one centroid per cell: a sparse stretch's simplices are no longer over a
    radius threshold set by the dense rest, so the axis follows the bend instead of its chord
    (the cause of the 98.7 m^2 Chamfer outliers on an unseen default-drive seed)."""
    pts, line = _sparse_bend(seed)
    d = polyline_distance(line[:, :2], delaunay_filter(pts).axis[:, :2])
    assert np.percentile(d, 95) < 0.1
    # every distinct point triangulated: the chord (the step line off: the mesh's effect alone)
    old = DelaunayParams(mesh_voxel_m=0.0, step_search_m=0.0)
    d_old = polyline_distance(line[:, :2], delaunay_filter(pts, old).axis[:, :2])
    assert np.percentile(d_old, 95) > 0.12


def test_the_curve_runs_at_the_curb_top():
    """The HD map records the curb's top edge: the axis heights are the sidewalk side's level, not
    the mean of road and top (0.06 m lower)."""
    line = curb_line("straight", 30.0)
    pts, _, _ = sample_curb(line, density=200, band_m=0.4, height_m=0.12, z_noise=0.02, rng=1)
    axis = delaunay_filter(pts + UTM).axis
    assert abs(np.median(axis[:, 2] - UTM[2]) - 0.12) < 0.015
    assert np.percentile(np.abs(axis[:, 2] - UTM[2] - 0.12), 90) < 0.03


def _ring_crossings(seed, every_m=3.0, dense_m=8.0):
    """A bend seen densely over its first ``dense_m`` and then only where a sparse lidar's rings
    cross it: 8 cm wide strips across the curb (road, face and top) every ``every_m``."""
    line = curb_line("curve", 40.0, radius=15.0)
    pts, _, s = sample_curb(line, density=300, band_m=0.6, lateral_noise=0.02, height_m=0.12, rng=seed)
    keep = s < dense_m
    for c in np.arange(dense_m + np.random.default_rng(seed).uniform(0, every_m), s.max(), every_m):
        keep |= np.abs(s - c) < 0.04
    return pts[keep] + UTM, line + UTM


def test_the_extension_steps_from_crossing_to_crossing_round_a_bend():
    """The axis carried on over a sparse lidar's crossings of a bend takes them one at a time
    (filter version 17): jumping to the farthest one in reach, as version 15 did, cut inside the
    bend (the fleet cities' curves 0.3 m inside a curb 1.7 m from the car)."""
    p95 = {}
    for name, params in (("v17", DelaunayParams()), ("v15", DelaunayParams(extend_tip_m=0.0))):
        errs = []
        for seed in range(4):
            pts, line = _ring_crossings(seed)
            axis = resample(delaunay_filter(pts, params).axis, 0.1)
            errs.append(np.percentile(polyline_distance(axis[:, :2], line[:, :2]), 95))
        p95[name] = float(np.median(errs))
    assert p95["v17"] < 0.13 < 0.3 < p95["v15"], p95


def _curb_behind_parked_cars(seed=0):
    """A straight curb with cars parked along it (filter version 18): the road under them hidden,
    and their ends, from the sill 0.18 m over the road up, reaching to 0.25 m from the curb."""
    line = curb_line("straight", 30.0)
    pts, _, _ = sample_curb(line, density=300, band_m=0.6, height_m=0.13, z_noise=0.01, rng=seed)
    across = pts[:, 1] - line[0, 1]  # the curb runs along x; +y is the sidewalk
    rng = np.random.default_rng(seed)
    hidden = np.zeros(len(pts), bool)
    ends = []
    for a, b in [(6.0, 10.5), (12.0, 16.5), (18.0, 22.5)]:
        hidden |= (pts[:, 0] > a) & (pts[:, 0] < b) & (across < -0.25)
        for x in (a, b):
            n = 400
            ends.append(
                np.column_stack(
                    [
                        x + rng.normal(0, 0.02, n),
                        line[0, 1] - rng.uniform(0.25, 0.6, n),
                        line[0, 2] + rng.uniform(0.18, 0.95, n),
                    ]
                )
            )
    return np.concatenate([pts[~hidden], *ends]) + UTM, line + UTM


def test_a_parked_cars_end_is_no_curb_step():
    """Below ``step_top_m`` a car's end is a higher level 0.25 m in front of the curb: the step line
    took it for the curb (a fleet city's curb behind a row of parked cars came out 0.25 m off over
    20 m).  The points within ``step_body_m`` across of a body's higher points are left out."""
    pts, line = _curb_behind_parked_cars()

    def off(p):
        axis = delaunay_filter(pts, p).axis
        along = axis[:, 0] - UTM[0]
        return float(np.mean(polyline_distance(axis[(along > 4) & (along < 25), :2], line[:, :2]) > 0.15))

    assert off(DelaunayParams()) < 0.1
    # in full-length windows (as where the points are sparse) the rule is what keeps the line off
    # the cars' ends: without it a third of the axis runs along them
    assert off(DelaunayParams(step_window_points=0)) < 0.1
    assert off(DelaunayParams(step_window_points=0, step_body_m=0.0)) > 0.25


def _island_beside_a_curb(half_width_m, seed=0):
    """A straight roadside curb and, 2.5 m out in the road, an island (two 10 m sides joined by
    half circles of ``half_width_m``) in one cluster, as a tracker joins them."""
    road = curb_line("straight", 30.0)  # along x, the road on its -y side
    a = np.linspace(-np.pi / 2, np.pi / 2, 20)
    y = -2.5 - half_width_m
    right = np.column_stack([21 + half_width_m * np.cos(a), y + half_width_m * np.sin(a)])
    left = np.column_stack([11 - half_width_m * np.cos(a), y - half_width_m * np.sin(a)])
    ring = np.vstack([right, left, right[:1]])
    ring = np.column_stack([ring, np.zeros(len(ring))]) + road[0] * [0, 1, 1]  # counter-clockwise: its top inside
    p1, _, _ = sample_curb(road, density=150, band_m=0.5, height_m=0.13, rng=seed)
    p2, _, _ = sample_curb(ring, density=150, band_m=0.3, height_m=0.15, rng=seed + 1)
    return np.concatenate([p1, p2]) + UTM, road + UTM, ring + UTM


def _off_both(line, road, ring):
    return np.minimum(polyline_distance(line[:, :2], road[:, :2]), polyline_distance(line[:, :2], ring[:, :2]))


def test_no_bridge_from_an_island_across_the_lane(monkeypatch):
    """The Voronoi pieces of an island and of the roadside curb beside it were joined by their
    shortest link, straight across the lane (filter version 20 keeps links over 1 m only where they
    run on along both pieces' lines, ``bridge_turn_deg``), and the axis's end was carried on across
    to the points of its own other part (version 24 leaves those out of the extension): the curves
    stay on the curbs.  In this scene either rule alone keeps them there (mirrored, the lane's
    link alone takes the curve across)."""
    pts, road, ring = _island_beside_a_curb(1.5)

    def worst(params=None):
        r = delaunay_filter(pts, params)
        return max(_off_both(line, road, ring).max() for line in [r.axis, *r.pieces]), len(r.pieces)

    off, pieces = worst()
    assert pieces >= 1 and off < 0.3
    assert worst(DelaunayParams(bridge_turn_deg=180.0))[0] < 0.3
    monkeypatch.setattr(filtering, "EXTEND_FREE_M", 0.0)
    assert worst()[0] < 0.3
    assert worst(DelaunayParams(bridge_turn_deg=180.0))[0] > 0.8


def test_an_island_beside_the_main_curb_is_a_ring():
    """A further piece may be a ring (its first vertex repeated at its end), found as the main
    axis's ring is, and kept when its step line is found in a wide band."""
    pts, road, ring = _island_beside_a_curb(2.5)
    r = delaunay_filter(pts)
    lines = [r.axis, *r.pieces]
    rings = [line for line in lines if is_ring(line)]
    assert len(rings) == 1
    assert polyline_distance(ring[:, :2], rings[0][:, :2]).max() < 0.3  # round the whole island
    assert max(_off_both(line, road, ring).max() for line in lines) < 0.3


@pytest.mark.parametrize("hint", [True, None])
@pytest.mark.parametrize("seed", [0, 1])
def test_a_narrow_island_is_one_ring_round_its_noses(hint, seed):
    """An island 3 m wide with noses of 0.5 m radius (an ellipse of 9 x 3 m), its top inside: the
    axis runs round it as one ring.  Before filter version 21 the ring test's corridor round the
    first path (half the island) covered the other side near the noses, so no path came back; with
    the ring hint the half was then closed straight across the island."""
    line = curb_line("ring", radius=4.5, step=0.05)
    pts, _, _ = sample_curb(line, density=300, band_m=0.3, lateral_noise=0.03, rng=seed)
    r = delaunay_filter(pts + UTM, closed=hint)
    assert r.closed and not r.pieces
    truth = line[:, :2] + UTM[:2]
    off = polyline_distance(r.axis[:, :2], truth)
    reach = polyline_distance(resample(truth, 0.1), r.axis[:, :2], closed=True)
    assert np.mean(off <= 0.2) > 0.95 and np.mean(reach <= 0.2) > 0.95
    # and with the ring hint half an island is not closed across it: its far side is a piece
    half = pts[pts[:, 1] < 0.2] + UTM
    h = delaunay_filter(half, closed=True)
    assert not h.closed and np.mean(polyline_distance(h.axis[:, :2], truth) <= 0.2) > 0.9


@pytest.mark.parametrize(("radius", "band", "seed"), [(15.0, 2.5, 3), (20.0, 2.5, 0)])
def test_a_wide_band_round_a_bend_is_no_ring(radius, band, seed):
    """A dense band 5 m wide round a bend has paths along both its edges; its inside is full of
    points, an island's is empty (:func:`_hollow`): no ring (a helper's review found these closed)."""
    line = curb_line("curve", radius=radius, step=0.05)
    pts, _, _ = sample_curb(line, density=150 * band, band_m=band, lateral_noise=0.03, rng=seed)
    assert not delaunay_filter(pts + UTM).closed


@pytest.mark.parametrize("hint", [True, None])
def test_a_ring_with_an_empty_gap_closes_across_it(hint):
    """A ring with 2 m of it unseen closes across the gap, hinted or not (a second review found the
    points-along-the-gap test of version 23's first cut applied to every gap)."""
    line = curb_line("ring", radius=6.0, step=0.05)
    pts, _, s = sample_curb(line, density=300, band_m=0.3, lateral_noise=0.03, rng=0)
    start = 0.35 * s.max()
    r = delaunay_filter(pts[(s < start) | (s > start + 2.0)] + UTM, closed=hint)
    assert r.closed and polyline_length(r.axis[:, :2]) < 1.02 * polyline_length(line[:, :2])


def test_a_gap_closes_alike_whichever_way_the_path_runs():
    """Both ends of a path are judged over the same metre (a review found the end's vertex taken
    within the last metre and the start's beyond the first: 343 of 3,000 noisy rings closed one way
    and not the other): rings with a gap close, a hairpin does not, either way round."""
    rng = np.random.default_rng(5)
    for _ in range(400):  # noisy rings, vertices 0.1-0.8 m apart (the review's construction)
        r, gap, step = rng.uniform(3.5, 10.0), rng.uniform(0.5, 2.5), rng.uniform(0.1, 0.8)
        length = 2 * np.pi * r - gap
        a = np.linspace(0.0, length / r, int(length / step) + 1)
        ring = np.column_stack([r * np.cos(a), r * np.sin(a)]) + rng.normal(0, 0.15, (len(a), 2))
        closes = filtering._gap_closes(ring, heading_deg=filtering.GAP_HEADING_DEG)
        assert closes == filtering._gap_closes(ring[::-1], heading_deg=filtering.GAP_HEADING_DEG)
    a = np.linspace(0.0, 2 * np.pi * 0.9, 120)
    clean = np.column_stack([4 * np.cos(a), 4 * np.sin(a)])  # a 2.5 m gap
    assert filtering._gap_closes(clean, heading_deg=60.0) and filtering._gap_closes(clean[::-1], heading_deg=60.0)
    side = np.linspace(16.0, 0.0, 161)
    b = np.linspace(np.pi / 2, 3 * np.pi / 2, 40)
    hairpin = np.vstack([np.column_stack([side, np.ones_like(side)]), np.column_stack([np.cos(b), np.sin(b)])[1:-1],
                         np.column_stack([side[::-1], -np.ones_like(side)])])  # fmt: skip
    assert filtering._gap_closes(hairpin) and not filtering._gap_closes(hairpin, heading_deg=60.0)
    assert not filtering._gap_closes(hairpin[::-1], heading_deg=60.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_an_island_cut_by_its_clusters_edge_is_not_closed_across_the_cut(seed, monkeypatch):
    """A narrow island (sides 2 m apart, 16 m long, one round nose) whose cluster ends across its
    middle, as a clustering cuts an island in two: the path runs round the nose and its ends, 2 m
    apart, run on side by side.  Before filter version 27 that gap closed the ring straight across
    the island (a fleet city's merged map took that 2.3 m chord from one drive); the ends of a ring
    seen with a gap head towards each other, these do not (``GAP_HEADING_DEG``)."""
    a = np.linspace(np.pi / 2, 3 * np.pi / 2, 40)
    nose = np.column_stack([np.cos(a), np.sin(a)])  # radius 1 m round x = 0, from the top side to the bottom
    side = np.linspace(16.0, 0.0, 161)
    u = np.vstack(
        [np.column_stack([side, np.ones_like(side)]), nose[1:-1], np.column_stack([side[::-1], -np.ones_like(side)])]
    )
    line = np.column_stack([u, np.zeros(len(u))])
    pts, _, _ = sample_curb(line, density=300, band_m=0.2, lateral_noise=0.03, rng=seed)

    def result():
        r = delaunay_filter(pts + UTM)
        return r, max(polyline_distance(c[:, :2] - UTM[:2], line[:, :2]).max() for c in [r.axis, *r.pieces])

    r, off = result()
    assert not r.closed and off < 0.3
    monkeypatch.setattr(filtering, "GAP_HEADING_DEG", 180.0)
    r, off = result()
    assert r.closed and off > 0.8  # the chord across the cut


@pytest.mark.parametrize("seed", [0, 1])
def test_a_ring_seen_sparsely_for_a_stretch_closes_across_it(seed):
    """With the ring hint, a ring whose 4.5 m stretch holds 1 % of its points closes across it:
    there are points along the gap (half an island has none across its inside)."""
    line = curb_line("ring", radius=6.0, step=0.05)
    pts, _, s = sample_curb(line, density=300, band_m=0.3, lateral_noise=0.03, rng=seed)
    stretch = (s > 0.35 * np.pi * 6.0) & (s < 0.35 * np.pi * 6.0 + 4.5)
    pts = pts[~stretch | (np.random.default_rng(seed + 999).uniform(size=len(s)) < 0.01)]
    r = delaunay_filter(pts + UTM, closed=True)
    reach = polyline_distance(resample(line[:, :2], 0.1), r.axis[:, :2] - UTM[:2], closed=r.closed)
    assert r.closed and np.mean(reach <= 0.2) > 0.98


def test_the_step_line_follows_an_islands_nose():
    """The step line's shifts are median-smoothed over ``step_smooth_m`` (0.75 m): over 1.5 m, as
    before filter version 22, the smoothing flattened the shift round a nose (radius 0.67 m),
    where it changes fast, and cut the nose."""

    def within(p):
        line = curb_line("ring", radius=6.0, step=0.05)
        share = []
        for seed in range(4):
            pts, _, _ = sample_curb(line, density=300, band_m=0.5, lateral_noise=0.03, rng=seed)
            r = delaunay_filter(pts + UTM, p, closed=True)
            share.append(np.mean(polyline_distance(resample(r.axis, 0.05)[:, :2], line[:, :2] + UTM[:2]) <= 0.1))
        return float(np.mean(share))

    now, before = within(DelaunayParams()), within(DelaunayParams(step_smooth_m=1.5))
    assert now > 0.97 and now > before + 0.01


def test_a_curb_in_dense_outliers_is_kept_by_the_mesh_over_every_point():
    """30 % of a 40 m curb's 30,000 points scattered 1.5 m either side: the mesh over one centroid
    per cell weighs each outlier's cell as much as the curb's and shows no band (rejected whole
    before filter version 25); the mesh over every point keeps the curb."""
    line = curb_line("curve", radius=25.0)
    pts, out, _ = sample_curb(
        line, density=21000 / (12.5 * np.pi), band_m=0.05, lateral_noise=0.05, outlier_fraction=0.3, rng=0
    )
    cells = filtering._delaunay(pts + UTM, DelaunayParams(), None)
    assert not cells.inliers.any() and cells.status.startswith("not a thin band")
    r = delaunay_filter(pts + UTM)
    assert r.inliers[~out].mean() > 0.95 and (~r.inliers[out]).mean() > 0.95
    assert "every point triangulated" in r.status


@pytest.mark.parametrize("stray", [0.33, -0.33])
def test_a_stray_last_step_is_not_carried_over_the_sparse_end(stray, monkeypatch):
    """Beyond the last step found (a curb's end seen only by a lidar's far rings, too sparse for a
    step), the vertices took that one step's shift: one stray step there put the rest of the curve
    0.3 m off the curb (filter version 24: no more than the steps within ``step_smooth_m`` of it
    agree on).  The step windows are the real ones, the last step found is made stray."""
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(0.0, 10.0, 6000), rng.uniform(10.0, 15.0, 8)])
    y = rng.uniform(-0.5, 0.5, len(x))
    pts = np.column_stack([x, y, np.where(y > 0, 0.15, 0.0) + rng.normal(0, 0.005, len(x))])
    axis = np.column_stack([np.arange(0.0, 15.0, 0.1), np.zeros(150), np.zeros(150)])
    real = filtering.step_windows

    def stray_last(*args):
        shift, *rest = real(*args)
        shift = shift.copy()
        shift[np.flatnonzero(np.isfinite(shift))[-1]] = stray
        return (shift, *rest)

    monkeypatch.setattr(filtering, "step_windows", stray_last)
    out, share = filtering._to_step(axis, pts, False, DelaunayParams())
    assert share > 0.5
    beyond = out[:, 0] > 11.0
    assert np.abs(out[beyond, 1]).max() < 0.05  # the old rule: |stray| all the way
    assert np.abs(out[out[:, 0] < 9.0, 1]).max() < 0.05


@pytest.mark.parametrize("height", [0.12, 0.2])
def test_a_curbs_noisy_top_is_no_body(height):
    """The body rule leaves a curb's top alone while its noise stays under ``step_top_m`` (a 0.3 m
    curb with 3 cm of noise passes it: a known limit, docs/measurements.md)."""
    line = curb_line("straight", 30.0)
    pts, _, _ = sample_curb(line, density=200, band_m=0.6, height_m=height, z_noise=0.03, rng=1)
    r = delaunay_filter(pts + UTM)
    assert r.diagnostics["step_share"] > 0.9
    assert np.percentile(polyline_distance(r.axis[:, :2], line[:, :2] + UTM[:2]), 90) < 0.1
    assert abs(np.median(r.axis[:, 2] - UTM[2]) - height) < 0.02


def test_a_scatter_with_steps_here_and_there_is_no_piece():
    """Outliers with heights up to 1 m off show a step along half of an axis through them: a further
    piece in a wide band needs one along ``piece_min_step_share`` (0.6) of it."""
    pts, out, line = _curb("corner", seed=3)
    r = delaunay_filter(pts)
    for piece in r.pieces:
        assert np.median(polyline_distance(piece[:, :2], line[:, :2])) < 0.3
