"""Filter speed: Delaunay (medial axis) and RANSAC filtering of one curb of 1k, 10k and 100k points.

    python benchmarks/bench_filters.py [--repeat 3]

Constructed curbs (``curbkit.sim.shapes``: a 40 m quarter-circle curve, 5 cm noise, 20 %
outliers) at three densities, in UTM coordinates; best of ``--repeat`` wall times per filter
and size (each filter with its default parameters, ``DelaunayParams()`` / ``RansacParams()``, written
beside the times), the growth exponent between sizes (time ~ n^k), and as a reference in the same run
Open3D's ``remove_statistical_outlier`` on the same cloud.  Results go to
``outputs/benchmarks/filters.json``.
"""

from __future__ import annotations

import argparse

import numpy as np
from common import best_of, write_result

from curbkit.algorithms.filtering import DelaunayParams, RansacParams, delaunay_filter, ransac_filter
from curbkit.config import to_dict
from curbkit.sim.shapes import curb_line, sample_curb


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    import open3d as o3d

    line = curb_line("curve", radius=25.0)
    length = 25.0 * np.pi / 2
    sizes = [1_000, 10_000, 100_000]
    dp, rp = DelaunayParams(), RansacParams()
    rows = []
    for n in sizes:
        pts, out, _ = sample_curb(
            line, density=0.8 * n / length, band_m=0.05, lateral_noise=0.05, outlier_fraction=0.2, rng=0
        )
        pts = pts + np.array([650_000.0, 6_565_000.0, 30.0])
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts - pts.mean(0)))
        t_d = best_of(lambda pts=pts: delaunay_filter(pts, dp), args.repeat)
        t_r = best_of(lambda pts=pts: ransac_filter(pts, rp), args.repeat)
        t_o = best_of(lambda pcd=pcd: pcd.remove_statistical_outlier(20, 2.0), args.repeat)
        rd, rr_ = delaunay_filter(pts, dp), ransac_filter(pts, rp)
        row = {
            "points": len(pts),
            "delaunay_s": t_d,
            "ransac_s": t_r,
            "open3d_statistical_s": t_o,
            "delaunay_over_open3d": t_d / t_o,
            "ransac_over_open3d": t_r / t_o,
            "delaunay_keep": float(rd.inliers[~out].mean()),
            "delaunay_reject": float((~rd.inliers[out]).mean()),
            "ransac_keep": float(rr_.inliers[~out].mean()),
            "ransac_reject": float((~rr_.inliers[out]).mean()),
        }
        rows.append(row)
        print(
            f"{len(pts):>7,} points: delaunay {t_d * 1e3:8.1f} ms  ransac {t_r * 1e3:8.1f} ms  "
            f"open3d statistical {t_o * 1e3:6.1f} ms  (ratios {t_d / t_o:.1f}x / {t_r / t_o:.1f}x)"
        )
    for a, b in zip(rows, rows[1:]):
        k = np.log(b["points"] / a["points"])
        print(
            f"growth {a['points']:,} -> {b['points']:,}: "
            f"delaunay n^{np.log(b['delaunay_s'] / a['delaunay_s']) / k:.2f}, "
            f"ransac n^{np.log(b['ransac_s'] / a['ransac_s']) / k:.2f}"
        )
    write_result("filters", {"rows": rows, "params": {"delaunay": to_dict(dp), "ransac": to_dict(rp)}})


if __name__ == "__main__":
    main()
