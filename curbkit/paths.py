"""Where drives and outputs live: ``<project>/data/drives`` and ``<project>/outputs``.

The project root is ``CURBKIT_HOME`` when set; else the folder holding curbkit's
``pyproject.toml`` found by walking up from the working directory (so notebooks, which run in
``notebooks/``, and the CLI agree); else, run from anywhere else, the checkout curbkit itself was
installed from (``pip install -e .``), so the shipped model and the built-in rig are found
wherever the command is typed.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = [
    "project_root",
    "drives_dir",
    "outputs_dir",
    "drive_dir",
    "resolve_drive",
    "parse_drive_name",
    "shipped_model",
    "cache_dir",
    "notebook_dir",
]


def project_root() -> Path:
    if os.environ.get("CURBKIT_HOME"):
        return Path(os.environ["CURBKIT_HOME"]).resolve()
    here = Path.cwd().resolve()
    for d in (here, *here.parents, _CHECKOUT):
        p = d / "pyproject.toml"
        if p.is_file() and 'name = "curbkit"' in p.read_text():
            return d
    return here


_CHECKOUT = Path(__file__).resolve().parents[1]  # the folder above the package: a checkout's root


def shipped_model() -> Path:
    """The segmenter checkpoint curbkit ships: ``<project>/data/models/segmenter.pt``."""
    return project_root() / "data" / "models" / "segmenter.pt"


def drives_dir() -> Path:
    return project_root() / "data" / "drives"


def outputs_dir() -> Path:
    return project_root() / "outputs"


def cache_dir() -> Path:
    """Files derived from the shipped ones and rebuilt when missing (the segmenter's ONNX graph):
    ``outputs/cache``, or ``$CURBKIT_CACHE``."""
    return Path(os.environ["CURBKIT_CACHE"]) if os.environ.get("CURBKIT_CACHE") else outputs_dir() / "cache"


def notebook_dir(drive: str | Path) -> Path:
    """Where the notebooks write what is their own for a drive (recordings, sweeps, demo runs):
    ``outputs/notebooks/<drive>``, apart from the main job's ``outputs/<drive>``, which they only read."""
    return outputs_dir() / "notebooks" / Path(drive).name


def drive_dir(preset: str, seed: int, style: str = "default", style_seed: int = 0) -> Path:
    """The built-in drive of a preset and seed: ``data/drives/<preset>-seed<seed>``, with
    ``-<style><style_seed>`` after it in a look other than the default (``ci-seed3-dusk2``)."""
    look = "" if style == "default" else f"-{style}{style_seed}"
    return drives_dir() / f"{preset}-seed{seed}{look}"


def city_dir(preset: str, seed: int) -> Path:
    """A built-in city (one world, several drives, an old map): ``data/cities/<preset>-seed<seed>``."""
    return project_root() / "data" / "cities" / f"{preset}-seed{seed}"


def fleet_dir(city: str | Path) -> Path:
    """Where the fleet job over a built-in city writes by default: ``outputs/fleet/<city>``."""
    return outputs_dir() / "fleet" / Path(city).name


def resolve_drive(name: str | Path) -> Path:
    """A drive directory given as a path, or as a name under ``data/drives`` (``ci-seed0``)."""
    p = Path(name)
    return p if p.is_dir() else drives_dir() / str(name)


def parse_drive_name(name: str) -> tuple[str, int]:
    """``"<preset>-seed<seed>"`` -> ``(preset, seed)``."""
    preset, _, seed = str(name).rpartition("-seed")
    if not preset or not seed.isdigit():
        raise ValueError(f"drive name {name!r}: expected '<preset>-seed<seed>', e.g. 'ci-seed0'")
    return preset, int(seed)
