"""The clustering stage and its artifact: curbs found in the candidates, in UTM.

``run_cluster(cfg, candidates_path, out_dir)`` feeds the candidates of every frame, in frame
order, to :class:`curbkit.algorithms.clustering.CurbTracker` and writes ``out_dir/curbs.npz``
(format: :class:`curbkit.io.artifacts.CurbClusters`) and ``out_dir/clustering.yaml`` (config,
counts, merge events, timings).  A finished stage with the same key
(:func:`cluster_key`) is skipped.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import yaml
from tqdm.auto import tqdm

from curbkit.algorithms.clustering import (
    ALGORITHM_VERSION,
    METHODS,
    ClusterConfig,
    CurbTracker,
    path_bridge_m,
    principal_path,
)
from curbkit.config import to_dict
from curbkit.geometry.arrays import group_rows
from curbkit.io.artifacts import Candidates, CurbClusters, CurbClustersError, read_key, stage_key, upstream_key
from curbkit.io.files import atomic_write_text
from curbkit.observer import NULL_OBSERVER, StageObserver

__all__ = ["CurbClusters", "CurbClustersError", "run_cluster", "track", "cluster_key"]

log = logging.getLogger(__name__)


def _frame_rows(frame: np.ndarray, reverse: bool) -> list[np.ndarray]:
    """Each frame's rows (in row order), frame after frame (last first with ``reverse``)."""
    groups = [g for g in group_rows(frame, int(frame.max()) + 1) if len(g)] if len(frame) else []
    return groups[::-1] if reverse else groups


def track(
    points_utm: np.ndarray,
    frame: np.ndarray,
    cfg: ClusterConfig = ClusterConfig(),
    reverse: bool = False,
    progress: bool = False,
    observer: StageObserver = NULL_OBSERVER,
    origin_utm: np.ndarray | None = None,
):
    """Run the tracker over the frames of a candidate cloud; returns (labels per point, curbs,
    tracker, seconds spent in ``update`` per frame).  ``observer`` sees every frame's clusters."""
    points_utm = np.asarray(points_utm, dtype=np.float64)
    frame = np.asarray(frame)
    tr = CurbTracker(cfg)
    groups = _frame_rows(frame, reverse)
    times = []
    origin = np.zeros(3) if origin_utm is None else np.asarray(origin_utm, dtype=np.float64)
    for rows in tqdm(groups, desc=f"cluster ({cfg.method})", unit="frame", disable=not progress):
        f = int(frame[rows[0]])
        t = time.perf_counter()
        n_events = len(tr.events)
        roots = tr.update(points_utm[rows], rows, f)
        times.append(time.perf_counter() - t)
        observer.tracker_frame(f, tr, roots, points_utm[rows], origin, tr.events[n_events:])
    labels, curbs = tr.finalize(points_utm)
    return labels, curbs, tr, np.asarray(times)


def cluster_key(cfg: ClusterConfig, candidates_path: str | Path) -> str:
    """The stage key: the config (of the chosen method only: the other methods' parameters do not
    change the result), the tracker's and the artifact's versions and the candidates' own key."""
    config = {k: v for k, v in to_dict(cfg).items() if k not in METHODS or k == cfg.method}
    return stage_key(
        "cluster", config, (ALGORITHM_VERSION, CurbClusters.FORMAT_VERSION), [upstream_key(candidates_path)]
    )


def _clusters(
    cands: Candidates,
    labels: np.ndarray,
    curbs,
    origin: np.ndarray,
    cfg: ClusterConfig,
    key: str,
    candidates_path: Path,
) -> CurbClusters:
    """The artifact of the tracker's result: the points in a curb, one row per curb."""
    keep = np.flatnonzero(labels >= 0)
    bridge = path_bridge_m(cfg.gap_m, cfg.merge_m)
    pts = {
        "points_utm": cands.points_utm[keep],
        "curb": labels[keep].astype(np.int32),
        "candidate": keep.astype(np.int64),
        "frame": cands.frame[keep].astype(np.int32),
        "stamp": cands.stamp[keep],
        "camera": cands.camera[keep],
        "lidar": cands.lidar[keep],
        "label": cands.label[keep],
    }
    table = {
        "points": np.array([len(c.points) for c in curbs], np.int64),
        "first_frame": np.array([c.first_frame for c in curbs], np.int32),
        "last_frame": np.array([c.last_frame for c in curbs], np.int32),
        "closed": np.array([c.closed for c in curbs], bool),
        "lowered": np.array([c.lowered for c in curbs], bool),
        "height_m": np.array([c.height_m for c in curbs], np.float32),
        "length_m": np.array(
            [principal_path(cands.points_utm[c.points], bridge_m=bridge).length for c in curbs], np.float32
        ),
    }
    meta = {
        "key": key,
        "candidates": str(candidates_path),
        "epsg": cands.meta.get("epsg"),
        "local_origin_utm": [float(x) for x in origin],
        "t0_ns": cands.meta.get("t0_ns"),
        "cameras": cands.meta.get("cameras"),
        "lidars": cands.meta.get("lidars"),
        "config": to_dict(cfg),
        "noise": int(len(labels) - len(keep)),
    }
    return CurbClusters(pts, table, meta)


def run_cluster(
    cfg: ClusterConfig,
    candidates_path: str | Path,
    out_dir: str | Path,
    observer: StageObserver = NULL_OBSERVER,
    progress: bool = True,
    overwrite: bool = False,
) -> Path:
    """Curbs of a candidates file -> ``out_dir/curbs.npz`` (skipped when already computed with
    this key; ``observer`` then sees the curbs only)."""
    candidates_path = Path(candidates_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result, summary = out / "curbs.npz", out / "clustering.yaml"
    key = cluster_key(cfg, candidates_path)
    if result.exists() and summary.exists() and not overwrite and read_key(result) == key:
        log.info("curbs %s already computed with this config; skipping", result)
        observer.curbs(result)
        return result
    cands = Candidates.load(candidates_path)
    origin = np.asarray(cands.meta.get("local_origin_utm", cands.points_utm.mean(0) if len(cands) else np.zeros(3)))
    t0 = time.perf_counter()
    labels, curbs, tr, times = track(
        cands.points_utm, cands.frame, cfg, progress=progress, observer=observer, origin_utm=origin
    )
    elapsed = time.perf_counter() - t0
    clusters = _clusters(cands, labels, curbs, origin, cfg, key, candidates_path)
    clusters.save(result)
    observer.curbs(result)
    table = clusters.curbs
    stats = {
        "key": key,
        "candidates": int(len(cands)),
        "frames": int(len(np.unique(cands.frame))),
        "frame_clusters": len(tr.clusters),
        "curbs": len(curbs),
        "closed": int(table["closed"].sum()),
        "lowered": int(table["lowered"].sum()),
        "noise_points": clusters.meta["noise"],
        "merge_events": len(tr.events),
        "seconds": round(elapsed, 2),
        "ms_per_frame_median": round(float(np.median(times)) * 1e3, 2) if len(times) else 0.0,
        "config": to_dict(cfg),
        "candidates_file": str(candidates_path),
    }
    atomic_write_text(summary, yaml.safe_dump(stats, sort_keys=False))
    return result
