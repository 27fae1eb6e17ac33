"""Typed records of the evaluation: one :class:`EvaluationRow` per Table II row.

The evaluation (:func:`curbkit.stages.evaluation.evaluate_combination`) computes a flat set of
named metrics per combination of semantics x clustering x filter; this module turns that set
into typed records once, at the boundary, so that the report, the recording, the CLI and the
tests read fields (``row.points.at(0.2).precision``, ``row.curves.completeness``) instead of
spelling string keys.  ``EvaluationRow.to_json()`` gives back the flat dict that
``table2.json`` and ``metrics.json`` store (its keys are documented in
:mod:`curbkit.algorithms.evaluation`: ``precision@0.2``, ``curve_completeness``, ...), and
``EvaluationRow.from_json`` reads it, so the files keep their format.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["AtTolerance", "SetScores", "Combination", "EvaluationRow", "TOLERANCES"]

#: the tolerances (m) at which precision / recall / F1 are reported
TOLERANCES = (0.1, 0.2, 0.3)


@dataclass(frozen=True)
class AtTolerance:
    """Precision, recall and F1 of one detection set at one distance tolerance (m); NaN where
    the set does not report it (the curves' recall is reported at 0.2 m only)."""

    tolerance_m: float
    precision: float
    recall: float = math.nan
    f1: float = math.nan


@dataclass(frozen=True)
class SetScores:
    """The point-set metrics of one detection set: the kept points, or the exported curves
    sampled every 0.1 m (definitions: :mod:`curbkit.algorithms.evaluation`)."""

    detections: int
    chamfer_m2: float  # the paper's eq. 4 against the reference ground truth, whole set
    tolerances: tuple[AtTolerance, ...]
    completeness: float  # reference curb length within 0.3 m of a detection
    completeness_all: float  # the same over the whole HD map
    lateral_median_m: float  # ground plane
    lateral_p95_m: float
    height_median_m: float = math.nan  # |height - the curb's height at the nearest point|
    height_p95_m: float = math.nan

    def at(self, tolerance_m: float) -> AtTolerance:
        for t in self.tolerances:
            if abs(t.tolerance_m - tolerance_m) < 1e-9:
                return t
        raise KeyError(f"no scores at {tolerance_m} m; reported: {[t.tolerance_m for t in self.tolerances]}")

    @classmethod
    def from_flat(cls, m: dict, prefix: str = "") -> SetScores:
        nan = math.nan
        tols = tuple(
            AtTolerance(
                t,
                m.get(f"{prefix}precision@{t:g}", nan),
                m.get(f"{prefix}recall@{t:g}", nan),
                m.get(f"{prefix}f1@{t:g}", nan),
            )
            for t in TOLERANCES
        )
        return cls(
            int(m[f"{prefix}detections"]),
            m[f"{prefix}chamfer_m2"],
            tols,
            m[f"{prefix}completeness"],
            m[f"{prefix}completeness_all"],
            m[f"{prefix}lateral_median_m"],
            m[f"{prefix}lateral_p95_m"],
            m.get(f"{prefix}height_median_m", nan),
            m.get(f"{prefix}height_p95_m", nan),
        )


@dataclass(frozen=True)
class Combination:
    """Which semantics, clustering method and filter produced a set of curbs."""

    semantics: str
    clustering: str
    filter: str

    @property
    def name(self) -> str:
        """``model/dbscan/delaunay``: the key of the combination in ``metrics.json``'s summary."""
        return f"{self.semantics}/{self.clustering}/{self.filter}"

    @property
    def slug(self) -> str:
        """``model-dbscan-delaunay``: the combination in file names."""
        return f"{self.semantics}-{self.clustering}-{self.filter}"


@dataclass(frozen=True)
class EvaluationRow:
    """One row of Table II.  ``points``/``curves`` are None for a drive without an HD map
    (curbs found and exported, not scored); ``metrics`` holds the complete flat set as stored."""

    combination: Combination
    curbs_found: int
    detections: int
    curve_length_m: float
    metrics: dict = field(repr=False)
    points: SetScores | None = None
    curves: SetScores | None = None
    chamfer_auto_mean_m2: float = math.nan  # automatic association, mean over curbs
    chamfer_auto_median_m2: float = math.nan
    normalized_l2_m: float = math.nan  # manual association (known segment ids)
    curbs_far_from_the_map: int = 0
    gt_runs: int = 0
    filter_status: dict = field(default_factory=dict)
    per_segment: dict = field(default_factory=dict, repr=False)
    pr_curve: tuple[AtTolerance, ...] = ()

    @property
    def evaluated(self) -> bool:
        return self.points is not None

    @classmethod
    def from_json(cls, row: dict) -> EvaluationRow:
        """The record of a flat row as ``table2.json`` / ``metrics.json`` store it."""
        combo = Combination(row["semantics"], row["clustering"], row["filter"])
        scored = "chamfer_m2" in row
        pr = row.get("pr_curve") or {}
        return cls(
            combo,
            int(row["curbs_found"]),
            int(row["detections"]),
            float(row["curve_length_m"]),
            dict(row),
            points=SetScores.from_flat(row) if scored else None,
            curves=SetScores.from_flat(row, "curve_") if scored else None,
            chamfer_auto_mean_m2=row.get("chamfer_auto_m2", math.nan),
            chamfer_auto_median_m2=row.get("chamfer_auto_median_m2", math.nan),
            normalized_l2_m=row.get("normalized_l2_manual_m", math.nan),
            curbs_far_from_the_map=int(row.get("curbs_far_from_the_map", 0)),
            gt_runs=int(row.get("gt_runs", 0)),
            filter_status=dict(row.get("filter_status", {})),
            per_segment=dict(row.get("per_segment", {})),
            pr_curve=tuple(
                AtTolerance(t, p, r)
                for t, p, r in zip(pr.get("tolerance_m", []), pr.get("precision", []), pr.get("recall", []))
            ),
        )

    def to_json(self, per_segment: bool = True, pr_curve: bool = True) -> dict:
        """The flat row (``metrics.json``'s ``combinations``; ``table2.json`` leaves out the
        per-segment errors and the precision/recall curve)."""
        drop = {k for k, keep in (("per_segment", per_segment), ("pr_curve", pr_curve)) if not keep}
        return {k: v for k, v in self.metrics.items() if k not in drop}
