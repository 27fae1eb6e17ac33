"""The fleet's merge stage: every drive's curves into one map with stable ids, and its changes.

``run_merge(MergeStageConfig(), drives, out_dir, old_map=...)`` reads, per drive, what the
single-drive job exported (``curbs_utm.geojson``, each curve with its ``support_points``,
``length_m`` and, where the export has them, ``vertex_points``: the fusion weighs a drive less
where its own points near its curve are few) and what the coverage stage wrote
(``coverage.npz``: the ground cells its lidars hit and its path), never the candidate points,
and writes into ``out_dir``:

* ``curbs.geojson`` (UTM, like a run's ``curbs_utm.geojson``): one feature per physical curb with
  ``curb_id``, ``support`` (drives that saw it), ``confidence`` (the share of the drives whose
  lidars looked at it that saw it; the median along the curb), ``drives``, ``parents`` (the
  previous version's curbs it was split from or fused from), ``length_m``, ``closed`` and ``lowered``
  (most of it measured lowered by most of the drives that saw it);
* ``curb_ids.json``: the next free id number and one entry per version (drives, ids kept, new,
  retired), so a re-run with more drives keeps the ids of the curbs already mapped
  (:func:`curbkit.algorithms.merge.assign_ids` against the previous ``curbs.geojson``);
* ``changes.geojson`` (UTM), with an old map: one feature per change
  (:func:`curbkit.algorithms.changes.detect_changes`): ``change`` = added | removed | moved,
  ``offset_m`` for moved curbs, ``support`` and ``distance_m`` as evidence, ``old_id`` /
  ``curb_id``.

The fused lines are rounded like the single-drive export (1 cm).  Every file is written atomically,
``curbs.geojson`` last of the map files, so an interrupted merge leaves the previous version whole.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from curbkit.algorithms.changes import CHANGE_KINDS, Change, ChangeConfig, detect_changes
from curbkit.algorithms.coverage import CoverageGrid
from curbkit.algorithms.merge import DriveCurve, MergeConfig, MergedCurb, assign_ids, merge_curves
from curbkit.config import check_ranges
from curbkit.geometry.polyline import polyline_length
from curbkit.io.artifacts import load_coverage
from curbkit.io.curbmap import HEIGHT_DECIMALS, UTM_DECIMALS, rounded_simple
from curbkit.io.files import atomic_write_json
from curbkit.io.hdmap import CurbLine, HDMapError, read_curbs_geojson, read_fleet_curbs, write_curbs_geojson
from curbkit.io.maps import read_map

__all__ = ["MergeStageConfig", "DriveOutputs", "run_merge"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MergeStageConfig:
    merge: MergeConfig = field(default_factory=MergeConfig)
    changes: ChangeConfig = field(default_factory=ChangeConfig)
    coverage_batch: int = 32  # drives whose coverage is counted in one pass (memory: one batch's cells)

    def __post_init__(self) -> None:
        check_ranges(self, coverage_batch="> 0")


@dataclass(frozen=True)
class DriveOutputs:
    """Where one drive's single-drive outputs are: its exported curves and its coverage."""

    name: str
    curves: Path  # curbs_utm.geojson
    coverage: Path  # coverage.npz


def _drive_curves(d: DriveOutputs) -> tuple[list[DriveCurve], int | None]:
    lines, epsg = read_curbs_geojson(d.curves)
    out = []
    for c in lines:
        length = max(float(c.properties.get("length_m") or c.length), 1e-3)
        evidence = float(c.properties.get("support_points", 1)) / length
        closed, lowered = bool(c.properties.get("closed", False)), bool(c.properties.get("lowered", False))
        out.append(DriveCurve(d.name, c.points_utm, evidence, closed, lowered, _vertex_points(c, d.curves)))
    return out, epsg


def _vertex_points(c, path: Path) -> np.ndarray | None:
    """A curve's ``vertex_points`` (per vertex, the drive's points near it), None where the export
    has none (older runs, other tools); one that does not fit its vertices is bad input."""
    got = c.properties.get("vertex_points")
    if got is None:
        return None
    numbers = isinstance(got, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in got)
    v = np.asarray(got if numbers else [], dtype=np.float64)
    if not numbers or v.shape != (len(c.points_utm),) or not np.all(np.isfinite(v)) or (v < 0).any():
        raise HDMapError(
            f"{path}: feature {c.id!r}: field 'vertex_points': expected one count >= 0 per vertex "
            f"({len(c.points_utm)} vertices), got {got!r:.60}"
        )
    return v


def _confidence(m: MergedCurb, grid: CoverageGrid) -> float:
    looked = grid.count_at(m.points)
    return float(np.clip(m.support / max(float(np.median(looked)), 1.0), 0.0, 1.0))


def _line(m: MergedCurb, grid: CoverageGrid) -> CurbLine:
    props = {
        "curb_id": m.curb_id,
        "support": m.support,
        "confidence": round(_confidence(m, grid), 3),
        "drives": list(m.drives),
        "parents": list(m.parents),
        "length_m": round(polyline_length(m.points[:, :2]), 2),
        "closed": m.closed,
        "lowered": bool(m.lowered_vertices().mean() > 0.5),  # most of it measured lowered by most of its drives
    }
    return CurbLine(m.curb_id, rounded_simple(m.points, UTM_DECIMALS, HEIGHT_DECIMALS, m.closed), props)


def _ids(
    out: Path, merged: list[MergedCurb], previous: dict[str, np.ndarray], names: list[str], cfg: MergeConfig
) -> tuple[list[MergedCurb], dict]:
    """The curbs with ids from the ``previous`` version in ``out`` (if any); the updated id registry."""
    reg_path = out / "curb_ids.json"
    registry = json.loads(reg_path.read_text()) if reg_path.is_file() else {"next": 1, "versions": []}
    merged, registry["next"] = assign_ids(merged, previous, int(registry["next"]), cfg)
    ids = {m.curb_id for m in merged}
    registry["versions"].append(
        {
            "version": len(registry["versions"]) + 1,
            "drives": names,
            "kept": sorted(ids & set(previous)),
            "new": sorted(ids - set(previous)),
            "retired": sorted(set(previous) - ids),
        }
    )
    return merged, registry


def _old_map(path: Path, epsg: int, paths: list[np.ndarray]) -> list[CurbLine]:
    return read_map(path, epsg, np.concatenate(paths))


def _change_line(c: Change) -> CurbLine:
    name = c.old_id if c.old_id is not None else c.curb_id
    return CurbLine(f"{c.change}_{name}", c.points, c.properties())


def run_merge(
    cfg: MergeStageConfig, drives: list[DriveOutputs], out_dir: str | Path, old_map: str | Path | None = None
) -> dict:
    """See the module docstring; returns the counts (curbs, support histogram, changes)."""
    if not drives:
        raise ValueError("merge: no drives to merge")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    curves, epsgs, paths, parts, batch, cell_m = [], set(), [], [], [], None
    for k, d in enumerate(drives):
        c, epsg = _drive_curves(d)
        curves += c
        epsgs.add(epsg)
        cov = load_coverage(d.coverage)
        cell_m = cov.cell_m if cell_m is None else cell_m
        if cov.cell_m != cell_m:
            raise ValueError(f"{d.coverage}: cell_m {cov.cell_m} m, the fleet's first drive has {cell_m} m cells")
        batch.append((cov.cells, cov.steps))
        paths.append(cov.path)
        if len(batch) == cfg.coverage_batch or k == len(drives) - 1:  # a batch's cells counted in one sort
            parts.append(CoverageGrid.of_drives(batch, cell_m))
            batch = []
    grid = CoverageGrid.total(parts)
    if len(epsgs) != 1 or None in epsgs:
        raise HDMapError(f"the drives' curves are not in one UTM CRS: EPSG {sorted(map(str, epsgs))}")
    epsg = epsgs.pop()
    previous = read_fleet_curbs(out / "curbs.geojson") if (out / "curbs.geojson").is_file() else {}
    merged = merge_curves(curves, cfg.merge, looked=grid.count_at, published=list(previous.values()), flat=grid.flat_at)
    merged, registry = _ids(out, merged, previous, [d.name for d in drives], cfg.merge)
    changes = []
    if old_map is not None:
        changes = detect_changes(_old_map(Path(old_map), epsg, paths), merged, grid, cfg.changes)
        write_curbs_geojson(out / "changes.geojson", [_change_line(c) for c in changes], epsg, UTM_DECIMALS)
    write_curbs_geojson(out / "curbs.geojson", [_line(m, grid) for m in merged], epsg, UTM_DECIMALS)
    atomic_write_json(out / "curb_ids.json", registry)
    support = np.bincount([m.support for m in merged], minlength=len(drives) + 1)
    return {
        "drives": len(drives),
        "curves_in": len(curves),
        "curbs": len(merged),
        "support_histogram": support.tolist(),
        "changes": {k: sum(c.change == k for c in changes) for k in CHANGE_KINDS},
        "epsg": epsg,
        "version": registry["versions"][-1]["version"],
    }
