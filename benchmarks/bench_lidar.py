"""Speed and quality of the lidar curb detector against a plain height-range baseline, same sweeps.

``python benchmarks/bench_lidar.py [--repeat 5]``: constructed streets
(:func:`curbkit.sim.scans.street_scan`) of 16, 32, 64 and 128 beams; per sweep the detector's and
the baseline's time (best of ``--repeat``), their ratio, and both methods' precision (detections
within 0.2 m of a curb's top edge) and crossing recall (rings that meet a curb within 20 m and got
a detection).  The baseline marks every return 5-30 cm above the lowest return of its 1 m ground
cell: what a height-range rule finds.  Results in ``outputs/benchmarks/bench_lidar.json``.
"""

from __future__ import annotations

import argparse

import numpy as np
from common import best_of, write_result

from curbkit.lidar import detect_curb_points
from curbkit.sim.scans import street_scan

HALF = 4.0


def height_range_baseline(points: np.ndarray, cell_m: float = 1.0, lo: float = 0.05, hi: float = 0.30) -> np.ndarray:
    """Returns ``lo``..``hi`` above the lowest return of their ``cell_m`` ground-plane cell."""
    ij = np.floor(points[:, :2] / cell_m).astype(np.int64)
    _, cell = np.unique(ij, axis=0, return_inverse=True)
    ground = np.full(cell.max() + 1, np.inf)
    np.minimum.at(ground, cell, points[:, 2])
    h = points[:, 2] - ground[cell]
    return (h >= lo) & (h <= hi)


def scores(points, rings, on_curb, mask) -> tuple[float, float]:
    d_edge = np.abs(np.abs(points[:, 1]) - HALF)
    side = np.sign(points[:, 1]).astype(int)
    truth = on_curb & (np.hypot(points[:, 0], points[:, 1]) < 20.0)
    crossed = set(zip(rings[truth], side[truth]))
    found = set(zip(rings[truth & mask], side[truth & mask]))
    return (float(np.mean(d_edge[mask] <= 0.2)) if mask.any() else 0.0), len(found & crossed) / max(len(crossed), 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    rows = []
    print("beams  points  detector ms  baseline ms  ratio   detector P / R     baseline P / R")
    for channels, columns in ((16, 1024), (32, 1024), (64, 1600), (128, 2048)):
        pts, rings, on_curb = street_scan(channels=channels, columns=columns)
        t_det = best_of(lambda: detect_curb_points(pts, rings), args.repeat, warmup=True)
        t_base = best_of(lambda: height_range_baseline(pts), args.repeat, warmup=True)
        p_det, r_det = scores(pts, rings, on_curb, detect_curb_points(pts, rings))
        p_base, r_base = scores(pts, rings, on_curb, height_range_baseline(pts))
        rows.append(
            {
                "beams": channels,
                "points": len(pts),
                "detector_s": t_det,
                "baseline_s": t_base,
                "ratio": t_det / t_base,
                "detector_precision": p_det,
                "detector_recall": r_det,
                "baseline_precision": p_base,
                "baseline_recall": r_base,
            }
        )
        print(
            f"{channels:5d} {len(pts):7d} {t_det * 1e3:12.1f} {t_base * 1e3:12.1f} {t_det / t_base:6.2f}   "
            f"{p_det:.3f} / {r_det:.2f}      {p_base:.3f} / {r_base:.2f}"
        )
    write_result("bench_lidar", {"repeat": args.repeat, "rows": rows})


if __name__ == "__main__":
    main()
