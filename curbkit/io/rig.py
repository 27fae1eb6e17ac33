"""The sensor rig: sensors, their extrinsics ``T_base_sensor`` and intrinsics, and its YAML file.

The calibration file has one entry per sensor under ``sensors:``.  Cameras are Kalibr camchain
entries (``camera_model``, ``distortion_model``, ``intrinsics``, ``distortion_coeffs``,
``resolution``: every model of :mod:`curbkit.camera`, e.g. ``pinhole``/``equidistant`` =
Kannala-Brandt, ``pinhole``/``radtan``, ``omni``/``radtan``, ``ds``, ``eucm``), with the
extrinsic given as ``T_base_sensor`` (maps points in the sensor frame to the base frame)
instead of Kalibr's ``T_cam_imu``, and an optional ``fov_deg`` that caps a Kannala-Brandt
lens' field of view.  Lidars carry their
beam model.  Loading is strict: an unknown key (a typo), a missing key, a wrong shape or a
matrix that is not a rigid transform raises :class:`CalibrationError` naming the file, the
sensor and the field.  See ``data/README.md`` for the full schema.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from curbkit.camera import (
    CameraModel,
    CameraModelError,
    DoubleSphere,
    ExtendedUnified,
    KannalaBrandt,
    Mei,
    PinholeRadtan,
    from_kalibr,
)
from curbkit.errors import CurbkitError
from curbkit.geometry.transforms import is_rotation, make_T, rpy_to_matrix
from curbkit.io.files import read_yaml

__all__ = [
    "CalibrationError",
    "BeamModel",
    "CameraSensor",
    "LidarSensor",
    "GnssSensor",
    "Vehicle",
    "Rig",
    "VLP32C_VERTICAL_ANGLES_DEG",
    "default_rig",
    "camera_preset",
    "CAMERA_PRESETS",
    "perturb_extrinsics",
]


class CalibrationError(CurbkitError, ValueError):
    """A rig file that cannot be used; the message names file, sensor and field."""


# Velodyne VLP-32C laser elevation angles (degrees, from the sensor manual), non-uniform and
# densest around the horizon.
VLP32C_VERTICAL_ANGLES_DEG: tuple[float, ...] = (
    -25.0, -15.639, -11.31, -8.843, -7.254, -6.148, -5.333, -4.667, -4.0, -3.667, -3.333,
    -3.0, -2.667, -2.333, -2.0, -1.667, -1.333, -1.0, -0.667, -0.333, 0.0, 0.333, 0.667,
    1.0, 1.333, 1.667, 2.333, 3.333, 4.667, 7.0, 10.333, 15.0,
)  # fmt: skip


# Velodyne HDL-64E (S2/S3): two blocks of 32 lasers, the upper from +2.0 to -8.33 degrees (about
# 1/3 degree apart), the lower from -8.83 to -24.33 degrees (1/2 degree apart), per its manual.
HDL64E_VERTICAL_ANGLES_DEG: tuple[float, ...] = tuple(
    round(float(a), 3) for a in (*np.linspace(2.0, -8.33, 32), *np.linspace(-8.83, -24.33, 32))
)
# Ouster OS1-128 (uniform beam spacing): 128 beams over the 45 degree vertical field of view.
OS1_128_VERTICAL_ANGLES_DEG: tuple[float, ...] = tuple(round(float(a), 4) for a in np.linspace(-22.5, 22.5, 128))


@dataclass(frozen=True)
class BeamModel:
    """A spinning lidar: one column of lasers fired ``columns`` times per revolution."""

    name: str
    vertical_angles_deg: tuple[float, ...]
    columns: int = 1024
    rate_hz: float = 10.0
    min_range: float = 1.0
    max_range: float = 100.0
    range_noise_std: float = 0.03
    dropout_prob: float = 0.02

    @property
    def channels(self) -> int:
        return len(self.vertical_angles_deg)

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class CameraSensor:
    name: str
    topic: str
    T_base_sensor: np.ndarray
    model: CameraModel
    rate_hz: float = 2.0


@dataclass(frozen=True)
class LidarSensor:
    """A lidar; ``beam`` (its laser angles, for the simulator and for reference) is optional for a
    real recording, whose sweeps carry their rings: then ``rate_hz`` gives the revolution rate."""

    name: str
    topic: str
    T_base_sensor: np.ndarray
    beam: BeamModel | None = None
    rate_hz: float = 10.0

    @property
    def period(self) -> float:
        """Seconds per revolution."""
        return self.beam.period if self.beam is not None else 1.0 / self.rate_hz


@dataclass(frozen=True)
class GnssSensor:
    """The GNSS/INS.  Its odometry topic reports ``T_world_base`` (the INS is configured to
    output the base frame); ``T_base_sensor`` is where the antenna sits, for reference."""

    name: str
    topic: str
    T_base_sensor: np.ndarray
    rate_hz: float = 100.0


@dataclass(frozen=True)
class Vehicle:
    """The vehicle body as a box in the base frame (rear-axle centre, x forward)."""

    length: float = 12.0
    width: float = 2.55
    height: float = 3.2
    rear_overhang: float = 3.3  # rear end of the body behind the rear axle

    @property
    def box_min(self) -> np.ndarray:
        return np.array([-self.rear_overhang, -self.width / 2, 0.3])

    @property
    def box_max(self) -> np.ndarray:
        return np.array([self.length - self.rear_overhang, self.width / 2, self.height])


@dataclass(frozen=True)
class Rig:
    cameras: dict[str, CameraSensor]
    lidars: dict[str, LidarSensor]
    gnss: GnssSensor
    vehicle: Vehicle = field(default_factory=Vehicle)
    base_frame: str = "base_link"

    def sensor(self, name: str) -> CameraSensor | LidarSensor | GnssSensor:
        for group in (self.cameras, self.lidars, {self.gnss.name: self.gnss}):
            if name in group:
                return group[name]
        raise KeyError(f"rig has no sensor {name!r}; sensors: {sorted(self.sensor_names)}")

    @property
    def sensor_names(self) -> list[str]:
        return [*self.cameras, *self.lidars, self.gnss.name]

    # ----------------------------------------------------------------- YAML
    def to_dict(self) -> dict[str, Any]:
        sensors: dict[str, Any] = {}
        for cam in self.cameras.values():
            lens = getattr(cam.model, "lens_fov_deg", None)
            sensors[cam.name] = {
                "type": "camera",
                "rostopic": cam.topic,
                **cam.model.kalibr(),
                **({"fov_deg": lens} if lens is not None else {}),
                "rate_hz": cam.rate_hz,
                "T_base_sensor": _T_to_list(cam.T_base_sensor),
            }
        for lid in self.lidars.values():
            b = lid.beam
            sensors[lid.name] = {
                "type": "lidar",
                "rostopic": lid.topic,
                "T_base_sensor": _T_to_list(lid.T_base_sensor),
            }
            if b is None:
                sensors[lid.name]["rate_hz"] = lid.rate_hz
            else:
                sensors[lid.name]["beam_model"] = {
                    "name": b.name,
                    "vertical_angles_deg": list(b.vertical_angles_deg),
                    "columns": b.columns,
                    "rate_hz": b.rate_hz,
                    "min_range": b.min_range,
                    "max_range": b.max_range,
                    "range_noise_std": b.range_noise_std,
                    "dropout_prob": b.dropout_prob,
                }
        g = self.gnss
        sensors[g.name] = {
            "type": "gnss",
            "rostopic": g.topic,
            "rate_hz": g.rate_hz,
            "T_base_sensor": _T_to_list(g.T_base_sensor),
        }
        v = self.vehicle
        return {
            "base_frame": self.base_frame,
            "vehicle": {"length": v.length, "width": v.width, "height": v.height, "rear_overhang": v.rear_overhang},
            "sensors": sensors,
        }

    def save(self, path: str | Path) -> None:
        path = Path(path)
        text = (
            "# curbkit rig calibration (see data/README.md). "
            "T_base_sensor maps sensor-frame points to the base frame.\n"
        )
        text += yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None, width=120)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(text)
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path) -> Rig:
        path = Path(path)
        return cls.from_dict(read_yaml(path, CalibrationError, "rig file"), source=str(path))

    @classmethod
    def from_dict(cls, data: Any, source: str = "<rig>") -> Rig:
        p = _Parser(source)
        top = p.mapping(data, "", "the rig file")
        p.keys(top, "", required={"sensors"}, optional={"base_frame", "vehicle"})
        vehicle = Vehicle()
        if "vehicle" in top:
            vd = p.mapping(top["vehicle"], "", "vehicle")
            p.keys(vd, "", required=set(), optional={"length", "width", "height", "rear_overhang"}, where="vehicle")
            vehicle = Vehicle(**{k: p.positive(vd[k], "", f"vehicle.{k}") for k in vd})
        sensors = p.mapping(top["sensors"], "", "sensors")
        cameras: dict[str, CameraSensor] = {}
        lidars: dict[str, LidarSensor] = {}
        gnss: list[GnssSensor] = []
        for name, sd in sensors.items():
            sd = p.mapping(sd, name, "sensor entry")
            kind = sd.get("type")
            if kind == "camera":
                cameras[name] = p.camera(name, sd)
            elif kind == "lidar":
                lidars[name] = p.lidar(name, sd)
            elif kind == "gnss":
                gnss.append(p.gnss(name, sd))
            else:
                raise CalibrationError(
                    f"{source}: sensor '{name}': field 'type': expected one of camera, lidar, gnss, got {kind!r}"
                )
        if len(gnss) != 1:
            raise CalibrationError(f"{source}: expected exactly one sensor of type gnss, found {len(gnss)}")
        if not lidars:  # a rig without cameras maps with the lidar curb detector (semantics 'lidar')
            raise CalibrationError(f"{source}: a rig needs at least one lidar")
        return cls(
            cameras=cameras,
            lidars=lidars,
            gnss=gnss[0],
            vehicle=vehicle,
            base_frame=str(top.get("base_frame", "base_link")),
        )


def _T_to_list(T: np.ndarray) -> list[list[float]]:
    return [[round(float(x), 12) for x in row] for row in np.asarray(T)]


_CAMERA_KEYS = {
    "type",
    "rostopic",
    "camera_model",
    "intrinsics",
    "resolution",
    "T_base_sensor",
}
_CAMERA_OPTIONAL = {"distortion_model", "distortion_coeffs", "fov_deg", "rate_hz"}
# Plausibility limits of a rig (RigReader.plausible_camera, .mounted): generous, to catch unit and
# copy-paste mistakes, not to judge a calibration.
FOCAL_PER_WIDTH = (0.05, 50.0)  # focal lengths in pixels, as multiples of the image width
MIN_FOV_DEG = 1.0  # the smallest field of view a camera may have in its image
MAX_MOUNT_M = 20.0  # how far a sensor may sit from the base frame origin

_LIDAR_KEYS = {"type", "rostopic", "T_base_sensor"}
_LIDAR_OPTIONAL = {"beam_model", "rate_hz"}
_BEAM_KEYS = {"vertical_angles_deg", "columns", "rate_hz", "min_range", "max_range"}
_BEAM_OPTIONAL = {"name", "range_noise_std", "dropout_prob"}
_GNSS_KEYS = {"type", "rostopic", "T_base_sensor"}
_GNSS_OPTIONAL = {"rate_hz"}


class _Parser:
    """Strict field-by-field validation that names file, sensor and field in every error."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, sensor: str, fld: str, expected: str, got: Any) -> None:
        who = f"sensor '{sensor}': " if sensor else ""
        raise CalibrationError(f"{self.source}: {who}field '{fld}': expected {expected}, got {got!r}")

    def mapping(self, value: Any, sensor: str, fld: str) -> dict:
        if not isinstance(value, dict):
            self.fail(sensor, fld, "a mapping", value)
        return value

    def keys(self, d: dict, sensor: str, required: set, optional: set, where: str = "") -> None:
        prefix = f"{where}." if where else ""
        known = required | optional
        for k in d:
            if k not in known:
                close = difflib.get_close_matches(str(k), sorted(known), n=1)
                hint = f" (did you mean '{prefix}{close[0]}'?)" if close else ""
                who = f"sensor '{sensor}': " if sensor else ""
                raise CalibrationError(f"{self.source}: {who}unknown field '{prefix}{k}'{hint}")
        for k in sorted(required - set(d)):
            who = f"sensor '{sensor}': " if sensor else ""
            raise CalibrationError(f"{self.source}: {who}missing field '{prefix}{k}'")

    def floats(self, value: Any, sensor: str, fld: str, n: int | None = None) -> tuple[float, ...]:
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            self.fail(sensor, fld, f"a list of {n or 'some'} numbers", value)
        if arr.ndim != 1 or (n is not None and len(arr) != n) or not np.all(np.isfinite(arr)):
            self.fail(sensor, fld, f"a list of {n or 'some'} finite numbers", value)
        return tuple(float(x) for x in arr)

    def positive(self, value: Any, sensor: str, fld: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
            self.fail(sensor, fld, "a positive number", value)
        return float(value)

    def non_negative(self, value: Any, sensor: str, fld: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value < 0:
            self.fail(sensor, fld, "a number >= 0", value)
        return float(value)

    def unit(self, value: Any, sensor: str, fld: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
            self.fail(sensor, fld, "a number in [0, 1]", value)
        return float(value)

    def string(self, value: Any, sensor: str, fld: str) -> str:
        if not isinstance(value, str) or not value:
            self.fail(sensor, fld, "a non-empty string", value)
        return value

    def transform(self, value: Any, sensor: str, fld: str = "T_base_sensor") -> np.ndarray:
        try:
            T = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            self.fail(sensor, fld, "a 4x4 matrix (list of 4 rows of 4 numbers)", value)
        if T.shape != (4, 4):
            self.fail(sensor, fld, "a 4x4 matrix (list of 4 rows of 4 numbers)", f"shape {T.shape}")
        if not np.all(np.isfinite(T)):
            self.fail(sensor, fld, "finite numbers", "non-finite entries")
        if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
            self.fail(sensor, fld, "last row [0, 0, 0, 1]", T[3].tolist())
        if not is_rotation(T[:3, :3], tol=1e-6):
            det = float(np.linalg.det(T[:3, :3]))
            err = float(np.abs(T[:3, :3].T @ T[:3, :3] - np.eye(3)).max())
            self.fail(
                sensor,
                fld,
                "a rotation in the upper-left 3x3 (orthonormal, det +1)",
                f"det={det:.6f}, max|R^T R - I|={err:.2e}",
            )
        return T

    def plausible_camera(self, name: str, m) -> None:
        """A calibration that parses but cannot be a real camera's: the principal point outside the
        image, focal lengths far from the resolution's (``FOCAL_PER_WIDTH``) or from each other, or
        no valid ray in the image (``MIN_FOV_DEG``)."""
        if not (0 <= m.cu <= m.width and 0 <= m.cv <= m.height):
            self.fail(name, "intrinsics", f"a principal point inside the {m.width}x{m.height} image", (m.cu, m.cv))
        lo, hi = FOCAL_PER_WIDTH
        if not (lo * m.width <= m.fu <= hi * m.width and lo * m.height <= m.fv <= hi * m.width):
            self.fail(
                name,
                "intrinsics",
                f"focal lengths between {lo:g} and {hi:g} times the image width {m.width} px",
                (m.fu, m.fv),
            )
        if not 0.5 <= m.fu / m.fv <= 2.0:
            self.fail(name, "intrinsics", "fu / fv between 0.5 and 2 (pixels about square)", (m.fu, m.fv))
        fov = m.fov_deg
        if not np.isfinite(fov) or fov < MIN_FOV_DEG:
            self.fail(
                name, "intrinsics", f"a model whose valid field of view in the image is >= {MIN_FOV_DEG} deg", fov
            )

    def mounted(self, T: np.ndarray, name: str) -> np.ndarray:
        """``T`` if the sensor sits within ``MAX_MOUNT_M`` of the base frame's origin (else a rig in
        millimetres, or a world pose pasted as an extrinsic)."""
        d = float(np.linalg.norm(T[:3, 3]))
        if d > MAX_MOUNT_M:
            self.fail(
                name, "T_base_sensor", f"a sensor within {MAX_MOUNT_M:g} m of the base frame (metres)", f"{d:.1f} m"
            )
        return T

    def camera(self, name: str, d: dict) -> CameraSensor:
        self.keys(d, name, _CAMERA_KEYS, _CAMERA_OPTIONAL)
        fov = self.positive(d["fov_deg"], name, "fov_deg") if "fov_deg" in d else None
        try:
            model = from_kalibr(d, where=f"{self.source}: sensor '{name}'", lens_fov_deg=fov)
        except CameraModelError as e:
            raise CalibrationError(str(e)) from None
        self.plausible_camera(name, model)
        return CameraSensor(
            name=name,
            topic=self.string(d["rostopic"], name, "rostopic"),
            T_base_sensor=self.mounted(self.transform(d["T_base_sensor"], name), name),
            model=model,
            rate_hz=self.positive(d.get("rate_hz", 2.0), name, "rate_hz"),
        )

    def lidar(self, name: str, d: dict) -> LidarSensor:
        self.keys(d, name, _LIDAR_KEYS, _LIDAR_OPTIONAL)
        common = dict(name=name, topic=self.string(d["rostopic"], name, "rostopic"))
        common["T_base_sensor"] = self.mounted(self.transform(d["T_base_sensor"], name), name)
        if "beam_model" not in d:  # a real lidar: its sweeps carry the rings; only the rate is needed
            return LidarSensor(**common, rate_hz=self.positive(d.get("rate_hz", 10.0), name, "rate_hz"))
        if "rate_hz" in d:
            self.fail(
                name, "rate_hz", "no top-level rate_hz beside beam_model (beam_model.rate_hz is the rate)", d["rate_hz"]
            )
        b = self.mapping(d["beam_model"], name, "beam_model")
        self.keys(b, name, _BEAM_KEYS, _BEAM_OPTIONAL, where="beam_model")
        angles = self.floats(b["vertical_angles_deg"], name, "beam_model.vertical_angles_deg")
        if not 1 <= len(angles) <= 256 or any(abs(a) >= 90 for a in angles):
            self.fail(name, "beam_model.vertical_angles_deg", "1 to 256 angles within (-90, 90) degrees", angles)
        cols = b["columns"]
        if isinstance(cols, bool) or not isinstance(cols, int) or cols < 8:
            self.fail(name, "beam_model.columns", "an integer >= 8", cols)
        beam = BeamModel(
            name=str(b.get("name", "lidar")),
            vertical_angles_deg=angles,
            columns=cols,
            rate_hz=self.positive(b["rate_hz"], name, "beam_model.rate_hz"),
            min_range=self.positive(b["min_range"], name, "beam_model.min_range"),
            max_range=self.positive(b["max_range"], name, "beam_model.max_range"),
            range_noise_std=self.non_negative(b.get("range_noise_std", 0.0), name, "beam_model.range_noise_std"),
            dropout_prob=self.unit(b.get("dropout_prob", 0.0), name, "beam_model.dropout_prob"),
        )
        if beam.max_range <= beam.min_range:
            self.fail(name, "beam_model.max_range", f"more than min_range={beam.min_range}", beam.max_range)
        return LidarSensor(**common, beam=beam, rate_hz=beam.rate_hz)

    def gnss(self, name: str, d: dict) -> GnssSensor:
        self.keys(d, name, _GNSS_KEYS, _GNSS_OPTIONAL)
        return GnssSensor(
            name=name,
            topic=self.string(d["rostopic"], name, "rostopic"),
            T_base_sensor=self.mounted(self.transform(d["T_base_sensor"], name), name),
            rate_hz=self.positive(d.get("rate_hz", 100.0), name, "rate_hz"),
        )


# --------------------------------------------------------------------------- default rig

# OpenCV camera axes (x right, y down, z forward) expressed in the base frame for a camera
# looking straight ahead: z_cam = x_base, x_cam = -y_base, y_cam = -z_base.
_R_BASE_CAM_FORWARD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera_extrinsic(position, yaw_deg: float, pitch_down_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """``T_base_cam`` of a camera at ``position`` turned by yaw (left positive) and pitched down."""
    R = rpy_to_matrix(0.0, np.radians(pitch_down_deg), np.radians(yaw_deg)) @ _R_BASE_CAM_FORWARD
    R = R @ rpy_to_matrix(0.0, 0.0, np.radians(roll_deg))  # roll about the optical axis
    return make_T(R, position)


#: name -> (vertical angles, range noise 1 sigma (m), max range (m)) of the built-in rig's lidars
LIDAR_MODELS: dict[str, tuple[tuple[float, ...], float, float]] = {
    "VLP-32C": (VLP32C_VERTICAL_ANGLES_DEG, 0.03, 100.0),
    "HDL-64E": (HDL64E_VERTICAL_ANGLES_DEG, 0.02, 120.0),
    "OS1-128": (OS1_128_VERTICAL_ANGLES_DEG, 0.02, 120.0),
}


def lidar_beam(model: str = "VLP-32C", columns: int = 1024) -> BeamModel:
    """A spinning lidar of the built-in rig by name (:data:`LIDAR_MODELS`): its real vertical angles,
    ``columns`` firings per turn, its range noise (1 sigma, from the data sheets: VLP-32C 3 cm,
    HDL-64E 2 cm, OS1-128 2 cm)."""
    if model not in LIDAR_MODELS:
        raise CalibrationError(f"lidar model {model!r}: expected one of {sorted(LIDAR_MODELS)}")
    angles, noise, max_range = LIDAR_MODELS[model]
    return BeamModel(
        name=model, vertical_angles_deg=angles, columns=columns, range_noise_std=noise, max_range=max_range
    )


def lidar_extrinsic(position, roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    return make_T(rpy_to_matrix(*np.radians([roll_deg, pitch_deg, yaw_deg])), position)


def _focal_for(model_of_f, theta: float, radius_px: float) -> float:
    """The focal length at which ``model_of_f(f)`` images the angle ``theta`` at ``radius_px`` from the centre."""
    ray = np.array([[np.sin(theta), 0.0, np.cos(theta)]])
    unit = model_of_f(1.0)
    uv, _ = unit.project(ray, check_bounds=False)
    return float(radius_px / (uv[0, 0] - unit.cu))


def camera_preset(name: str = "pinhole-equi", width: int = 1024, height: int = 640) -> CameraModel:
    """A lens of the built-in rig by Kalibr name (:data:`CAMERA_PRESETS`), all with the image centre at
    the principal point. The fisheyes (``pinhole-equi``, ``omni-radtan``, ``ds``, ``eucm``) image 95
    degrees off axis at 0.83 of the half width (the 190-degree circle of the built-in lens); the
    ``pinhole-radtan`` lens sees 120 degrees across the width, with mild barrel distortion."""
    cu, cv = (width - 1) / 2.0, (height - 1) / 2.0
    rim, wide = np.radians(95.0), 0.83 * width / 2.0
    if name == "pinhole-equi":
        k = (0.05, -0.01, 0.002, -0.0005)
        f = 310.0 * width / 1024.0
        return KannalaBrandt(f, f, cu, cv, k, width, height, 190.0)
    if name == "pinhole-radtan":
        f = (width / 2.0) / np.tan(np.radians(60.0)) * 1.08  # the barrel distortion pulls the edge in by ~8 %
        return PinholeRadtan(f, f, cu, cv, (-0.12, 0.02, 0.0005, -0.0003), width, height)
    if name == "omni-radtan":
        d = (-0.05, 0.008, 0.0003, -0.0002)
        f = _focal_for(lambda f: Mei(1.1, f, f, cu, cv, d, width, height), rim, wide)
        return Mei(1.1, f, f, cu, cv, d, width, height)
    if name == "ds":
        f = _focal_for(lambda f: DoubleSphere(-0.2, 0.6, f, f, cu, cv, width, height), rim, wide)
        return DoubleSphere(-0.2, 0.6, f, f, cu, cv, width, height)
    if name == "eucm":
        f = _focal_for(lambda f: ExtendedUnified(0.62, 1.05, f, f, cu, cv, width, height), rim, wide)
        return ExtendedUnified(0.62, 1.05, f, f, cu, cv, width, height)
    raise CalibrationError(f"camera model {name!r}: expected one of {list(CAMERA_PRESETS)}")


#: the built-in rig's lenses by Kalibr name (:func:`camera_preset`)
CAMERA_PRESETS: tuple[str, ...] = ("pinhole-equi", "pinhole-radtan", "omni-radtan", "ds", "eucm")


def default_rig(
    lidar_columns: int = 1024,
    camera_rate_hz: float = 2.0,
    lidar_model: str = "VLP-32C",
    camera_model: str = "pinhole-equi",
) -> Rig:
    """A 12 m bus with two front-corner lidars (VLP-32C, tilted outward) and two front fisheyes.

    The rear axle (base origin, on the ground) is 3.3 m ahead of the rear end, so the front
    face is at x = 8.7 m.  Lidars sit on brackets at the front corners, x = 8.8 m,
    y = +-1.35 m, 2.6 m high, just outside the body, rolled 20 degrees outward so their scan
    dips towards the curb beside the bus.  The fisheyes (190 degrees, 1024x640) sit on the
    front face (6 cm ahead of it) at 2.3 m and look 40 degrees outward and 25 degrees down.
    ``camera_model`` swaps the lens for another model of :func:`camera_preset`.
    """
    lens = camera_preset(camera_model)
    cams = {}
    for name, side in (("camera_fl", 1.0), ("camera_fr", -1.0)):
        cams[name] = CameraSensor(
            name=name,
            topic=f"/{name}/image/compressed",
            T_base_sensor=camera_extrinsic((8.76, side * 1.1, 2.3), yaw_deg=side * 40.0, pitch_down_deg=25.0),
            model=lens,
            rate_hz=camera_rate_hz,
        )
    beam = lidar_beam(lidar_model, lidar_columns)
    lidars = {}
    for name, side in (("lidar_fl", 1.0), ("lidar_fr", -1.0)):
        lidars[name] = LidarSensor(
            name=name,
            topic=f"/{name}/points",
            T_base_sensor=lidar_extrinsic(
                (8.8, side * 1.35, 2.6), roll_deg=-side * 20.0, pitch_deg=5.0, yaw_deg=side * 45.0
            ),
            beam=beam,
            rate_hz=beam.rate_hz,
        )
    gnss = GnssSensor(name="gnss", topic="/gnss/odometry", T_base_sensor=make_T(t=(4.0, 0.0, 3.25)))
    return Rig(cameras=cams, lidars=lidars, gnss=gnss)


def perturb_extrinsics(rig: Rig, rot_std_deg: float, trans_std_m: float, rng: np.random.Generator) -> Rig:
    """A copy of ``rig`` whose camera and lidar extrinsics carry random errors.

    The simulator renders with the perturbed ("true") rig and writes the nominal one to
    disk, which is what a miscalibration looks like to the pipeline.
    """

    def jitter(T: np.ndarray) -> np.ndarray:
        dR = Rotation.from_rotvec(np.radians(rot_std_deg) * rng.standard_normal(3)).as_matrix()
        return make_T(dR @ T[:3, :3], T[:3, 3] + trans_std_m * rng.standard_normal(3))

    cams = {k: replace(c, T_base_sensor=jitter(c.T_base_sensor)) for k, c in rig.cameras.items()}
    lids = {k: replace(s, T_base_sensor=jitter(s.T_base_sensor)) for k, s in rig.lidars.items()}
    return replace(rig, cameras=cams, lidars=lids)
