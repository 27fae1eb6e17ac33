"""The fleet job's report: what each drive mapped, the merged map, the changes; on a built-in city
also how good the merged map and the changes are against the truth.

* :func:`evaluate_fleet` scores the merged ``curbs.geojson`` and every drive's own
  ``curbs_utm.geojson`` against a map of the world as it is now (the built-in city's
  ``hdmap_current.geojson``), each near its own path and near the fleet's paths together
  (``*_fleet``: how much of what the fleet could reach a single drive maps), the merged map where
  each drive drove (``merged_here``: its curves within reach of that drive's path, scored near
  it: like for like with the drive alone), and the found changes against
  ``changes_truth.geojson`` (:func:`curbkit.algorithms.changes.score_changes`);
* :func:`id_stability`: how many curbs of one version of a fleet map keep their ``curb_id`` in the
  next, on the same curb (the issue's target: at least 95 % when one more drive is mapped);
* :func:`write_fleet_report` writes ``report.md``: the drives, the merged map's support, the
  changes, and the evaluation when there is one;
* :func:`plot_merged_vs_single`: every drive alone against the merged map, as bars;
* :func:`plot_fleet` draws the city: the old map, the merged curbs coloured by support, the drives'
  paths and the changes found beside the true ones.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from scipy.spatial import cKDTree

from curbkit.algorithms.changes import score_changes
from curbkit.algorithms.evaluation import REFERENCE_M, evaluate_points, sample_polylines
from curbkit.algorithms.merge import overlaps
from curbkit.geometry.polyline import polyline_length
from curbkit.io.artifacts import COVERAGE_FILE, load_coverage
from curbkit.io.files import atomic_write_text
from curbkit.io.hdmap import CurbLine, read_curbs_geojson, read_fleet_curbs

__all__ = ["evaluate_fleet", "id_stability", "write_fleet_report", "plot_fleet", "plot_merged_vs_single", "drive_paths"]

KEYS = ("precision@0.2", "completeness", "lateral_median_m", "lateral_p95_m")
CHANGE_COLOURS = {"added": "tab:green", "removed": "tab:purple", "moved": "tab:orange"}


def drive_paths(out: str | Path, drives: list[str] | None = None) -> dict[str, np.ndarray]:
    """Each drive's path (UTM, one position per metre) from its coverage artifact: of ``drives``,
    or of every drive below ``out/drives`` that has one."""
    root = Path(out) / "drives"
    names = sorted(drives) if drives is not None else sorted(d.name for d in root.iterdir())
    files = {n: root / n / "stages" / "coverage" / COVERAGE_FILE for n in names}
    return {n: load_coverage(f).path for n, f in files.items() if drives is not None or f.is_file()}


def _scores(lines: list[np.ndarray], now: list[CurbLine], own: np.ndarray, fleet: np.ndarray) -> dict:
    pts = sample_polylines(lines)
    m = evaluate_points(pts, now, own)
    f = evaluate_points(pts, now, fleet)
    return {**{k: m[k] for k in KEYS}, "completeness_fleet": f["completeness"]}


def evaluate_fleet(
    out: str | Path, current_map: str | Path, changes_truth: str | Path | None = None, drives: list[str] | None = None
) -> dict:
    """See the module docstring; ``{"merged": {...}, "drives": {name: {...}}, "changes": {...}}``
    (``drives``: the fleet's drives, default every one below ``out/drives``)."""
    out = Path(out)
    now, _ = read_curbs_geojson(current_map)
    paths = drive_paths(out, drives)
    fleet_path = np.concatenate(list(paths.values()))
    merged = [c.points_utm for c in read_curbs_geojson(out / "curbs.geojson")[0]]
    result = {"merged": _scores(merged, now, fleet_path, fleet_path), "drives": {}}
    merged_pts = sample_polylines(merged)
    for name, path in paths.items():
        lines = [c.points_utm for c in read_curbs_geojson(out / "drives" / name / "curbs_utm.geojson")[0]]
        result["drives"][name] = _scores(lines, now, path, fleet_path)
        here = cKDTree(path[:, :2]).query(merged_pts[:, :2])[0] <= REFERENCE_M  # as the truth is selected
        h = evaluate_points(merged_pts[here], now, path)
        result["drives"][name]["merged_here"] = {k: h[k] for k in ("precision@0.2", "completeness")}
    if changes_truth is not None and (out / "changes.geojson").is_file():
        result["changes"] = score_changes(
            read_curbs_geojson(out / "changes.geojson")[0], read_curbs_geojson(changes_truth)[0]
        )
    return result


def id_stability(previous: str | Path, current: str | Path, near_m: float = 1.0, step: float = 0.5) -> dict:
    """Of the curbs of the ``previous`` version of a fleet map (``curbs.geojson``), the share whose
    ``curb_id`` the ``current`` version still has on the same curb: its line there runs within
    ``near_m`` of the previous line over at least half of either's length.  Returns ``stable``,
    ``curbs`` (the previous version's) and the ids that were ``lost``."""
    before, after = read_fleet_curbs(previous), read_fleet_curbs(current)
    lost = []
    for cid, line in before.items():
        if cid not in after:
            lost.append(cid)
            continue
        ab = overlaps([line], [after[cid]], step, near_m)[0, 0]  # metres of the previous line along the new
        ba = overlaps([after[cid]], [line], step, near_m)[0, 0]
        if max(ab / max(polyline_length(line[:, :2]), step), ba / max(polyline_length(after[cid][:, :2]), step)) < 0.5:
            lost.append(cid)
    n = len(before)
    return {"stable": (n - len(lost)) / n if n else 1.0, "curbs": n, "lost": sorted(lost)}


def _fmt(v) -> str:
    if isinstance(v, float):
        return "-" if v != v else f"{v:.3f}"
    return str(v)


def write_fleet_report(out: str | Path, summary: dict, evaluation: dict | None = None) -> Path:
    """``out/report.md`` (see the module docstring)."""
    out = Path(out)
    m = summary["merge"]
    lines = [
        "# Fleet map",
        "",
        f"{m['drives']} drives on the `{summary['engine']}` engine ({summary['workers']} workers): "
        f"{summary['seconds_drives']:.0f} s for the drives, {m['seconds']:.2f} s for the merge. "
        f"{m['curves_in']} single-drive curves became {m['curbs']} curbs (map version {m['version']}).",
        "",
        "Curbs by support (drives that saw them): "
        + ", ".join(f"{k}: {n}" for k, n in enumerate(m["support_histogram"]) if k and n),
        "",
        "| drive | seconds | peak memory (MB) | "
        + " | ".join(f"curve {k}" for k in ("precision@0.2", "completeness"))
        + " |",
        "|---|---|---|---|---|",
    ]
    for name, r in sorted(summary["drives"].items()):
        met = r["metrics"]
        lines.append(
            f"| {name} | {r['seconds']} | {r['peak_rss_mb']} | "
            f"{_fmt(met.get('curve_precision@0.2', '-'))} | {_fmt(met.get('curve_completeness', '-'))} |"
        )
    for name, why in sorted(summary.get("failed", {}).items()):
        lines.append(f"| {name} | failed: {why} | | | |")
    lines += ["", "## Changes against the old map", ""]
    changes = out / "changes.geojson"
    if changes.is_file():
        found, _ = read_curbs_geojson(changes)
        lines += ["| change | old curb | curb | offset (m) | support | distance (m) |", "|---|---|---|---|---|---|"]
        for c in found:
            p = c.properties
            lines.append(
                f"| {p['change']} | {p.get('old_id') or '-'} | {p.get('curb_id') or '-'} | "
                f"{_fmt(p.get('offset_m', '-'))} | {p['support']} | {_fmt(p['distance_m'])} |"
            )
        lines.append("")
        lines.append(f"{len(found)} changes: " + ", ".join(f"{k} {n}" for k, n in m["changes"].items()) + ".")
    else:
        lines.append("No old map was given (`--map`).")
    if evaluation:
        lines += _evaluation_lines(evaluation)
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def _evaluation_lines(ev: dict) -> list[str]:
    head = ["map", *KEYS, "completeness_fleet", "merged here: precision@0.2 / completeness"]
    rows = [("merged", ev["merged"])] + sorted(ev["drives"].items())
    lines = ["", "## Against the world as it is now", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for n, r in rows:
        h = r.get("merged_here")
        here = f"{_fmt(h['precision@0.2'])} / {_fmt(h['completeness'])}" if h else "-"
        lines.append("| " + " | ".join([n] + [_fmt(r[k]) for k in head[1:-1]] + [here]) + " |")
    lines += [
        "",
        "(merged here: the merged map within reach of that drive's path, scored near it, as the drive alone is)",
    ]
    if "changes" in ev:
        s = ev["changes"]
        lines += [
            "",
            f"Changes: {s['true_positives']} of {s['reported']} reported are true (precision {_fmt(s['precision'])}); "
            f"{_fmt(s['recall'])} of the {s['true_observable']} observable true changes found; "
            f"moved offsets off by {_fmt(s['offset_error_m'])} m on average.",
        ]
    return lines


def plot_fleet(
    out: str | Path, old_map: str | Path | None = None, truth: str | Path | None = None, ax=None, drives=None
):
    """The city (see the module docstring); returns the axes."""
    out = Path(out)
    ax = ax or plt.subplots(figsize=(10, 10))[1]
    if old_map is not None:
        for c in read_curbs_geojson(old_map)[0]:
            ax.plot(*c.points_utm[:, :2].T, color="0.6", lw=0.8, ls="--")
    curbs, _ = read_curbs_geojson(out / "curbs.geojson")
    top = max([c.properties["support"] for c in curbs] or [1])
    cmap = plt.get_cmap("viridis")
    for c in curbs:
        ax.plot(*c.points_utm[:, :2].T, color=cmap(c.properties["support"] / top), lw=1.8)
    for p in drive_paths(out, drives).values():
        ax.plot(*p[:, :2].T, color="tab:blue", lw=0.5, alpha=0.5)
    if truth is not None:
        for c in read_curbs_geojson(truth)[0]:
            ax.plot(*c.points_utm[:, :2].T, color=CHANGE_COLOURS[c.properties["change"]], lw=9, alpha=0.18)
    if (out / "changes.geojson").is_file():
        for c in read_curbs_geojson(out / "changes.geojson")[0]:
            ax.plot(*c.points_utm[:, :2].T, color=CHANGE_COLOURS[c.properties["change"]], lw=3.5, alpha=0.9)
    for k, col in CHANGE_COLOURS.items():
        ax.plot([], [], color=col, lw=3.5, label=f"{k} (found; wide and pale: true)")
    ax.plot([], [], color=cmap(1.0), lw=1.8, label=f"merged curb (colour: support, up to {top} drives)")
    ax.plot([], [], color="0.6", lw=0.8, ls="--", label="old map")
    ax.set_aspect("equal")
    ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("UTM easting (m)")
    ax.set_ylabel("UTM northing (m)")
    return ax


def plot_merged_vs_single(evaluation: dict, ax=None):
    """Precision@0.2, completeness near each map's own path and over the fleet's reach: every drive
    alone against the merged map (bars), and beside each drive's own bars the merged map's where
    that drive drove (``merged_here``, hatched: like for like); returns the axes."""
    ax = ax or plt.subplots(figsize=(10, 3.8))[1]
    rows = sorted(evaluation["drives"].items()) + [("merged", evaluation["merged"])]
    bars = [
        ("precision@0.2", lambda r: r["precision@0.2"], "tab:blue", None),
        (
            "merged here: precision@0.2",
            lambda r: r.get("merged_here", {}).get("precision@0.2", np.nan),
            "tab:blue",
            "//",
        ),
        ("completeness", lambda r: r["completeness"], "tab:orange", None),
        (
            "merged here: completeness",
            lambda r: r.get("merged_here", {}).get("completeness", np.nan),
            "tab:orange",
            "//",
        ),
        ("completeness_fleet", lambda r: r["completeness_fleet"], "tab:green", None),
    ]
    x, w = np.arange(len(rows)), 0.8 / len(bars)
    for k, (label, value, colour, hatch) in enumerate(bars):
        heights = [value(r) for _, r in rows]
        ax.bar(x + (k - 2) * w, heights, width=w, label=label, color=colour, hatch=hatch, alpha=0.55 if hatch else 1.0)
    ax.set_xticks(x, [n for n, _ in rows], rotation=20)
    ax.set_ylim(0, 1)
    ax.legend(loc="lower left", fontsize=7, ncols=2)
    ax.set_title("single drives against the merged map (hatched: the merged map where that drive drove)")
    return ax
