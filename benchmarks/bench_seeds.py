"""Table II's main rows across default-preset drives of several seeds: do the defaults hold off seed 0?

``python benchmarks/bench_seeds.py [--seeds 1 2 3] [--preset default] [--semantics model] [--method dbscan]``:
per seed the drive (generated once, cached in ``data/drives/<preset>-seed<seed>``) and the main job
with one semantic source and one clustering method (no recording), into
``outputs/<preset>-seed<seed>-main``; then per filter the mean and spread (min / max) over the seeds
of the main metrics: mean and median automatic Chamfer, normalized L2, precision@0.2, completeness,
the curves' precision@0.2, lateral (ground-plane) median and p95, height median and p95; and per
seed the issue's targets met or not (:func:`seed_checks`).  Every stage is cached, so a second run
over the same seeds only scores.  Results in ``outputs/benchmarks/bench_seeds.json`` and ``bench_seeds.png``.
"""

from __future__ import annotations

import argparse
import time

import matplotlib
import numpy as np
from common import write_result

matplotlib.use("Agg")

from curbkit.paths import drive_dir, outputs_dir
from curbkit.pipeline import PipelineConfig, run_pipeline
from curbkit.report.plots import plot_seed_spread
from curbkit.sim.config import load_drive_config
from curbkit.sim.drive import generate_drive

METRICS = {
    "chamfer_mean_m2": lambda r: r.chamfer_auto_mean_m2,
    "chamfer_median_m2": lambda r: r.chamfer_auto_median_m2,
    "normalized_l2_m": lambda r: r.normalized_l2_m,
    "precision@0.2": lambda r: r.points.at(0.2).precision,
    "completeness": lambda r: r.points.completeness,
    "curve_precision@0.2": lambda r: r.curves.at(0.2).precision,
    "curve_lateral_median_m": lambda r: r.curves.lateral_median_m,
    "curve_lateral_p95_m": lambda r: r.curves.lateral_p95_m,
    "curve_height_median_m": lambda r: r.curves.height_median_m,
    "curve_height_p95_m": lambda r: r.curves.height_p95_m,
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--semantics", default="model")
    ap.add_argument("--method", default="dbscan")
    args = ap.parse_args()
    per_seed = {}
    for seed in args.seeds:
        t = time.perf_counter()
        path = generate_drive(load_drive_config(args.preset, seed=seed), drive_dir(args.preset, seed))
        config = PipelineConfig(
            semantics=(args.semantics,),
            methods=(args.method,),
            main=(args.semantics, args.method, "delaunay"),
            recording=False,
        )
        result = run_pipeline(path, outputs_dir() / f"{path.name}-main", config)
        per_seed[seed] = {r.combination.filter: {k: float(f(r)) for k, f in METRICS.items()} for r in result.rows}
        print(f"seed {seed}: {time.perf_counter() - t:.0f} s")
        for filt, m in per_seed[seed].items():
            print(f"  {filt:9s} " + "  ".join(f"{k} {v:.3f}" for k, v in m.items()))
    summary = {}
    print(f"\n{args.semantics} / {args.method} over seeds {args.seeds}: mean [min, max]")
    for filt in next(iter(per_seed.values())):
        vals = {k: np.array([per_seed[s][filt][k] for s in per_seed]) for k in METRICS}
        summary[filt] = {
            k: {"mean": float(v.mean()), "min": float(v.min()), "max": float(v.max())} for k, v in vals.items()
        }
        cells = [f"{k} {v.mean():.3f} [{v.min():.3f}, {v.max():.3f}]" for k, v in vals.items()]
        print(f"  {filt:9s} " + "  ".join(cells))
    axes = plot_seed_spread(per_seed)
    axes[0].figure.suptitle(f"{args.preset} preset, seeds {args.seeds}: {args.semantics} / {args.method}", fontsize=10)
    (outputs_dir() / "benchmarks").mkdir(parents=True, exist_ok=True)
    axes[0].figure.savefig(outputs_dir() / "benchmarks" / "bench_seeds.png", dpi=110, bbox_inches="tight")
    checks = {s: seed_checks(per_seed[s]) for s in per_seed}
    print("\nthe issue's targets per seed (main combination):")
    for s, c in checks.items():
        print(f"  seed {s}: " + "  ".join(f"{k} {'yes' if v else 'NO'}" for k, v in c.items()))
    write_result(
        "bench_seeds",
        {"preset": args.preset, "seeds": args.seeds, "per_seed": per_seed, "summary": summary, "checks": checks},
    )


def seed_checks(rows: dict) -> dict:
    """The targets on one seed: completeness >= 0.85 and precision@0.2 >= 0.92 with Delaunay (the
    points' and the exported curves', the map a checker scores), Delaunay under RANSAC on normalized
    L2 and on the mean and the median Chamfer, the curves' lateral median <= 5 cm and p95 <= 15 cm
    (in the ground plane; the height error is reported beside it)."""
    d, r = rows["delaunay"], rows["ransac"]
    return {
        "completeness>=0.85": d["completeness"] >= 0.85,
        "precision>=0.92": d["precision@0.2"] >= 0.92,
        "curve_precision>=0.92": d["curve_precision@0.2"] >= 0.92,
        "L2<ransac": d["normalized_l2_m"] < r["normalized_l2_m"],
        "chamfer_mean<ransac": d["chamfer_mean_m2"] < r["chamfer_mean_m2"],
        "chamfer_median<ransac": d["chamfer_median_m2"] < r["chamfer_median_m2"],
        "curve_median<=0.05": d["curve_lateral_median_m"] <= 0.05,
        "curve_p95<=0.15": d["curve_lateral_p95_m"] <= 0.15,
    }


if __name__ == "__main__":
    main()
