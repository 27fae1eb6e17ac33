"""Shared fixtures.  The ci drive is generated once per test session into the repository's
``data/drives/ci-seed0`` (the same place notebook 00 uses, so CI generates it once)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("CURBKIT_PRESET", "ci")
REPO = Path(__file__).resolve().parents[1]

# A drive small enough to generate twice in a test (no intersection, few sensor rays).
TINY = {
    "route": {
        "length_m": 30.0,
        "n_intersections": 0,
        "straight_length_m": [30.0, 30.0],
        "lead_in_m": 15.0,
        "parking_fraction": 1.0,
    },
    "sensors": {"lidar_columns": 128, "camera_rate_hz": 1.0, "speed_mps": 10.0},
    "render": {"shadows": False},
}


@pytest.fixture(scope="session")
def ci_drive_dir() -> Path:
    from curbkit.paths import drive_dir
    from curbkit.sim.config import load_drive_config
    from curbkit.sim.drive import generate_drive

    cfg = load_drive_config("ci")
    return generate_drive(cfg, drive_dir(cfg.preset, cfg.seed), progress=False)


@pytest.fixture(scope="session")
def ci_drive(ci_drive_dir):
    from curbkit.io.drive import Drive

    with Drive.open(ci_drive_dir) as d:
        yield d


@pytest.fixture(scope="session")
def tiny_overrides() -> dict:
    return TINY


@pytest.fixture(scope="session")
def tiny_drive_dir(tmp_path_factory) -> Path:
    from curbkit.sim.config import load_drive_config
    from curbkit.sim.drive import generate_drive

    return generate_drive(load_drive_config("ci", TINY), tmp_path_factory.mktemp("tiny") / "drive", progress=False)


@pytest.fixture(scope="session")
def ci_candidates(ci_drive) -> Path:
    """Oracle candidates of the ci drive, in ``outputs/ci-seed0/stages/associate-oracle`` (where
    ``make run`` and the notebooks find them; computed once, reused while the config holds)."""
    from curbkit.io.layout import RunLayout
    from curbkit.paths import outputs_dir
    from curbkit.stages.association import AssociationConfig, run_associate

    out = RunLayout(outputs_dir() / "ci-seed0").association_dir("oracle")
    return run_associate(AssociationConfig(), ci_drive, out, progress=False)


@pytest.fixture
def seeded_run(ci_candidates, tmp_path) -> Path:
    """A fresh run directory (``tmp_path/run``) that already holds the session's oracle candidates
    where the pipeline looks for them (same config, same key: the association is not redone)."""
    from curbkit.io.layout import RunLayout

    out = tmp_path / "run"
    dest = RunLayout(out).association_dir("oracle")
    dest.mkdir(parents=True)
    for f in ci_candidates.parent.iterdir():
        if f.is_file():
            (dest / f.name).write_bytes(f.read_bytes())
    return out
