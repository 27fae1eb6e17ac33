"""Filter speed: Delaunay (medial axis) and RANSAC filtering of one curb of 1k, 10k and 100k points.

    python benchmarks/bench_filters.py [--repeat 3] [--against REV] [--clusters CURBS.npz ...]

Constructed curbs (``curbkit.sim.shapes``: a 40 m quarter-circle curve, 5 cm noise, 20 %
outliers) at three densities, in UTM coordinates; best of ``--repeat`` wall times per filter
and size (each filter with its default parameters, ``DelaunayParams()`` / ``RansacParams()``, written
beside the times), the growth exponent between sizes (time ~ n^k), and as a reference in the same run
Open3D's ``remove_statistical_outlier`` on the same cloud, and the filters as they were at git
revision ``--against`` (default ``5b3e9ff``, before the filters' passes were compiled), with the
ratio old / new and whether their inliers agree, and the share of the curb's points each keeps and of
the outliers each rejects (a fast filter that keeps nothing is no result: at 10k points this
benchmark's cloud is one the Delaunay filter loses, docs/measurements.md "Islands' noses").
``--clusters`` also times both versions over every cluster of a clustering stage's ``curbs.npz``
(a drive's real workload; e.g. ``outputs/ci-seed0/stages/cluster-model-dbscan/curbs.npz`` after ``make run PRESET=ci``).
Results go to ``outputs/benchmarks/filters.json``.
"""

from __future__ import annotations

import argparse

import numpy as np
from common import best_of, module_at, write_result

from curbkit.algorithms.filtering import DelaunayParams, RansacParams, delaunay_filter, ransac_filter
from curbkit.config import to_dict
from curbkit.sim.shapes import curb_line, sample_curb


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--against", default="5b3e9ff", help="the git revision of the previous filters")
    ap.add_argument("--clusters", nargs="*", default=[], help="curbs.npz files whose clusters to time too")
    args = ap.parse_args()
    import open3d as o3d

    old = module_at(args.against, "curbkit/algorithms/filtering.py")
    # and its exact distances as they were then (today's index has no sampling step)
    old.CurbIndex = module_at(args.against, "curbkit/algorithms/ground_truth.py").CurbIndex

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
        t_dold = best_of(lambda pts=pts: old.delaunay_filter(pts, old.DelaunayParams()), args.repeat)
        t_rold = best_of(lambda pts=pts: old.ransac_filter(pts, old.RansacParams()), args.repeat)
        rd, rr_ = delaunay_filter(pts, dp), ransac_filter(pts, rp)
        same_d = bool(np.array_equal(rd.inliers, old.delaunay_filter(pts, old.DelaunayParams()).inliers))
        same_r = bool(np.array_equal(rr_.inliers, old.ransac_filter(pts, old.RansacParams()).inliers))
        row = {
            "points": len(pts),
            "delaunay_s": t_d,
            "ransac_s": t_r,
            "delaunay_previous_s": t_dold,
            "ransac_previous_s": t_rold,
            "delaunay_speedup": t_dold / t_d,
            "ransac_speedup": t_rold / t_r,
            "delaunay_same_inliers": same_d,
            "ransac_same_inliers": same_r,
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
            f"open3d statistical {t_o * 1e3:6.1f} ms  (ratios {t_d / t_o:.1f}x / {t_r / t_o:.1f}x)\n"
            f"{'':16s}previous ({args.against}): delaunay {t_dold * 1e3:8.1f} ms ({t_dold / t_d:.1f}x, same inliers "
            f"{same_d})  ransac {t_rold * 1e3:8.1f} ms ({t_rold / t_r:.1f}x, same inliers {same_r})\n"
            f"{'':16s}curb points kept / outliers rejected: delaunay {row['delaunay_keep']:.2f} / "
            f"{row['delaunay_reject']:.2f}  ransac {row['ransac_keep']:.2f} / {row['ransac_reject']:.2f}"
        )
    for a, b in zip(rows, rows[1:]):
        k = np.log(b["points"] / a["points"])
        print(
            f"growth {a['points']:,} -> {b['points']:,}: "
            f"delaunay n^{np.log(b['delaunay_s'] / a['delaunay_s']) / k:.2f}, "
            f"ransac n^{np.log(b['ransac_s'] / a['ransac_s']) / k:.2f}"
        )
    drives = [_clusters(path, old) for path in args.clusters]
    result = {"against": args.against, "rows": rows, "clusters": drives}
    write_result("filters", {**result, "params": {"delaunay": to_dict(dp), "ransac": to_dict(rp)}})


def _clusters(path: str, old) -> dict:
    """Both versions of both filters over every cluster of one ``curbs.npz`` (once each, with the
    clustering stage's ring hint, as the filtering stage calls them)."""
    import time

    from curbkit.io.artifacts import CurbClusters

    clusters = CurbClusters.load(path)
    times = {k: 0.0 for k in ("delaunay", "delaunay_previous", "ransac", "ransac_previous")}
    differ = {"delaunay": 0, "ransac": 0}
    for i, rows in enumerate(clusters.groups()):
        pts = clusters.points_utm[rows]
        kw = {"closed": True} if bool(clusters.curbs["closed"][i]) else {}
        runs = {
            "delaunay": lambda: delaunay_filter(pts, **kw),
            "delaunay_previous": lambda: old.delaunay_filter(pts, **kw),
            "ransac": lambda: ransac_filter(pts),
            "ransac_previous": lambda: old.ransac_filter(pts),
        }
        inliers = {}
        for name, fn in runs.items():
            t = time.perf_counter()
            inliers[name] = fn().inliers
            times[name] += time.perf_counter() - t
        for f in differ:
            differ[f] += not np.array_equal(inliers[f], inliers[f"{f}_previous"])
    n, pts = len(clusters.groups()), len(clusters.points_utm)
    print(
        f"{path}: {n} clusters, {pts:,} points: delaunay {times['delaunay']:.1f} s (previous "
        f"{times['delaunay_previous']:.1f} s, {times['delaunay_previous'] / times['delaunay']:.1f}x, "
        f"{differ['delaunay']} clusters' inliers differ), ransac {times['ransac']:.1f} s (previous "
        f"{times['ransac_previous']:.1f} s, {times['ransac_previous'] / times['ransac']:.1f}x, "
        f"{differ['ransac']} differ)"
    )
    return {"file": path, "clusters": n, "points": pts, "seconds": times, "inliers_differ": differ}


if __name__ == "__main__":
    main()
