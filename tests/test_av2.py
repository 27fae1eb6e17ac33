"""The AV2 importer on a synthetic log written in the published AV2 layout.

The log: a straight street (heading 30 degrees in the PIT city frame) with 15 cm curbs 4 m either
side of the ego path, 64-ring sweeps in the egovehicle frame (float16 x y z, uint8 intensity and
laser_number, int32 offset_ns, rows in firing order), poses at 20 Hz, one drivable-area polygon
whose long edges lie on the curbs, a ground-height raster with the sidewalk 15 cm up, and one ring
camera with two small JPEGs.
"""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pyarrow as pa
import pytest
from pyarrow import feather
from pyproj import Transformer
from scipy.spatial.transform import Rotation

from curbkit.camera import PinholeRadtan
from curbkit.cli import main
from curbkit.io.artifacts import Candidates
from curbkit.io.av2 import AV2Error, import_av2, is_av2_log
from curbkit.io.drive import Drive
from curbkit.io.hdmap import read_curbs_geojson
from curbkit.sim.scans import street_scan
from curbkit.stages.association import AssociationConfig, run_associate

LOG_ID = "0c6e62d7-bdfa-3061-8d3d-03b13aa21f68"
T0 = 315968112437425433
PIT_LAT_LON = (40.44177902989321, -80.01294377242584)  # av2-api src/av2/geometry/utm.py
START = np.array([2500.0, 1200.0])  # city frame
YAW = np.radians(30.0)
SPEED = 5.0  # m/s
EGO_Z, GROUND_Z = 10.0, 9.67  # the ego origin sits ~0.33 m above the road
HALF, CURB = 4.0, 0.15
S0, S1 = -20.0, 40.0  # the drivable area along the road
LIDAR_AT = np.array([1.35, 0.0, 1.64])  # up_lidar in the ego frame (sensor.md example)
SWEEPS_NS = [T0 + 50_000_000 + k * 100_000_000 for k in range(4)] + [T0 + 900_000_000]  # the last: after the poses
IMAGES_NS = [T0 + 100_000_000, T0 + 150_000_000]
FRONT_Q = (0.502809, -0.499689, 0.500147, -0.497340)  # ring_front_center, sensor.md example
FRONT_T = (1.631216, -0.000779, 1.432780)


def _city(s, lateral) -> np.ndarray:
    """City (x, y) of a point ``s`` metres along the road and ``lateral`` metres left of it."""
    d = np.array([np.cos(YAW), np.sin(YAW)])
    n = np.array([-np.sin(YAW), np.cos(YAW)])
    return START + np.multiply.outer(s, d) + np.multiply.outer(lateral, n)


def _write(path, columns: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    feather.write_feather(pa.table(columns), str(path))


def _poses(log) -> None:
    stamps = T0 + np.arange(13, dtype=np.int64) * 50_000_000  # 0..0.6 s at 20 Hz
    s = SPEED * (stamps - T0) * 1e-9
    xy = _city(s, 0.0)
    q = Rotation.from_euler("z", YAW).as_quat()  # x y z w
    n = len(stamps)
    _write(
        log / "city_SE3_egovehicle.feather",
        {
            "timestamp_ns": stamps,
            "qw": np.full(n, q[3]),
            "qx": np.full(n, q[0]),
            "qy": np.full(n, q[1]),
            "qz": np.full(n, q[2]),
            "tx_m": xy[:, 0],
            "ty_m": xy[:, 1],
            "tz_m": np.full(n, EGO_Z),
        },
    )


def _sweeps(log) -> None:
    for k, stamp in enumerate(SWEEPS_NS):
        pts, rings, _ = street_scan(
            channels=64, columns=360, height_m=LIDAR_AT[2] + EGO_Z - GROUND_Z, half_width_m=HALF, curb_m=CURB,
            crown=0.0, sidewalk_slope=0.0, cars=(), range_noise_m=0.005, seed=k,
        )  # fmt: skip
        az = np.mod(np.arctan2(pts[:, 1], pts[:, 0]), 2 * np.pi)
        order = np.argsort(az, kind="stable")  # AV2 rows come in firing order
        pts, rings, az = pts[order] + LIDAR_AT, rings[order], az[order]
        _write(
            log / "sensors" / "lidar" / f"{stamp}.feather",
            {
                "x": pts[:, 0].astype(np.float16),
                "y": pts[:, 1].astype(np.float16),
                "z": pts[:, 2].astype(np.float16),
                "intensity": (np.arange(len(pts)) % 200).astype(np.uint8),
                "laser_number": rings.astype(np.uint8),
                "offset_ns": (az / (2 * np.pi) * 1e8).astype(np.int32),
            },
        )


def _calibration(log) -> None:
    _write(
        log / "calibration" / "egovehicle_SE3_sensor.feather",
        {
            "sensor_name": ["ring_front_center", "up_lidar", "down_lidar"],
            "qw": [FRONT_Q[0], 1.0, 0.0],
            "qx": [FRONT_Q[1], 0.0, -0.994497],
            "qy": [FRONT_Q[2], 0.0, 0.104767],
            "qz": [FRONT_Q[3], 0.0, 0.0],
            "tx_m": [FRONT_T[0], 1.35, 1.355],
            "ty_m": [FRONT_T[1], 0.0, 0.0],
            "tz_m": [FRONT_T[2], 1.64, 1.565],
        },
    )
    row = {"fx_px": 50.0, "fy_px": 50.0, "cx_px": 32.0, "cy_px": 24.0, "k1": -0.2, "k2": 0.1, "k3": 0.01}
    _write(
        log / "calibration" / "intrinsics.feather",
        {"sensor_name": ["ring_front_center"], **{k: [v] for k, v in row.items()}, "height_px": [48], "width_px": [64]},
    )
    for stamp in IMAGES_NS:
        path = log / "sensors" / "cameras" / "ring_front_center" / f"{stamp}.jpg"
        path.parent.mkdir(parents=True, exist_ok=True)
        img = np.full((48, 64, 3), 90, np.uint8)
        img[30:] = 160
        path.write_bytes(cv2.imencode(".jpg", img)[1].tobytes())


def _map(log) -> None:
    corners = _city(np.array([S0, S1, S1, S0]), np.array([-HALF, -HALF, HALF, HALF]))
    boundary = [{"x": float(x), "y": float(y), "z": GROUND_Z} for x, y in corners]
    doc = {
        "drivable_areas": {"7": {"id": 7, "area_boundary": boundary}},
        "lane_segments": {},
        "pedestrian_crossings": {},
    }
    (log / "map").mkdir(parents=True, exist_ok=True)
    (log / "map" / f"log_map_archive_{LOG_ID}____PIT_city_31785.json").write_text(json.dumps(doc))
    lo = START - 60.0
    s = 1 / 0.3
    h, w = 400, 400
    v, u = np.mgrid[0:h, 0:w]
    xy = np.column_stack([(u.ravel() + 0.5) / s, (v.ravel() + 0.5) / s]) + lo
    d = xy - START
    lateral = -np.sin(YAW) * d[:, 0] + np.cos(YAW) * d[:, 1]
    grid = np.where(np.abs(lateral) < HALF, GROUND_Z, GROUND_Z + CURB).reshape(h, w).astype(np.float16)
    np.save(log / "map" / f"{LOG_ID}_ground_height_surface____PIT.npy", grid)
    sim = {"R": [1.0, 0.0, 0.0, 1.0], "t": [-lo[0], -lo[1]], "s": s}
    (log / "map" / f"{LOG_ID}___img_Sim2_city.json").write_text(json.dumps(sim))


@pytest.fixture(scope="module")
def av2_log(tmp_path_factory):
    log = tmp_path_factory.mktemp("av2") / LOG_ID
    _poses(log)
    _sweeps(log)
    _calibration(log)
    _map(log)
    return log


@pytest.fixture(scope="module")
def imported(av2_log, tmp_path_factory):
    return import_av2(av2_log, tmp_path_factory.mktemp("drives") / "av2", progress=False)


@pytest.fixture
def log_copy(av2_log, tmp_path):
    return shutil.copytree(av2_log, tmp_path / LOG_ID)


def _columns(path, *names) -> np.ndarray:
    table = feather.read_table(path)
    return np.column_stack([table.column(n).to_numpy().astype(np.float64) for n in names])


def _city_origin() -> np.ndarray:
    tr = Transformer.from_crs("EPSG:4326", "EPSG:32617", always_xy=True)
    return np.array(tr.transform(PIT_LAT_LON[1], PIT_LAT_LON[0]))


def test_the_drive_opens_with_utm_poses_and_the_log_timing(av2_log, imported):
    assert is_av2_log(av2_log) and not is_av2_log(imported)
    drive = Drive.open(imported)
    assert drive.epsg == 32617 and drive.t0_ns == T0 and drive.rig.base_frame == "egovehicle"
    poses = _columns(av2_log / "city_SE3_egovehicle.feather", "tx_m", "ty_m")
    T = drive.poses.T_world_base
    assert len(T) == len(poses)
    np.testing.assert_allclose(T[:, :2, 3], poses + _city_origin(), atol=1e-6)
    np.testing.assert_allclose(T[:, 2, 3], EGO_Z)
    np.testing.assert_allclose(T[0, :3, :3], Rotation.from_euler("z", YAW).as_matrix(), atol=1e-9)
    np.testing.assert_allclose(drive.local_origin_utm, [*np.round(T[0, :2, 3], -2), 0.0])
    assert drive.manifest["dropped"]["sweeps_outside_poses"] == 1
    lidar = drive.rig.lidars["lidar"]
    # the lidar frame: the ego axes at the upper lidar (ranges and ring azimuths as the lasers see them)
    np.testing.assert_array_equal(lidar.T_base_sensor[:3, :3], np.eye(3))
    np.testing.assert_allclose(lidar.T_base_sensor[:3, 3], LIDAR_AT)
    assert lidar.rate_hz == pytest.approx(10.0)
    assert drive.rig.gnss.topic == "/gnss/odometry" and drive.rig.gnss.rate_hz == pytest.approx(20.0)


def test_sweeps_keep_the_points_rings_and_stamps(av2_log, imported):
    drive = Drive.open(imported)
    sweeps = list(drive.sweeps())
    assert [s.stamp_ns for s in sweeps] == SWEEPS_NS[:4]
    assert drive.manifest["messages"]["points"] == sum(len(s) for s in sweeps)
    for s in sweeps:
        src = _columns(
            av2_log / "sensors" / "lidar" / f"{s.stamp_ns}.feather", "x", "y", "z", "laser_number", "intensity"
        )
        assert len(s) == len(src) > 10000
        np.testing.assert_allclose(s.points, src[:, :3] - LIDAR_AT, atol=1e-5)  # ego frame -> lidar frame
        np.testing.assert_array_equal(s.ring, src[:, 3])
        assert s.ring.max() == 63
        np.testing.assert_array_equal(s.times, s.stamp)  # compensated to the stamp: t = 0 for every point
        np.testing.assert_array_equal(s.intensity, src[:, 4].astype(np.float32))


def test_the_camera_has_opencv_axes_and_no_distortion(imported):
    drive = Drive.open(imported)
    cam = drive.rig.cameras["ring_front_center"]
    assert isinstance(cam.model, PinholeRadtan) and (cam.model.width, cam.model.height) == (64, 48)
    assert (cam.model.fu, cam.model.cu) == (50.0, 32.0) and not any(cam.model.d)
    np.testing.assert_allclose(cam.T_base_sensor[:3, 2], [1, 0, 0], atol=0.01)  # z forward
    np.testing.assert_allclose(cam.T_base_sensor[:3, 1], [0, 0, -1], atol=0.01)  # y down
    np.testing.assert_allclose(cam.T_base_sensor[:3, 3], FRONT_T)
    assert cam.rate_hz == pytest.approx(20.0)
    assert drive.manifest["published_radial_distortion_k1_k2_k3"]["ring_front_center"] == [-0.2, 0.1, 0.01]
    images = list(drive.images())
    assert [i.stamp_ns for i in images] == IMAGES_NS and images[0].image.shape == (48, 64, 3)
    frames = list(drive.frames())
    assert len(frames) == 2 and all("lidar" in f.sweeps for f in frames)


def test_the_map_is_the_drivable_area_boundary_in_utm(imported):
    curbs, epsg = read_curbs_geojson(imported / "hdmap_curbs.geojson")
    assert epsg == 32617 and curbs
    assert all(c.properties["kind"] == "drivable_area_boundary" and c.properties["proxy"] for c in curbs)
    d = np.array([np.cos(YAW), np.sin(YAW)])
    n = np.array([-np.sin(YAW), np.cos(YAW)])
    for c in curbs:
        rel = c.points_utm[:, :2] - _city_origin() - START
        s, lat = rel @ d, rel @ n
        on_long = np.isclose(np.abs(lat), HALF, atol=1e-5) & (s > S0 - 1e-5) & (s < S1 + 1e-5)
        on_short = (np.isclose(s, S0, atol=1e-5) | np.isclose(s, S1, atol=1e-5)) & (np.abs(lat) < HALF + 1e-5)
        assert (on_long | on_short).all()
        assert np.linalg.norm(np.diff(c.points_utm[:, :2], axis=0), axis=1).max() <= 0.5 + 1e-6
        np.testing.assert_allclose(c.points_utm[:, 2], GROUND_Z)
        # the raster has the sidewalk 15 cm up: the long edges are curbs, the ends lie on open road
        assert (on_short if c.properties["lowered"] else on_long[1:-1]).all()
    # a segment is lowered when both its ends are: the first 0.5 m past each corner stays a curb
    assert sum(c.length for c in curbs if not c.properties["lowered"]) == pytest.approx(2 * (S1 - S0) + 2.0, abs=0.01)
    assert sum(c.length for c in curbs if c.properties["lowered"]) == pytest.approx(4 * HALF - 2.0, abs=0.01)


def test_reimport_skips_and_other_options_reimport(av2_log, imported, tmp_path):
    stamp = (imported / "drive.yaml").stat().st_mtime_ns
    assert import_av2(av2_log, imported, progress=False) == imported
    assert (imported / "drive.yaml").stat().st_mtime_ns == stamp
    out = shutil.copytree(imported, tmp_path / "copy")
    import_av2(av2_log, out, progress=False, max_sweeps=2)
    drive = Drive.open(out)
    assert drive.count("lidar") == 2 and drive.manifest["source"]["options"] == {"max_sweeps": 2, "cameras": True}
    assert not out.with_name("copy.partial").exists()
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not an AV2 import"):
        import_av2(av2_log, other, progress=False)


def test_a_log_without_cameras_and_a_single_sweep(log_copy, tmp_path):
    shutil.rmtree(log_copy / "sensors" / "cameras")
    drive = Drive.open(import_av2(log_copy, tmp_path / "drive", progress=False, max_sweeps=1))
    assert not drive.rig.cameras and len(list(drive.sweeps())) == 1 and len(list(drive.frames())) == 1


def _lidar_files(log) -> list:
    return list((log / "sensors" / "lidar").iterdir())


def _drop_column(path, column):
    table = feather.read_table(path)
    feather.write_feather(table.drop_columns([column]), str(path))


@pytest.mark.parametrize(
    "break_log, match",
    [
        (lambda log: (log / "city_SE3_egovehicle.feather").unlink(), r"city_SE3_egovehicle\.feather: file not found"),
        (lambda log: _drop_column(log / "city_SE3_egovehicle.feather", "qz"), r"egovehicle\.feather: missing.*'qz'"),
        (
            lambda log: _drop_column(log / "sensors" / "lidar" / f"{SWEEPS_NS[0]}.feather", "laser_number"),
            rf"{SWEEPS_NS[0]}\.feather: missing column.*'laser_number'",
        ),
        (
            lambda log: _drop_column(log / "calibration" / "intrinsics.feather", "fx_px"),
            r"intrinsics\.feather: missing column.*'fx_px'",
        ),
        (
            lambda log: next((log / "map").glob("log_map_archive_*")).rename(
                log / "map" / f"log_map_archive_{LOG_ID}____XYZ_city_1.json"
            ),
            r"____XYZ_city_1\.json: file name field 'city': expected one of .*'PIT'.* got 'XYZ'",
        ),
        (lambda log: shutil.rmtree(log / "map"), r"map: no vector map"),
        (
            lambda log: [p.rename(p.with_name(f"{int(p.stem) + 10**10}.feather")) for p in _lidar_files(log)],
            r"lidar: file name field 'timestamp_ns': every sweep stamp .* outside the poses",
        ),
    ],
)  # fmt: skip
def test_bad_logs_name_the_file_and_the_field(log_copy, tmp_path, break_log, match):
    break_log(log_copy)
    with pytest.raises(AV2Error, match=match):
        import_av2(log_copy, tmp_path / "drive", progress=False)
    assert not (tmp_path / "drive").exists() and not (tmp_path / "drive.partial").exists()


def test_lidar_semantics_find_the_curb_steps(imported, tmp_path):
    drive = Drive.open(imported)
    c = Candidates.load(run_associate(AssociationConfig(semantics="lidar"), drive, tmp_path, progress=False))
    assert len(c) > 50
    T0_utm = drive.poses.T_world_base[0]
    rel = c.points_utm[:, :2] - T0_utm[:2, 3]
    lateral = rel @ T0_utm[:2, 1]  # the base frame's y axis: left of the (straight) path
    assert np.mean(np.abs(np.abs(lateral) - HALF) < 0.3) > 0.8
    assert (lateral > 0).any() and (lateral < 0).any()


def test_run_on_the_log_as_published(av2_log, tmp_path):
    """``python -m curbkit run --data LOGDIR --semantics lidar --out OUT``: the layout is detected, the
    log imported, and the exported curbs lie along the drivable-area edges."""
    out = tmp_path / "out"
    args = ["run", "--data", str(av2_log), "--semantics", "lidar", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    curbs, epsg = read_curbs_geojson(out / "curbs_utm.geojson")
    assert epsg == 32617 and curbs
    n = np.array([-np.sin(YAW), np.cos(YAW)])
    pts = np.vstack([c.points_utm[:, :2] for c in curbs]) - _city_origin() - START
    assert np.median(np.abs(np.abs(pts @ n) - HALF)) < 0.15
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["evaluated"] and metrics["map_alignment"] is not None
    assert main(["run", "--data", str(av2_log), "--format", "bag", "--out", str(tmp_path / "x")]) == 2
