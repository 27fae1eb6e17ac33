"""The clustering defaults' search: each method's own parameters, chosen on a training drive.

On the built-in drive DBSCAN (eps 1 m), OPTICS (a 1 m reachability cut) and single-linkage
agglomerative clustering at 1 m all reduce to single linkage at 1 m over the same voxel centroids,
so a comparison of the four methods with those parameters compares one method with itself.
:func:`search_clustering` runs the tracker over one drive's candidates with every parameter set of
:data:`SEARCH_GRID` (each method's own knobs: DBSCAN's radius and core count, OPTICS's xi
extraction, agglomerative's linkage, BIRCH's subcluster radius) and scores the curbs against the
HD map with

    score = harmonic mean of (purity, completeness, count agreement, precision@0.2, 1 / fragmentation)

(:func:`curbkit.algorithms.ground_truth.clustering_scores`: mean purity of the curbs, mean
completeness of the ground-truth runs, ``min(r, 1/r)`` of the curbs-found / runs ratio ``r``; the
share of the clustered points within 0.2 m of a curb, which is what the noise a method drops buys;
and the per-frame fragmentation, :func:`frame_fragmentation`: the tracker joins pieces of a curb
across frames, not within one, so a method that cuts each frame's curb into pieces (Ward linkage,
a fine BIRCH tree) can score well over a whole drive and still leave the last frames, or a
single-sweep user, with a curb in pieces).
:func:`best_parameters` picks each method's best set; the defaults in
:mod:`curbkit.algorithms.clustering` are that pick on the training drive (default preset, seed 1,
``model`` semantics: ``python benchmarks/search_clustering.py``), never on a drive Table II is
reported on.

Rows are written to ``out`` (JSON, atomically) after every parameter set, so a re-run resumes; a
row is recomputed when the candidates or the tracker change (its key).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from tqdm.auto import tqdm

from curbkit.algorithms.clustering import ALGORITHM_VERSION, ClusterConfig
from curbkit.algorithms.evaluation import evaluate_points
from curbkit.algorithms.ground_truth import clustering_scores, curb_runs, ground_truth_segments
from curbkit.config import to_dict
from curbkit.geometry.arrays import group_rows
from curbkit.io.artifacts import Candidates, stage_key, upstream_key
from curbkit.io.files import atomic_write_json
from curbkit.io.hdmap import CurbLine
from curbkit.stages.clustering import track

__all__ = [
    "SEARCH_GRID",
    "method_config",
    "search_clustering",
    "best_parameters",
    "search_score",
    "frame_fragmentation",
    "where_methods_differ",
    "FAR_M",
]

#: bumped whenever a search row's columns change, so rows of an older search are recomputed
SEARCH_VERSION = 2

#: a ground-truth run is "far" when the median distance of its candidates from the route exceeds this (m)
FAR_M = 7.0

#: per method the parameter sets tried (overrides of its dataclass's fields); the first is the paper-like
#: single-linkage-at-1-m setting every method shared before the search
SEARCH_GRID: dict[str, list[dict]] = {
    "dbscan": [
        {"eps": 1.0, "min_samples": 5},
        *({"eps": e, "min_samples": m} for e in (0.5, 0.75, 1.5) for m in (3, 10)),
    ],
    "optics": [
        {"cluster_method": "dbscan", "eps": 1.0, "max_eps": 1.0, "min_samples": 5},
        *(
            {"cluster_method": "xi", "xi": x, "max_eps": 2.0, "min_samples": m}
            for x in (0.02, 0.05, 0.1)
            for m in (5, 10)
        ),
    ],
    "agglomerative": [
        {"linkage": "single", "distance_threshold": 1.0},
        {"linkage": "single", "distance_threshold": 0.5},
        {"linkage": "single", "distance_threshold": 1.5},
        {"linkage": "average", "distance_threshold": 2.0},
        {"linkage": "average", "distance_threshold": 4.0},
        {"linkage": "complete", "distance_threshold": 4.0},
        {"linkage": "ward", "distance_threshold": 8.0},
    ],
    "birch": [
        {"threshold": 0.25, "distance_threshold": 1.0},
        *({"threshold": t, "distance_threshold": d} for t in (0.1, 0.5) for d in (0.75, 1.5)),
    ],
}


def search_score(row: dict) -> float:
    """The harmonic mean of purity, completeness, count agreement, precision@0.2 and one over the
    per-frame fragmentation (0 when any is 0)."""
    r = row["count_ratio"]
    parts = np.array(
        [
            row["purity"],
            row["completeness"],
            min(r, 1 / r) if r > 0 else 0.0,
            row["precision@0.2"],
            1 / max(row["frame_fragmentation"], 1.0),
        ]
    )
    parts = np.nan_to_num(parts)
    return float(len(parts) / np.sum(1 / parts)) if np.all(parts > 0) else 0.0


def method_config(method: str, overrides: dict | None = None, base: ClusterConfig = ClusterConfig()) -> ClusterConfig:
    """``base`` with ``method`` chosen and its parameters' fields ``overrides`` replaced."""
    params = replace(getattr(base, method), **(overrides or {}))
    return replace(base, method=method, **{method: params})


def search_clustering(
    candidates_path: str | Path,
    curbs: list[CurbLine],
    out: str | Path,
    grid: dict[str, list[dict]] = SEARCH_GRID,
    base: ClusterConfig = ClusterConfig(),
    progress: bool = True,
) -> list[dict]:
    """One row per method and parameter set of ``grid``: the parameters, the clustering scores, the
    clustered points' precision@0.2 and completeness, the search score and the seconds; written to
    ``out`` after each (resumed from it)."""
    candidates_path, out = Path(candidates_path), Path(out)
    try:
        done = {r["key"]: r for r in json.loads(out.read_text())["rows"]}
    except (OSError, ValueError, KeyError, TypeError):
        done = {}
    cands = Candidates.load(candidates_path)
    seg = ground_truth_segments(cands.points_utm, curbs, runs=True)
    rows = []
    todo = [(m, o) for m in grid for o in grid[m]]
    for method, overrides in tqdm(todo, desc="clustering search", unit="set", disable=not progress):
        cfg = method_config(method, overrides, base)
        key = stage_key(
            "cluster-search", to_dict(cfg), (ALGORITHM_VERSION, SEARCH_VERSION), [upstream_key(candidates_path)]
        )
        if key in done:
            rows.append(done[key])
            continue
        labels, _, tracker, times = track(cands.points_utm, cands.frame, cfg)
        s = clustering_scores(labels, seg)
        pts = cands.points_utm[labels >= 0]
        m = evaluate_points(pts, curbs, reference_m=None)
        row = {
            "key": key,
            "method": method,
            "params": to_dict(getattr(cfg, method)),
            "overrides": overrides,
            **{k: s[k] for k in ("curbs_found", "segments_observed", "count_ratio", "purity", "completeness")},
            "noise_fraction": s["noise_fraction"],
            "frame_fragmentation": frame_fragmentation(tracker.labels_by_frame, cands.frame, seg),
            "precision@0.2": m["precision@0.2"],
            "map_completeness": m["completeness"],
            "seconds": float(np.sum(times)),
        }
        row["score"] = search_score(row)
        rows.append(row)
        atomic_write_json(out, {"candidates": str(candidates_path), "rows": rows})
    atomic_write_json(out, {"candidates": str(candidates_path), "rows": rows})
    return rows


def frame_fragmentation(labels_by_frame: dict, frame: np.ndarray, seg: np.ndarray, min_points: int = 30) -> float:
    """The mean number of one frame's clusters over a ground-truth run's points in that frame (1:
    each curb whole in every frame), over the (frame, run) pairs with at least ``min_points``
    clustered points."""
    frame_rows = group_rows(frame, int(frame.max()) + 1) if len(frame) else []
    counts = []
    for f, lab in labels_by_frame.items():
        rows = frame_rows[f]  # the frame's rows in row order, as the tracker saw them
        ok = lab >= 0
        g, k = seg[rows][ok], lab[ok]
        inside = g >= 0
        if not inside.any():
            continue
        pairs = np.unique(np.column_stack([g[inside], k[inside]]), axis=0)
        runs, n = np.unique(g[inside], return_counts=True)
        pieces = np.bincount(np.searchsorted(runs, pairs[:, 0]), minlength=len(runs))
        counts += list(pieces[n >= min_points])
    return float(np.mean(counts)) if counts else 1.0


def best_parameters(rows: list[dict]) -> dict[str, dict]:
    """Each method's row with the highest search score."""
    best: dict[str, dict] = {}
    for r in rows:
        if r["method"] not in best or r["score"] > best[r["method"]]["score"]:
            best[r["method"]] = r
    return best


def where_methods_differ(
    points_utm: np.ndarray,
    labels: dict[str, np.ndarray],
    curbs: list[CurbLine],
    trajectory: np.ndarray,
    far_m: float = FAR_M,
) -> list[dict]:
    """Per method (``labels``: name -> the tracker's labels per candidate) the clustering scores
    where the methods part: all runs, the far runs (candidates' median distance from the route over
    ``far_m``: sparse, seen in few frames), the island rings, and clutter (the share of clustered
    points within 0.5 m of a curb; the candidates further from every curb that each method labels noise)."""
    seg = ground_truth_segments(points_utm, curbs, runs=True)
    runs = curb_runs(curbs)
    island = {int(runs[i]) for i, c in enumerate(curbs) if c.properties.get("kind") == "island"}
    dist = cKDTree(np.asarray(trajectory)[:, :2]).query(points_utm[:, :2])[0]
    ids = np.unique(seg[seg >= 0])
    far = {int(g) for g in ids if np.median(dist[seg == g]) > far_m}
    clutter = seg < 0
    rows = []
    for name, lab in labels.items():
        lab = np.asarray(lab)
        row = {"method": name, **clustering_scores(lab, seg)}
        for part, members in (("far", far), ("island", island)):
            mask = np.isin(seg, list(members)) if members else np.zeros(len(seg), bool)
            sub = clustering_scores(np.where(mask, lab, -1), np.where(mask, seg, -1)) if mask.any() else None
            row[f"{part}_runs"] = sub["segments_observed"] if sub else 0
            row[f"{part}_completeness"] = sub["completeness"] if sub else float("nan")
        row["clutter_labelled_noise"] = float(np.mean(lab[clutter] < 0)) if clutter.any() else float("nan")
        row["clustered_near_a_curb"] = float(np.mean(~clutter[lab >= 0])) if (lab >= 0).any() else float("nan")
        rows.append(row)
    return rows
