"""The fleet job: many drives mapped by the single-drive job's stages, merged into one map.

``run_fleet(drive_dirs, out_dir, FleetConfig(engine="ray", workers=2), old_map=...)``:

1. one task per drive (:func:`map_drive`): the main job's own stage code (:func:`curbkit.pipeline.main_job`
   with the fleet's combination, model semantics + DBSCAN + Delaunay by default, and no report or
   recording; a drive without cameras maps with the lidar curb detector instead,
   :func:`drive_pipeline`) into ``out_dir/drives/<name>/``, then the coverage stage
   (:mod:`curbkit.stages.coverage`).  Each stage caches its artifact, so a re-run with one more
   drive only runs that drive;
2. the merge (:mod:`curbkit.stages.merge`) of the drives' exported curves and coverage: one map
   with stable ids (``curbs.geojson``, ``curb_ids.json``) and, given the old map, its changes
   (``changes.geojson``);
3. ``fleet.json``: per drive its seconds, peak memory and single-drive metrics (a drive that failed:
   its reason, under ``failed``; the others are merged and a re-run retries it); the merge's seconds
   and counts; the engine and workers; ``report.md`` (:mod:`curbkit.report.fleet`).  When the old
   map is a built-in city's (``hdmap_old.geojson`` beside ``city.yaml``), both also score the merged
   map against the city as it is now and the changes against the true ones;
4. ``fleet.rrd`` (rerun): the old map, every drive's path and curves, the merged curbs coloured by
   support, the changes found (and the true ones on a built-in city).

Engines: ``local`` runs the tasks one after another in this process (a laptop without Ray);
``ray`` submits them as Ray tasks of one CPU each, to a local Ray instance of ``workers`` CPUs
started for the job, or to an existing cluster (``address``).  Both run the same
:func:`map_drive`; progress is one bar for the fleet.
"""

from __future__ import annotations

import json
import logging
import resource
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

from tqdm.auto import tqdm

from curbkit.config import ConfigError, check_ranges, to_dict
from curbkit.io.curbmap import load_curbs
from curbkit.io.drive import Drive, DriveError
from curbkit.io.files import OutputLock, atomic_write_json
from curbkit.io.hdmap import read_curbs_geojson
from curbkit.io.layout import RunLayout
from curbkit.io.rig import CalibrationError, Rig
from curbkit.pipeline import PipelineConfig, main_job
from curbkit.report.fleet import drive_paths, evaluate_fleet, write_fleet_report
from curbkit.stages.coverage import CoverageConfig, run_coverage
from curbkit.stages.merge import DriveOutputs, MergeStageConfig, run_merge
from curbkit.viz.recordings import write_fleet_recording

__all__ = ["FleetConfig", "ENGINES", "map_drive", "drive_pipeline", "run_fleet", "drive_name", "fleet_layout"]

log = logging.getLogger(__name__)
ENGINES = ("local", "ray")


def _fleet_pipeline() -> PipelineConfig:
    return PipelineConfig(
        semantics=("model",), methods=("dbscan",), filters=("delaunay",), jobs=1, report=False, recording=False
    )


@dataclass(frozen=True)
class FleetConfig:
    engine: str = "local"  # local | ray
    workers: int = 2  # Ray CPUs of a local instance (one per drive task)
    address: str | None = None  # an existing Ray cluster ("auto", "ray://host:10001"); None: a local one
    pipeline: PipelineConfig = field(default_factory=_fleet_pipeline)
    coverage: CoverageConfig = field(default_factory=CoverageConfig)
    merge: MergeStageConfig = field(default_factory=MergeStageConfig)
    recording: bool = True  # fleet.rrd: the old map, every drive's curves, the merged map, the changes

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise ConfigError(f"config: FleetConfig.engine: expected one of {list(ENGINES)}, got {self.engine!r}")
        check_ranges(self, workers="> 0")


def drive_name(drive_dir: str | Path) -> str:
    return Path(drive_dir).resolve().name


def map_drive(drive_dir: str, out_dir: str, pipeline: PipelineConfig, coverage: CoverageConfig) -> dict:
    """One drive's task: the single-drive stages, then its coverage; what the merge needs to find
    them.  A drive that cannot be mapped (an unreadable bag, no poses, a broken manifest) returns
    its ``error`` instead, so the fleet goes on with the others."""
    try:
        return _map_drive(drive_dir, out_dir, pipeline, coverage)
    except Exception as e:  # noqa: BLE001 - one drive's failure, whatever it is, must not sink the fleet
        log.warning("drive %s failed: %s", drive_dir, e)
        return {"drive": drive_name(drive_dir), "error": f"{type(e).__name__}: {e}"}


def drive_pipeline(drive_dir: str | Path, pipeline: PipelineConfig) -> PipelineConfig:
    """The fleet's pipeline for one drive: ``pipeline`` as it is, or, for a drive whose rig has
    no cameras (a lidar-only recording, an Argoverse 2 lidar log), the same clustering and filter
    on the lidar curb detector's candidates (``lidar`` semantics), so a fleet can mix both."""
    try:
        cameras = Rig.load(Path(drive_dir) / "rig.yaml").cameras
    except CalibrationError:  # the drive's own checks (main_job) name what is wrong with it, manifest first
        return pipeline
    if cameras or pipeline.main[0] == "lidar":
        return pipeline
    _, method, filt = pipeline.main
    return replace(pipeline, semantics=("lidar",), main=("lidar", method, filt))


def _map_drive(drive_dir: str, out_dir: str, pipeline: PipelineConfig, coverage: CoverageConfig) -> dict:
    t0 = time.perf_counter()
    pipeline = drive_pipeline(drive_dir, pipeline)
    result = main_job(drive_dir, out_dir, pipeline, progress=False)
    t1 = time.perf_counter()
    with Drive.open(drive_dir) as drive:
        cov = run_coverage(coverage, drive, result.layout.stages / "coverage", progress=False)
    main = result.row(pipeline.main_combination).metrics if result.evaluated else {}
    keep = ("curve_precision@0.2", "curve_completeness", "curve_lateral_median_m", "curve_lateral_p95_m")
    return {
        "drive": drive_name(drive_dir),
        "curves": str(result.layout.root / "curbs_utm.geojson"),
        "coverage": str(cov),
        "seconds": round(time.perf_counter() - t0, 1),
        "seconds_stages": round(t1 - t0, 1),
        "semantics": pipeline.main[0],
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "metrics": {k: main[k] for k in keep if k in main},
    }


def _local(tasks: list[tuple], cfg: FleetConfig) -> Iterator[dict]:
    for t in tasks:
        yield map_drive(*t)


def _ray(tasks: list[tuple], cfg: FleetConfig) -> Iterator[dict]:
    import ray  # only the ray engine needs it

    started = not ray.is_initialized()
    if started:
        kw = {"address": cfg.address} if cfg.address else {"num_cpus": cfg.workers, "include_dashboard": False}
        ray.init(log_to_driver=False, **kw)
    try:
        remote = ray.remote(num_cpus=1, max_retries=1)(map_drive)
        names = {remote.remote(*t): drive_name(t[0]) for t in tasks}
        pending = list(names)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                yield ray.get(done[0])
            except ray.exceptions.RayError as e:  # the worker died (out of memory, killed): the drive failed
                yield {"drive": names[done[0]], "error": f"{type(e).__name__}: {e}"}
    finally:
        if started:
            ray.shutdown()


_ENGINES: dict[str, Callable[[list[tuple], FleetConfig], Iterator[dict]]] = {"local": _local, "ray": _ray}


def _check_drives(drive_dirs: list[Path]) -> None:
    names = [drive_name(d) for d in drive_dirs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"fleet: two drives share the name {dup[0]!r}: each drive needs its own directory name")


def run_fleet(
    drive_dirs: list[str | Path],
    out_dir: str | Path,
    cfg: FleetConfig = FleetConfig(),
    old_map: str | Path | None = None,
    progress: bool = True,
) -> dict:
    """See the module docstring; returns what ``fleet.json`` holds."""
    drive_dirs = [Path(d) for d in drive_dirs]
    if not drive_dirs:
        raise ConfigError("fleet: no drives given")
    _check_drives(drive_dirs)
    out = Path(out_dir)
    t0 = time.perf_counter()
    with OutputLock(out, "the fleet job"):
        per_drive = _map_drives(drive_dirs, out, cfg, progress)
        failed = {n: r["error"] for n, r in per_drive.items() if "error" in r}
        per_drive = {n: r for n, r in per_drive.items() if "error" not in r}
        if not per_drive:
            raise DriveError(f"fleet: no drive could be mapped: {failed}")
        t1 = time.perf_counter()
        outputs = [DriveOutputs(n, Path(r["curves"]), Path(r["coverage"])) for n, r in sorted(per_drive.items())]
        merge = run_merge(cfg.merge, outputs, out, old_map)
        summary = {
            "engine": cfg.engine,
            "workers": cfg.workers,
            "drives": per_drive,
            "failed": failed,
            "merge": {**merge, "seconds": round(time.perf_counter() - t1, 2)},
            "seconds_drives": round(t1 - t0, 1),
            "old_map": str(old_map) if old_map else None,
            "config": json.loads(json.dumps(to_dict(replace(cfg, address=None)), default=str)),
        }
        _observe(out, summary, cfg, old_map, merge["epsg"])
        summary["seconds"] = round(time.perf_counter() - t0, 1)
        atomic_write_json(out / "fleet.json", summary)
    return summary


def _map_drives(drive_dirs: list[Path], out: Path, cfg: FleetConfig, progress: bool) -> dict[str, dict]:
    """Every drive's task on the engine, with one bar for the fleet."""
    tasks = [(str(d), str(fleet_layout(out, drive_name(d)).root), cfg.pipeline, cfg.coverage) for d in drive_dirs]
    desc = f"fleet ({cfg.engine}, {cfg.workers} workers)"
    per_drive = {}
    with tqdm(total=len(tasks), desc=desc, unit="drive", disable=not progress) as bar:
        for res in _ENGINES[cfg.engine](tasks, cfg):
            per_drive[res["drive"]] = res
            bar.update(1)
    return per_drive


def _observe(out: Path, summary: dict, cfg: FleetConfig, old_map, epsg: int) -> None:
    """The report and the recording; on a built-in city the evaluation against its truth first."""
    truth, drives = _city_truth(old_map), sorted(summary["drives"])
    if truth is not None:
        summary["evaluation"] = evaluate_fleet(out, *truth, drives=drives)
    write_fleet_report(out, summary, summary.get("evaluation"))
    if cfg.recording:
        old = load_curbs(old_map, epsg) if old_map else None
        true_changes = read_curbs_geojson(truth[1])[0] if truth else None
        write_fleet_recording(out, drive_paths(out, drives), old, true_changes)


def _city_truth(old_map: str | Path | None) -> tuple[Path, Path] | None:
    """A built-in city's map of now and true changes, when ``old_map`` is that city's old map."""
    if old_map is None:
        return None
    city = Path(old_map).resolve().parent
    files = (city / "hdmap_current.geojson", city / "changes_truth.geojson")
    return files if (city / "city.yaml").is_file() and all(f.is_file() for f in files) else None


def fleet_layout(out_dir: str | Path, drive: str) -> RunLayout:
    """Where the fleet job keeps one drive's single-drive outputs."""
    return RunLayout(Path(out_dir) / "drives" / drive)
