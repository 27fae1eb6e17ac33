"""The fleet's accuracy across cities: the merged map against the best single drive, the changes
found against the true ones, and how many curb ids survive one more drive.

    python benchmarks/bench_fleet_accuracy.py [--preset ci] [--seeds 0 1 2] [--drives 3 10 4]
                                              [--engine ray] [--workers 2]

For each seed (``--drives`` gives each city's drive count, in turn; a city already on disk keeps
its own):

1. generates the city when missing (``data/cities/<preset>-seed<seed>``) and runs the fleet job
   over all its drives with the old map into ``outputs/benchmarks/fleet-accuracy/<city>/`` (each
   drive's stages are cached there, so a re-run only merges again; the map is merged as a first
   version, without the ids of an earlier run);
2. scores the merged map and every drive alone against the city as it is now
   (:func:`curbkit.report.fleet.evaluate_fleet`: precision@0.2 of the curves, completeness near
   each map's own path; and like for like, the merged map within reach of each drive's path
   against that drive alone) and the changes against the true ones;
3. id stability: for k = 2 .. N-1, the merge of the first k drives, then of k + 1 into the same
   directory (the issue's re-run with one more drive; the drives' cached outputs are reused), and
   :func:`curbkit.report.fleet.id_stability` between the two versions.

Prints one row per city and writes ``outputs/benchmarks/fleet-accuracy.json``.  The targets
(issue 20): merged precision and completeness at least the best single drive's, change precision
and recall at least 0.8, ids kept for at least 95 % of the curbs.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

from common import write_result

from curbkit import __version__
from curbkit.fleet import FleetConfig, fleet_layout, run_fleet
from curbkit.io.artifacts import COVERAGE_FILE
from curbkit.paths import city_dir, outputs_dir
from curbkit.report.fleet import evaluate_fleet, id_stability
from curbkit.sim.city import CityConfig, generate_city
from curbkit.sim.config import load_drive_config
from curbkit.stages.merge import DriveOutputs, MergeStageConfig, run_merge


def _outputs(out: Path, names: list[str]) -> list[DriveOutputs]:
    layouts = {n: fleet_layout(out, n) for n in names}
    return [
        DriveOutputs(n, lay.root / "curbs_utm.geojson", lay.stages / "coverage" / COVERAGE_FILE)
        for n, lay in layouts.items()
    ]


def stability(out: Path, names: list[str], old_map: Path) -> list[dict]:
    """Merge the first k drives, then k + 1 into the same directory, for k = 2 .. N-1."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(2, len(names)):
            dest = Path(tmp) / f"k{k}"
            run_merge(MergeStageConfig(), _outputs(out, names[:k]), dest, old_map)
            shutil.copy(dest / "curbs.geojson", dest / "previous.geojson")
            run_merge(MergeStageConfig(), _outputs(out, names[: k + 1]), dest, old_map)
            s = id_stability(dest / "previous.geojson", dest / "curbs.geojson")
            rows.append({"drives": f"{k}->{k + 1}", **s})
    return rows


def city_row(preset: str, seed: int, drives: int, cfg: FleetConfig) -> dict:
    city = city_dir(preset, seed)
    generate_city(load_drive_config(preset, seed=seed), CityConfig(drives=drives), city, progress=True)
    names = sorted(d.name for d in (city / "drives").iterdir())
    out = outputs_dir() / "benchmarks" / "fleet-accuracy" / city.name
    old = city / "hdmap_old.geojson"
    for f in ("curbs.geojson", "curb_ids.json", "changes.geojson"):  # the map's first version, as a new fleet's
        (out / f).unlink(missing_ok=True)
    run_fleet([city / "drives" / n for n in names], out, cfg, old_map=old, progress=True)
    ev = evaluate_fleet(out, city / "hdmap_current.geojson", city / "changes_truth.geojson", drives=names)
    best_p = max(r["precision@0.2"] for r in ev["drives"].values())
    best_c = max(r["completeness"] for r in ev["drives"].values())
    # like for like: the merged map where each drive drove against that drive alone
    here = [(r["merged_here"], r) for r in ev["drives"].values()]
    p_here = sum(h["precision@0.2"] >= r["precision@0.2"] for h, r in here)
    c_here = sum(h["completeness"] >= r["completeness"] for h, r in here)
    ids = stability(out, names, old)
    return {
        "city": city.name,
        "drives": len(names),
        "merged_precision": ev["merged"]["precision@0.2"],
        "best_single_precision": best_p,
        "merged_completeness": ev["merged"]["completeness"],
        "best_single_completeness": best_c,
        "drives_merged_here_precision_at_least": p_here,
        "drives_merged_here_completeness_at_least": c_here,
        "change_precision": ev["changes"]["precision"],
        "change_recall": ev["changes"]["recall"],
        "ids_worst": min([r["stable"] for r in ids] or [1.0]),
        "ids": ids,
        "evaluation": ev,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="ci")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--drives", type=int, nargs="+", default=[3, 10, 4])
    ap.add_argument("--engine", default="ray", choices=("local", "ray"))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    cfg = FleetConfig(engine=args.engine, workers=args.workers, recording=False)
    counts = [args.drives[min(i, len(args.drives) - 1)] for i in range(len(args.seeds))]
    rows = [city_row(args.preset, s, n, cfg) for s, n in zip(args.seeds, counts)]
    write_result("fleet-accuracy", {"curbkit_version": __version__, "cities": rows})
    keys = ("merged_precision", "best_single_precision", "merged_completeness", "best_single_completeness")
    keys += ("change_precision", "change_recall", "ids_worst")
    print("| city | drives | " + " | ".join(keys) + " |")
    print("|---|---|" + "---|" * len(keys))
    for r in rows:
        print(f"| {r['city']} | {r['drives']} | " + " | ".join(f"{r[k]:.3f}" for k in keys) + " |")
    for r in rows:
        print(
            f"{r['city']}: where each drive drove, the merged map's precision is at least the drive's for "
            f"{r['drives_merged_here_precision_at_least']} of {r['drives']} drives, its completeness for "
            f"{r['drives_merged_here_completeness_at_least']}"
        )
    for r in rows:
        print(r["city"], "ids:", json.dumps([(x["drives"], round(x["stable"], 3), x["curbs"]) for x in r["ids"]]))


if __name__ == "__main__":
    main()
