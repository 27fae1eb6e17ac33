"""Kalibr camchain YAML -> the cameras of a curbkit rig (``python -m curbkit kalibr``).

A camchain (``kalibr_calibrate_cameras`` writes ``camchain.yaml``, ``kalibr_calibrate_imu_camera``
``camchain-imucam.yaml``) has one entry per camera, ``cam0``, ``cam1``, ...: the intrinsics
(:func:`curbkit.camera.from_kalibr`), ``rostopic``, and extrinsics as ``T_cn_cnm1`` (camera n
from camera n-1: maps points in cam n-1's frame to cam n's) and/or ``T_cam_imu`` (the camera
from the IMU). A rig needs ``T_base_sensor`` for each camera, so one more transform anchors the
chain in the base frame:

- by default a camera the rig already has (matched by ``rostopic``, or named with
  ``names={"cam0": "camera_fl"}``) keeps its ``T_base_sensor``; every other camera follows
  through the ``T_cn_cnm1`` chain (or through ``T_cam_imu`` when both have it);
- with ``imu_is_base`` the IMU frame is the base frame and every camera needs ``T_cam_imu``.

Matched cameras take the camchain's model and extrinsics and keep their name and rate; cameras
the rig lacks are added under their camchain name. Errors name the file, the camera and the field.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from curbkit.camera import CameraModelError, from_kalibr
from curbkit.geometry.transforms import invert, is_rotation
from curbkit.io.files import read_yaml
from curbkit.io.rig import CalibrationError, CameraSensor, Rig

__all__ = ["read_camchain", "rig_from_camchain"]


def _transform(path: Path, cam: str, key: str, value) -> np.ndarray:
    try:
        T = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        T = np.zeros(0)
    if T.shape != (4, 4) or not np.isfinite(T).all() or not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
        raise CalibrationError(f"{path}: {cam}: field '{key}': expected a 4x4 rigid transform, got {value!r}")
    if not is_rotation(T[:3, :3], tol=1e-5):
        raise CalibrationError(f"{path}: {cam}: field '{key}': the upper-left 3x3 is not a rotation")
    return T


def read_camchain(path: str | Path) -> dict[str, dict]:
    """``{cam name: {"model", "topic", "T_cn_cnm1" or None, "T_cam_imu" or None}}`` in chain order."""
    path = Path(path)
    data = read_yaml(path, CalibrationError, "camchain file")
    if not isinstance(data, dict) or not data:
        raise CalibrationError(f"{path}: expected a mapping of cameras cam0, cam1, ..., got {type(data).__name__}")
    cams: dict[str, dict] = {}
    for name, e in data.items():
        if not isinstance(e, dict):
            raise CalibrationError(f"{path}: {name}: expected a camera entry (a mapping)")
        try:
            model = from_kalibr(e, where=f"{path}: {name}")
        except CameraModelError as err:
            raise CalibrationError(str(err)) from None
        cams[str(name)] = {
            "model": model,
            "topic": e.get("rostopic"),
            "T_cn_cnm1": _transform(path, name, "T_cn_cnm1", e["T_cn_cnm1"]) if "T_cn_cnm1" in e else None,
            "T_cam_imu": _transform(path, name, "T_cam_imu", e["T_cam_imu"]) if "T_cam_imu" in e else None,
        }
    return cams


def rig_from_camchain(
    path: str | Path, rig: Rig, names: dict[str, str] | None = None, imu_is_base: bool = False
) -> Rig:
    """``rig`` with its cameras replaced or extended by the camchain's (module docstring)."""
    path = Path(path)
    cams = read_camchain(path)
    order = list(cams)
    by_topic = {c.topic: n for n, c in rig.cameras.items()}
    names = dict(names or {})
    for key in names:
        if key not in cams:
            raise CalibrationError(f"{path}: --names names {key!r}, but the camchain has {order}")
    match = {k: names.get(k) or by_topic.get(c["topic"]) for k, c in cams.items()}
    T_base: dict[str, np.ndarray] = {}
    if imu_is_base:
        for k, c in cams.items():
            if c["T_cam_imu"] is None:
                raise CalibrationError(f"{path}: {k}: missing field 'T_cam_imu' (needed with the IMU as base frame)")
            T_base[k] = invert(c["T_cam_imu"])
    else:
        anchors = [k for k in order if match[k] in rig.cameras]
        if not anchors:
            listing = ", ".join(f"{n} {c.topic!r}" for n, c in rig.cameras.items()) or "none"
            raise CalibrationError(
                f"{path}: no camera matches a camera of the rig by rostopic (camchain: "
                + ", ".join(f"{k} {c['topic']!r}" for k, c in cams.items())
                + f"; rig: {listing}): name one with names={{'cam0': 'camera_fl'}} (--names cam0=camera_fl), "
                "or use the IMU as base frame"
            )
        a = anchors[0]
        T_base[a] = rig.cameras[match[a]].T_base_sensor
        # along the chain, both ways: T_base_cn = T_base_cnm1 @ inv(T_cn_cnm1)
        for i in range(order.index(a) + 1, len(order)):
            k, prev = order[i], order[i - 1]
            T = cams[k]["T_cn_cnm1"]
            if T is None and cams[k]["T_cam_imu"] is not None and cams[prev]["T_cam_imu"] is not None:
                T = cams[k]["T_cam_imu"] @ invert(cams[prev]["T_cam_imu"])
            if T is None:
                raise CalibrationError(f"{path}: {k}: missing field 'T_cn_cnm1' (its pose relative to {prev})")
            T_base[k] = T_base[prev] @ invert(T)
        for i in range(order.index(a) - 1, -1, -1):
            k, nxt = order[i], order[i + 1]
            T = cams[nxt]["T_cn_cnm1"]
            if T is None:
                raise CalibrationError(f"{path}: {nxt}: missing field 'T_cn_cnm1' (its pose relative to {k})")
            T_base[k] = T_base[nxt] @ T
    cameras = dict(rig.cameras)
    for k, c in cams.items():
        old = rig.cameras.get(match[k]) if match[k] else None
        if match[k] and old is None:
            raise CalibrationError(f"{path}: {k} is named {match[k]!r}, which is not a camera of the rig")
        if old is not None:
            cameras[old.name] = replace(old, model=c["model"], T_base_sensor=T_base[k], topic=c["topic"] or old.topic)
        else:
            if not c["topic"]:
                raise CalibrationError(f"{path}: {k}: missing field 'rostopic' (a new camera needs its topic)")
            rate = next(iter(rig.cameras.values())).rate_hz if rig.cameras else 10.0
            cameras[k] = CameraSensor(name=k, topic=c["topic"], T_base_sensor=T_base[k], model=c["model"], rate_hz=rate)
    return replace(rig, cameras=cameras)
