"""The built-in drive's configuration: route, sensors, error sources, rendering, named presets.

``load_drive_config(preset, overrides)`` resolves a preset (``ci``, ``default``) and applies a
nested dict or a YAML file of overrides (:func:`curbkit.config.apply_overrides`: an unknown key
anywhere is an error, with a suggestion).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from curbkit.config import ConfigError, apply_overrides, load_overrides
from curbkit.sim.style import STYLES

__all__ = [
    "RouteConfig",
    "SensorConfig",
    "ErrorConfig",
    "RenderConfig",
    "PassConfig",
    "DriveConfig",
    "PRESETS",
    "load_drive_config",
]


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
    lidar_model: str = "VLP-32C"  # VLP-32C | HDL-64E | OS1-128 (curbkit.io.rig.LIDAR_MODELS: real vertical angles)
    camera_model: str = "pinhole-equi"  # any of curbkit.io.rig.CAMERA_PRESETS (Kalibr names)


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
    jpeg_quality: int = 92  # unless the style sets one
    noise_std: float = 2.0  # sensor noise, in 8-bit grey levels, unless the style sets one
    style: str = "default"  # the look (curbkit.sim.style.STYLES), apart from the geometry
    style_seed: int = 0  # which look of that style (the same pair, the same look)

    def __post_init__(self) -> None:
        if self.style not in STYLES:
            raise ConfigError(f"field 'render.style': '{self.style}' is not a style; expected one of {sorted(STYLES)}")
        if self.style_seed < 0:
            raise ConfigError(f"field 'render.style_seed': expected an integer >= 0, got {self.style_seed}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"field 'render.jpeg_quality': expected 1..100, got {self.jpeg_quality}")


@dataclass(frozen=True)
class PassConfig:
    """Which stretch of the world's route the bus drives, and which way: one drive of a city
    (:mod:`curbkit.sim.city`).  The defaults drive the whole route forward, as a lone drive does."""

    start_m: float = 0.0  # where the pass starts, in metres along the route after its lead-in
    length_m: float = 0.0  # how far it drives (0: to the route's end)
    reverse: bool = False  # drive the other way, in the lanes of the other direction
    realisation: int = 0  # which draw of the errors and sensor noise (0: the seed's own; a city's drives differ)

    def __post_init__(self) -> None:
        for name in ("start_m", "length_m", "realisation"):
            if getattr(self, name) < 0:
                raise ConfigError(f"field 'drive_pass.{name}': expected a value >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class DriveConfig:
    preset: str = "default"
    seed: int = 0
    route: RouteConfig = field(default_factory=RouteConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    errors: ErrorConfig = field(default_factory=ErrorConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    drive_pass: PassConfig = field(default_factory=PassConfig)
    utm_zone: int = 33  # 33N, near Södertälje
    origin_lat_lon: tuple[float, float] = (59.1955, 17.6253)  # where the route starts


def _ci() -> DriveConfig:
    return DriveConfig(
        preset="ci",
        route=RouteConfig(
            length_m=115.0,
            n_intersections=1,
            straight_length_m=(50.0, 60.0),
            curve_radius_m=(25.0, 35.0),
            multilane_fraction=0.0,
            parking_fraction=1.0,
            driveway_spacing_m=30.0,
            side_street_length_m=35.0,
            lead_in_m=20.0,
        ),
        sensors=SensorConfig(speed_mps=10.0, lateral_accel_mps2=2.0),
    )


PRESETS: dict[str, DriveConfig] = {"default": DriveConfig(), "ci": _ci()}


def load_drive_config(
    preset: str = "default", overrides: dict | str | Path | None = None, seed: int | None = None
) -> DriveConfig:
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
