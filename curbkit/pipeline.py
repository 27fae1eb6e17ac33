"""The main job: association, clustering, filtering, evaluation and export, end to end.

``run_pipeline(drive_dir, out_dir)`` runs, for each semantic source (the shipped segmenter
``model``, and the ``oracle``), the association stage, every clustering method's tracker and
every filter (``none``, ``delaunay``, ``ransac``), evaluates every combination against the
drive's HD map (:mod:`curbkit.evaluate`), and writes to ``out_dir``:

* ``table2.md`` / ``table2.json``: the paper's Table II and the stronger metrics per combination;
* ``metrics.json``: every metric of every combination, the best combination, stage counts;
* ``curbs.geojson`` (WGS84), ``curbs_utm.geojson``, ``curbs.osm`` (Lanelet2): the filtered curbs of
  the main combination (``model`` semantics, DBSCAN, Delaunay filtering), one line per curb axis;
* ``report.md`` with the table and the key plots as PNG beside it;
* the stages' own artifacts in sub-directories (each reused when finished: a re-run resumes).
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np

from .candidates import Candidates, run_associate
from .config import AssociationConfig, ClusterConfig, FilterConfig
from .curbs import CurbClusters, run_cluster
from .dataset import Drive
from .evaluate import assign_automatic, evaluate_points, normalized_l2
from .filtering import FilteredCurbs, run_filter
from .io.curbmap import export_curbs
from .io.files import atomic_write_text
from .io.hdmap import CurbLine
from .metrics import ground_truth_segments

__all__ = ["run_pipeline", "evaluate_combination", "MAIN", "table_markdown"]

log = logging.getLogger(__name__)
MAIN = ("model", "dbscan", "delaunay")
METHODS = ("dbscan", "optics", "agglomerative", "birch")
FILTERS = ("none", "delaunay", "ransac")


def evaluate_combination(curb_points: list[np.ndarray], drive: Drive, observed: np.ndarray) -> dict:
    """The paper's columns and the stronger metrics for one set of detected curbs."""
    pts = np.concatenate(curb_points) if curb_points else np.zeros((0, 3))
    curbs = drive.curbs
    auto = assign_automatic(curb_points, curbs)
    cds = [cd for _, cd in auto if np.isfinite(cd)]
    m = evaluate_points(pts, curbs, trajectory=drive.poses.T_world_base[:, :3, 3], observed=observed)
    m.update({"curbs_found": len(curb_points), "segments_observed": int(observed.sum()),
              "segments_total": len(curbs), "chamfer_auto_m2": float(np.mean(cds)) if cds else float("nan"),
              "chamfer_auto_median_m2": float(np.median(cds)) if cds else float("nan"),
              "normalized_l2_manual_m": normalized_l2(pts, curbs)["normalized_l2_m"]})
    return m


def table_markdown(rows: list[dict]) -> str:
    head = ("| semantics | clustering | filter | Chamfer (auto, mean over curbs, m²) | Chamfer (median) | detected points | "
            "normalized L2 (manual, m) | precision@0.2 | recall@0.2 | F1@0.2 | completeness | lateral median (m) | "
            "curbs / GT segments |")
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        lines.append(f"| {r['semantics']} | {r['clustering']} | {r['filter']} | {r['chamfer_auto_m2']:.4f} | "
                     f"{r['chamfer_auto_median_m2']:.4f} | "
                     f"{r['detections']:,} | {r['normalized_l2_manual_m']:.3f} | {r['precision@0.2']:.3f} | "
                     f"{r['recall@0.2']:.3f} | {r['f1@0.2']:.3f} | {r['completeness']:.3f} | "
                     f"{r['lateral_median_m']:.3f} | {r['curbs_found']} / {r['segments_observed']} |")
    return "\n".join(lines)


def _axis_lines(filtered: FilteredCurbs, clusters: CurbClusters) -> list[CurbLine]:
    lines = []
    for i in range(len(filtered)):
        ax = filtered.axis(i)
        if len(ax) < 2:
            continue
        closed = bool(filtered.curbs["closed"][i])
        if closed:
            ax = np.vstack([ax, ax[:1]])
        lines.append(CurbLine(f"curb_{i:04d}", ax, {"lowered": bool(clusters.curbs["lowered"][i]), "closed": closed,
                                                    "points": int(filtered.curbs["points_kept"][i]),
                                                    "status": str(filtered.curbs["status"][i])}))
    return lines


def run_pipeline(drive_dir: str | Path, out_dir: str | Path, semantics=("model", "oracle"), methods=METHODS,
                 filters=FILTERS, progress: bool = True, rec=None, main: tuple = MAIN,
                 association: AssociationConfig = AssociationConfig(), cluster: ClusterConfig = ClusterConfig()) -> dict:
    """See the module docstring; ``main`` = (semantics, clustering, filter) of the exported curbs;
    ``association`` / ``cluster``: base configs (their ``semantics`` / ``method`` are replaced)."""
    from dataclasses import replace

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    summary = {"drive": str(drive_dir), "stages": {}, "frames": {}}
    rows = []
    with Drive.open(drive_dir) as drive:
        epsg = drive.epsg
        for sem in semantics:
            t = time.perf_counter()
            cand_path = run_associate(replace(association, semantics=sem), drive, out / f"associate-{sem}", rec=rec,
                                      progress=progress, rec_image_every=10)
            cands = Candidates.load(cand_path)
            fr = cands.frames
            summary["frames"][sem] = {"frames": int(len(fr["index"])), "candidates": int(len(cands)),
                                      "points_dropped_time": int(fr["dropped_time"].sum()),
                                      "points_dropped_nonfinite": int(fr["dropped_nonfinite"].sum()),
                                      "images_skipped": len(drive.skipped)}
            summary["stages"][f"associate-{sem}"] = round(time.perf_counter() - t, 1)
            seg = ground_truth_segments(cands.points_utm, drive.curbs)
            observed = np.zeros(len(drive.curbs), bool)
            ids, counts = np.unique(seg[seg >= 0], return_counts=True)
            observed[ids[counts >= 30]] = True
            for method in methods:
                t = time.perf_counter()
                curbs_path = run_cluster(replace(cluster, method=method), cand_path, out / f"cluster-{sem}-{method}",
                                         progress=progress)
                clusters = CurbClusters.load(curbs_path)
                summary["stages"][f"cluster-{sem}-{method}"] = round(time.perf_counter() - t, 1)
                for filt in filters:
                    t = time.perf_counter()
                    if filt == "none":
                        groups = [clusters.points_utm[g] for g in clusters.groups()]
                    else:
                        fpath = run_filter(FilterConfig(method=filt), curbs_path, out / f"cluster-{sem}-{method}-{filt}",
                                           progress=progress)
                        f = FilteredCurbs.load(fpath)
                        groups = [f.points_utm[g] for g in f.groups() if len(g)]
                        if (sem, method, filt) == tuple(main):
                            summary["exports"] = {k: str(v) for k, v in
                                                  export_curbs(_axis_lines(f, clusters), epsg, out).items()}
                    m = evaluate_combination(groups, drive, observed)
                    summary["stages"][f"filter+evaluate-{sem}-{method}-{filt}"] = round(time.perf_counter() - t, 1)
                    rows.append({"semantics": sem, "clustering": method, "filter": filt, **m})
                    log.info("%s/%s/%s: CD %.4f, precision@0.2 %.3f, completeness %.3f", sem, method, filt,
                             m["chamfer_auto_m2"], m["precision@0.2"], m["completeness"])
    summary["seconds"] = round(time.perf_counter() - t0, 1)
    main_row = next((r for r in rows if (r["semantics"], r["clustering"], r["filter"]) == tuple(main)), None)
    filtered_rows = [r for r in rows if r["filter"] != "none"]
    best = max(filtered_rows or rows, key=lambda r: r["f1@0.2"]) if rows else None
    metrics = {"combinations": rows, "main": main_row, "best_by_f1@0.2": best, "summary": summary,
               "definitions": "curbkit/evaluate.py module docstring"}
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2))
    atomic_write_text(out / "table2.json", json.dumps(rows, indent=2))
    atomic_write_text(out / "table2.md", "# Table II on the built-in drive\n\n" + table_markdown(rows) + "\n")
    return metrics
