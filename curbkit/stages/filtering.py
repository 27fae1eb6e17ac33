"""The filtering stage and its artifact: each curb's inlier points and axis polyline, in UTM.

``run_filter(cfg, curbs_path, out_dir)`` runs the filter ``cfg.method`` of
``curbkit.algorithms.filtering.FILTERS`` with its parameters ``cfg.method_params()`` on every curb
of a ``curbs.npz`` (clustering stage), with the ring hint ``closed=True`` for the Delaunay filter
on the curbs the clustering stage found closed, and writes ``out_dir/filtered.npz``:

=====================  ===========  ==========================================================
``points_utm``         (N, 3) f8    the inlier points of every curb, UTM, metres
``curb``               (N,) i4      their curb id (as in ``curbs.npz``)
``candidate``          (N,) i8      their row in ``candidates.npz``
``axis_utm``           (M, 3) f8    the axis polylines (medial axis / fitted curve), curb after curb
``axis_curb``          (M,) i4      the curb each axis vertex belongs to (vertices in order)
``axis_piece``         (M,) i4      which of the curb's polylines: 0 the axis, 1.. further pieces
                                    (Delaunay filtering of a branching curb; always open)
``curbs_points_in``    (C,) i8      points before filtering
``curbs_points_kept``  (C,) i8      inliers
``curbs_closed``       (C,) bool    the axis is a closed loop (an island)
``curbs_lowered``      (C,) bool    copied from ``curbs.npz``
``curbs_status``       (C,) str     "ok", or why the curb could not be filtered (kept whole)
``meta``               str          JSON: format_version, method, params (the method's), config (all of
                                    FilterConfig), curbs file, epsg, local origin
=====================  ===========  ==========================================================
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from curbkit.algorithms.clustering import group_rows
from curbkit.algorithms.filtering import ALGORITHM_VERSION, FILTERS, DelaunayParams, FilterError, RansacParams
from curbkit.config import to_dict
from curbkit.io.files import load_npz, save_npz
from curbkit.stages.clustering import CurbClusters

__all__ = ["FilterConfig", "FilteredCurbs", "FilteredCurbsError", "run_filter", "filter_curbs", "FORMAT_VERSION"]

log = logging.getLogger(__name__)
FORMAT_VERSION = 2
FIELDS = {"points_utm": (np.float64, (3,)), "curb": (np.int32, ()), "candidate": (np.int64, ()),
          "axis_utm": (np.float64, (3,)), "axis_curb": (np.int32, ()), "axis_piece": (np.int32, ())}
CURB_FIELDS = ("points_in", "points_kept", "closed", "lowered", "status")


class FilteredCurbsError(ValueError):
    pass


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


@dataclass
class FilteredCurbs:
    arrays: dict[str, np.ndarray]
    curbs: dict[str, np.ndarray]
    meta: dict

    def __len__(self) -> int:
        return len(self.curbs["status"])

    @property
    def points_utm(self) -> np.ndarray:
        return self.arrays["points_utm"]

    @property
    def curb(self) -> np.ndarray:
        return self.arrays["curb"]

    def groups(self) -> list[np.ndarray]:
        """Row indices of every curb's inliers, in curb order."""
        return group_rows(self.curb, len(self))

    def axis(self, i: int) -> np.ndarray:
        """Curb ``i``'s axis (its first polyline)."""
        return self.arrays["axis_utm"][(self.arrays["axis_curb"] == i) & (self.arrays["axis_piece"] == 0)]

    def axes(self, i: int) -> list[np.ndarray]:
        """All of curb ``i``'s polylines: the axis, then further pieces."""
        m = self.arrays["axis_curb"] == i
        pieces = self.arrays["axis_piece"][m]
        return [self.arrays["axis_utm"][m][pieces == k] for k in np.unique(pieces)]

    def curves(self) -> list[list[np.ndarray]]:
        """Every curb's polylines (closed axes with their first vertex repeated at the end); none
        for a curb the filter rejected whole (no points kept)."""
        out = []
        for i in range(len(self)):
            lines = self.axes(i) if self.curbs["points_kept"][i] > 0 else []
            if lines and bool(self.curbs["closed"][i]) and len(lines[0]) > 2:
                lines[0] = np.vstack([lines[0], lines[0][:1]])
            out.append(lines)
        return out

    def save(self, path: str | Path) -> None:
        save_npz(path, {**self.arrays, **{f"curbs_{k}": v for k, v in self.curbs.items()}}, self.meta)

    @classmethod
    def load(cls, path: str | Path) -> "FilteredCurbs":
        arrays, curbs, meta = load_npz(path, FIELDS, [f"curbs_{f}" for f in CURB_FIELDS], FilteredCurbsError,
                                       "filtered curbs file not found (run `python -m curbkit filter`)")
        return cls(arrays, {f: curbs[f"curbs_{f}"] for f in CURB_FIELDS}, meta)


def filter_curbs(clusters: CurbClusters, cfg: FilterConfig = FilterConfig(), progress: bool = False, rec=None):
    """Filter every curb; returns (FilteredCurbs without meta, per-curb FilterResults)."""
    params = cfg.method_params()
    fn = FILTERS[cfg.method].function
    pts, cid, cand, axes, axis_id, axis_piece, results = [], [], [], [], [], [], []
    table = {k: [] for k in CURB_FIELDS}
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
        table["points_in"].append(len(p))
        table["points_kept"].append(int(r.inliers.sum()))
        table["closed"].append(r.closed)
        table["lowered"].append(bool(clusters.curbs["lowered"][i]))
        table["status"].append(r.status)
        if rec is not None:
            from curbkit.viz.rerun_log import log_filtered_curb

            log_filtered_curb(rec, i, p, r, cfg.method, np.asarray(clusters.meta["local_origin_utm"]))
    cat = lambda xs, shape, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(shape, dt)  # noqa: E731
    arrays = {"points_utm": cat(pts, (0, 3), np.float64), "curb": cat(cid, (0,), np.int32),
              "candidate": cat(cand, (0,), np.int64), "axis_utm": cat(axes, (0, 3), np.float64),
              "axis_curb": cat(axis_id, (0,), np.int32), "axis_piece": cat(axis_piece, (0,), np.int32)}
    curbs = {"points_in": np.array(table["points_in"], np.int64), "points_kept": np.array(table["points_kept"], np.int64),
             "closed": np.array(table["closed"], bool), "lowered": np.array(table["lowered"], bool),
             "status": np.array(table["status"], dtype=str) if table["status"] else np.zeros(0, "U1")}
    return FilteredCurbs(arrays, curbs, {}), results


def run_filter(cfg: FilterConfig, curbs_path: str | Path, out_dir: str | Path, rec=None, progress: bool = True,
               overwrite: bool = False) -> Path:
    """Filtered curbs of a ``curbs.npz`` -> ``out_dir/filtered.npz`` (skipped when up to date)."""
    curbs_path = Path(curbs_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result = out / "filtered.npz"
    if not curbs_path.is_file():
        CurbClusters.load(curbs_path)  # the loader's error names the missing file
    params = to_dict(cfg.method_params())  # the other filters' parameters do not change the result
    stamp = {"method": cfg.method, "params": params, "curbs": str(curbs_path.resolve()),
             "algorithm_version": ALGORITHM_VERSION,
             "curbs_mtime_ns": curbs_path.stat().st_mtime_ns}
    if result.exists() and not overwrite and rec is None:
        try:
            if FilteredCurbs.load(result).meta.get("stamp") == stamp:
                log.info("filtered curbs %s already computed; skipping", result)
                return result
        except FilteredCurbsError:
            pass
    clusters = CurbClusters.load(curbs_path)
    t = time.perf_counter()
    filtered, _ = filter_curbs(clusters, cfg, progress=progress, rec=rec)
    filtered.meta = {"format_version": FORMAT_VERSION, "method": cfg.method, "params": params, "config": to_dict(cfg),
                     "curbs_file": str(curbs_path), "epsg": clusters.meta.get("epsg"),
                     "local_origin_utm": clusters.meta.get("local_origin_utm"), "stamp": stamp,
                     "seconds": round(time.perf_counter() - t, 3)}
    filtered.save(result)
    return result
