"""Appearance styles for the renderer, apart from the geometry: how a drive looks, not where it goes.

A segmenter trained on one procedural look learns that look (issue 16: curb IoU 0.718 on the
built-in drive, 0.001 on real street images).  A *style* is a named family of looks; a *style
seed* draws one :class:`Appearance` from it, independently of the drive's geometry seed, so the
same streets can be rendered in many looks and the same look over many streets.

What a style sets (each a range the seed draws from):

* materials: asphalt tone and wear (large darker / lighter patches, patched repairs), the
  curbstone (``concrete``, speckled ``granite``, ``painted`` in alternating stripes), the
  sidewalk's paving (tile size, joint darkness; ``0`` tiles: poured asphalt), lane-marking wear,
  a colour tint per class and the textures' contrast;
* light: sun azimuth and elevation (cast shadows of buildings, poles and trees come from the
  shadow rays), direct and ambient strength and colour (overcast: soft ambient and no shadows;
  dusk: a low, warm sun and a dim sky), wet roads (darker, and a Fresnel reflection of the sky);
* the camera: white balance, gamma, exposure, saturation, vignetting, Gaussian blur, noise and
  JPEG quality.

``default`` is the renderer's look before styles existed, bit for bit, whatever the seed.
:data:`HELD_OUT` is never used for training: the sim-to-real experiment tests on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from curbkit.classes import CLASS_ID

__all__ = ["Appearance", "DEFAULT_LOOK", "STYLES", "HELD_OUT", "TRAINING_STYLES", "appearance", "CURB_MATERIALS"]

CURB_MATERIALS = ("concrete", "granite", "painted")


def sun_vector(azimuth_rad: float, elevation_rad: float) -> np.ndarray:
    """The unit vector towards a sun at that azimuth (from +x, counter-clockwise) and elevation."""
    return np.array(
        [
            np.cos(elevation_rad) * np.cos(azimuth_rad),
            np.cos(elevation_rad) * np.sin(azimuth_rad),
            np.sin(elevation_rad),
        ]
    )


@dataclass(frozen=True)
class Appearance:
    """One drive's realised look (every number a value, not a range); the defaults are ``default``'s."""

    style: str = "default"
    seed: int = 0
    # materials
    tint: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # class name -> RGB gain on albedo
    texture_contrast: float = 1.0  # scales every texture's departure from 1
    asphalt_wear: float = 0.0  # strength of large-scale patches on the road (0: none)
    curb_material: str = "concrete"
    paint: tuple[float, float, float] = (0.75, 0.12, 0.1)  # the painted curb's second colour (linear RGB)
    tile_m: float = 0.35  # sidewalk tile size; 0: poured (no joints)
    joint_dark: float = 0.3  # how much darker the joints are
    marking_wear: float = 0.0  # 0: fresh paint, 1: almost gone
    # light
    sun_azimuth_deg: float | None = None  # None: the world's sun
    sun_elevation_deg: float | None = None
    ambient: float = 0.35
    sky_light: float = 0.15
    direct: float = 0.9
    light_rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)
    sky_rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)
    shadows: bool = True
    wet: float = 0.0  # 0 dry .. 1 soaked
    # camera
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    exposure: float = 1.0
    gamma: float = 2.2
    saturation: float = 1.0
    vignetting: float = 0.3
    blur_px: float = 0.0  # Gaussian sigma in pixels (0: none)
    noise_std: float | None = None  # None: the render config's
    jpeg_quality: int | None = None  # None: the render config's

    def sun_dir(self, world_sun: np.ndarray) -> np.ndarray:
        """The unit vector towards the sun: the style's where it sets one, else the world's."""
        if self.sun_azimuth_deg is None or self.sun_elevation_deg is None:
            return np.asarray(world_sun, dtype=np.float64)
        return sun_vector(np.radians(self.sun_azimuth_deg), np.radians(self.sun_elevation_deg))

    def class_gain(self, num_classes: int) -> np.ndarray:
        """(num_classes, 3) float32: the albedo gain of every class id."""
        gain = np.ones((num_classes, 3), np.float32)
        for name, rgb in self.tint.items():
            gain[CLASS_ID[name]] = rgb
        return gain

    def to_dict(self) -> dict:
        """Plain data for a drive's manifest."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["tint"] = {k: [round(float(c), 4) for c in v] for k, v in self.tint.items()}
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in out.items()}


DEFAULT_LOOK = Appearance()  # the built-in look


def _grey(rng: np.random.Generator, lo: float, hi: float, warmth: float = 0.04) -> tuple[float, float, float]:
    """A near-grey RGB gain: a level in [lo, hi] and a small warm / cool cast."""
    v, w = rng.uniform(lo, hi), rng.uniform(-warmth, warmth)
    return (v * (1 + w), v, v * (1 - w))


def _camera(rng: np.random.Generator, wb: float, blur: tuple[float, float], jpeg: tuple[int, int]) -> dict:
    return {
        "white_balance": tuple(float(x) for x in (lambda g: g / g.mean())(np.exp(rng.normal(0, wb, 3)))),
        "exposure": float(np.exp(rng.normal(0, 0.25))),
        "gamma": float(rng.uniform(1.8, 2.6)),
        "saturation": float(rng.uniform(0.6, 1.3)),
        "vignetting": float(rng.uniform(0.1, 0.6)),
        "blur_px": float(rng.uniform(*blur)),
        "noise_std": float(rng.uniform(1.0, 6.0)),
        "jpeg_quality": int(rng.integers(jpeg[0], jpeg[1] + 1)),
    }


def _materials(rng: np.random.Generator, curbs: tuple[str, ...]) -> dict:
    return {
        "tint": {
            "road": _grey(rng, 0.6, 1.5),
            "sidewalk": _grey(rng, 0.7, 1.3, 0.08),
            "curb": _grey(rng, 0.7, 1.3),
            "terrain": _grey(rng, 0.6, 1.4, 0.15),
            "vegetation": _grey(rng, 0.6, 1.4, 0.15),
            "building": _grey(rng, 0.5, 1.5, 0.2),
            "lane_marking": _grey(rng, 0.8, 1.1),
        },
        "texture_contrast": float(rng.uniform(0.6, 1.8)),
        "asphalt_wear": float(rng.uniform(0.0, 0.5)),
        "curb_material": str(rng.choice(curbs)),
        "paint": (float(rng.uniform(0.6, 0.9)), float(rng.uniform(0.05, 0.7)), float(rng.uniform(0.02, 0.15))),
        "tile_m": float(rng.choice([0.0, 0.2, 0.3, 0.35, 0.5, 0.7])),
        "joint_dark": float(rng.uniform(0.1, 0.45)),
        "marking_wear": float(rng.uniform(0.0, 0.8)),
    }


def _sunny(rng: np.random.Generator) -> dict:
    return {
        **_materials(rng, CURB_MATERIALS),
        **_camera(rng, 0.05, (0.0, 0.8), (80, 95)),
        "sun_azimuth_deg": float(rng.uniform(0, 360)),
        "sun_elevation_deg": float(rng.uniform(20, 65)),
        "direct": float(rng.uniform(0.8, 1.1)),
        "ambient": float(rng.uniform(0.25, 0.4)),
    }


def _overcast(rng: np.random.Generator) -> dict:
    return {
        **_materials(rng, CURB_MATERIALS),
        **_camera(rng, 0.04, (0.0, 1.0), (75, 95)),
        "sun_azimuth_deg": float(rng.uniform(0, 360)),
        "sun_elevation_deg": float(rng.uniform(30, 70)),
        "direct": float(rng.uniform(0.05, 0.2)),
        "ambient": float(rng.uniform(0.6, 0.85)),
        "sky_light": float(rng.uniform(0.15, 0.3)),
        "shadows": False,
        "sky_rgb": _grey(rng, 0.85, 1.0, 0.02),
    }


def _dusk(rng: np.random.Generator) -> dict:
    warm = rng.uniform(0.15, 0.4)
    return {
        **_materials(rng, CURB_MATERIALS),
        **_camera(rng, 0.08, (0.3, 1.2), (70, 92)),
        "sun_azimuth_deg": float(rng.uniform(0, 360)),
        "sun_elevation_deg": float(rng.uniform(4, 14)),
        "direct": float(rng.uniform(0.5, 0.8)),
        "ambient": float(rng.uniform(0.15, 0.3)),
        "light_rgb": (1.0 + warm, 1.0, 1.0 - warm),
        "sky_rgb": (1.0 + warm / 2, 0.9, 0.8 - warm / 2),
    }


def _wet(rng: np.random.Generator) -> dict:
    return {**_overcast(rng), "wet": float(rng.uniform(0.4, 1.0)), "asphalt_wear": float(rng.uniform(0.0, 0.3))}


def _worn(rng: np.random.Generator) -> dict:
    return {
        **_sunny(rng),
        "asphalt_wear": float(rng.uniform(0.4, 0.9)),
        "marking_wear": float(rng.uniform(0.5, 0.95)),
        "texture_contrast": float(rng.uniform(1.2, 2.2)),
        "curb_material": str(rng.choice(["concrete", "painted"])),
    }


def _evening_rain(rng: np.random.Generator) -> dict:
    """The held-out look: a wet street at dusk under a warm, dim light, granite curbs, a soft,
    strongly compressed image; no training style combines these."""
    return {
        **_dusk(rng),
        **_camera(rng, 0.1, (0.8, 1.6), (55, 75)),
        "wet": float(rng.uniform(0.6, 1.0)),
        "curb_material": "granite",
        "exposure": float(rng.uniform(0.55, 0.8)),
        "saturation": float(rng.uniform(0.5, 0.8)),
    }


#: named styles -> how a style seed draws an appearance (``default``: the fixed pre-style look)
STYLES = {
    "default": None,
    "sunny": _sunny,
    "overcast": _overcast,
    "dusk": _dusk,
    "wet": _wet,
    "worn": _worn,
    "evening-rain": _evening_rain,
}
HELD_OUT = "evening-rain"
TRAINING_STYLES = tuple(s for s in STYLES if s != HELD_OUT)


def appearance(style: str = "default", seed: int = 0) -> Appearance:
    """The look that ``seed`` draws from the named ``style`` (the same pair, the same look)."""
    if style not in STYLES:
        raise ValueError(f"style '{style}': expected one of {sorted(STYLES)}")
    if int(seed) < 0:
        raise ValueError(f"style seed {seed}: expected an integer >= 0")
    draw = STYLES[style]
    if draw is None:
        return Appearance(style=style, seed=int(seed))
    rng = np.random.default_rng([int(seed), sorted(STYLES).index(style), 16])
    return replace(Appearance(style=style, seed=int(seed)), **draw(rng))
