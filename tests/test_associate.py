"""Projection and semantic association: constructed cases with known answers, and the stage on the ci drive."""

import numpy as np
import pytest

from curbkit.algorithms.association import (
    associate_frame,
    curb_distance,
    curb_distance_map,
    fuse,
    height_above_ground,
    motion_correct,
    project,
    visible,
)
from curbkit.algorithms.ground_truth import CurbIndex, covered, curb_samples, visible_curb_samples
from curbkit.algorithms.semantics import DegradedOracle, Oracle
from curbkit.classes import CLASS_ID, CURB
from curbkit.geometry.transforms import PoseStream, invert, make_T, rpy_to_matrix, transform_points
from curbkit.io.drive import LidarSweep
from curbkit.io.rig import default_rig
from curbkit.stages.association import AssociationConfig, Candidates, run_associate

ROAD = CLASS_ID["road"]


def moving_base(speed=10.0, yaw_rate=0.5):
    t = np.linspace(0.0, 2.0, 201)
    yaw = yaw_rate * t
    p = np.column_stack([speed * t, np.zeros_like(t), np.zeros_like(t)])
    return PoseStream(t, make_T(np.stack([rpy_to_matrix(0, 0, y) for y in yaw]), p))


def test_motion_correction_puts_a_static_point_where_it_is():
    poses = moving_base()
    T_bl = make_T(rpy_to_matrix(0.1, 0.0, 0.3), [8.8, 1.3, 2.6])
    p_world = np.array([30.0, 4.0, 0.2])
    times = np.array([0.50, 0.55, 0.60])  # the same point seen at three times while the base moves and turns
    pts_lidar = np.stack([transform_points(invert(poses.at(t) @ T_bl), p_world[None])[0] for t in times])
    out, kept, dt, dn = motion_correct(pts_lidar, times, T_bl, poses, t_ref=0.58)
    expected = transform_points(invert(poses.at(0.58)), p_world[None])[0]
    np.testing.assert_allclose(out, np.tile(expected, (3, 1)), atol=1e-9)
    assert kept.all() and dt == 0 and dn == 0
    # without per-point times (all at the sweep stamp) the points smear by the motion in between
    smeared, *_ = motion_correct(pts_lidar, np.full(3, 0.5), T_bl, poses, t_ref=0.58)
    assert np.linalg.norm(smeared - expected, axis=1).max() > 0.5


def test_points_outside_the_pose_stream_and_nonfinite_are_dropped_and_counted():
    poses = moving_base()
    pts = np.array([[1.0, 0, 0], [2.0, 0, 0], [np.nan, 0, 0], [np.inf, 1, 1], [3.0, 0, 0]])
    times = np.array([0.5, 2.5, 0.5, 0.5, -1.0])
    out, kept, dt, dn = motion_correct(pts, times, np.eye(4), poses, t_ref=1.0)
    assert kept.tolist() == [True, False, False, False, False] and dt == 2 and dn == 2 and len(out) == 1
    sweep = LidarSweep("lidar_fl", 0.5, pts.astype(np.float32), times)
    cloud = fuse([sweep], {"lidar_fl": np.eye(4)}, ["lidar_fl"], poses, 1.0)
    assert (cloud.dropped_time, cloud.dropped_nonfinite, len(cloud.points)) == (2, 2, 1)
    with pytest.raises(ValueError, match="outside the pose stream"):
        motion_correct(pts, times, np.eye(4), poses, t_ref=5.0)


def test_empty_sweeps_give_no_candidates():
    rig = default_rig()
    poses = moving_base()
    empty = LidarSweep("lidar_fl", 0.5, np.zeros((0, 3), np.float32), np.zeros(0))
    cloud = fuse([empty], {"lidar_fl": np.eye(4)}, ["lidar_fl"], poses, 0.5)
    sem = {n: np.full((c.model.height, c.model.width), CURB, np.uint8) for n, c in rig.cameras.items()}
    res = associate_frame(cloud, rig.cameras, sem)
    assert len(res.index) == 0 and res.stats["candidates"] == 0
    assert len(fuse([], {}, [], poses, 0.5).points) == 0


def test_curb_distance_from_a_hand_made_mask():
    sem = np.full((50, 80), ROAD, np.uint8)
    sem[20, 30] = CURB
    dmap = curb_distance_map(sem)
    uv = np.array([[30.0, 20.0], [32.0, 20.0], [34.0, 20.0], [30.0, 23.0], [33.0, 24.0]])
    d = curb_distance(uv, np.ones(5, bool), dmap)
    np.testing.assert_allclose(d, [0.0, 2.0, 4.0, 3.0, 5.0], atol=1e-3)
    assert (d <= 3.0).tolist() == [True, True, False, True, False]
    assert np.isinf(curb_distance_map(np.full((5, 5), ROAD, np.uint8))).all(), "no curb pixels: infinitely far"


def test_chamfer_transform_decides_like_the_euclidean_one_for_its_radii():
    import cv2

    from curbkit.algorithms.association import CHAMFER_EXACT_RADII

    sem = np.full((41, 41), ROAD, np.uint8)
    sem[20, 20] = CURB  # one source: every offset up to 20 px is a pure chamfer path
    exact = cv2.distanceTransform((sem != CURB).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    for r in CHAMFER_EXACT_RADII:
        fast = curb_distance_map(sem, radius_px=r)
        assert ((fast <= r) == (exact <= r)).all(), r
        assert np.abs(fast - exact)[exact <= r].max() < 0.1
    near = exact <= 2.5 + 1  # the exact transform, over the curb pixels' box grown by the radius
    np.testing.assert_allclose(curb_distance_map(sem, radius_px=2.5)[near], exact[near], atol=1e-5)
    assert np.isinf(curb_distance_map(sem, radius_px=2.5)[exact > 6]).all()  # beyond: farther than the radius
    np.testing.assert_allclose(curb_distance_map(sem), exact, atol=1e-5)  # no radius: the whole image


def _points_at_pixels(cam, pixels, rng_m):
    rays, ok = cam.model.unproject(np.asarray(pixels, float))
    assert ok.all()
    return transform_points(cam.T_base_sensor, rays * np.asarray(rng_m, float)[:, None])


def _cloud(points):
    from curbkit.algorithms.association import FusedCloud

    n = len(points)
    return FusedCloud(points, np.zeros(n), np.zeros(n, np.uint8), None, 0.0, 0, 0)


def _road_camera(*curb_pixels):
    """The default rig's front-left camera and a road image with curb pixels at ``curb_pixels`` (u, v)."""
    name = "camera_fl"
    cam = default_rig().cameras[name]
    sem = np.full((cam.model.height, cam.model.width), ROAD, np.uint8)
    for u, v in curb_pixels:
        sem[v, u] = CURB
    return name, cam, sem


def test_association_keeps_2px_and_drops_4px_and_frames_without_curbs():
    name, cam, sem = _road_camera((600, 300))
    h, w = sem.shape
    pts = _points_at_pixels(cam, [[602, 300], [604, 300], [600, 300]], [8.0, 8.0, 8.0])
    res = associate_frame(_cloud(pts), {name: cam}, {name: sem}, radius_px=3.0, zbuffer=False)
    assert res.index.tolist() == [0, 2]
    np.testing.assert_allclose(res.pixel_dist, [2.0, 0.0], atol=1e-3)
    none = associate_frame(_cloud(pts), {name: cam}, {name: np.full((h, w), ROAD, np.uint8)})
    assert len(none.index) == 0


def test_the_height_gate_drops_a_candidate_high_above_the_ground_around_it():
    name, cam, sem = _road_camera((600, 300), (900, 300))
    low, high = _points_at_pixels(cam, [[600, 300], [900, 300]], [8.0, 8.0])
    assert np.linalg.norm(low[:2] - high[:2]) > 4  # in windows of their own
    # the ground: 0.1 m under the first (a curb's top), 1.2 m under the second (a car's door)
    ground = np.array([low - [0.3, 0.0, 0.1], high - [0.3, 0.0, 1.2]])
    cloud = _cloud(np.vstack([low, high, ground]))
    kept = associate_frame(cloud, {name: cam}, {name: sem}, zbuffer=False)
    gated = associate_frame(cloud, {name: cam}, {name: sem}, zbuffer=False, max_height_m=0.5)
    assert {0, 1} <= set(kept.index.tolist()) and "above_ground" not in kept.stats
    assert 0 in gated.index and 1 not in gated.index and gated.stats["above_ground"] >= 1


def test_points_on_the_own_vehicle_body_are_not_candidates():
    rig = default_rig()
    name = "camera_fl"
    cam = rig.cameras[name]
    sem = np.full((cam.model.height, cam.model.width), CLASS_ID["ego_vehicle"], np.uint8)
    sem[:, 500:] = ROAD
    sem[300, 500] = CURB
    pts = _points_at_pixels(cam, [[499, 300], [501, 300]], [8.0, 8.0])
    res = associate_frame(_cloud(pts), {name: cam}, {name: sem}, zbuffer=False)
    assert res.index.tolist() == [1]


def test_zbuffer_hides_points_behind_a_nearer_surface():
    rig = default_rig()
    cam = rig.cameras["camera_fl"]
    shape = (cam.model.height, cam.model.width)
    # a sparse occluder at 5 m (every 3rd pixel of a 30x30 patch) and a dense background at 15 m
    occ = [[u, v] for u in range(500, 530, 3) for v in range(300, 330, 3)]
    behind = [[u, v] for u in range(501, 529) for v in range(301, 329)]
    beside = [[u, v] for u in range(600, 620) for v in range(300, 320)]
    pts = np.concatenate(
        [
            _points_at_pixels(cam, occ, [5.0] * len(occ)),
            _points_at_pixels(cam, behind, [15.0] * len(behind)),
            _points_at_pixels(cam, beside, [15.0] * len(beside)),
        ]
    )
    uv, rng, ok = project(pts, cam.T_base_sensor, cam.model)
    vis = visible(uv, rng, ok, shape, window_px=2)
    n_occ, n_b = len(occ), len(behind)
    assert vis[:n_occ].all(), "the occluder is visible"
    assert vis[n_occ : n_occ + n_b].mean() < 0.05, "what is behind it is not"
    assert vis[n_occ + n_b :].all(), "the background beside it is"
    assert visible(uv, rng, ok, shape, window_px=0)[n_occ : n_occ + n_b].mean() > 0.5, "no neighbourhood: leaks"


def test_degraded_semantics_move_the_boundary_and_add_blobs(ci_drive):
    im = next(ci_drive.images("camera_fl"))
    base = (Oracle()(im) == CURB).sum()
    grown = (DegradedOracle(k_px=2, fp_blobs=0)(im) == CURB).sum()
    shrunk = (DegradedOracle(k_px=-1, fp_blobs=0)(im) == CURB).sum()
    blobs = DegradedOracle(k_px=0, fp_blobs=20, seed=1)(im)
    assert shrunk < base < grown
    assert (blobs == CURB).sum() > base
    np.testing.assert_array_equal(blobs, DegradedOracle(k_px=0, fp_blobs=20, seed=1)(im))


@pytest.fixture(scope="module")
def oracle_candidates(ci_candidates):
    return Candidates.load(ci_candidates)


def test_oracle_candidates_lie_on_curbs_and_cover_them(ci_drive, oracle_candidates):
    """The issue's check: >= 90% of the candidates within 0.3 m of a ground-truth curb, and
    candidates along >= 80% of the curb length within 20 m of the route that the cameras see."""
    c = oracle_candidates
    d, _ = CurbIndex(ci_drive.curbs).query(c.points_utm)
    assert np.mean(d <= 0.3) >= 0.90
    samples, length = curb_samples(ci_drive.curbs)
    vis = visible_curb_samples(ci_drive, samples)
    cov = covered(samples[vis], c.points_utm, 0.3)
    assert (length[vis] * cov).sum() / length[vis].sum() >= 0.80
    assert c.points_utm.dtype == np.float64 and c.points_utm[:, 1].min() > 6.5e6


def test_candidates_artifact_and_provenance(ci_drive, oracle_candidates):
    c = oracle_candidates
    assert set(c.meta["cameras"]) == set(ci_drive.rig.cameras) and c.meta["epsg"] == 32633
    assert len(c.frames["index"]) == len(ci_drive) and c.frames["candidates"].sum() >= len(c)
    ident = np.column_stack([c.lidar, np.round(c.point_time * 1e9), np.round(c.points_utm * 1000)])
    assert len(np.unique(ident, axis=0)) == len(c), "a lidar point is a candidate once, not once per frame"
    assert set(np.unique(c.camera)) <= {0, 1} and set(np.unique(c.lidar)) == {0, 1}
    assert np.all(c.pixel_dist <= 3.0) and np.all(c.range_m <= 12.0)
    # provenance is consistent: base-frame point + the pose at the frame time = UTM point
    i = np.arange(0, len(c), 997)
    T = ci_drive.poses.at(c.stamp[i])
    np.testing.assert_allclose(transform_points(T, c.points_base[i].astype(np.float64)), c.points_utm[i], atol=1e-3)


def test_curb_index_is_exact():
    from curbkit.io.hdmap import CurbLine

    # a long segment 0.29 m away and a finely sampled curb 0.305 m away (the review's case)
    long = CurbLine("long", np.array([[-50.0, 0.29, 0], [50.0, 0.29, 0]]))
    fine = CurbLine("fine", np.column_stack([np.linspace(-1, 1, 41), np.full(41, -0.305), np.zeros(41)]))
    d, c = CurbIndex([long, fine]).query(np.array([[0.0, 0.0, 0.0], [49.99, 0.0, 0.0], [3.0, 7.0, 0.0]]))
    np.testing.assert_allclose(d, [0.29, 0.29, 6.71], atol=1e-9)
    assert c.tolist() == [0, 0, 0]
    rng = np.random.default_rng(0)
    q = rng.uniform(-60, 60, (500, 3))
    brute = np.min([np.abs(q[:, 1] - 0.29) * (np.abs(q[:, 0]) <= 50) + np.where(np.abs(q[:, 0]) <= 50, 0, np.inf)], 0)
    d, _ = CurbIndex([long]).query(q * [1, 1, 0])
    inside = np.abs(q[:, 0]) <= 50
    np.testing.assert_allclose(d[inside], brute[inside], atol=1e-9)


def test_empty_candidates_roundtrip(tmp_path):
    empty = Candidates.concatenate([], {"cameras": ["a"], "t0_ns": 1780000000000000000})
    empty.save(tmp_path / "e.npz")
    back = Candidates.load(tmp_path / "e.npz")
    assert len(back) == 0 and back.meta["t0_ns"] == 1780000000000000000
    assert back.frames["index"].dtype == np.int32 and back.points_utm.shape == (0, 3)


def test_pixel_rounding_follows_the_half_open_convention():
    from curbkit.algorithms.association import pixels

    iu, iv = pixels(np.array([[0.5, 0.49], [1.5, 2.5], [2.4999, -0.5]]), (10, 10))
    assert iu.tolist() == [1, 2, 2] and iv.tolist() == [0, 3, 0]


def test_resume_after_interruption(ci_drive, tmp_path):
    cfg = AssociationConfig(chunk_frames=4)
    calls = {"n": 0}

    def flaky(image):
        calls["n"] += 1
        if calls["n"] == 13:  # inside the 2nd part (2 cameras x 4 frames per part)
            raise KeyboardInterrupt
        return image.labels

    with pytest.raises(KeyboardInterrupt):
        run_associate(cfg, ci_drive, tmp_path, progress=False, max_frames=12, semantics=flaky)
    assert (tmp_path / "parts" / "part_00000.npz").exists()
    calls["n"] = -(10**9)  # no more interruptions
    before = calls["n"]
    out = run_associate(cfg, ci_drive, tmp_path, progress=False, max_frames=12, semantics=flaky)
    assert calls["n"] - before == 2 * 8, "the first part was reused, parts 2 and 3 computed"
    full = run_associate(cfg, ci_drive, tmp_path / "fresh", progress=False, max_frames=12)
    np.testing.assert_array_equal(Candidates.load(out).points_utm, Candidates.load(full).points_utm)


def test_one_pass_for_several_sources_in_ranges_gives_each_source_alone(ci_drive, tmp_path):
    """The main job's way: oracle and lidar in one pass over the frames, in three ranges of parts
    taken by separate jobs (as worker processes take them), then put together: the same candidates,
    frames and events as each source associated alone."""
    from curbkit.stages.association import AssociationJob

    cfgs = [AssociationConfig(chunk_frames=2), AssociationConfig(semantics="lidar", chunk_frames=2)]
    dirs = [tmp_path / "pass" / c.semantics for c in cfgs]
    n = AssociationJob(cfgs, ci_drive, dirs, max_frames=11).n_parts
    assert n == 6
    for lo, hi in [(0, 2), (4, 6), (2, 4)]:  # out of order, each its own job
        AssociationJob(cfgs, ci_drive, dirs, max_frames=11).run_parts(lo, hi, progress=False)
    with pytest.raises(RuntimeError, match="not computed"):  # a source with missing parts is not put together
        AssociationJob(cfgs[:1], ci_drive, [tmp_path / "other"], max_frames=11).finish()
    job = AssociationJob(cfgs, ci_drive, dirs, max_frames=11)
    assert job.pending == ["oracle", "lidar"]
    together = job.finish()
    assert AssociationJob(cfgs, ci_drive, dirs, max_frames=11).pending == []
    for cfg, path in zip(cfgs, together):
        alone = Candidates.load(
            run_associate(cfg, ci_drive, tmp_path / "alone" / cfg.semantics, progress=False, max_frames=11)
        )
        got = Candidates.load(path)
        assert len(got) == len(alone) > 0
        for k in Candidates.TABLES["points"].fields:
            np.testing.assert_array_equal(getattr(got, k), getattr(alone, k))
        for k in Candidates.TABLES["frames"].fields:
            np.testing.assert_array_equal(got.frames[k], alone.frames[k])
        assert got.meta["events"] == alone.meta["events"]
        assert not (path.parent / "parts").exists()


def test_remembered_semantics_segment_each_image_once():
    """The model and fused passes and the recording share one segmentation per image: the second
    call returns the same labels from memory, a different image is segmented anew."""
    from curbkit.algorithms.semantics import Remembered
    from curbkit.io.drive import CameraImage

    calls = []

    def source(im):
        calls.append(im.stamp)
        return (im.image[..., 0] > 128).astype(np.uint8) * 3

    rng = np.random.default_rng(0)
    a = CameraImage("cam", 0.0, 0, rng.integers(0, 255, (64, 80, 3), dtype=np.uint8))
    b = CameraImage("cam", 0.5, 500_000_000, rng.integers(0, 255, (64, 80, 3), dtype=np.uint8))
    memo = Remembered(source, max_images=1)
    first = memo(a)
    assert np.array_equal(memo(a), first) and calls == [0.0]
    assert np.array_equal(memo(b), source(b)) and memo.misses == 2 and memo.hits == 1
    memo(a)  # only the most recent image is kept: a was evicted
    assert memo.misses == 3


def test_height_above_ground_drops_a_parked_cars_body_and_keeps_the_curb():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 20, (20000, 2))
    z = np.where(xy[:, 1] > 10.0, 0.15, 0.0) + 0.02 * xy[:, 0] / 20  # a curb step at y = 10 on a slope
    car = (xy[:, 0] > 5) & (xy[:, 0] < 9.5) & (xy[:, 1] > 8.0) & (xy[:, 1] < 9.8)
    ground = np.column_stack([xy[~car], z[~car]])
    roof = np.column_stack([rng.uniform(5.2, 9.3, (300, 2)) * [1, 0] + [0, 8.9], np.full(300, 1.45)])
    door = np.array([[7.0, 9.79, 0.9], [7.5, 9.79, 0.3]])
    cloud = np.vstack([ground, roof, door])
    q = np.vstack([[[3.0, 10.05, 0.15], [3.0, 9.95, 0.0]], roof[:3], door, [[60.0, 60.0, 0.0]]])
    h = height_above_ground(cloud, q)
    assert np.all(np.abs(h[:2] - [0.15, 0.0]) < 0.05)  # the curb's top and its foot
    assert np.all(h[2:5] > 1.3)  # the roof, over the car's middle too (the road beside it reaches)
    assert h[5] > 0.8 and h[6] < 0.5  # the door above half a metre goes, the sill stays
    assert np.isnan(h[7])  # no return around: unknown, kept by the gate
    assert len(height_above_ground(cloud, q[:0])) == 0 and np.isnan(height_above_ground(cloud[:0], q)).all()
    with_nan = height_above_ground(cloud, np.vstack([q, [[np.nan, 3.0, 0.0]]]))  # a query with no position
    assert np.array_equal(with_nan[:-1], h, equal_nan=True) and np.isnan(with_nan[-1])
