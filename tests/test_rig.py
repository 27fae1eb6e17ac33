from pathlib import Path

import numpy as np
import pytest
import yaml

from curbkit.geometry.transforms import is_rotation
from curbkit.io.rig import CalibrationError, Rig, default_rig, perturb_extrinsics

REPO = Path(__file__).resolve().parents[1]


def write(tmp_path, data) -> Path:
    p = tmp_path / "rig.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def rig_dict():
    return default_rig().to_dict()


def test_default_rig_roundtrip(tmp_path):
    rig = default_rig()
    rig.save(tmp_path / "rig.yaml")
    back = Rig.load(tmp_path / "rig.yaml")
    assert set(back.cameras) == {"camera_fl", "camera_fr"} and set(back.lidars) == {"lidar_fl", "lidar_fr"}
    for name in rig.sensor_names:
        np.testing.assert_allclose(back.sensor(name).T_base_sensor, rig.sensor(name).T_base_sensor, atol=1e-11)
    assert back.cameras["camera_fl"].model == rig.cameras["camera_fl"].model
    assert back.lidars["lidar_fl"].beam == rig.lidars["lidar_fl"].beam


def test_shipped_rig_file_matches_default():
    shipped = Rig.load(REPO / "data" / "rig.yaml")
    assert shipped.to_dict() == default_rig().to_dict()


def test_rig_geometry_is_a_bus_with_front_corner_sensors():
    rig = default_rig()
    v = rig.vehicle
    for s in [*rig.cameras.values(), *rig.lidars.values()]:
        p = s.T_base_sensor[:3, 3]
        assert p[0] > 8.0, "front of the bus"
        inside = np.all((p > v.box_min) & (p < v.box_max))
        assert not inside, f"{s.name} must sit outside the body box or it would see only the body"
    assert rig.lidars["lidar_fl"].T_base_sensor[1, 3] > 0 > rig.lidars["lidar_fr"].T_base_sensor[1, 3]
    # tilted outward: the left lidar's spin axis leans left
    assert rig.lidars["lidar_fl"].T_base_sensor[1, 2] > 0.2
    assert rig.lidars["lidar_fl"].beam.channels == 32


@pytest.mark.parametrize(
    "mutate, pattern",
    [
        (
            lambda d: d["sensors"]["camera_fl"].update(intrinsic=d["sensors"]["camera_fl"].pop("intrinsics")),
            r"rig\.yaml: sensor 'camera_fl': unknown field 'intrinsic' \(did you mean 'intrinsics'\?\)",
        ),
        (
            lambda d: d["sensors"]["camera_fr"].pop("distortion_coeffs"),
            r"sensor 'camera_fr': field 'distortion_coeffs': equidistant needs 4 coefficients, got 0",
        ),
        (
            lambda d: d["sensors"]["camera_fl"].update(intrinsics=[300, 300, 512]),
            r"sensor 'camera_fl': field 'intrinsics': pinhole needs 4 values \(fu, fv, cu, cv\), got 3",
        ),
        (
            lambda d: d["sensors"]["lidar_fl"].update(T_base_sensor=[[1, 0, 0], [0, 1, 0], [0, 0, 1]]),
            r"sensor 'lidar_fl': field 'T_base_sensor': expected a 4x4 matrix.*shape \(3, 3\)",
        ),
        (
            lambda d: d["sensors"]["lidar_fr"].update(
                T_base_sensor=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]]
            ),
            r"sensor 'lidar_fr': field 'T_base_sensor': expected a rotation.*det=-1",
        ),
        (
            lambda d: d["sensors"]["lidar_fr"].update(
                T_base_sensor=[[1.1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
            ),
            r"sensor 'lidar_fr': field 'T_base_sensor': expected a rotation",
        ),
        (
            lambda d: d["sensors"]["camera_fl"].update(distortion_model="fisheye"),
            r"sensor 'camera_fl': field 'distortion_model': camera_model 'pinhole' takes one of "
            r"\['equi', 'equidistant', 'none', 'radtan'\], got 'fisheye'",
        ),
        (
            lambda d: d["sensors"]["camera_fl"].update(camera_model="kb4"),
            r"sensor 'camera_fl': field 'camera_model': expected one of \['ds', 'eucm', 'omni', 'pinhole'\]",
        ),
        (
            lambda d: d["sensors"]["camera_fl"].update(distortion_model="radtan", distortion_coeffs=[0.1, 0.0]),
            r"sensor 'camera_fl': field 'distortion_coeffs': radtan needs 4 or 5 coefficients, got 2",
        ),
        (
            lambda d: d["sensors"]["camera_fl"].update(camera_model="ds", distortion_model="none", intrinsics=[1, 2]),
            r"sensor 'camera_fl': field 'intrinsics': ds needs 6 values \(xi, alpha, fu, fv, cu, cv\), got 2",
        ),
        (
            lambda d: d["sensors"]["camera_fl"].update(resolution=[1024.5, 640]),
            r"sensor 'camera_fl': field 'resolution'",
        ),
        (
            lambda d: d["sensors"]["lidar_fl"]["beam_model"].update(colums=1024),
            r"sensor 'lidar_fl': unknown field 'beam_model.colums' \(did you mean 'beam_model.columns'\?\)",
        ),
        (
            lambda d: d["sensors"]["lidar_fl"]["beam_model"].update(max_range=0.5),
            r"sensor 'lidar_fl': field 'beam_model.max_range'",
        ),
        (lambda d: d["sensors"]["gnss"].update(type="imu"), r"sensor 'gnss': field 'type'"),
        (lambda d: d.update(sensor=d.pop("sensors")), r"unknown field 'sensor' \(did you mean 'sensors'\?\)"),
    ],
)
def test_bad_rig_files_name_file_sensor_and_field(tmp_path, mutate, pattern):
    d = rig_dict()
    mutate(d)
    with pytest.raises(CalibrationError, match=pattern):
        Rig.load(write(tmp_path, d))


def test_non_monotonic_distortion_is_rejected(tmp_path):
    d = rig_dict()
    d["sensors"]["camera_fl"]["distortion_coeffs"] = [0.0, -0.5, 0.0, 0.0]
    with pytest.raises(CalibrationError, match="camera_fl"):
        Rig.load(write(tmp_path, d))


def test_missing_and_invalid_files(tmp_path):
    with pytest.raises(CalibrationError, match="not found"):
        Rig.load(tmp_path / "nope.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text("sensors: [unclosed")
    with pytest.raises(CalibrationError, match="bad.yaml: not valid YAML"):
        Rig.load(p)


def test_perturbed_extrinsics_stay_rigid():
    rig = default_rig()
    bad = perturb_extrinsics(rig, 0.5, 0.05, np.random.default_rng(0))
    for name in rig.cameras:
        T0, T1 = rig.cameras[name].T_base_sensor, bad.cameras[name].T_base_sensor
        assert is_rotation(T1[:3, :3])
        assert 0 < np.linalg.norm(T1[:3, 3] - T0[:3, 3]) < 0.5


def test_beam_noise_must_be_a_non_negative_number(tmp_path):
    d = rig_dict()
    d["sensors"]["lidar_fl"]["beam_model"]["range_noise_std"] = "3cm"
    with pytest.raises(CalibrationError, match=r"sensor 'lidar_fl': field 'beam_model.range_noise_std'"):
        Rig.load(write(tmp_path, d))


def test_lidar_models_of_the_built_in_rig():
    from curbkit.io.rig import LIDAR_MODELS, CalibrationError, lidar_beam
    from curbkit.sim.config import load_drive_config

    beams = {m: lidar_beam(m) for m in LIDAR_MODELS}
    assert [b.channels for b in beams.values()] == [32, 64, 128]
    assert beams["HDL-64E"].vertical_angles_deg[0] == 2.0 and beams["HDL-64E"].vertical_angles_deg[-1] == -24.33
    assert np.allclose(np.diff(beams["OS1-128"].vertical_angles_deg), 45.0 / 127, atol=1e-3)
    assert default_rig().lidars["lidar_fl"].beam == lidar_beam("VLP-32C")  # the default rig as before
    rig = default_rig(lidar_model="OS1-128")
    assert all(lid.beam.channels == 128 for lid in rig.lidars.values())
    with pytest.raises(CalibrationError, match="lidar model 'VLP-16'"):
        lidar_beam("VLP-16")
    assert load_drive_config("ci", {"sensors": {"lidar_model": "HDL-64E"}}).sensors.lidar_model == "HDL-64E"


def test_a_real_lidar_needs_no_beam_model(tmp_path):
    d = default_rig().to_dict()
    lid = d["sensors"]["lidar_fl"]
    lid.pop("beam_model")
    lid["rate_hz"] = 20.0
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(d))
    rig = Rig.load(tmp_path / "rig.yaml")
    assert rig.lidars["lidar_fl"].beam is None and rig.lidars["lidar_fl"].period == pytest.approx(0.05)
    assert rig.lidars["lidar_fr"].period == pytest.approx(0.1)  # from its beam model
    rig.save(tmp_path / "again.yaml")
    assert Rig.load(tmp_path / "again.yaml").lidars["lidar_fl"].rate_hz == 20.0
    lid["beam_model"] = default_rig().to_dict()["sensors"]["lidar_fr"]["beam_model"]
    (tmp_path / "both.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(CalibrationError, match=r"sensor 'lidar_fl': field 'rate_hz': expected no top-level rate_hz"):
        Rig.load(tmp_path / "both.yaml")
