"""Clustering speed: scikit-learn DBSCAN against Open3D's ``cluster_dbscan`` on one cloud, and the
curb tracker's time per frame.

    python benchmarks/bench_cluster.py [--drive default-seed0] [--repeat 3]

1. The drive's accumulated oracle candidates (``outputs/<drive>/stages/associate-oracle``, computed
   when missing), voxel-downsampled to ``ClusterConfig().voxel_m`` (0.1 m), clustered whole by
   ``sklearn.cluster.DBSCAN(eps, min_samples)`` and by
   ``open3d.geometry.PointCloud.cluster_dbscan(eps, min_points)`` with the same parameters;
   the adjusted Rand index of the two labelings is printed (the algorithms agree up to
   border points, which DBSCAN may give to either neighbouring cluster).
2. The tracker (``curbkit.stages.clustering.track``, default ``ClusterConfig``) over every frame of the
   drive: median and 95th percentile time per frame, and the whole stage.

Results go to ``outputs/benchmarks/cluster.json``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from common import best_of, write_result

from curbkit.algorithms.clustering import ClusterConfig
from curbkit.config import to_dict
from curbkit.geometry.polyline import voxel_grid
from curbkit.io.drive import Drive
from curbkit.io.layout import RunLayout
from curbkit.paths import outputs_dir, resolve_drive
from curbkit.stages.association import AssociationConfig, Candidates, run_associate
from curbkit.stages.clustering import track


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drive", default="default-seed0")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--eps", type=float, default=0.3)
    ap.add_argument("--min-samples", type=int, default=5)
    args = ap.parse_args()
    import open3d as o3d
    from sklearn.cluster import DBSCAN
    from sklearn.metrics import adjusted_rand_score

    path = RunLayout(outputs_dir() / args.drive).candidates("oracle")
    if not path.exists():
        with Drive.open(resolve_drive(args.drive)) as d:
            run_associate(AssociationConfig(), d, path.parent)
    cands = Candidates.load(path)
    cfg = ClusterConfig()
    pts = cands.points_utm - cands.points_utm.mean(0)
    vox = voxel_grid(pts, cfg.voxel_m)[0]
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(vox))
    res = {}
    t_sk = best_of(
        lambda: res.__setitem__("sk", DBSCAN(eps=args.eps, min_samples=args.min_samples).fit_predict(vox)), args.repeat
    )
    t_o3d = best_of(
        lambda: res.__setitem__("o3d", np.asarray(pcd.cluster_dbscan(args.eps, args.min_samples))), args.repeat
    )
    ari = adjusted_rand_score(res["sk"], res["o3d"])
    print(
        f"cloud: {len(cands):,} candidates -> {len(vox):,} points at {cfg.voxel_m} m; eps {args.eps} m, "
        f"min {args.min_samples}"
    )
    print(f"  sklearn DBSCAN       {t_sk * 1e3:8.1f} ms  ({res['sk'].max() + 1} clusters)")
    print(
        f"  open3d cluster_dbscan {t_o3d * 1e3:7.1f} ms  ({res['o3d'].max() + 1} clusters)  "
        f"sklearn/open3d time ratio {t_sk / t_o3d:.2f}, adjusted Rand index {ari:.4f}"
    )
    t = time.perf_counter()
    labels, curbs, tr, times = track(cands.points_utm, cands.frame, cfg)
    stage = time.perf_counter() - t
    print(
        f"tracker: {len(times)} frames, median {np.median(times) * 1e3:.1f} ms/frame, "
        f"p95 {np.percentile(times, 95) * 1e3:.1f} ms; whole stage {stage:.1f} s "
        f"({len(tr.clusters)} frame clusters -> {len(curbs)} curbs)"
    )
    write_result(
        "cluster",
        {
            "drive": args.drive,
            "candidates": int(len(cands)),
            "points_voxel_0.1m": int(len(vox)),
            "eps": args.eps,
            "min_samples": args.min_samples,
            "sklearn_dbscan_s": t_sk,
            "open3d_dbscan_s": t_o3d,
            "sklearn_over_open3d": t_sk / t_o3d,
            "adjusted_rand_index": ari,
            "tracker_ms_per_frame_median": float(np.median(times) * 1e3),
            "tracker_ms_per_frame_p95": float(np.percentile(times, 95) * 1e3),
            "tracker_stage_s": stage,
            "frames": int(len(times)),
            "curbs": len(curbs),
            "tracker_config": to_dict(cfg),
        },
    )


if __name__ == "__main__":
    main()
