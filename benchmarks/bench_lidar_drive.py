"""The lidar curb detector on built-in drives, per lidar model: precision and recall per range bin.

``python benchmarks/bench_lidar_drive.py [--preset ci] [--seed 0] [--models VLP-32C HDL-64E OS1-128]``:
per model a drive of the preset with ``sensors.lidar_model`` set (generated once, cached under
``data/drives/<preset>-seed<seed>-<model>``; the VLP-32C drive is the preset's own), the
association stage with ``semantics: lidar`` (every frame, the detector on every sweep), and
:func:`curbkit.algorithms.ground_truth.range_scores` against the HD map at 0.2 m: precision per
range from the sensor, recall of the map's curb length per distance from the route.  Results
in ``outputs/benchmarks/bench_lidar_drive.json``.
"""

from __future__ import annotations

import argparse
import time

from common import write_result

from curbkit.algorithms.ground_truth import range_scores
from curbkit.io.artifacts import Candidates
from curbkit.io.drive import Drive
from curbkit.io.layout import RunLayout
from curbkit.paths import drive_dir, outputs_dir
from curbkit.sim.config import load_drive_config
from curbkit.sim.drive import generate_drive
from curbkit.stages.association import AssociationConfig, run_associate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="ci")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--models", nargs="+", default=["VLP-32C", "HDL-64E", "OS1-128"])
    ap.add_argument("--tol", type=float, default=0.2)
    args = ap.parse_args()
    rows = []
    for model in args.models:
        cfg = load_drive_config(args.preset, {"sensors": {"lidar_model": model}}, seed=args.seed)
        base = drive_dir(args.preset, args.seed)
        path = base if model == "VLP-32C" else base.with_name(f"{base.name}-{model}")
        generate_drive(cfg, path, progress=True)
        t = time.perf_counter()
        with Drive.open(path) as drive:
            out = RunLayout(outputs_dir() / path.name).association_dir("lidar")
            cands = Candidates.load(run_associate(AssociationConfig(semantics="lidar"), drive, out))
            seconds = time.perf_counter() - t
            scores = range_scores(
                cands.points_utm, cands.range_m, drive.curbs, drive.poses.T_world_base[:, :3, 3], tol=args.tol
            )
        rows.append({"model": model, "drive": str(path), "candidates": len(cands), "seconds": seconds, "bins": scores})
        print(f"{model}: {len(cands):,} candidates ({seconds:.0f} s)")
        print("  range (m)   points   precision   curb length (m)   recall")
        for b in scores:
            print(
                f"  {b['lo_m']:4.0f}-{b['hi_m']:<4.0f} {b['points']:9,d}   {b['precision']:9.3f}   "
                f"{b['curb_length_m']:15.0f}   {b['recall']:6.3f}"
            )
    write_result("bench_lidar_drive", {"preset": args.preset, "seed": args.seed, "tol_m": args.tol, "rows": rows})


if __name__ == "__main__":
    main()
