"""Typed configuration: one dataclass per concern, named presets, strict YAML overrides.

``load_drive_config(preset, overrides)`` resolves a preset and applies a nested dict or a
YAML file of overrides.  An unknown key anywhere is an error (with a suggestion), never
ignored; the resolved config is written next to every output (``to_dict``).
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "ConfigError",
    "RouteConfig",
    "SensorConfig",
    "ErrorConfig",
    "RenderConfig",
    "DriveConfig",
    "AssociationConfig",
    "PRESETS",
    "load_drive_config",
    "to_dict",
    "apply_overrides",
    "read_overrides",
]


class ConfigError(ValueError):
    pass


@dataclass(frozen=True)
class RouteConfig:
    """The procedural urban route (lengths in metres)."""

    length_m: float = 1500.0  # target length of the driven route
    n_intersections: int = 3  # crossings with side streets, each with a curbed splitter island
    curve_radius_m: tuple[float, float] = (15.0, 100.0)
    straight_length_m: tuple[float, float] = (60.0, 160.0)
    lane_width_m: float = 3.25
    multilane_fraction: float = 0.35  # fraction of straights with two lanes per direction
    parking_fraction: float = 0.5  # fraction of straights with a parking lane (parked cars hide curbs)
    curb_height_m: tuple[float, float] = (0.10, 0.18)
    lowered_curb_height_m: float = 0.02
    driveway_spacing_m: float = 45.0  # mean spacing of driveways (lowered curbs) along each side
    sidewalk_width_m: tuple[float, float] = (2.2, 4.0)
    corner_radius_m: float = 8.0  # radius of the curb arc at intersection corners
    side_street_length_m: float = 45.0
    terrain_amplitude_m: float = 1.5  # gentle hills: grades of a few percent
    lead_in_m: float = 25.0  # road before the start and after the end of the drive


@dataclass(frozen=True)
class SensorConfig:
    lidar_columns: int = 1024  # firings per revolution (0.35 degrees; a VLP-32C can do 0.2 at 10 Hz)
    camera_rate_hz: float = 2.0
    speed_mps: float = 8.3  # cruise speed (30 km/h)
    lateral_accel_mps2: float = 1.5  # slows the bus down in curves


@dataclass(frozen=True)
class ErrorConfig:
    """Error sources: what the recording contains versus what really happened."""

    extrinsic_rot_deg: float = 0.1  # std of the true-vs-nominal extrinsic rotation, per axis
    extrinsic_trans_m: float = 0.01  # std of the true-vs-nominal extrinsic translation, per axis
    camera_time_offset_s: float = 0.0  # recorded camera stamp minus true capture time
    gnss_pos_std_m: float = 0.02  # RTK-fixed horizontal position noise (vertical is 1.5x)
    gnss_rot_std_deg: float = 0.05  # attitude noise (yaw; roll/pitch are half)
    gnss_corr_time_s: float = 2.0  # Gauss-Markov correlation time of the GNSS/INS error


@dataclass(frozen=True)
class RenderConfig:
    shadows: bool = True  # cast a shadow ray per pixel towards the sun
    jpeg_quality: int = 92
    noise_std: float = 2.0  # sensor noise, in 8-bit grey levels


@dataclass(frozen=True)
class DriveConfig:
    preset: str = "default"
    seed: int = 0
    route: RouteConfig = field(default_factory=RouteConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    errors: ErrorConfig = field(default_factory=ErrorConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    utm_zone: int = 33  # 33N, near Södertälje
    origin_lat_lon: tuple[float, float] = (59.1955, 17.6253)  # where the route starts


@dataclass(frozen=True)
class AssociationConfig:
    """Projection and semantic association (issue 3).  Defaults measured on the ci drive
    (notebook 02): 3 px is the paper's radius; beyond ~12 m a 3 px band on a fisheye covers
    decimetres of road at grazing angles, so farther points are left to later frames; the
    sweeps of one camera period around each trigger (each sweep serves its two nearest
    frames, motion-corrected to each) fill in what a single sweep's rings miss."""

    semantics: str = "oracle"  # oracle | degraded | model
    model_checkpoint: str = "data/models/segmenter.pt"  # semantics 'model'; relative to the project root
    radius_px: float = 3.0
    max_range_m: float = 12.0  # from the camera; 0 disables the limit
    sweep_window_s: float = -1.0  # sweeps whose mid-time is within this of the trigger; < 0: one camera period
    zbuffer: bool = True
    zbuffer_window_px: int = 2
    zbuffer_margin_m: float = 0.3
    zbuffer_rel: float = 0.05
    degraded_k_px: int = 2  # semantics 'degraded': curb boundary shift (px, > 0 dilates)
    degraded_fp_blobs: float = 2.0  # semantics 'degraded': false-positive curb blobs per image
    seed: int = 0
    chunk_frames: int = 20  # frames per resumable part



@dataclass(frozen=True)
class ClusterConfig:
    """Clustering and frame-to-frame curb association (issue 5, ``curbkit.clustering``).
    Defaults tuned on the default drive with oracle semantics (notebook 03)."""

    method: str = "dbscan"  # dbscan | optics | agglomerative | birch
    params: dict = field(default_factory=dict)  # the method's parameters, plus voxel_m / min_points
    merge_m: float = 2.0  # boundary point of one cluster within this of the other's points: one curb
    gap_m: float = 6.0  # ends facing each other across a gap up to this long: one curb (0 disables)
    lateral_m: float = 2.0  # ... when each end lies within this of the other's outward line
    rule: str = "ends"  # boundary points: ends (principal path) | paper (furthest from the centroid)
    split_height: bool = True  # split curbs into runs of high and lowered curb
    low_m: float = 0.06  # step height below which (and below 0.6x the curb around it) a curb is lowered
    min_curb_points: int = 60  # smaller curbs are noise


@dataclass(frozen=True)
class FilterConfig:
    """Outlier removal per curb (issue 6, ``curbkit.filters``)."""

    method: str = "delaunay"  # delaunay | ransac
    params: dict = field(default_factory=dict)  # keyword arguments of the filter function

def _ci() -> DriveConfig:
    return DriveConfig(
        preset="ci",
        route=RouteConfig(length_m=115.0, n_intersections=1, straight_length_m=(50.0, 60.0),
                          curve_radius_m=(25.0, 35.0), multilane_fraction=0.0, parking_fraction=1.0,
                          driveway_spacing_m=30.0, side_street_length_m=35.0, lead_in_m=20.0),
        sensors=SensorConfig(speed_mps=10.0, lateral_accel_mps2=2.0),
    )


PRESETS: dict[str, DriveConfig] = {"default": DriveConfig(), "ci": _ci()}


def to_dict(cfg: Any) -> Any:
    if is_dataclass(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in fields(cfg)}
    if isinstance(cfg, tuple):
        return [to_dict(x) for x in cfg]
    return cfg


def apply_overrides(cfg: Any, overrides: dict, where: str = "") -> Any:
    """A copy of dataclass ``cfg`` with ``overrides`` (nested dict) applied; unknown keys raise."""
    if not isinstance(overrides, dict):
        raise ConfigError(f"config{where}: expected a mapping, got {overrides!r}")
    known = {f.name: f for f in fields(cfg)}
    changes = {}
    for key, value in overrides.items():
        if key not in known:
            close = difflib.get_close_matches(str(key), list(known), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(f"config: unknown key '{where.lstrip('.')}{'.' if where else ''}{key}'{hint}; "
                              f"known: {sorted(known)}")
        current = getattr(cfg, key)
        if is_dataclass(current):
            changes[key] = apply_overrides(current, value, f"{where}.{key}")
        else:
            changes[key] = _coerce(current, value, f"{where.lstrip('.')}{'.' if where else ''}{key}")
    return dataclasses.replace(cfg, **changes)


def _coerce(current: Any, value: Any, name: str) -> Any:
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"config: '{name}' expects true/false, got {value!r}")
        return value
    if isinstance(current, tuple):
        if not isinstance(value, (list, tuple)) or len(value) != len(current):
            raise ConfigError(f"config: '{name}' expects a list of {len(current)} values, got {value!r}")
        return tuple(_coerce(c, v, name) for c, v in zip(current, value))
    if isinstance(current, (int, float)) and not isinstance(current, bool):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config: '{name}' expects a number, got {value!r}")
        if isinstance(current, int) and not float(value).is_integer():
            raise ConfigError(f"config: '{name}' expects an integer, got {value!r}")
        return type(current)(value)
    if isinstance(current, str) and not isinstance(value, str):
        raise ConfigError(f"config: '{name}' expects a string, got {value!r}")
    return value


def read_overrides(path: str | Path) -> dict:
    """A YAML file of config overrides (empty file: none)."""
    path = Path(path)
    try:
        return yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as e:
        raise ConfigError(f"{path}: cannot read config overrides: {e}") from None


def load_overrides(cfg: Any, path: str | Path) -> Any:
    """``cfg`` with the overrides of the YAML file ``path`` applied; errors name the file."""
    try:
        return apply_overrides(cfg, read_overrides(path))
    except ConfigError as e:
        msg = str(e)
        raise ConfigError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None


def load_drive_config(preset: str = "default", overrides: dict | str | Path | None = None,
                      seed: int | None = None) -> DriveConfig:
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; presets: {sorted(PRESETS)}")
    cfg = PRESETS[preset]
    if isinstance(overrides, (str, Path)):
        cfg = load_overrides(cfg, overrides)
    elif overrides:
        cfg = apply_overrides(cfg, overrides)
    if seed is not None:
        cfg = dataclasses.replace(cfg, seed=int(seed))
    return cfg
