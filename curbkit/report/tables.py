"""Table II as markdown and JSON, from the typed evaluation rows."""

from __future__ import annotations

from curbkit.io.files import atomic_write_json, atomic_write_text
from curbkit.io.layout import RunLayout
from curbkit.io.records import EvaluationRow

__all__ = ["table_markdown", "write_tables", "PAPER_ROWS"]

HEADER = (
    "| semantics | clustering | filter | Chamfer ↓ (eq. 4 per curb, mean, m²) | Chamfer ↓ (median) | detected points | "
    "normalized L2 ↓ (manual, m) | precision@0.2 ↑ | recall@0.2 ↑ | F1@0.2 ↑ | completeness ↑ | "
    "lateral median ↓ (m) | curve precision@0.2 ↑ | curve completeness ↑ | curve lateral median / p95 ↓ (m) | "
    "curve height median / p95 ↓ (m) | curbs / GT runs |"
)
#: the paper's Table II (real data; units not given; its normalized L2 is of the unclustered points)
PAPER_ROWS = (("dbscan", "delaunay", 14.753, 6678, 19.947), ("dbscan", "ransac", 17.220, 5314, 27.659))
NOTE = (
    "★ the main combination (the exported map); ↓ lower is better, ↑ higher is better. The paper's rows "
    "are its real data (units not given; its normalized L2 is of the points before clustering): a reference, "
    "not comparable one-to-one."
)


def table_markdown(rows: list[EvaluationRow], main=None) -> str:
    """Table II: the paper's columns (Chamfer, detected points, normalized L2) and the stronger metrics,
    ``main`` (a Combination) marked, the paper's own rows below."""
    lines = [HEADER, "|" + "---|" * 17]
    for r in rows:
        c, p, k = r.combination, r.points, r.curves
        at = p.at(0.2)
        star = "★ " if main is not None and c == main else ""
        lines.append(
            f"| {star}{c.semantics} | {c.clustering} | {c.filter} | {r.chamfer_auto_mean_m2:.4f} | "
            f"{r.chamfer_auto_median_m2:.4f} | {r.detections:,} | {r.normalized_l2_m:.3f} | "
            f"{at.precision:.3f} | {at.recall:.3f} | {at.f1:.3f} | {p.completeness:.3f} | "
            f"{p.lateral_median_m:.3f} | {k.at(0.2).precision:.3f} | {k.completeness:.3f} | "
            f"{k.lateral_median_m:.3f} / {k.lateral_p95_m:.3f} | {k.height_median_m:.3f} / {k.height_p95_m:.3f} | "
            f"{r.curbs_found} / {r.gt_runs} |"
        )
    for method, filt, chamfer, points, l2 in PAPER_ROWS:
        lines.append(f"| paper (real data) | {method} | {filt} | {chamfer:.3f} | | {points:,} | {l2:.3f} |" + " |" * 10)
    return "\n".join(lines) + "\n\n" + NOTE


def write_tables(layout: RunLayout, rows: list[EvaluationRow], evaluated: bool, main=None) -> None:
    """``table2.json`` always; ``table2.md`` when the rows are scored (else an earlier run's scored
    table, report and reference would sit beside this unscored run, and are removed)."""
    atomic_write_json(layout.table2_json, [r.to_json(per_segment=False, pr_curve=False) for r in rows])
    if not evaluated:
        for stale in (layout.table2_md, layout.report, layout.reference):
            stale.unlink(missing_ok=True)
        return
    atomic_write_text(layout.table2_md, "# Table II\n\n" + table_markdown(rows, main) + "\n")
