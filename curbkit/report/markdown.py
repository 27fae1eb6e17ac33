"""``report.md`` of the main job: the summary of counts, the main combination, Table II and the
key plots as PNG (``report/``), written from ``metrics.json``'s content and the stage artifacts."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # the report is written headless; notebooks draw inline with their own backend
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from curbkit.io.files import atomic_write_text  # noqa: E402

__all__ = ["write_report"]


def _save(fig, path: Path) -> None:
    tmp = path.with_name(path.stem + ".partial.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)


def _fmt(x, spec=".3f") -> str:
    return format(x, spec) if isinstance(x, (int, float)) and np.isfinite(x) else str(x)


def write_report(out: Path, metrics: dict, curbs, trajectory: np.ndarray, clusters, main: tuple) -> Path:
    """PNGs under ``out/report/`` and ``out/report.md`` (see the module docstring)."""
    from curbkit.stages.filtering import FilteredCurbs
    from curbkit.pipeline import table_markdown
    from curbkit.report.plots import plot_curb_map, plot_pr_tolerance, plot_segment_errors, plot_table2

    out = Path(out)
    figdir = out / "report"
    figdir.mkdir(parents=True, exist_ok=True)
    sem, method, filt = main
    rows = metrics["combinations"]
    mine = {r["filter"]: r for r in rows if r["semantics"] == sem and r["clustering"] == method}
    # Fig. 1: route, ground truth, detections of the main combination
    if filt == "none":
        pts, lines = clusters.points_utm, []
    else:
        f = FilteredCurbs.load(out / f"cluster-{sem}-{method}-{filt}" / "filtered.npz")
        pts, lines = f.points_utm, [c for pieces in f.curves() for c in pieces]
    fig, ax = plt.subplots(figsize=(11, 9))
    plot_curb_map(curbs, trajectory, pts, lines, ax=ax,
                  title=f"{sem} semantics, {method}, {filt}: {len(pts):,} points, {len(lines)} curves "
                        f"(ground truth green, detections blue)")
    _save(fig, figdir / "fig1_map.png")
    fig, ax = plt.subplots(figsize=(12, 4))
    plot_segment_errors({k: r["per_segment"] for k, r in mine.items()}, curbs, trajectory, ax=ax,
                        title=f"per-segment error along the route ({sem}, {method})")
    _save(fig, figdir / "segment_error.png")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    plot_pr_tolerance(list(mine.values()), ax=ax, title=f"precision / recall against tolerance ({sem}, {method})")
    _save(fig, figdir / "pr_tolerance.png")
    fig, axs = plt.subplots(1, 2, figsize=(15, 4))
    plot_table2(rows, "chamfer_auto_median_m2", ax=axs[0], title="Chamfer distance (median over curbs, m²)")
    plot_table2(rows, "normalized_l2_manual_m", ax=axs[1], title="normalized L2 (m)")
    _save(fig, figdir / "table2.png")

    s = metrics["summary"]
    m = metrics["main"]
    ref = metrics["reference"]
    best = metrics["best_by_f1@0.2"]
    lines_md = [f"# curbkit report: {Path(s['drive']).name}", "",
                f"Drive `{s['drive']}`, outputs `{s['out']}`; semantics {', '.join(s['semantics'])}; "
                f"{s.get('seconds', 0):.0f} s for this run (finished stages are reused).", "",
                "## Counts", "",
                "| semantics | frames in drive | frames read | frames skipped | images skipped | images without curb pixels | "
                "points dropped (non-finite) | frames with non-finite points | points dropped (outside poses) | candidates |",
                "|---|---|---|---|---|---|---|---|---|---|"]
    for name, fr in s["frames"].items():
        lines_md.append(f"| {name} | {fr['frames_in_drive']} | {fr['frames_read']} | {fr['frames_skipped']} | "
                        f"{fr['images_skipped']} | {fr['images_without_curb_pixels']} | {fr['points_dropped_nonfinite']:,} | "
                        f"{fr['frames_with_nonfinite_points']} | {fr['points_dropped_outside_poses']:,} | {fr['candidates']:,} |")
    reasons = sorted({r for fr in s["frames"].values() for r in fr["skip_reasons"]})
    if reasons:
        lines_md += ["", "Skip reasons: " + "; ".join(reasons[:10])]
    status = s["filter_status"].get(f"{sem}/{method}/{filt}", {})
    lines_md += ["", f"Curbs found ({sem}/{method}): {m['curbs_found']} for {m['gt_runs']} ground-truth runs "
                     f"({ref['segments']} HD-map segments) in the reference; filter outcomes: "
                     + (", ".join(f"{k} {v}" for k, v in status.items()) or "-") + ".", "",
                 "## Main combination", "",
                 f"`{sem}` semantics, `{method}` clustering, `{filt}` filtering. Reference: {ref['definition']}, "
                 f"{ref['length_m']:.0f} m of the map's {ref['map_length_m']:.0f} m.", "",
                 "| metric | points | exported curves |", "|---|---|---|"]
    for label, k in (("precision@0.2", "precision@0.2"), ("completeness", "completeness"),
                     ("completeness (whole map)", "completeness_all"), ("lateral median (m)", "lateral_median_m"),
                     ("lateral p95 (m)", "lateral_p95_m"), ("Chamfer, whole set (m²)", "chamfer_m2")):
        lines_md.append(f"| {label} | {_fmt(m[k])} | {_fmt(m['curve_' + k])} |")
    lines_md += [f"| normalized L2 (m) | {_fmt(m['normalized_l2_manual_m'])} | |",
                 f"| Chamfer, automatic association (mean / median over curbs, m²) | {_fmt(m['chamfer_auto_m2'], '.4f')} / "
                 f"{_fmt(m['chamfer_auto_median_m2'], '.4f')} | |",
                 "", f"Best combination by F1@0.2: {best['semantics']}/{best['clustering']}/{best['filter']} "
                     f"(F1 {best['f1@0.2']:.3f}, precision@0.2 {best['precision@0.2']:.3f}, "
                     f"completeness {best['completeness']:.3f}).", "",
                 "![route, ground truth and detections](report/fig1_map.png)", "",
                 "![per-segment error](report/segment_error.png)", "",
                 "![precision and recall against tolerance](report/pr_tolerance.png)", "",
                 "## Table II", "", table_markdown(rows), "", "![Table II](report/table2.png)", "",
                 "Definitions: `curbkit/evaluate.py`. Exports: " + ", ".join(f"`{Path(v).name}`" for v in s["exports"].values())
                 + "."]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines_md) + "\n")
    return path
