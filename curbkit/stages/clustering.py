"""The clustering stage and its artifact: curbs found in the candidates, in UTM.

``run_cluster(cfg, candidates_path, out_dir)`` feeds the candidates of every frame, in frame
order, to :class:`curbkit.algorithms.clustering.CurbTracker` and writes ``out_dir/curbs.npz`` (format
below) and ``out_dir/clustering.yaml`` (config, counts, merge events, timings).  A finished
stage with the same config and candidates is skipped.

``curbs.npz`` (numpy ``savez``):

=====================  ===========  ==========================================================
``points_utm``         (N, 3) f8    every candidate point that belongs to a curb, UTM, metres
``curb``               (N,) i4      its curb id (index into the ``curbs_*`` arrays)
``candidate``          (N,) i8      its row in ``candidates.npz`` (all provenance is there)
``frame``              (N,) i4      frame index (camera trigger) it was found in
``stamp``              (N,) f8      camera time of that frame, s since ``t0_ns``
``camera``, ``lidar``  (N,) u1      indices into ``meta.cameras`` / ``meta.lidars``
``label``              (N,) u1      the lidar point's ground-truth class (built-in drives), 255 unknown
``curbs_points``       (C,) i8      points per curb
``curbs_first_frame``  (C,) i4      first and last frame that saw it
``curbs_last_frame``   (C,) i4
``curbs_closed``       (C,) bool    a closed ring (an island)
``curbs_lowered``      (C,) bool    a lowered curb (driveway, crossing), by its measured step height
``curbs_height_m``     (C,) f4      median step height across the curb (NaN where not measurable)
``curbs_length_m``     (C,) f4      length of its principal path
``meta``               str          JSON: format_version, candidates file, epsg, local_origin_utm,
                                    t0_ns, cameras, lidars, config, noise (candidates in no curb)
=====================  ===========  ==========================================================
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from tqdm.auto import tqdm

from curbkit.algorithms.clustering import ALGORITHM_VERSION, ClusterConfig, CurbTracker, group_rows, principal_path
from curbkit.config import to_dict
from curbkit.io.files import atomic_write_text, check_lengths, load_npz, save_npz
from curbkit.stages.association import Candidates

__all__ = ["CurbClusters", "CurbClustersError", "run_cluster", "track", "FORMAT_VERSION"]

log = logging.getLogger(__name__)
FORMAT_VERSION = 1
POINT_FIELDS = {"points_utm": (np.float64, (3,)), "curb": (np.int32, ()), "candidate": (np.int64, ()),
                "frame": (np.int32, ()), "stamp": (np.float64, ()), "camera": (np.uint8, ()),
                "lidar": (np.uint8, ()), "label": (np.uint8, ())}
CURB_FIELDS = {"points": np.int64, "first_frame": np.int32, "last_frame": np.int32, "closed": np.bool_,
               "lowered": np.bool_, "height_m": np.float32, "length_m": np.float32}


class CurbClustersError(ValueError):
    pass


@dataclass
class CurbClusters:
    """Curbs of a drive (see the module docstring for the fields)."""

    points: dict[str, np.ndarray]
    curbs: dict[str, np.ndarray]
    meta: dict

    def __len__(self) -> int:
        return len(self.curbs["points"])

    @property
    def points_utm(self) -> np.ndarray:
        return self.points["points_utm"]

    @property
    def curb(self) -> np.ndarray:
        return self.points["curb"]

    def curb_points(self, i: int) -> np.ndarray:
        """(n, 3) UTM points of curb ``i``."""
        return self.points_utm[self.curb == i]

    def groups(self) -> list[np.ndarray]:
        """Row indices of every curb, in curb order."""
        return group_rows(self.curb, len(self))

    def save(self, path: str | Path) -> None:
        save_npz(path, {**self.points, **{f"curbs_{k}": v for k, v in self.curbs.items()}}, self.meta)

    @classmethod
    def load(cls, path: str | Path) -> "CurbClusters":
        pts, curbs, meta = load_npz(path, POINT_FIELDS, [f"curbs_{f}" for f in CURB_FIELDS], CurbClustersError,
                                    "curbs file not found (run `python -m curbkit cluster`)")
        check_lengths(path, pts, "point fields", CurbClustersError)
        curbs = {f: curbs[f"curbs_{f}"] for f in CURB_FIELDS}
        check_lengths(path, curbs, "curbs_* fields", CurbClustersError)
        if len(pts["curb"]) and (pts["curb"].min() < 0 or pts["curb"].max() >= len(curbs["points"])):
            raise CurbClustersError(f"{path}: field 'curb': ids must lie in [0, {len(curbs['points'])})")
        return cls(pts, curbs, meta)


def track(points_utm: np.ndarray, frame: np.ndarray, cfg: ClusterConfig = ClusterConfig(), reverse: bool = False,
          progress: bool = False, rec=None, origin_utm: np.ndarray | None = None):
    """Run the tracker over the frames of a candidate cloud; returns (labels per point, curbs,
    tracker, seconds spent in ``update`` per frame)."""
    points_utm = np.asarray(points_utm, dtype=np.float64)
    frame = np.asarray(frame)
    tr = CurbTracker(cfg)
    order = np.argsort(frame, kind="stable")
    fr = frame[order]
    starts = np.flatnonzero(np.concatenate([[True], fr[1:] != fr[:-1]])) if len(fr) else np.zeros(0, int)
    bounds = list(zip(starts, np.append(starts[1:], len(fr))))
    if reverse:
        bounds = bounds[::-1]
    times = []
    origin = np.zeros(3) if origin_utm is None else np.asarray(origin_utm, dtype=np.float64)
    for a, b in tqdm(bounds, desc=f"cluster ({cfg.method})", unit="frame", disable=not progress):
        rows = order[a:b]
        t = time.perf_counter()
        n_events = len(tr.events)
        roots = tr.update(points_utm[rows], rows, int(fr[a]))
        times.append(time.perf_counter() - t)
        if rec is not None:
            from curbkit.viz.rerun_log import log_tracker_frame

            log_tracker_frame(rec, int(fr[a]), tr, roots, points_utm[rows], origin, tr.events[n_events:])
    labels, curbs = tr.finalize(points_utm)
    return labels, curbs, tr, np.asarray(times)


def _key(cfg: ClusterConfig, candidates_path: Path) -> str:
    h = hashlib.sha256(json.dumps({"config": to_dict(cfg), "version": ALGORITHM_VERSION}, sort_keys=True).encode())
    with open(candidates_path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()[:16]


def run_cluster(cfg: ClusterConfig, candidates_path: str | Path, out_dir: str | Path, rec=None,
                progress: bool = True, overwrite: bool = False) -> Path:
    """Curbs of a candidates file -> ``out_dir/curbs.npz`` (skipped when already computed)."""
    candidates_path = Path(candidates_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result, summary = out / "curbs.npz", out / "clustering.yaml"
    key = _key(cfg, candidates_path)
    if result.exists() and summary.exists() and not overwrite and rec is None:
        if (yaml.safe_load(summary.read_text()) or {}).get("key") == key:
            log.info("curbs %s already computed with this config; skipping", result)
            return result
    cands = Candidates.load(candidates_path)
    origin = np.asarray(cands.meta.get("local_origin_utm", cands.points_utm.mean(0) if len(cands) else np.zeros(3)))
    t0 = time.perf_counter()
    labels, curbs, tr, times = track(cands.points_utm, cands.frame, cfg, progress=progress, rec=rec, origin_utm=origin)
    elapsed = time.perf_counter() - t0
    keep = np.flatnonzero(labels >= 0)
    pts = {"points_utm": cands.points_utm[keep], "curb": labels[keep].astype(np.int32),
           "candidate": keep.astype(np.int64), "frame": cands.frame[keep].astype(np.int32),
           "stamp": cands.stamp[keep], "camera": cands.camera[keep], "lidar": cands.lidar[keep],
           "label": cands.label[keep]}
    lengths = [principal_path(cands.points_utm[c.points]).length for c in curbs]
    table = {"points": np.array([len(c.points) for c in curbs], np.int64),
             "first_frame": np.array([c.first_frame for c in curbs], np.int32),
             "last_frame": np.array([c.last_frame for c in curbs], np.int32),
             "closed": np.array([c.closed for c in curbs], bool),
             "lowered": np.array([c.lowered for c in curbs], bool),
             "height_m": np.array([c.height_m for c in curbs], np.float32),
             "length_m": np.array(lengths, np.float32)}
    meta = {"format_version": FORMAT_VERSION, "candidates": str(candidates_path), "epsg": cands.meta.get("epsg"),
            "local_origin_utm": [float(x) for x in origin], "t0_ns": cands.meta.get("t0_ns"),
            "cameras": cands.meta.get("cameras"), "lidars": cands.meta.get("lidars"), "config": to_dict(cfg),
            "noise": int(len(labels) - len(keep))}
    clusters = CurbClusters(pts, table, meta)
    clusters.save(result)
    if rec is not None:
        from curbkit.viz.rerun_log import log_curbs

        log_curbs(rec, clusters)
    stats = {"key": key, "candidates": int(len(cands)), "frames": int(len(np.unique(cands.frame))),
             "frame_clusters": len(tr.clusters), "curbs": len(curbs), "closed": int(table["closed"].sum()),
             "lowered": int(table["lowered"].sum()), "noise_points": meta["noise"],
             "merge_events": len(tr.events), "seconds": round(elapsed, 2),
             "ms_per_frame_median": round(float(np.median(times)) * 1e3, 2) if len(times) else 0.0,
             "config": to_dict(cfg), "candidates_file": str(candidates_path)}
    atomic_write_text(summary, yaml.safe_dump(stats, sort_keys=False))
    return result
