"""The filtering stage and its artifact: each curb's inlier points and axis polyline, in UTM.

``run_filter(cfg, curbs_path, out_dir)`` runs the filter ``cfg.method`` of
``curbkit.algorithms.filtering.FILTERS`` with its parameters ``cfg.method_params()`` on every curb
of a ``curbs.npz`` (clustering stage), with the ring hint ``closed=True`` for the Delaunay filter
on the curbs the clustering stage found closed, and writes ``out_dir/filtered.npz`` (format:
:class:`curbkit.io.artifacts.FilteredCurbs`); a finished stage with the same key is skipped.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from curbkit.algorithms.filtering import ALGORITHM_VERSION, FILTERS, DelaunayParams, FilterError, RansacParams
from curbkit.config import to_dict
from curbkit.io.artifacts import CurbClusters, FilteredCurbs, FilteredCurbsError, read_key, stage_key, upstream_key
from curbkit.observer import NULL_OBSERVER, StageObserver

__all__ = ["FilterConfig", "FilteredCurbs", "FilteredCurbsError", "run_filter", "filter_curbs", "filter_key"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FilterConfig:
    """Outlier removal per curb (issue 6, ``curbkit.algorithms.filtering``): one field per filter
    holds its parameters; ``method`` picks the one used (:meth:`method_params`)."""

    method: str = "delaunay"  # delaunay | ransac
    delaunay: DelaunayParams = DelaunayParams()
    ransac: RansacParams = RansacParams()

    def method_params(self):
        """The parameters of the chosen filter (FilterError for an unknown method)."""
        if self.method not in FILTERS:
            raise FilterError(f"filter method {self.method!r}: expected one of {sorted(FILTERS)}")
        return getattr(self, self.method)


def _cat(xs: list, shape: tuple, dtype) -> np.ndarray:
    return np.concatenate(xs).astype(dtype) if xs else np.zeros(shape, dtype)


def filter_curbs(
    clusters: CurbClusters,
    cfg: FilterConfig = FilterConfig(),
    progress: bool = False,
    observer: StageObserver = NULL_OBSERVER,
):
    """Filter every curb; returns (FilteredCurbs without meta, per-curb FilterResults)."""
    params = cfg.method_params()
    fn = FILTERS[cfg.method].function
    origin = np.asarray(clusters.meta.get("local_origin_utm", np.zeros(3)))
    pts, cid, cand, axes, axis_id, axis_piece, results = [], [], [], [], [], [], []
    cand_all = clusters.points["candidate"]
    for i, rows in enumerate(tqdm(clusters.groups(), desc=f"filter ({cfg.method})", unit="curb", disable=not progress)):
        p = clusters.points_utm[rows]
        ring = cfg.method == "delaunay" and bool(clusters.curbs["closed"][i])  # the clustering stage found a ring
        r = fn(p, params, closed=True) if ring else fn(p, params)
        results.append(r)
        pts.append(p[r.inliers])
        cid.append(np.full(int(r.inliers.sum()), i, np.int32))
        cand.append(cand_all[rows][r.inliers])
        for k, line in enumerate([r.axis, *r.pieces]):
            axes.append(line)
            axis_id.append(np.full(len(line), i, np.int32))
            axis_piece.append(np.full(len(line), k, np.int32))
        observer.filtered_curb(i, p, r, cfg.method, origin)
    points = {
        "points_utm": _cat(pts, (0, 3), np.float64),
        "curb": _cat(cid, (0,), np.int32),
        "candidate": _cat(cand, (0,), np.int64),
    }
    axis = {
        "utm": _cat(axes, (0, 3), np.float64),
        "curb": _cat(axis_id, (0,), np.int32),
        "piece": _cat(axis_piece, (0,), np.int32),
    }
    status = [r.status for r in results]
    curbs = {
        "points_in": np.array([len(g) for g in clusters.groups()], np.int64),
        "points_kept": np.array([int(r.inliers.sum()) for r in results], np.int64),
        "closed": np.array([r.closed for r in results], bool),
        "lowered": np.array([bool(x) for x in clusters.curbs["lowered"][: len(results)]], bool),
        "status": np.array(status, dtype=str) if status else np.zeros(0, "U1"),
    }
    return FilteredCurbs(points, axis, curbs, {}), results


def filter_key(cfg: FilterConfig, curbs_path: str | Path) -> str:
    """The stage key: the chosen filter and its parameters (the other filters' do not change the
    result), the filters' version and the curbs' own key."""
    params = {"method": cfg.method, "params": to_dict(cfg.method_params())}
    return stage_key("filter", params, (ALGORITHM_VERSION, FilteredCurbs.FORMAT_VERSION), [upstream_key(curbs_path)])


def run_filter(
    cfg: FilterConfig,
    curbs_path: str | Path,
    out_dir: str | Path,
    observer: StageObserver = NULL_OBSERVER,
    progress: bool = True,
    overwrite: bool = False,
) -> Path:
    """Filtered curbs of a ``curbs.npz`` -> ``out_dir/filtered.npz`` (skipped when up to date)."""
    curbs_path = Path(curbs_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result = out / "filtered.npz"
    if not curbs_path.is_file():
        CurbClusters.load(curbs_path)  # the loader's error names the missing file
    key = filter_key(cfg, curbs_path)
    if result.exists() and not overwrite and read_key(result) == key:
        log.info("filtered curbs %s already computed; skipping", result)
        observer.filtered(result)
        return result
    clusters = CurbClusters.load(curbs_path)
    t = time.perf_counter()
    filtered, _ = filter_curbs(clusters, cfg, progress=progress, observer=observer)
    filtered.meta = {
        "key": key,
        "method": cfg.method,
        "params": to_dict(cfg.method_params()),
        "config": to_dict(cfg),
        "curbs_file": str(curbs_path),
        "epsg": clusters.meta.get("epsg"),
        "local_origin_utm": clusters.meta.get("local_origin_utm"),
        "seconds": round(time.perf_counter() - t, 3),
    }
    filtered.save(result)
    observer.filtered(result)
    return result
