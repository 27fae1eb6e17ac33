"""Evaluation speed on this machine: the point metrics and the automatic association of one
Table II combination, against a plain reference in the same run.

* ``evaluate_points`` (exact point-to-polyline distances through ``CurbIndex``: the blocked
  nearest-segment index of ``curbkit.geometry.nearest``) against the same distances from a
  ``cKDTree`` over the map sampled every 1 cm, on the drive's detections;
* ``assign_automatic`` per cluster.

    python benchmarks/bench_evaluate.py [--out outputs/default-seed0] [--drive data/drives/default-seed0]

It reads the main job's ``stages/cluster-model-dbscan-delaunay/filtered.npz``; results go to
``outputs/benchmarks/evaluate.json``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from common import best_of, write_result
from scipy.spatial import cKDTree

from curbkit.algorithms.evaluation import assign_automatic, evaluate_points, sample_curbs
from curbkit.algorithms.ground_truth import CurbIndex
from curbkit.io.drive import Drive
from curbkit.io.layout import RunLayout
from curbkit.io.records import Combination
from curbkit.paths import drive_dir, outputs_dir
from curbkit.stages.filtering import FilteredCurbs


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drive", default=str(drive_dir("default", 0)))
    ap.add_argument("--out", default=str(outputs_dir() / "default-seed0"))
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    f = FilteredCurbs.load(RunLayout(args.out).filtered(Combination("model", "dbscan", "delaunay")))
    with Drive.open(args.drive) as d:
        curbs, traj = d.curbs, d.poses.T_world_base[:, :3, 3]
    pts = f.points_utm
    t_eval = best_of(lambda: evaluate_points(pts, curbs, trajectory=traj), args.repeat, warmup=True)
    t_exact = best_of(lambda: CurbIndex(curbs).query(pts), args.repeat, warmup=True)
    dense = sample_curbs(curbs, 0.01)[0]
    t_brute = best_of(lambda: cKDTree(dense).query(pts, workers=1), args.repeat, warmup=True)
    d_exact = CurbIndex(curbs).query(pts)[0]
    d_brute = cKDTree(dense).query(pts)[0]
    groups = [pts[g] for g in f.groups() if len(g)]
    t = time.perf_counter()
    assign_automatic(groups, curbs)
    t_auto = time.perf_counter() - t
    result = {
        "points": int(len(pts)),
        "curbs": len(groups),
        "map_samples_1cm": int(len(dense)),
        "evaluate_points_s": t_eval,
        "exact_distances_s": t_exact,
        "brute_force_1cm_kdtree_s": t_brute,
        "exact_vs_brute_ratio": t_exact / t_brute,
        "max_abs_difference_m": float(np.abs(d_exact - d_brute).max()),
        "assign_automatic_s": t_auto,
        "assign_automatic_ms_per_curb": 1e3 * t_auto / max(len(groups), 1),
    }
    print(
        f"{len(pts):,} points, {len(groups)} curbs: evaluate_points {t_eval:.2f} s; exact distances {t_exact:.2f} s "
        f"against a 1 cm brute-force KD-tree {t_brute:.2f} s (ratio {t_exact / t_brute:.2f}, max difference "
        f"{result['max_abs_difference_m'] * 1e3:.1f} mm); assign_automatic {t_auto:.2f} s "
        f"({result['assign_automatic_ms_per_curb']:.0f} ms per curb)"
    )
    write_result("evaluate", result)
    return result


if __name__ == "__main__":
    main()
