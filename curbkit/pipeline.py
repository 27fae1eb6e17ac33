"""The main job: association, clustering, filtering, evaluation, export and report, end to end.

``run_pipeline(drive_dir, out_dir)`` runs, for each semantic source (the shipped segmenter
``model``, and the ``oracle`` when the drive has label images), the association stage, every
clustering method's tracker and every filter (``none``, ``delaunay``, ``ransac``), evaluates
every combination against the drive's HD map (:mod:`curbkit.algorithms.evaluation`), and writes to ``out_dir``:

* ``table2.md`` / ``table2.json``: the paper's Table II and the stronger metrics per combination;
* ``metrics.json``: every metric of every combination, the main and the best combination, the
  reference ground truth, the summary of counts (frames read and skipped with their reasons,
  candidates, curbs, filter outcomes) and the seconds per stage;
* ``curbs.geojson`` (WGS84), ``curbs_utm.geojson``, ``curbs.osm`` (Lanelet2): the curves of the
  main combination (``model`` semantics, DBSCAN, Delaunay filtering), one line per axis piece;
* ``reference_curbs_utm.geojson``: the ground truth the metrics count (the HD-map curb within
  the range limit of the trajectory), in the HD map's format;
* ``report.md`` with the table and the key plots as PNG beside it (``report/``);
* ``pipeline.rrd``: one rerun recording of every stage, written from the artifacts;
* the stages' own artifacts in sub-directories, each reused when finished, so a re-run (or an
  interrupted one) resumes: ``associate-<semantics>/``, ``cluster-<semantics>-<method>/``,
  ``cluster-<semantics>-<method>-<filter>/``, ``evaluation/<combination>.json``.

The branches after the association (one per semantics x clustering method: its tracker, both
filters and the three evaluations) are independent; they run in ``jobs`` worker processes.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml
from tqdm.auto import tqdm

from curbkit.stages.association import Candidates, event_counts, run_associate
from curbkit.stages.association import AssociationConfig
from curbkit.algorithms.clustering import ClusterConfig
from curbkit.stages.filtering import FilterConfig
from curbkit.stages.clustering import CurbClusters, run_cluster
from curbkit.io.drive import Drive
from curbkit.algorithms.evaluation import (REFERENCE_M, assign_automatic, evaluate_points, normalized_l2, reference_mask, sample_curbs,
                       sample_polylines)
from curbkit.stages.filtering import FilteredCurbs, run_filter
from curbkit.io.curbmap import export_curbs
from curbkit.io.files import atomic_write_text
from curbkit.io.hdmap import CurbLine
from curbkit.algorithms.ground_truth import curb_runs

__all__ = ["run_pipeline", "evaluate_combination", "MAIN", "METHODS", "FILTERS", "table_markdown", "EVAL_VERSION"]

log = logging.getLogger(__name__)
MAIN = ("model", "dbscan", "delaunay")
METHODS = ("dbscan", "optics", "agglomerative", "birch")
FILTERS = ("none", "delaunay", "ransac")
PR_TOLERANCES = tuple(np.round(np.arange(0.05, 0.501, 0.05), 2))
#: bumped whenever the evaluation changes, so cached evaluations are recomputed
EVAL_VERSION = 7


def evaluate_combination(curb_points: list[np.ndarray], curves: list[np.ndarray], curbs: list[CurbLine],
                         trajectory: np.ndarray | None, reference_m: float | None = REFERENCE_M,
                         extent_points: list[np.ndarray] | None = None) -> dict:
    """The paper's columns and the stronger metrics for one set of detected curbs:
    ``curb_points`` per curb (the detected points), ``curves`` (every polyline of the map they
    give), against the HD-map ``curbs`` (reference: within ``reference_m`` of ``trajectory``);
    ``extent_points``: the same curbs before filtering (the map part each stands for)."""
    pts = np.concatenate(curb_points) if curb_points else np.zeros((0, 3))
    kept = [i for i, p in enumerate(curb_points) if len(p)]
    auto = assign_automatic([curb_points[i] for i in kept], curbs,
                            extent_points=None if extent_points is None else [extent_points[i] for i in kept])
    cds = [cd for _, cd in auto if np.isfinite(cd)]
    unassigned = sum(g < 0 for g, _ in auto)
    m = evaluate_points(pts, curbs, trajectory=trajectory, reference_m=reference_m, pr_tolerances=PR_TOLERANCES)
    l2 = normalized_l2(pts, curbs)
    m.update({"curbs_found": len(kept), "curbs_far_from_the_map": int(unassigned), "chamfer_auto_m2": float(np.mean(cds)) if cds else float("nan"),
              "chamfer_auto_median_m2": float(np.median(cds)) if cds else float("nan"),
              "normalized_l2_manual_m": l2["normalized_l2_m"], "per_segment": l2["per_segment"]})
    c = evaluate_points(sample_polylines(curves), curbs, trajectory=trajectory, reference_m=reference_m)
    m.update({f"curve_{k}": c[k] for k in ("detections", "chamfer_m2", "precision@0.1", "precision@0.2",
                                           "precision@0.3", "recall@0.2", "completeness", "completeness_all",
                                           "lateral_median_m", "lateral_p95_m")})
    m["curve_length_m"] = _curve_length(curves)
    return m


def table_markdown(rows: list[dict]) -> str:
    head = ("| semantics | clustering | filter | Chamfer (auto, mean over curbs, m²) | Chamfer (median) | detected points | "
            "normalized L2 (manual, m) | precision@0.2 | recall@0.2 | F1@0.2 | completeness | lateral median (m) | "
            "curve precision@0.2 | curve completeness | curbs / GT runs |")
    lines = [head, "|" + "---|" * 15]
    for r in rows:
        lines.append(f"| {r['semantics']} | {r['clustering']} | {r['filter']} | {r['chamfer_auto_m2']:.4f} | "
                     f"{r['chamfer_auto_median_m2']:.4f} | "
                     f"{r['detections']:,} | {r['normalized_l2_manual_m']:.3f} | {r['precision@0.2']:.3f} | "
                     f"{r['recall@0.2']:.3f} | {r['f1@0.2']:.3f} | {r['completeness']:.3f} | "
                     f"{r['lateral_median_m']:.3f} | {r['curve_precision@0.2']:.3f} | {r['curve_completeness']:.3f} | "
                     f"{r['curbs_found']} / {r['gt_runs']} |")
    return "\n".join(lines)


def _curves_none(clusters: CurbClusters) -> list[np.ndarray]:
    from curbkit.algorithms.clustering import principal_path

    out = []
    for g in clusters.groups():
        p = principal_path(clusters.points_utm[g])
        out.append(np.vstack([p.nodes, p.nodes[:1]]) if p.closed and len(p.nodes) > 2 else p.nodes)
    return out


def _axis_lines(filtered: FilteredCurbs, clusters: CurbClusters) -> list[CurbLine]:
    lines = []
    for i, pieces in enumerate(filtered.curves()):
        for k, ax in enumerate(pieces):
            if len(ax) < 2:
                continue
            closed = bool(filtered.curbs["closed"][i]) and k == 0
            name = f"curb_{i:04d}" + (f"_{k}" if k else "")
            lines.append(CurbLine(name, ax, {"curb": i, "piece": k, "lowered": bool(clusters.curbs["lowered"][i]),
                                             "closed": closed, "points": int(filtered.curbs["points_kept"][i]),
                                             "status": str(filtered.curbs["status"][i])}))
    return lines


def _stamp(path: Path) -> str:
    st = path.stat()
    return f"{path.resolve()}:{st.st_mtime_ns}:{st.st_size}"


def _branch(out: Path, sem: str, method: str, cand_path: Path, cluster_cfg: ClusterConfig, filters: tuple,
            filter_params: dict, curbs: list[CurbLine], trajectory: np.ndarray, reference_m: float,
            truth_key: str, worker: bool = False) -> dict:
    """One semantics x clustering method: the tracker, the filters, the evaluations (each cached;
    ``truth_key`` digests the ground truth and trajectory the evaluations depend on)."""
    if worker:
        logging.getLogger().setLevel(logging.WARNING)  # a worker's INFO lines would interleave with the bar
    res = {"rows": [], "seconds": {}}
    t = time.perf_counter()
    curbs_path = run_cluster(replace(cluster_cfg, method=method), cand_path, out / f"cluster-{sem}-{method}",
                             progress=False)
    res["seconds"][f"cluster-{sem}-{method}"] = round(time.perf_counter() - t, 1)
    res["noise_points"] = (yaml.safe_load((curbs_path.parent / "clustering.yaml").read_text()) or {}).get("noise_points")
    clusters = None
    for filt in filters:
        t = time.perf_counter()
        fpath = curbs_path if filt == "none" else run_filter(
            FilterConfig(method=filt, params=dict(filter_params.get(filt, {}))), curbs_path,
            out / f"cluster-{sem}-{method}-{filt}", progress=False)
        res["seconds"][f"filter-{sem}-{method}-{filt}"] = round(time.perf_counter() - t, 1)
        t = time.perf_counter()
        key = hashlib.sha256(json.dumps([_stamp(fpath), EVAL_VERSION, reference_m, truth_key]).encode()).hexdigest()[:16]
        cache = out / "evaluation" / f"{sem}-{method}-{filt}.json"
        row = None
        if cache.exists():
            try:
                got = json.loads(cache.read_text())
                row = got["row"] if got.get("key") == key else None
            except (ValueError, KeyError):
                row = None
        if row is None:
            clusters = clusters or CurbClusters.load(curbs_path)
            unfiltered = [clusters.points_utm[g] for g in clusters.groups()]
            if filt == "none":
                groups, curves, statuses = unfiltered, _curves_none(clusters), {}
            else:
                f = FilteredCurbs.load(fpath)
                groups = [f.points_utm[g] for g in f.groups()]
                curves = [c for pieces in f.curves() for c in pieces]
                st, n = np.unique([str(x).split(" (")[0] for x in f.curbs["status"]], return_counts=True)
                statuses = {str(a): int(b) for a, b in zip(st, n)}
            if curbs:
                m = evaluate_combination(groups, curves, curbs, trajectory, reference_m, extent_points=unfiltered)
            else:  # no HD map: the curbs are found, filtered and exported, not scored
                m = {"detections": int(sum(len(g) for g in groups)), "curbs_found": int(sum(len(g) > 0 for g in groups)),
                     "curve_length_m": _curve_length(curves)}
            row = {"semantics": sem, "clustering": method, "filter": filt, **m, "filter_status": statuses}
            cache.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(cache, json.dumps({"key": key, "row": row}))
        res["seconds"][f"evaluate-{sem}-{method}-{filt}"] = round(time.perf_counter() - t, 1)
        res["rows"].append(row)
    return res


def _truth_key(curbs: list[CurbLine], trajectory: np.ndarray) -> str:
    h = hashlib.sha256(np.ascontiguousarray(trajectory, dtype=np.float64).tobytes())
    for c in curbs:
        h.update(np.ascontiguousarray(c.points_utm, dtype=np.float64).tobytes())
        h.update(json.dumps(c.properties, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def _curve_length(curves: list[np.ndarray]) -> float:
    return float(sum(np.linalg.norm(np.diff(c, axis=0), axis=1).sum() for c in curves if len(c) > 1))


def _reference_lines(curbs: list[CurbLine], trajectory: np.ndarray, reference_m: float) -> list[CurbLine]:
    """The parts of the HD-map curbs within ``reference_m`` of the trajectory, as lines (what the
    metrics count as ground truth), for anyone who recomputes them."""
    out = []
    for c in curbs:
        s = sample_curbs([c], 0.1)[0]
        s = np.vstack([s, c.points_utm[-1:]])
        inside = reference_mask(s, trajectory, reference_m)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(int), [0]])))
        for k, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
            if b - a >= 2:
                whole = bool(inside.all() and c.properties.get("closed", False))
                out.append(CurbLine(f"{c.id}" + (f"_{k}" if k else ""), s[a:b],
                                    {**c.properties, "closed": whole, "source": c.id}))
    return out


def _reference(curbs: list[CurbLine], trajectory: np.ndarray, reference_m: float) -> dict:
    samples, seg, w = sample_curbs(curbs, 0.1)
    ref = reference_mask(samples, trajectory, reference_m)
    runs = curb_runs(curbs)
    per_seg = np.bincount(seg[ref], weights=w[ref], minlength=len(curbs))
    return {"definition": f"HD-map curb length within {reference_m:g} m of the driven trajectory (ground plane)",
            "range_m": reference_m, "length_m": round(float(w[ref].sum()), 1),
            "map_length_m": round(float(w.sum()), 1), "segments": int((per_seg > 0).sum()),
            "segments_total": len(curbs), "runs": int(len(np.unique(runs[per_seg > 0]))),
            "segment_length_m": {c.id: round(float(x), 2) for c, x in zip(curbs, per_seg) if x > 0}}


def run_pipeline(drive_dir: str | Path, out_dir: str | Path, semantics: tuple | None = None, methods=METHODS,
                 filters=FILTERS, progress: bool = True, main: tuple = MAIN, jobs: int = 2,
                 association: AssociationConfig = AssociationConfig(), cluster: ClusterConfig = ClusterConfig(),
                 filter_params: dict | None = None, report: bool = True, recording: bool = True) -> dict:
    """See the module docstring.  ``semantics`` None: ``model``, plus ``oracle`` when the drive
    has label images; ``main`` = (semantics, clustering, filter) of the exported curbs;
    ``association`` / ``cluster``: base configs (their ``semantics`` / ``method`` are replaced);
    ``filter_params``: filter name -> parameters."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    seconds: dict[str, float] = {}
    filter_params = filter_params or {}
    with Drive.open(drive_dir) as drive:
        has_labels = drive.labels_dir is not None and drive.labels_dir.is_dir()
        sems = tuple(semantics) if semantics else (("model", "oracle") if has_labels else ("model",))
        if main[0] not in sems or main[1] not in methods or main[2] not in filters:
            raise ValueError(f"main combination {main} is not among semantics {sems} x methods {tuple(methods)} x "
                             f"filters {tuple(filters)}")
        if not drive.curbs:
            log.warning("%s has no HD map: curbs are found, filtered and exported, not evaluated", drive_dir)
        curbs, trajectory, epsg = drive.curbs, drive.poses.T_world_base[:, :3, 3].copy(), drive.epsg
        reference_m = association.max_range_m if association.max_range_m > 0 else REFERENCE_M
        n_frames = len(drive)
        cand_paths, frames = {}, {}
        for sem in sems:
            t = time.perf_counter()
            cand_paths[sem] = run_associate(replace(association, semantics=sem), drive, out / f"associate-{sem}",
                                            progress=progress)
            seconds[f"associate-{sem}"] = round(time.perf_counter() - t, 1)
    for sem, path in cand_paths.items():
        c = Candidates.load(path)
        fr, events = c.frames, c.meta.get("events", [])
        frames[sem] = {"frames_in_drive": n_frames, "frames_read": int(len(fr["index"])), **event_counts(events),
                       "candidates": int(len(c)), "points_dropped_outside_poses": int(fr["dropped_time"].sum()),
                       "points_dropped_nonfinite": int(fr["dropped_nonfinite"].sum()),
                       "frames_with_nonfinite_points": int((fr["dropped_nonfinite"] > 0).sum()),
                       "skip_reasons": sorted({e["reason"] for e in events if e["kind"] != "no curb pixels"})[:20]}
    evaluated = bool(curbs)
    ref = _reference(curbs, trajectory, reference_m) if evaluated else {}
    tasks = [(sem, method) for sem in sems for method in methods]
    slow_first = sorted(tasks, key=lambda t: t[1] != "optics")  # the longest branches first: no lone tail
    truth_key = _truth_key(curbs, trajectory)
    work = [(out, sem, method, cand_paths[sem], cluster, tuple(filters), filter_params, curbs, trajectory, reference_m,
             truth_key) for sem, method in slow_first]
    results = {}
    bar = tqdm(total=len(tasks), desc="cluster, filter, evaluate", unit="branch", disable=not progress)
    if jobs > 1 and len(tasks) > 1:
        from joblib import Parallel, delayed

        par = Parallel(n_jobs=min(jobs, len(tasks)), return_as="generator_unordered")
        for res in par(delayed(_branch)(*w, worker=True) for w in work):
            results[(res["rows"][0]["semantics"], res["rows"][0]["clustering"])] = res
            bar.update(1)
    else:
        for w in work:
            res = _branch(*w)
            results[(w[1], w[2])] = res
            bar.update(1)
    bar.close()
    rows = [r for key in tasks for r in results[key]["rows"]]
    for key in tasks:
        seconds.update(results[key]["seconds"])
    for r in rows:
        r["gt_runs"] = ref.get("runs", 0)
    # the main combination's curves, exported
    sem, method, filt = main
    fdir = out / f"cluster-{sem}-{method}" if filt == "none" else out / f"cluster-{sem}-{method}-{filt}"
    clusters = CurbClusters.load(out / f"cluster-{sem}-{method}" / "curbs.npz")
    if filt == "none":
        lines = [CurbLine(f"curb_{i:04d}", c, {"curb": i, "piece": 0}) for i, c in enumerate(_curves_none(clusters))
                 if len(c) >= 2]
    else:
        lines = _axis_lines(FilteredCurbs.load(fdir / "filtered.npz"), clusters)
    exports = {k: str(v) for k, v in export_curbs(lines, epsg, out).items()}
    if evaluated:
        from curbkit.io.hdmap import write_curbs_geojson

        write_curbs_geojson(out / "reference_curbs_utm.geojson", _reference_lines(curbs, trajectory, reference_m), epsg)
        exports["reference"] = str(out / "reference_curbs_utm.geojson")
    main_row = next(r for r in rows if (r["semantics"], r["clustering"], r["filter"]) == tuple(main))
    filtered_rows = [r for r in rows if r["filter"] != "none"]
    best = max(filtered_rows or rows, key=lambda r: r["f1@0.2"]) if evaluated else None
    summary = {"drive": str(drive_dir), "out": str(out), "semantics": list(sems), "frames": frames,
               "curbs": {f"{r['semantics']}/{r['clustering']}/{r['filter']}": r["curbs_found"] for r in rows},
               "filter_status": {f"{r['semantics']}/{r['clustering']}/{r['filter']}": r["filter_status"]
                                 for r in rows if r["filter"] != "none"},
               "noise_points": {f"{s}/{m}": results[(s, m)]["noise_points"] for s, m in tasks},
               "exports": exports, "seconds_per_stage": seconds}
    table_rows = [{k: v for k, v in r.items() if k not in ("per_segment", "pr_curve")} for r in rows]
    metrics = {"main": {k: v for k, v in main_row.items() if k != "per_segment"},
               "main_combination": dict(zip(("semantics", "clustering", "filter"), main)),
               "evaluated": evaluated,
               "best_by_f1@0.2": {k: best[k] for k in ("semantics", "clustering", "filter", "f1@0.2", "precision@0.2",
                                                       "completeness", "chamfer_auto_m2", "normalized_l2_manual_m")}
               if best else None,
               "reference": {**ref, "hdmap": str(Path(drive_dir) / "hdmap_curbs.geojson"),
                             "lines": "reference_curbs_utm.geojson"} if evaluated else None,
               "combinations": rows, "summary": summary,
               "definitions": "curbkit/evaluate.py module docstring; curve_* = the same metrics of the exported curves"}
    atomic_write_text(out / "table2.json", json.dumps(table_rows, indent=1))
    if not evaluated:  # an earlier run's scores would sit beside this unscored one
        for stale in ("table2.md", "report.md", "reference_curbs_utm.geojson"):
            (out / stale).unlink(missing_ok=True)
    if evaluated:
        atomic_write_text(out / "table2.md", "# Table II on the built-in drive\n\n" + table_markdown(rows) + "\n")
    summary["seconds"] = round(time.perf_counter() - t0, 1)
    if report and evaluated:
        t = time.perf_counter()
        from curbkit.report.markdown import write_report

        write_report(out, metrics, curbs, trajectory, clusters, main)
        seconds["report"] = round(time.perf_counter() - t, 1)
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=1))  # before the recording, which may fail
    if recording:
        t = time.perf_counter()
        from curbkit.viz.rerun_log import write_pipeline_recording

        with Drive.open(drive_dir) as drive:
            write_pipeline_recording(drive, out, main, methods=methods, progress=progress,
                                     table=rows if evaluated else None, association=association)
        seconds["recording"] = round(time.perf_counter() - t, 1)
    summary["seconds"] = round(time.perf_counter() - t0, 1)
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=1))
    return metrics
