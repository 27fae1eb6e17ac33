"""The main job: association, clustering, filtering, evaluation, export and report, end to end.

``run_pipeline(drive_dir, out_dir, PipelineConfig())`` runs, for each semantic source
(:func:`default_semantics`: the shipped segmenter ``model``, the lidar curb detector ``lidar``, the
segmenter checked by the lidar ``fused``, and the ``oracle`` when the drive has label images;
``lidar`` alone on a drive without cameras), the association stage, every clustering method's
tracker and every filter (``none``, ``delaunay``, ``ransac``), evaluates every combination against
the drive's HD map, and writes the run's outputs where :class:`curbkit.io.layout.RunLayout` puts
them:

* ``table2.md`` / ``table2.json``: the paper's Table II and the stronger metrics per combination;
* ``metrics.json``: every metric of every combination, the main and the best combination, the
  reference ground truth, the summary of counts (frames read and skipped with their reasons,
  candidates, curbs, filter outcomes) and the seconds per stage;
* ``curbs.geojson`` (WGS84), ``curbs_utm.geojson``, ``curbs.osm`` (Lanelet2): the curves of the
  main combination (``model`` semantics, DBSCAN, Delaunay filtering), one line per axis piece;
* ``reference_curbs_utm.geojson``: the ground truth the metrics count, in the HD map's format;
* ``report.md`` with the table and the key plots as PNG beside it (``report/``);
* ``pipeline.rrd``: one rerun recording of every stage (every semantic source's candidates),
  written from the artifacts, on a thread of its own from the moment the main semantics'
  branches are done;
* the stages' own artifacts, each reused when finished, so a re-run (or an interrupted one)
  resumes.

The chain: associate (every semantic source in one pass over the frames) -> branches (per
semantics x method: cluster -> filter -> evaluate) -> export -> tables -> report, and the recording
beside the last branches and the report; the association (in ``jobs`` ranges of frames) and the
branches are one task graph on ``jobs`` worker processes, each source's branches starting when its
candidates are put together.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import threading
import time
from concurrent.futures import FIRST_COMPLETED, wait
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

from joblib.externals.loky import get_reusable_executor
from tqdm.auto import tqdm

from curbkit import __version__
from curbkit.algorithms.clustering import ClusterConfig
from curbkit.algorithms.evaluation import REFERENCE_M, ClusteringCache
from curbkit.config import ConfigError, check_ranges, to_dict
from curbkit.io.artifacts import CurbClusters, read_key, read_meta
from curbkit.io.curbmap import BUILT_IN_DATUM, POSE_DATUM, export_curbs
from curbkit.io.drive import Drive, DriveError, DriveIdentity
from curbkit.io.files import OutputLock, atomic_write_json
from curbkit.io.hdmap import write_curbs_geojson
from curbkit.io.layout import RunLayout
from curbkit.io.maps import check_near_drive, read_map
from curbkit.io.records import Combination, EvaluationRow
from curbkit.report.markdown import write_report
from curbkit.report.tables import write_tables
from curbkit.stages.association import (
    SEMANTICS,
    AssociationConfig,
    AssociationJob,
    association_key,
    association_summary,
    semantics_for,
    stored_labels,
)
from curbkit.stages.clustering import cluster_key, run_cluster
from curbkit.stages.evaluation import EVAL_VERSION, GroundTruth, check_map_alignment, export_lines, run_evaluation
from curbkit.stages.filtering import FilterConfig, filter_key, run_filter
from curbkit.viz.recordings import write_pipeline_recording

__all__ = [
    "PipelineConfig",
    "RunResult",
    "run_pipeline",
    "load_run",
    "main_job",
    "default_semantics",
    "MAIN",
    "METHODS",
    "FILTERS",
]

log = logging.getLogger(__name__)
MAIN = ("model", "dbscan", "delaunay")
METHODS = ("dbscan", "optics", "agglomerative", "birch")
FILTERS = ("none", "delaunay", "ransac")


@dataclass(frozen=True)
class PipelineConfig:
    """What the main job runs.  ``semantics`` empty: :func:`default_semantics`; ``main``:
    (semantics, clustering, filter) of the exported curves (with ``semantics`` empty and a drive
    that lacks the main semantics, e.g. no cameras: the first default one);
    ``association`` / ``cluster`` / ``filter``: base configs whose ``semantics`` / ``method``
    each branch replaces."""

    semantics: tuple[str, ...] = ()
    methods: tuple[str, ...] = METHODS
    filters: tuple[str, ...] = FILTERS
    main: tuple[str, str, str] = MAIN
    jobs: int = 2
    association: AssociationConfig = field(default_factory=AssociationConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    report: bool = True
    recording: bool = True
    viewer: str | None = None  # also stream pipeline.rrd to a viewer: "spawn", or a gRPC URL ("": rerun's default)
    hdmap: Path | None = None  # a user's map (GeoJSON / Lanelet2, curbkit.io.maps) instead of the drive's

    def __post_init__(self) -> None:
        """Names and counts checked where the config is built, before any stage runs."""
        for name, allowed in (("semantics", SEMANTICS), ("methods", METHODS), ("filters", FILTERS)):
            for v in getattr(self, name):
                if v not in allowed:
                    raise ConfigError(
                        f"config: PipelineConfig.{name}: expected names from {sorted(allowed)}, got {v!r}"
                    )
        if len(self.main) != 3:
            raise ConfigError(
                f"config: PipelineConfig.main: expected (semantics, clustering, filter), got {self.main!r}"
            )
        check_ranges(self, jobs="> 0")

    @property
    def main_combination(self) -> Combination:
        return Combination(*self.main)


@dataclass
class RunResult:
    """What a run produced: its layout, the Table II rows and the content of ``metrics.json``."""

    layout: RunLayout
    rows: list[EvaluationRow]
    metrics: dict

    @property
    def evaluated(self) -> bool:
        return bool(self.metrics["evaluated"])

    def row(self, combo: Combination | tuple) -> EvaluationRow:
        combo = combo if isinstance(combo, Combination) else Combination(*combo)
        return next(r for r in self.rows if r.combination == combo)


class StageClock:
    """Seconds per stage, as ``metrics.json`` records them."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.t0 = time.perf_counter()

    @contextmanager
    def __call__(self, name: str):
        t = time.perf_counter()
        yield
        self.seconds[name] = round(time.perf_counter() - t, 1)

    def total(self) -> float:
        return round(time.perf_counter() - self.t0, 1)


def _exit_with(parent_pid: int) -> None:
    """In a worker process: a daemon thread that ends the process as soon as the main job's process
    ``parent_pid`` is gone (after a SIGKILL nobody stops joblib's workers, which would go on writing
    artifacts for minutes); started once per worker."""
    global _WATCHING
    if _WATCHING:
        return
    _WATCHING, ppid = True, os.getppid()

    def watch() -> None:
        while True:
            try:
                os.kill(parent_pid, 0)
            except ProcessLookupError:
                os._exit(70)
            if os.getppid() != ppid:  # re-parented: the process that started this one has died
                os._exit(70)
            time.sleep(0.25)

    threading.Thread(target=watch, name="curbkit-exit-with-parent", daemon=True).start()


_WATCHING = False


def _branch(
    layout: RunLayout,
    sem: str,
    method: str,
    config: PipelineConfig,
    truth: GroundTruth,
    worker: bool = False,
    parent_pid: int | None = None,
) -> dict:
    """One semantics x clustering method: the tracker, the filters, the evaluations (each cached)."""
    if worker:
        _worker(parent_pid)
    clock = StageClock()
    with clock(f"cluster-{sem}-{method}"):
        curbs_path = run_cluster(
            replace(config.cluster, method=method),
            layout.candidates(sem),
            layout.cluster_dir(sem, method),
            progress=False,
        )
    noise = (read_meta(curbs_path) or {}).get("noise")
    clusters = functools.cache(lambda: CurbClusters.load(curbs_path))  # loaded once, by the first evaluation that runs
    shared = ClusteringCache()  # what the branch's three evaluations share (the unfiltered clusters' side)
    rows = []
    for filt in config.filters:
        combo = Combination(sem, method, filt)
        with clock(f"filter-{combo.slug}"):
            if filt != "none":
                run_filter(replace(config.filter, method=filt), curbs_path, layout.filter_dir(combo), progress=False)
        with clock(f"evaluate-{combo.slug}"):
            rows.append(run_evaluation(combo, layout, truth, clusters=clusters, cache=shared).to_json())
    return {"sem": sem, "method": method, "rows": rows, "seconds": clock.seconds, "noise_points": noise}


#: the thread-count variables set in worker processes (as joblib does): one pool of threads per core
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS", "NUMBA_NUM_THREADS")


def _recording_semantics(layout: RunLayout, cfg: AssociationConfig, sem: str, sems: tuple):
    """The class images the recording shows for the main semantics: the oracle's are read with the
    images (None), the segmenter's are those its association stored in this run (``model`` and
    ``fused`` show the segmenter's; only when ``model`` is one of the run's sources ``sems``, so the
    labels are this checkpoint's), else the source runs again."""
    if sem == "oracle":
        return None
    mine = sem in ("model", "fused") and "model" in sems
    stored = stored_labels(layout.association_dir("model")) if mine else None
    return stored or semantics_for(replace(cfg, semantics=sem))


def _association_job(drive: Drive, layout: RunLayout, sems: tuple, config: PipelineConfig) -> AssociationJob:
    """Every source's association in one pass over the frames (:class:`AssociationJob`)."""
    cfgs = [replace(config.association, semantics=s) for s in sems]
    return AssociationJob(cfgs, drive, [layout.association_dir(s) for s in sems])


def _worker(parent_pid: int | None) -> None:
    """In a worker process: warnings only (INFO lines would interleave with the bar), and gone
    with the main job's process."""
    if parent_pid is not None and parent_pid != os.getpid():  # a worker process, not a thread of the job
        logging.getLogger().setLevel(logging.WARNING)
        _exit_with(parent_pid)


def _associate_parts(
    drive_dir: Path, layout: RunLayout, sems: tuple, config: PipelineConfig, lo: int, hi: int, parent_pid=None
) -> dict[str, float]:
    """A task: the association parts ``lo:hi`` of every source of ``sems`` (one pass over those frames)."""
    _worker(parent_pid)
    clock = StageClock()
    with clock(f"associate-parts-{lo}"), Drive.open(drive_dir) as d:
        _association_job(d, layout, sems, config).run_parts(lo, hi, progress=False)
    return clock.seconds


def _finish_association(drive_dir: Path, layout: RunLayout, sem: str, config: PipelineConfig, parent_pid=None):
    """A task: one source's candidates from its parts."""
    _worker(parent_pid)
    clock = StageClock()
    with clock(f"associate-finish-{sem}"), Drive.open(drive_dir) as d:
        _association_job(d, layout, (sem,), config).finish()
    return clock.seconds


def _part_ranges(n_parts: int, tasks: int) -> list[tuple[int, int]]:
    """``n_parts`` parts in at most ``tasks`` contiguous ranges of about equal length."""
    bounds = sorted({n_parts * j // tasks for j in range(tasks + 1)})
    return [(a, b) for a, b in zip(bounds, bounds[1:]) if b > a]


def _branch_order(sems: tuple, methods: tuple) -> list[tuple[str, str]]:
    """Every branch of ``sems``, the longest (OPTICS) first so no lone branch runs last."""
    return sorted(((s, m) for s in sems for m in methods), key=lambda t: t[1] != "optics")


def _run_stages(
    drive: Drive,
    drive_dir: Path,
    layout: RunLayout,
    sems: tuple,
    config: PipelineConfig,
    truth: GroundTruth,
    progress: bool,
    main_done=None,
) -> tuple[dict[str, float], dict]:
    """Every association and every branch: ``(seconds of the association's tasks, branches)``;
    ``main_done(branches)`` is called once every branch of the main semantics is done.

    The associations are one pass over the frames for every source (:class:`AssociationJob`); with
    ``config.jobs`` > 1 that pass is ``jobs`` tasks over contiguous ranges of frames, each source's
    candidates are then put together by a task of its own, and its branches run as soon as that is
    done, all on that many worker processes."""
    job = _association_job(drive, layout, sems, config)
    todo = tuple(job.pending)
    ranges = _part_ranges(job.n_parts, max(1, config.jobs)) if todo else []
    n_branches = len(sems) * len(config.methods)
    bar = tqdm(
        total=len(ranges) + len(todo) + n_branches,
        desc="associate, cluster, filter, evaluate",
        unit="task",
        disable=not progress,
    )
    seconds, results = {}, {}
    if config.jobs == 1 or len(ranges) + n_branches <= 2:
        clock = StageClock()
        with clock("associate"):
            job.run_parts(progress=progress)
            job.finish()
        seconds.update(clock.seconds)
        bar.update(len(ranges) + len(todo))
        for s, m in _branch_order(sems, config.methods):
            results[(s, m)] = _branch(layout, s, m, config, truth)
            bar.update(1)
        bar.close()
        if main_done is not None:
            main_done(results)
        return seconds, results
    try:
        _task_graph(drive_dir, layout, sems, todo, ranges, config, truth, seconds, results, bar, main_done)
    finally:
        bar.close()
    return seconds, results


def _task_graph(
    drive_dir, layout, sems, todo, ranges, config, truth, seconds: dict, results: dict, bar, main_done
) -> None:
    """The association's ranges of frames, then per source of ``todo`` the task that puts its
    candidates together, then that source's branches (a source not in ``todo``: its branches at once),
    on ``config.jobs`` worker processes; ``seconds`` and ``results`` filled in as tasks finish."""
    threads = str(max(1, (os.cpu_count() or 1) // config.jobs))
    pool = get_reusable_executor(max_workers=config.jobs, env={v: threads for v in _THREAD_VARS})
    pid = os.getpid()
    pending = {
        pool.submit(_associate_parts, Path(drive_dir), layout, todo, config, a, b, pid): "parts" for a, b in ranges
    }
    left, unfinished, started = len(pending), set(todo), [main_done is None]

    def branches(group) -> None:
        for s, m in _branch_order(group, config.methods):
            pending[pool.submit(_branch, layout, s, m, config, truth, True, pid)] = None

    def finish(group) -> None:
        for s in group:
            pending[pool.submit(_finish_association, Path(drive_dir), layout, s, config, pid)] = s

    def recording_may_start() -> None:
        # the main semantics' branches done and every source's candidates written (the recording shows them all)
        if not started[0] and not unfinished and all((config.main[0], m) in results for m in config.methods):
            started[0] = True
            main_done(results)

    branches(tuple(s for s in sems if s not in todo))  # the sources whose candidates are current
    if not ranges:  # no frame to associate (an empty drive): the candidates are still written
        finish(todo)
    try:
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                kind, res = pending.pop(f), f.result()
                bar.update(1)
                if kind is None:  # a branch
                    results[(res["sem"], res["method"])] = res
                elif kind == "parts":
                    seconds.update(res)
                    if not (left := left - 1):  # every frame associated: each source's candidates
                        finish(todo)
                else:  # a source's candidates written
                    seconds.update(res)
                    unfinished.discard(kind)
                    branches((kind,))
                recording_may_start()
    except BaseException:  # a failed task or an interrupt: no task goes on writing into the run
        for f in pending:
            f.cancel()
        pool.shutdown(wait=True, kill_workers=True)
        raise


def _summary(drive_dir, layout: RunLayout, sems, frames, rows: list[EvaluationRow], branches, exports, seconds) -> dict:
    filtered = [r for r in rows if r.combination.filter != "none"]
    return {
        "drive": str(drive_dir),
        "out": str(layout.root),
        "semantics": list(sems),
        "frames": frames,
        "curbs": {r.combination.name: r.curbs_found for r in rows},
        "filter_status": {r.combination.name: r.filter_status for r in filtered},
        "noise_points": {f"{s}/{m}": b["noise_points"] for (s, m), b in branches.items()},
        "exports": exports,
        "seconds_per_stage": seconds,
    }


def _metrics(
    config: PipelineConfig, truth: GroundTruth, drive_dir, rows: list[EvaluationRow], summary, alignment
) -> dict:
    main = next(r for r in rows if r.combination == config.main_combination)
    evaluated = bool(truth.curbs)
    best = (
        max([r for r in rows if r.combination.filter != "none"] or rows, key=lambda r: r.points.at(0.2).f1)
        if evaluated
        else None
    )
    best_keys = (
        "semantics",
        "clustering",
        "filter",
        "f1@0.2",
        "precision@0.2",
        "completeness",
        "chamfer_auto_m2",
        "normalized_l2_manual_m",
    )
    return {
        "curbkit_version": __version__,
        "evaluation_version": EVAL_VERSION,
        "config": json.loads(json.dumps(to_dict(config), default=str)),  # what ran, once (the report quotes it)
        "main": main.to_json(per_segment=False),
        "main_combination": dict(zip(("semantics", "clustering", "filter"), config.main)),
        "evaluated": evaluated,
        "best_by_f1@0.2": {k: best.metrics[k] for k in best_keys} if best else None,
        "reference": {
            **truth.summary(),
            "hdmap": str(config.hdmap or Path(drive_dir) / "hdmap_curbs.geojson"),
            "lines": "reference_curbs_utm.geojson",
        }
        if evaluated
        else None,
        "map_alignment": alignment.to_json() if alignment is not None else None,
        "combinations": [r.to_json() for r in rows],
        "summary": summary,
        "definitions": "curbkit/algorithms/evaluation.py module docstring; curve_* = the same metrics of the "
        "exported curves",
    }


def _export(layout: RunLayout, config: PipelineConfig, truth: GroundTruth, epsg: int, built_in: bool) -> dict:
    datum = BUILT_IN_DATUM if built_in else POSE_DATUM
    lines = export_lines(layout, config.main_combination, truth)
    exports = {k: str(v) for k, v in export_curbs(lines, epsg, layout.root, datum).items()}
    if truth.curbs:
        write_curbs_geojson(layout.reference, truth.reference_lines(), epsg)
        exports["reference"] = str(layout.reference)
    return exports


def _check(config: PipelineConfig, sems: tuple) -> None:
    sem, method, filt = config.main
    if sem not in sems or method not in config.methods or filt not in config.filters:
        raise ConfigError(
            f"main combination {config.main} is not among semantics {sems} x methods "
            f"{tuple(config.methods)} x filters {tuple(config.filters)}"
        )


def default_semantics(drive: Drive) -> tuple[str, ...]:
    """The semantic sources the main job compares: the shipped segmenter (``model``), the lidar
    curb detector (``lidar``), the segmenter checked by the lidar (``fused``) and, when the drive
    has label images, the ``oracle``; a drive without cameras: ``lidar`` alone."""
    if not drive.rig.cameras:
        return ("lidar",)
    has_labels = drive.labels_dir is not None and drive.labels_dir.is_dir()
    return ("model", "oracle", "lidar", "fused") if has_labels else ("model", "lidar", "fused")


def _ground_truth(drive: Drive, drive_dir, config: PipelineConfig) -> GroundTruth:
    """The drive's HD map, or the user's (``config.hdmap``, in the drive's CRS, clipped to the drive)."""
    trajectory = drive.poses.T_world_base[:, :3, 3].copy()
    curbs = drive.curbs
    if config.hdmap is None:  # the drive's own map: of this place? (a user's is clipped to the drive, and checked)
        check_near_drive(curbs, trajectory, f"{drive_dir}/hdmap_curbs.geojson")
    else:
        if drive.epsg is None:
            raise DriveError(f"{drive_dir}: drive.yaml has no field 'epsg' (the drive's UTM CRS): --map needs it")
        curbs = read_map(config.hdmap, drive.epsg, trajectory)
        log.info("HD map: %d curbs from %s", len(curbs), config.hdmap)
    if not curbs:
        log.warning("%s has no HD map: curbs are found, filtered and exported, not evaluated", drive_dir)
    reference_m = config.association.max_range_m if config.association.max_range_m > 0 else REFERENCE_M
    return GroundTruth(curbs, trajectory, reference_m)


#: fields of PipelineConfig that change what a run writes beside its results, not the results
_OUTPUT_ONLY = ("jobs", "report", "recording", "viewer")


def _result_config(config: PipelineConfig | dict) -> dict:
    d = config if isinstance(config, dict) else json.loads(json.dumps(to_dict(config), default=str))
    return {k: v for k, v in d.items() if k not in _OUTPUT_ONLY}


def load_run(out_dir: str | Path, drive_dir: str | Path, config: PipelineConfig = PipelineConfig()) -> RunResult | None:
    """A finished main job's result read back from its ``metrics.json``, without running or
    writing anything; ``None`` when there is none for this drive, this curbkit version and this
    config (the output-only fields aside: jobs, report, recording, viewer), when its candidates,
    clusters or filtered curbs are not those the stages would make now (another segmenter
    checkpoint, a regenerated drive, a new clustering or filter version: the stage keys differ),
    when its rows were scored by another evaluation version or when the main combination's curves
    are gone."""
    layout = RunLayout(Path(out_dir))
    try:
        metrics = json.loads(layout.metrics.read_text())
    except (OSError, ValueError):
        return None
    sems = tuple(metrics.get("summary", {}).get("semantics", ()))
    if sems and not config.semantics and config.main[0] not in sems:  # as _run substitutes it
        config = replace(config, main=(sems[0], *config.main[1:]))
    if (
        not sems
        or metrics.get("curbkit_version") != __version__
        or metrics.get("evaluation_version") != EVAL_VERSION
        or Path(metrics.get("summary", {}).get("drive", "")).resolve() != Path(drive_dir).resolve()
        or _result_config(metrics.get("config", {})) != _result_config(config)
        or not layout.filtered(config.main_combination).is_file()
    ):
        return None
    drive = DriveIdentity.of(drive_dir)
    for sem in sems:
        path, key = layout.candidates(sem), association_key(replace(config.association, semantics=sem), drive)
        if not path.is_file() or read_key(path) != key:
            return None
    if not _stages_current(layout, config, metrics["combinations"]):
        return None
    return RunResult(layout, [EvaluationRow.from_json(r) for r in metrics["combinations"]], metrics)


def _stages_current(layout: RunLayout, config: PipelineConfig, rows: list[dict]) -> bool:
    """Whether every combination's clusters and filtered curbs carry the keys the stages would
    give them now (a filter whose algorithm changed, with its parameters not, must run again)."""
    combos = [Combination(r["semantics"], r["clustering"], r["filter"]) for r in rows]
    for sem, method in dict.fromkeys((c.semantics, c.clustering) for c in combos):  # each clustering once
        if read_key(layout.curbs(sem, method)) != cluster_key(
            replace(config.cluster, method=method), layout.candidates(sem)
        ):
            return False
    for c in combos:
        curbs = layout.curbs(c.semantics, c.clustering)
        if c.filter != "none" and read_key(layout.filtered(c)) != filter_key(
            replace(config.filter, method=c.filter), curbs
        ):
            return False
    return True


def main_job(
    drive_dir: str | Path, out_dir: str | Path, config: PipelineConfig = PipelineConfig(), progress: bool = True
) -> RunResult:
    """The main job's result: read back when ``out_dir`` holds a finished run of this drive and
    config (:func:`load_run`: nothing is rewritten), else run (:func:`run_pipeline`).  What the
    notebooks call, so they reuse ``make run`` instead of redoing it."""
    return load_run(out_dir, drive_dir, config) or run_pipeline(drive_dir, out_dir, config, progress)


def run_pipeline(
    drive_dir: str | Path, out_dir: str | Path, config: PipelineConfig = PipelineConfig(), progress: bool = True
) -> RunResult:
    """See the module docstring.  One run at a time per ``out_dir`` (:class:`curbkit.io.files.OutputLock`)."""
    with OutputLock(out_dir, "the main job"):
        return _run(drive_dir, out_dir, config, progress)


class _Recording:
    """``pipeline.rrd`` written on a thread of the main process from the moment the main semantics'
    branches are done (:meth:`start`), while the other sources' branches, the export and the report
    go on; :meth:`join` waits for it and raises what it raised."""

    def __init__(self, drive_dir, layout: RunLayout, config: PipelineConfig, sems: tuple, truth: GroundTruth) -> None:
        self.drive_dir, self.layout, self.config, self.sems, self.truth = drive_dir, layout, config, sems, truth
        self.thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.seconds = 0.0

    def start(self, branches: dict) -> None:
        rows = _rows(branches, [(self.config.main[0], m) for m in self.config.methods], self.truth)
        self.thread = threading.Thread(
            target=self._write, args=(rows if self.truth.curbs else None,), name="curbkit-recording", daemon=True
        )
        self.thread.start()

    def _write(self, rows) -> None:
        t = time.perf_counter()
        try:
            with Drive.open(self.drive_dir) as drive:
                write_pipeline_recording(
                    drive,
                    self.layout,
                    self.config.main_combination,
                    rows,
                    methods=self.config.methods,
                    semantics=_recording_semantics(
                        self.layout, self.config.association, self.config.main[0], self.sems
                    ),
                    sources=self.sems,
                    progress=False,  # beside the stages' bar
                    sink=self.config.viewer,
                )
        except BaseException as e:  # noqa: BLE001 - raised by join, in the main thread
            self.error = e
        self.seconds = round(time.perf_counter() - t, 1)

    def join(self, branches: dict | None = None, raise_error: bool = True) -> float:
        """The recording's seconds once written (started now on ``branches`` if it was not yet)."""
        if self.thread is None and branches is not None:
            self.start(branches)
        if self.thread is not None:
            self.thread.join()
        if self.error is not None and raise_error:
            raise self.error
        return self.seconds


def _run(drive_dir, out_dir, config: PipelineConfig, progress: bool) -> RunResult:
    layout, clock = RunLayout(Path(out_dir)), StageClock()
    with Drive.open(drive_dir) as drive:
        sems = tuple(config.semantics) or default_semantics(drive)
        if not config.semantics and config.main[0] not in sems:
            config = replace(config, main=(sems[0], *config.main[1:]))
        _check(config, sems)
        truth = _ground_truth(drive, drive_dir, config)
        epsg, n_frames, pose_checks = drive.epsg, len(drive), drive.pose_checks
        built_in = (drive.manifest or {}).get("generator") == "curbkit built-in drive"
        recording = _Recording(drive_dir, layout, config, sems, truth) if config.recording else None
        try:
            seconds, branches = _run_stages(
                drive, Path(drive_dir), layout, sems, config, truth, progress, recording.start if recording else None
            )
            about = (n_frames, epsg, built_in, pose_checks)
            result = _results(layout, config, truth, drive_dir, sems, about, seconds, branches, clock)
            summary = result.metrics["summary"]
            summary["seconds"] = clock.total()
            atomic_write_json(layout.metrics, result.metrics)  # before the recording, which may fail
        except BaseException:
            if recording is not None:
                recording.join(raise_error=False)  # no thread goes on writing into a failed run
            raise
    if recording is not None:
        clock.seconds["recording"] = recording.join(branches)
    summary["seconds"] = clock.total()
    atomic_write_json(layout.metrics, result.metrics)
    return result


def _rows(branches: dict, keys: list[tuple[str, str]], truth: GroundTruth) -> list[EvaluationRow]:
    """Table II rows of the branches ``keys`` ((semantics, method)), with the map's kerb-line count."""
    gt_runs = truth.summary()["runs"] if truth.curbs else 0
    return [EvaluationRow.from_json({**row, "gt_runs": gt_runs}) for k in keys for row in branches[k]["rows"]]


def _results(layout, config, truth, drive_dir, sems, about, seconds, branches, clock) -> RunResult:
    """The branches' rows into Table II, the exports, ``metrics.json``'s content, the tables and the
    report; ``about``: the drive's frame count, EPSG code, whether it is built in, its pose checks."""
    n_frames, epsg, built_in, pose_checks = about
    clock.seconds.update(seconds)
    frames = {sem: association_summary(layout.candidates(sem), n_frames) for sem in sems}
    alignment = check_map_alignment(layout.candidates(config.main[0]), truth) if truth.curbs else None
    if alignment is not None:
        (log.warning if alignment.shifted else log.info)("%s", alignment.message)
    rows = _rows(branches, [(s, m) for s in sems for m in config.methods], truth)
    for b in branches.values():
        clock.seconds.update(b["seconds"])
    summary = _summary(
        drive_dir, layout, sems, frames, rows, branches, _export(layout, config, truth, epsg, built_in), clock.seconds
    )
    summary["poses"] = pose_checks  # out of order (sorted), duplicates and jumps (dropped), counted
    result = RunResult(layout, rows, _metrics(config, truth, drive_dir, rows, summary, alignment))
    write_tables(layout, rows, evaluated=result.evaluated, main=config.main_combination)
    if config.report and result.evaluated:
        with clock("report"):
            write_report(layout, result.metrics, rows, truth.curbs, truth.trajectory, config.main_combination)
    return result
