"""The evaluation stage: one combination's curbs against the HD map -> one cached Table II row.

``run_evaluation(combo, layout, truth)`` loads the combination's artifacts (the clusters, and
the filtered curbs unless the filter is ``none``), scores them with
:func:`evaluate_combination` (metric definitions: :mod:`curbkit.algorithms.evaluation`) and
caches the row in ``evaluation/<semantics>-<method>-<filter>.json``, keyed
(:func:`curbkit.io.artifacts.stage_key`) by the key of the artifact it scored, the ground truth
and :data:`EVAL_VERSION`; a drive without an HD map gets a row of
counts only.  :class:`GroundTruth` is what the rows are scored against: the HD-map curbs within
``reference_m`` of the driven trajectory (``reference_lines`` writes that part out, for anyone
who recomputes the metrics).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from curbkit.algorithms.alignment import MapAlignment, map_alignment
from curbkit.algorithms.clustering import path_bridge_m, principal_path
from curbkit.algorithms.evaluation import (
    REFERENCE_M,
    ClusteringCache,
    MapReference,
    assign_automatic,
    evaluate_points,
    normalized_l2,
    reference_mask,
    sample_curbs,
    sample_polylines,
)
from curbkit.algorithms.ground_truth import curb_runs
from curbkit.geometry.nearest import count_within
from curbkit.geometry.polyline import clip_to_corridor, is_ring, polyline_length
from curbkit.io.artifacts import Candidates, CurbClusters, FilteredCurbs, stage_key, upstream_key
from curbkit.io.curbmap import utm_line
from curbkit.io.files import atomic_write_text
from curbkit.io.hdmap import CurbLine
from curbkit.io.layout import RunLayout
from curbkit.io.records import Combination, EvaluationRow

__all__ = [
    "EVAL_VERSION",
    "GroundTruth",
    "evaluate_combination",
    "run_evaluation",
    "curves_without_filter",
    "export_lines",
    "ring_curves",
    "curve_length",
    "check_map_alignment",
]

#: bumped whenever the evaluation changes, so cached evaluations are recomputed
EVAL_VERSION = 11  # 11: the exported curves carry vertex_points
PR_TOLERANCES = tuple(np.round(np.arange(0.05, 0.501, 0.05), 2))
CURVE_KEYS = (
    "detections",
    "chamfer_m2",
    "precision@0.1",
    "precision@0.2",
    "precision@0.3",
    "recall@0.2",
    "completeness",
    "completeness_all",
    "lateral_median_m",
    "lateral_p95_m",
    "height_median_m",
    "height_p95_m",
    "distance_median_m",
    "distance_p95_m",
)


#: the maps' sides of the metrics this process built (:meth:`GroundTruth.reference`), the two newest
_REFERENCES: dict[tuple[str, float], MapReference] = {}


@dataclass(frozen=True)
class GroundTruth:
    """The HD-map curbs, the driven trajectory (UTM positions) and the reference range."""

    curbs: list[CurbLine]
    trajectory: np.ndarray
    reference_m: float = REFERENCE_M

    @cached_property
    def key(self) -> str:
        """A digest of everything the scores depend on (map geometry and properties, trajectory)."""
        h = hashlib.sha256(np.ascontiguousarray(self.trajectory, dtype=np.float64).tobytes())
        for c in self.curbs:
            h.update(np.ascontiguousarray(c.points_utm, dtype=np.float64).tobytes())
            h.update(json.dumps(c.properties, sort_keys=True, default=str).encode())
        return h.hexdigest()[:16]

    def summary(self) -> dict:
        """The reference as ``metrics.json`` records it: its definition, length and segment counts."""
        samples, seg, w = sample_curbs(self.curbs, 0.1)
        ref = reference_mask(samples, self.trajectory, self.reference_m)
        runs = curb_runs(self.curbs)
        per_seg = np.bincount(seg[ref], weights=w[ref], minlength=len(self.curbs))
        return {
            "definition": f"HD-map curb length within {self.reference_m:g} m of the driven trajectory (ground plane)",
            "range_m": self.reference_m,
            "length_m": round(float(w[ref].sum()), 1),
            "map_length_m": round(float(w.sum()), 1),
            "segments": int((per_seg > 0).sum()),
            "segments_total": len(self.curbs),
            "runs": int(len(np.unique(runs[per_seg > 0]))),
            "segment_length_m": {c.id: round(float(x), 2) for c, x in zip(self.curbs, per_seg) if x > 0},
        }

    def reference(self) -> MapReference:
        """The map's side of the metrics (:class:`curbkit.algorithms.evaluation.MapReference`),
        built once per process for this map, trajectory and range: the branches of one run share it."""
        key = (self.key, self.reference_m)
        if key not in _REFERENCES:
            if len(_REFERENCES) >= 2:
                _REFERENCES.pop(next(iter(_REFERENCES)))
            _REFERENCES[key] = MapReference(self.curbs, self.trajectory, self.reference_m)
        return _REFERENCES[key]

    def reference_lines(self) -> list[CurbLine]:
        """The parts of the HD-map curbs within ``reference_m`` of the trajectory, as lines."""
        out = []
        for c in self.curbs:
            s = np.vstack([sample_curbs([c], 0.1)[0], c.points_utm[-1:]])
            inside = reference_mask(s, self.trajectory, self.reference_m)
            edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(int), [0]])))
            for k, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
                if b - a >= 2:
                    whole = bool(inside.all() and c.properties.get("closed", False))
                    out.append(
                        CurbLine(
                            f"{c.id}" + (f"_{k}" if k else ""),
                            s[a:b],
                            {**c.properties, "closed": whole, "source": c.id},
                        )
                    )
        return out


#: candidates the map-alignment fit uses at most (evenly spaced through the file)
ALIGNMENT_POINTS = 20_000


def check_map_alignment(candidates_path, truth: GroundTruth) -> MapAlignment:
    """Does the HD map sit where the curb candidates are? :func:`curbkit.algorithms.alignment.map_alignment`
    of the candidates within the reference range (at most :data:`ALIGNMENT_POINTS`) against the map's
    reference samples."""
    points = Candidates.load(candidates_path).points_utm
    samples, _, _ = sample_curbs(truth.curbs, 0.1)
    ref = samples[reference_mask(samples, truth.trajectory, truth.reference_m)]
    near = np.flatnonzero(reference_mask(points, truth.trajectory, truth.reference_m))
    if len(near) > ALIGNMENT_POINTS:  # a fixed, even subsample: the fit needs thousands, not millions
        near = near[np.linspace(0, len(near) - 1, ALIGNMENT_POINTS).astype(np.int64)]
    return map_alignment(points[near, :2], ref[:, :2] if len(ref) else samples[:, :2])


def curve_length(curves: list[np.ndarray]) -> float:
    """Total length of the polylines (m)."""
    return float(sum(polyline_length(c) for c in curves if len(c) > 1))


def evaluate_combination(
    curb_points: list[np.ndarray],
    curves: list[np.ndarray],
    truth: GroundTruth,
    extent_points: list[np.ndarray] | None = None,
    cache: ClusteringCache | None = None,
    point_ids: list[np.ndarray] | None = None,
) -> dict:
    """The paper's columns and the stronger metrics for one set of detected curbs: ``curb_points``
    per curb (the detected points), ``curves`` (every polyline of the map they give), against
    ``truth``; ``extent_points``: the same curbs before filtering (the map part each stands for);
    ``cache``: a :class:`~curbkit.algorithms.evaluation.ClusteringCache` shared by the evaluations
    of one clustering, ``point_ids`` an id per point of ``curb_points`` (their candidate rows) for
    its per-point answers."""
    curbs, ref = truth.curbs, truth.reference()
    pts = np.concatenate(curb_points) if curb_points else np.zeros((0, 3))
    kept = [i for i, p in enumerate(curb_points) if len(p)]
    auto = assign_automatic(
        [curb_points[i] for i in kept],
        curbs,
        extent_points=None if extent_points is None else [extent_points[i] for i in kept],
        reference=ref,
        cache=cache,
    )
    cds = [cd for _, cd in auto if np.isfinite(cd)]
    nearest = ground = None
    if len(pts) and curbs:  # the map's answers per detection, shared by both metrics below
        shared = cache if cache is not None else ClusteringCache()
        ids = np.concatenate(point_ids) if point_ids is not None and curb_points else None
        nearest = shared.nearest(ref, pts, ids)
        ground = shared.nearest(ref, pts, ids, ground=True)
    m = evaluate_points(pts, curbs, pr_tolerances=PR_TOLERANCES, nearest=nearest, reference=ref, ground_nearest=ground)
    l2 = normalized_l2(pts, curbs, nearest=nearest)
    m.update(
        {
            "curbs_found": len(kept),
            "curbs_far_from_the_map": int(sum(g < 0 for g, _ in auto)),
            "chamfer_auto_m2": float(np.mean(cds)) if cds else float("nan"),
            "chamfer_auto_median_m2": float(np.median(cds)) if cds else float("nan"),
            "normalized_l2_manual_m": l2["normalized_l2_m"],
            "per_segment": l2["per_segment"],
        }
    )
    c = evaluate_points(sample_polylines(curves), curbs, reference=ref)
    m.update({f"curve_{k}": c[k] for k in CURVE_KEYS})
    m["curve_length_m"] = curve_length(curves)
    return m


def curves_without_filter(clusters: CurbClusters) -> list[np.ndarray]:
    """The map the clusters give without a filter: each curb's principal path (rings closed), joined
    across the gaps the tracker joined it over (its config in the clusters' meta)."""
    cfg = clusters.meta.get("config") or {}
    bridge = path_bridge_m(cfg.get("gap_m", 0.0), cfg.get("merge_m", 0.0)) if cfg else 0.0
    out = []
    for g in clusters.groups():
        p = principal_path(clusters.points_utm[g], bridge_m=bridge)
        out.append(np.vstack([p.nodes, p.nodes[:1]]) if p.closed and len(p.nodes) > 2 else p.nodes)
    return out


#: exported curve ids: "det" (a detection), never the HD map's "curb_" ids
DETECTION_ID = "det_{curb:04d}"
#: an exported vertex's ``vertex_points``: the curb's points within this of it (ground plane)
VERTEX_POINTS_M = 0.3


def within_range(curves: list[list[np.ndarray]], truth: GroundTruth) -> list[list[np.ndarray]]:
    """Each curb's curves cut to the association's range round the driven path (``truth.reference_m``
    from ``truth.trajectory``, ground plane): the map a run exports and is scored on.  The candidates
    lie within that range of a camera, so beyond it a curve only follows the far edge of a band seen
    at grazing range: on five default-preset seeds 22-72 % of those stretches lay within 0.2 m of
    the HD map against 88-99 % nearer (docs/measurements.md)."""
    if not len(truth.trajectory):
        return curves
    flat = [c for pieces in curves for c in pieces]
    clipped = iter(clip_to_corridor(flat, truth.trajectory, truth.reference_m))
    return [[c for _ in pieces for c in next(clipped)] for pieces in curves]


def export_lines(layout: RunLayout, combo: Combination, truth: GroundTruth) -> list[CurbLine]:
    """The curves of a combination as exported lines (:func:`within_range`): one per axis piece (ids
    ``det_0007``, ``det_0007_1``: detections, not map curbs), with ``curb``, ``piece``, ``closed``,
    ``lowered``, ``length_m`` (ground plane), ``height_m`` (the curb's measured step, None where not
    measurable), ``support_points`` (the points behind it), ``vertex_points`` (per vertex, the
    curb's points within ``VERTEX_POINTS_M`` of it: where along the curve its evidence is) and the
    filter's ``status``."""
    clusters = CurbClusters.load(layout.curbs(combo.semantics, combo.clustering))
    if combo.filter == "none":
        curves = [[c] for c in curves_without_filter(clusters)]
        support, status, kept = clusters.curbs["points"], None, clusters
        closed_of = np.array([len(c) > 3 and np.array_equal(c[0], c[-1]) for (c,) in curves])  # the path's own ring
    else:
        filtered = FilteredCurbs.load(layout.filtered(combo))
        curves, support, kept = filtered.curves(), filtered.curbs["points_kept"], filtered
        status, closed_of = filtered.curbs["status"], filtered.curbs["closed"]
    groups = kept.groups()
    rings = ring_curves(curves, closed_of)  # before the cut to the range: a ring wholly inside comes back as itself
    curves = within_range(curves, truth)
    lines = []
    for i, pieces in enumerate(curves):
        height = float(clusters.curbs["height_m"][i])
        for k, ax in enumerate(pieces):
            if len(ax) < 2:
                continue
            closed = any(ax is c for c in rings[i])  # a ring cut open is none
            ax = utm_line(ax, closed)  # as exported, so the per-vertex counts fit its vertices
            props = {
                "curb": i,
                "piece": k,
                "closed": closed,
                "lowered": bool(clusters.curbs["lowered"][i]),
                "length_m": round(polyline_length(np.asarray(ax)[:, :2]), 2),
                "height_m": round(height, 3) if np.isfinite(height) else None,
                "support_points": int(support[i]),
                "vertex_points": count_within(ax, kept.points_utm[groups[i]], VERTEX_POINTS_M).tolist(),
            }
            if status is not None:
                props["status"] = str(status[i])
            lines.append(CurbLine(DETECTION_ID.format(curb=i) + (f"_{k}" if k else ""), ax, props))
    return lines


def ring_curves(curves: list[list[np.ndarray]], closed_of) -> list[list[np.ndarray]]:
    """Each curb's closed curves: its axis when the filter closed it, and every further piece
    that repeats its first vertex at its end (a ring beside the curb).  Compare by identity after
    :func:`within_range`: a ring cut open by the range is no ring."""
    return [
        [c for k, c in enumerate(pcs) if is_ring(c) and (k > 0 or bool(closed_of[i]))] for i, pcs in enumerate(curves)
    ]


def _cached(path: Path, key: str) -> dict | None:
    try:
        got = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return got.get("row") if isinstance(got, dict) and got.get("key") == key else None


def _score(
    combo: Combination, clusters: CurbClusters, layout: RunLayout, truth: GroundTruth, cache: ClusteringCache | None
) -> dict:
    rows = clusters.groups()
    unfiltered = [clusters.points_utm[g] for g in rows]
    statuses: dict[str, int] = {}
    if combo.filter == "none":
        groups, curves = unfiltered, [[c] for c in curves_without_filter(clusters)]
        ids = [clusters.points["candidate"][g] for g in rows]
    else:
        f = FilteredCurbs.load(layout.filtered(combo))
        inliers = f.groups()
        groups = [f.points_utm[g] for g in inliers]
        ids = [f.points["candidate"][g] for g in inliers]
        curves = f.curves()
        st, n = np.unique([str(x).split(" (")[0] for x in f.curbs["status"]], return_counts=True)
        statuses = {str(a): int(b) for a, b in zip(st, n)}
    curves = [c for pieces in within_range(curves, truth) for c in pieces]  # the exported map
    if truth.curbs:
        m = evaluate_combination(groups, curves, truth, extent_points=unfiltered, cache=cache, point_ids=ids)
    else:  # no HD map: the curbs are found, filtered and exported, not scored
        m = {
            "detections": int(sum(len(g) for g in groups)),
            "curbs_found": int(sum(len(g) > 0 for g in groups)),
            "curve_length_m": curve_length(curves),
        }
    return {
        "semantics": combo.semantics,
        "clustering": combo.clustering,
        "filter": combo.filter,
        **m,
        "filter_status": statuses,
    }


def run_evaluation(
    combo: Combination,
    layout: RunLayout,
    truth: GroundTruth,
    clusters: Callable[[], CurbClusters] | None = None,
    cache: ClusteringCache | None = None,
) -> EvaluationRow:
    """The combination's row, from its cache when the artifact and the ground truth are unchanged
    (``clusters``: a loader of the combination's clusters and ``cache`` a
    :class:`~curbkit.algorithms.evaluation.ClusteringCache`, both shared by the caller between the
    evaluations of one clustering; a ``truth`` without curbs: the drive has no HD map, the row
    holds counts only)."""
    scored = layout.filtered(combo)
    key = stage_key("evaluate", {"reference_m": truth.reference_m}, EVAL_VERSION, [upstream_key(scored), truth.key])
    row_path = layout.evaluation(combo)
    row = _cached(row_path, key)
    if row is None:
        loaded = clusters() if clusters else CurbClusters.load(layout.curbs(combo.semantics, combo.clustering))
        row = _score(combo, loaded, layout, truth, cache)
        atomic_write_text(row_path, json.dumps({"key": key, "row": row}))
    return EvaluationRow.from_json(row)
