"""The coverage stage: where a drive's lidars looked, as ground cells of a UTM grid.

``run_coverage(CoverageConfig(), drive, out_dir)`` reads every sweep, places it with the drive's
poses at the sweep's mid-time (at ``cell_m`` = 0.5 m a sweep's motion of at most 1.4 m at 50 km/h
moves a return by less than a cell over a tenth of it, so no per-point correction) and keeps the
cells of the returns near the ground within ``range_m`` of the sensor
(:func:`curbkit.algorithms.coverage.ground_cells`).  It writes ``out_dir/coverage.npz``: ``cells``
(K, 2) int64 indices of the UTM grid (cell = floor(utm / cell_m)) with the meta ``epsg``,
``cell_m`` and the stage key, reused when the key matches.  A fleet's merge reads it, never the
points.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from curbkit.algorithms.coverage import ground_cells, neighbourhood_steps, reduce_cells
from curbkit.config import check_ranges
from curbkit.io.artifacts import COVERAGE_FILE, read_key, stage_key
from curbkit.io.drive import Drive, DriveIdentity, drive_key
from curbkit.io.files import save_npz

__all__ = ["CoverageConfig", "run_coverage", "coverage_key"]

log = logging.getLogger(__name__)
COVERAGE_VERSION = 5  # 5: cells stored as they are (4 wrapped x past 2^31 cells in the key)


@dataclass(frozen=True)
class CoverageConfig:
    cell_m: float = 0.5
    range_m: float = 12.0  # the association's range limit
    ground_band_m: tuple[float, float] = (-0.4, 0.45)  # of the base's height (the road under the bus)
    path_step_m: float = 1.0  # the drive's path, kept beside the cells: one position per this travel

    def __post_init__(self) -> None:
        check_ranges(self, cell_m="> 0", range_m="> 0", path_step_m="> 0")


def coverage_key(cfg: CoverageConfig, drive: Drive | DriveIdentity) -> str:
    return stage_key("coverage", cfg, COVERAGE_VERSION, [drive_key(drive)])


def run_coverage(cfg: CoverageConfig, drive: Drive, out_dir: str | Path, progress: bool = True) -> Path:
    """See the module docstring."""
    out = Path(out_dir) / COVERAGE_FILE
    key = coverage_key(cfg, drive)
    if read_key(out) == key:
        log.info("coverage %s already computed with this config; skipping", out)
        return out
    found = []
    n = sum(drive.count(name) for name in drive.rig.lidars)
    for sweep in tqdm(drive.sweeps(), total=n, desc="coverage", unit="sweep", disable=not progress):
        if not len(sweep) or not drive.poses.covers(np.array([sweep.times.mean()]))[0]:
            continue
        T_world_base = drive.poses.at(float(sweep.times.mean()))
        T = T_world_base @ drive.rig.lidars[sweep.sensor].T_base_sensor
        pts = sweep.points.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        cells, z = ground_cells(pts, T[:3, 3], float(T_world_base[2, 3]), cfg.cell_m, cfg.range_m, cfg.ground_band_m)
        found.append((cells, neighbourhood_steps(cells, z)))  # within one sweep: no pose drift
    if found:
        steps = np.concatenate([f[1] for f in found])
        cells, steps = reduce_cells(np.concatenate([f[0] for f in found]), steps, "max")
        steps = steps.astype(np.float32)
    else:
        cells, steps = np.zeros((0, 2), np.int64), np.zeros(0, np.float32)
    arrays = {"cells": cells, "steps": steps, "path": _path(drive.poses.T_world_base[:, :3, 3], cfg.path_step_m)}
    save_npz(out, arrays, {"key": key, "epsg": drive.epsg, "cell_m": cfg.cell_m, "sweeps": n})
    return out


def _path(xyz: np.ndarray, step: float) -> np.ndarray:
    """The positions thinned to one every ``step`` metres of travel."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz[:, :2], axis=0), axis=1))])
    keep = np.unique(np.searchsorted(s, np.arange(0.0, s[-1] + step, step)).clip(0, len(s) - 1))
    return xyz[keep]
