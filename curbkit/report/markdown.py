"""``report.md`` of the main job: the summary of counts, the main combination, Table II and the
key plots as PNG (``report/``), written from ``metrics.json``'s content and the stage artifacts."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure  # figures without pyplot: no backend, headless or in a notebook alike

from curbkit.io.artifacts import CurbClusters, FilteredCurbs
from curbkit.io.files import atomic_path, atomic_write_text
from curbkit.io.hdmap import CurbLine
from curbkit.io.layout import RunLayout
from curbkit.io.records import Combination, EvaluationRow
from curbkit.report.plots import plot_curb_map, plot_pr_tolerance, plot_segment_errors, plot_table2
from curbkit.report.tables import table_markdown

__all__ = ["write_report"]


def _save(fig, path: Path) -> None:
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")


def _fmt(x, spec=".3f") -> str:
    return format(x, spec) if isinstance(x, (int, float)) and np.isfinite(x) else str(x)


def _main_points(layout: RunLayout, combo: Combination) -> tuple[np.ndarray, list[np.ndarray]]:
    """The main combination's points and curves (Fig. 1)."""
    if combo.filter == "none":
        return CurbClusters.load(layout.curbs(combo.semantics, combo.clustering)).points_utm, []
    f = FilteredCurbs.load(layout.filtered(combo))
    return f.points_utm, [c for pieces in f.curves() for c in pieces]


def write_figures(
    layout: RunLayout, rows: list[EvaluationRow], curbs: list[CurbLine], trajectory: np.ndarray, combo: Combination
) -> None:
    """The report's PNGs under ``report/``: Fig. 1, per-segment error, P/R against tolerance, Table II bars."""
    figdir = layout.report_figures
    figdir.mkdir(parents=True, exist_ok=True)
    sem, method, filt = combo.semantics, combo.clustering, combo.filter
    mine = {
        r.combination.filter: r for r in rows if (r.combination.semantics, r.combination.clustering) == (sem, method)
    }
    pts, lines = _main_points(layout, combo)
    fig = Figure(figsize=(11, 9))
    ax = fig.subplots()
    plot_curb_map(
        curbs,
        trajectory,
        pts,
        lines,
        ax=ax,
        title=f"{sem} semantics, {method}, {filt}: {len(pts):,} points, {len(lines)} curves "
        f"(ground truth green, points orange, curves black)",
    )
    _save(fig, figdir / "fig1_map.png")
    fig = Figure(figsize=(12, 4))
    ax = fig.subplots()
    plot_segment_errors(
        {k: r.per_segment for k, r in mine.items()},
        curbs,
        trajectory,
        ax=ax,
        title=f"per-segment error along the route ({sem}, {method})",
    )
    _save(fig, figdir / "segment_error.png")
    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    plot_pr_tolerance(list(mine.values()), ax=ax, title=f"precision / recall against tolerance ({sem}, {method})")
    _save(fig, figdir / "pr_tolerance.png")
    fig = Figure(figsize=(15, 4))
    axs = fig.subplots(1, 2)
    plot_table2(
        rows,
        lambda r: r.chamfer_auto_median_m2,
        ax=axs[0],
        title="Chamfer distance (median over curbs, m²)",
        ylabel="Chamfer (m²)",
    )
    plot_table2(rows, lambda r: r.normalized_l2_m, ax=axs[1], title="normalized L2 (m)", ylabel="normalized L2 (m)")
    _save(fig, figdir / "table2.png")


def _counts_md(s: dict) -> list[str]:
    """The association's counts per semantic source, and the reasons frames were skipped."""
    lines = [
        "## Counts",
        "",
        "| semantics | frames in drive | frames read | frames skipped | images skipped | images without curb pixels | "
        "images / sweeps dropped (stamps) | sweeps reordered | "
        "points dropped (non-finite) | frames with non-finite points | points dropped (outside poses) | candidates |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, fr in s["frames"].items():
        lines.append(
            f"| {name} | {fr['frames_in_drive']} | {fr['frames_read']} | {fr['frames_skipped']} | "
            f"{fr['images_skipped']} | {fr['images_without_curb_pixels']} | "
            f"{fr.get('images_dropped_stamp', 0)} / {fr.get('sweeps_dropped', 0)} | {fr.get('sweeps_reordered', 0)} | "
            f"{fr['points_dropped_nonfinite']:,} | "
            f"{fr['frames_with_nonfinite_points']} | {fr['points_dropped_outside_poses']:,} | {fr['candidates']:,} |"
        )
    reasons = sorted({r for fr in s["frames"].values() for r in fr["skip_reasons"]})
    poses = s.get("poses") or {}
    if poses:
        lines += [
            "",
            f"Poses: {poses['poses']} read, {poses['out_of_order']} out of order (sorted), "
            f"{poses['duplicates_dropped']} duplicate stamps and {poses['jumps_dropped']} jumps dropped.",
        ]
    return lines + (["", "Skip reasons: " + "; ".join(reasons[:10])] if reasons else [])


def _main_md(metrics: dict, combo: Combination) -> list[str]:
    """The main combination: curbs found, its points' and curves' metrics, the best combination."""
    s, m, ref, best = metrics["summary"], metrics["main"], metrics["reference"], metrics["best_by_f1@0.2"]
    status = s["filter_status"].get(combo.name, {})
    lines = [
        "",
        f"Curbs found ({combo.semantics}/{combo.clustering}): {m['curbs_found']} for {m['gt_runs']} "
        f"ground-truth runs ({ref['segments']} HD-map segments) in the reference; filter outcomes: "
        + (", ".join(f"{k} {v}" for k, v in status.items()) or "-")
        + ".",
        "",
        "## Main combination",
        "",
        f"`{combo.semantics}` semantics, `{combo.clustering}` clustering, `{combo.filter}` filtering. "
        f"Reference: {ref['definition']}, {ref['length_m']:.0f} m of the map's {ref['map_length_m']:.0f} m.",
        "",
        "| metric | points | exported curves |",
        "|---|---|---|",
    ]
    for label, k in (
        ("precision@0.2", "precision@0.2"),
        ("completeness", "completeness"),
        ("completeness (whole map)", "completeness_all"),
        ("lateral median (m, ground plane)", "lateral_median_m"),
        ("lateral p95 (m)", "lateral_p95_m"),
        ("height median (m)", "height_median_m"),
        ("height p95 (m)", "height_p95_m"),
        ("3-D distance median (m)", "distance_median_m"),
        ("3-D distance p95 (m)", "distance_p95_m"),
    ):
        lines.append(f"| {label} | {_fmt(m[k])} | {_fmt(m['curve_' + k])} |")
    return lines + [
        f"| normalized L2 (m) | {_fmt(m['normalized_l2_manual_m'])} | |",
        f"| Chamfer (the paper's equation 4 per curb, automatic association; mean / median over curbs, m²) | "
        f"{_fmt(m['chamfer_auto_m2'], '.4f')} / {_fmt(m['chamfer_auto_median_m2'], '.4f')} | |",
        "",
        "Another distance, not the paper's: the whole-set Chamfer (every detection against the whole "
        f"reference at once) is {_fmt(m['chamfer_m2'], '.4f')} m² for the points and "
        f"{_fmt(m['curve_chamfer_m2'], '.4f')} m² for the curves.",
        "",
        f"Best combination by F1@0.2: {best['semantics']}/{best['clustering']}/{best['filter']} "
        f"(F1 {best['f1@0.2']:.3f}, precision@0.2 {best['precision@0.2']:.3f}, "
        f"completeness {best['completeness']:.3f}).",
    ]


def _relative(path: str, root: Path) -> str:
    """``path`` relative to the run's folder (so the report reads the same wherever the run is)."""
    return os.path.relpath(path, root)


def write_report(
    layout: RunLayout,
    metrics: dict,
    rows: list[EvaluationRow],
    curbs: list[CurbLine],
    trajectory: np.ndarray,
    combo: Combination,
) -> Path:
    """PNGs under ``report/`` and ``report.md`` (see the module docstring), from ``metrics.json``'s
    content and the Table II rows."""
    write_figures(layout, rows, curbs, trajectory, combo)
    s = metrics["summary"]
    lines = [
        f"# curbkit report: {Path(s['drive']).name}",
        "",
        f"Drive `{_relative(s['drive'], layout.root)}`; semantics {', '.join(s['semantics'])}; curbkit "
        f"{metrics.get('curbkit_version', '?')}. What ran, and each stage's seconds: `metrics.json` "
        "(`config`, `summary.seconds`).",
        "",
        *_counts_md(s),
        *_main_md(metrics, combo),
        "",
        "![route, ground truth and detections](report/fig1_map.png)",
        "",
        "![per-segment error](report/segment_error.png)",
        "",
        "![precision and recall against tolerance](report/pr_tolerance.png)",
        "",
        "## Table II",
        "",
        table_markdown(rows, main=combo),
        "",
        "![Table II](report/table2.png)",
        "",
        "Definitions: `curbkit/algorithms/evaluation.py`. Exports: "
        + ", ".join(f"`{Path(v).name}`" for v in s["exports"].values())
        + ".",
    ]
    atomic_write_text(layout.report, "\n".join(lines) + "\n")
    return layout.report
