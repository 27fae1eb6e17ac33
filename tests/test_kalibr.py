"""Kalibr camchain import (curbkit.io.kalibr, ``python -m curbkit kalibr``) and the simulator's lenses."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from scipy.ndimage import binary_dilation

from curbkit.classes import CURB
from curbkit.cli import main
from curbkit.geometry.transforms import invert, make_T, rpy_to_matrix
from curbkit.io.kalibr import rig_from_camchain
from curbkit.io.rig import CAMERA_PRESETS, CalibrationError, Rig, default_rig
from curbkit.sim.config import PRESETS, RenderConfig, SensorConfig
from curbkit.sim.sensors import FisheyeRenderer, make_scene, make_trajectory
from curbkit.sim.world import build_world

T_C1_C0 = make_T(rpy_to_matrix(0.01, -0.02, 1.4), [0.3, -0.05, 1.2])  # cam1 from cam0


def camchain(tmp_path, cam0_topic="/camera_fl/image/compressed", with_chain=True):
    chain = {
        "cam0": {
            "camera_model": "omni",
            "distortion_model": "radtan",
            "intrinsics": [1.1, 450.0, 451.0, 511.5, 319.5],
            "distortion_coeffs": [-0.05, 0.008, 0.0003, -0.0002],
            "resolution": [1024, 640],
            "rostopic": cam0_topic,
            "cam_overlaps": [1],
        },
        "cam1": {
            "camera_model": "ds",
            "distortion_model": "none",
            "intrinsics": [-0.2, 0.6, 216.0, 216.0, 511.5, 319.5],
            "distortion_coeffs": [],
            "resolution": [1024, 640],
            "rostopic": "/camera_side/image_raw",
            "cam_overlaps": [0],
        },
    }
    if with_chain:
        chain["cam1"]["T_cn_cnm1"] = T_C1_C0.tolist()
    path = tmp_path / "camchain.yaml"
    path.write_text(yaml.safe_dump(chain))
    return path


def test_camchain_chain_is_anchored_on_the_rig_camera(tmp_path):
    base = default_rig()
    rig = rig_from_camchain(camchain(tmp_path), base)
    assert set(rig.cameras) == {"camera_fl", "camera_fr", "cam1"}
    fl, side = rig.cameras["camera_fl"], rig.cameras["cam1"]
    assert fl.model.kalibr_name == "omni-radtan" and side.model.kalibr_name == "ds-none"
    np.testing.assert_allclose(fl.T_base_sensor, base.cameras["camera_fl"].T_base_sensor)
    # a point seen by cam0 is the same point seen by cam1 through T_cn_cnm1
    p0 = np.array([0.4, -0.2, 3.0, 1.0])
    p_base = fl.T_base_sensor @ p0
    np.testing.assert_allclose(invert(side.T_base_sensor) @ p_base, T_C1_C0 @ p0, atol=1e-12)
    assert rig.cameras["camera_fr"] == base.cameras["camera_fr"]  # not in the camchain: unchanged
    rig.save(tmp_path / "rig.yaml")
    again = Rig.load(tmp_path / "rig.yaml")
    assert again.cameras["cam1"].model == side.model and again.cameras["camera_fl"].model == fl.model


def test_kalibr_command_and_its_errors(tmp_path, capsys):
    default_rig().save(tmp_path / "base.yaml")
    chain = camchain(tmp_path, cam0_topic="/cam0/image_raw")
    out = tmp_path / "new.yaml"
    assert main(["kalibr", str(chain), "--rig", str(tmp_path / "base.yaml"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no camera matches a camera of the rig by rostopic" in err and "cam0 '/cam0/image_raw'" in err
    args = ["kalibr", str(chain), "--rig", str(tmp_path / "base.yaml"), "--out", str(out), "--names", "cam0=camera_fr"]
    assert main(args) == 0
    assert "camera_fr: omni-radtan 1024x640" in capsys.readouterr().out
    assert Rig.load(out).cameras["camera_fr"].topic == "/cam0/image_raw"
    with pytest.raises(CalibrationError, match=r"cam1: missing field 'T_cn_cnm1'"):
        rig_from_camchain(camchain(tmp_path, with_chain=False), default_rig())
    with pytest.raises(CalibrationError, match=r"cam0: missing field 'T_cam_imu'"):
        rig_from_camchain(camchain(tmp_path), default_rig(), imu_is_base=True)
    bad = yaml.safe_load(chain.read_text())
    bad["cam1"]["intrinsics"] = [0.6, 216.0, 216.0, 511.5, 319.5]
    chain.write_text(yaml.safe_dump(bad))
    with pytest.raises(CalibrationError, match=r"camchain.yaml: cam1: field 'intrinsics': ds needs 6 values"):
        rig_from_camchain(chain, default_rig(), names={"cam0": "camera_fl"})


@pytest.fixture(scope="module")
def ci_scene():
    world = build_world(PRESETS["ci"].route, np.random.default_rng(0))
    return world, make_scene(world), make_trajectory(world, SensorConfig(), rate_hz=10.0)


@pytest.mark.parametrize("lens", CAMERA_PRESETS)
def test_the_simulator_renders_every_lens_where_the_model_projects(ci_scene, lens):
    """Curb faces projected with the model land on the pixels the renderer labels curb."""
    world, scene, truth = ci_scene
    rig = default_rig(camera_model=lens)
    cam = rig.cameras["camera_fr"]
    renderer = FisheyeRenderer(scene, world, cam, rig.vehicle, RenderConfig(shadows=False))
    n = len(truth.times)
    views = [(T, renderer.render(T, np.random.default_rng(0))[1] == CURB) for T in truth.T_world_base[n // 5 :: n // 5]]
    T_wb, curb = max(views, key=lambda v: v[1].sum())  # the view with the most curb
    assert curb.sum() > 300, lens
    tris = world.vertices[world.faces[world.face_class == CURB]]
    centroids = tris.mean(axis=1)
    T_wc = T_wb @ cam.T_base_sensor
    p_cam = (centroids - T_wc[:3, 3]) @ T_wc[:3, :3]
    near = np.linalg.norm(p_cam, axis=1) < 12.0
    uv, ok = cam.model.project(p_cam[near])
    iu, iv = np.floor(uv[ok] + 0.5).astype(int).T
    near_curb = binary_dilation(curb, iterations=2)
    assert ok.sum() > 20 and near_curb[iv, iu].mean() > 0.7, (lens, ok.sum(), near_curb[iv, iu].mean())
