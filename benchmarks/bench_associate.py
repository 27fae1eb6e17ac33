"""Projection and association speed, against OpenCV in the same run.

    python benchmarks/bench_associate.py [--repeat 7]

1. ``KannalaBrandt.project`` against ``cv2.fisheye.projectPoints`` on the same 250k and 1M
   points (directions within 89 degrees of the axis, where OpenCV is right; both give the same
   pixels, the largest difference is printed).
2. The whole association of one frame — fuse and motion-correct two 64-channel sweeps (1024
   columns, Ouster-OS1-64-like uniform elevations over 45 degrees) simulated on the ci world,
   project into both fisheyes, keep the points within the 12 m range limit, z-buffer, distance
   transform, select (``fuse`` + ``associate_frame``, and its steps timed one by one) — on one core
   (``cv2.setNumThreads(1)``; numpy here is single-threaded), per step and in total, next to
   the time OpenCV's ``projectPoints`` alone takes for the same two projections.

The same frame is timed with the association as it was at git revision ``--against`` (default
``5b3e9ff``, before the distance transform was cropped and the motion correction compiled; its
imports resolve to today's package, so today's faster pose interpolation helps it too), and the
two frames' candidates are compared.

Targets: projection >= 5x OpenCV on 250k points; the frame under 20 ms.
Results go to ``outputs/benchmarks/associate.json``.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import cv2
import numpy as np
from common import best_of, module_at, write_result

from curbkit.algorithms import association
from curbkit.io.drive import LidarSweep
from curbkit.io.rig import BeamModel, default_rig
from curbkit.sim.config import load_drive_config
from curbkit.sim.sensors import FisheyeRenderer, LidarSimulator, make_scene, make_trajectory
from curbkit.sim.world import build_world

OS1_64 = BeamModel(name="OS1-64", vertical_angles_deg=tuple(np.linspace(-22.5, 22.5, 64)), columns=1024)


def bench_projection(repeat: int) -> dict:
    cam = default_rig().cameras["camera_fl"].model
    rng = np.random.default_rng(0)
    out = {}
    for n in (250_000, 1_000_000):
        theta = np.arccos(rng.uniform(np.cos(np.radians(89)), 1.0, n))
        phi = rng.uniform(0, 2 * np.pi, n)
        r = rng.uniform(0.5, 80.0, n)
        p = r[:, None] * np.column_stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
        ours = best_of(lambda: cam.project(p), repeat)
        ref = best_of(
            lambda: cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.D), repeat
        )
        uv, _ = cam.project(p, check_bounds=False)
        uv_cv = cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.D)[0].reshape(-1, 2)
        out[n] = {
            "curbkit_ms": ours * 1e3,
            "opencv_ms": ref * 1e3,
            "ratio": ref / ours,
            "max_diff_px": float(np.abs(uv - uv_cv).max()),
        }
    return out


def bench_frame(repeat: int, previous) -> dict:
    cv2.setNumThreads(1)
    cfg = load_drive_config("ci")
    world = build_world(cfg.route, np.random.default_rng(0))
    scene = make_scene(world)
    truth = make_trajectory(world, cfg.sensors)
    rig = default_rig()
    rig = replace(rig, lidars={n: replace(lid, beam=OS1_64) for n, lid in rig.lidars.items()})
    rng = np.random.default_rng(0)
    t = truth.end / 2
    sweeps = []
    for name, lid in rig.lidars.items():
        f = LidarSimulator(scene, world.face_class, lid, rig.vehicle).sweep(truth, t - 0.05, rng)
        pts = np.column_stack([f["x"], f["y"], f["z"]])
        sweeps.append(LidarSweep(name, t - 0.05, pts, t - 0.05 + f["t"] * 1e-9, label=f["label"]))
    sem = {
        n: FisheyeRenderer(scene, world, c, rig.vehicle, replace(cfg.render, shadows=False)).render(truth.at(t), rng)[1]
        for n, c in rig.cameras.items()
    }
    T_bl = {n: lid.T_base_sensor for n, lid in rig.lidars.items()}
    names = list(rig.lidars)
    steps = {}

    def timed(key, fn):
        start = time.perf_counter()
        out = fn()
        steps[key] = steps.get(key, 0.0) + time.perf_counter() - start
        return out

    def steps_of_frame():
        """The current association's steps, one by one, as ``associate_frame`` runs them."""
        cloud = timed("fuse + motion correction", lambda: association.fuse(sweeps, T_bl, names, truth, t))
        for name, cam in rig.cameras.items():
            uv, rng_m, ok = timed("projection", lambda: association.project(cloud.points, cam.T_base_sensor, cam.model))
            ok &= rng_m <= 12.0
            vis = timed("z-buffer", lambda: association.visible(uv, rng_m, ok, (cam.model.height, cam.model.width)))
            dmap = timed("distance transform", lambda: association.curb_distance_map(sem[name], radius_px=3.0))
            d = timed("lookup + select", lambda: association.curb_distance(uv, vis, dmap))
            timed("lookup + select", lambda: np.flatnonzero(d <= 3.0))

    def frame(m):
        """One frame as the association stage runs it: fuse, then ``associate_frame``."""
        cloud = m.fuse(sweeps, T_bl, names, truth, t)
        res = m.associate_frame(cloud, rig.cameras, sem, radius_px=3.0, max_range_m=12.0)
        return len(cloud.points), res.index

    def best(fn):
        out = fn()
        totals = []
        for _ in range(repeat):
            steps.clear()
            start = time.perf_counter()
            fn()
            totals.append((time.perf_counter() - start, dict(steps)))
        return out, min(totals, key=lambda x: x[0])

    (n_points, found), (total, _) = best(lambda: frame(association))
    (_, found_before), (before, _) = best(lambda: frame(previous))
    _, (_, per_step) = best(steps_of_frame)
    same = bool(np.array_equal(found, found_before))
    cloud = association.fuse(sweeps, T_bl, names, truth, t)
    ref = sum(
        best_of(
            lambda c=c: cv2.fisheye.projectPoints(
                ((cloud.points - c.T_base_sensor[:3, 3]) @ c.T_base_sensor[:3, :3]).reshape(-1, 1, 3),
                np.zeros(3),
                np.zeros(3),
                c.model.K,
                c.model.D,
            ),
            repeat,
        )
        for c in rig.cameras.values()
    )
    return {
        "points": int(n_points),
        "frame_ms": total * 1e3,
        "previous_frame_ms": before * 1e3,
        "speedup_over_previous": before / total,
        "same_candidates_as_previous": bool(same),
        "steps_ms": {k: v * 1e3 for k, v in per_step.items()},
        "opencv_projectPoints_both_cameras_ms": ref * 1e3,
        "frame_vs_opencv_projection": total / ref,
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--against", default="5b3e9ff", help="the git revision of the previous association")
    args = ap.parse_args(argv)
    proj = bench_projection(args.repeat)
    print(f"projection (best of {args.repeat})      curbkit     OpenCV   ratio   max |diff|")
    for n, r in proj.items():
        print(
            f"  {n:>9,} points      {r['curbkit_ms']:7.1f} ms {r['opencv_ms']:7.1f} ms  {r['ratio']:5.2f}x   "
            f"{r['max_diff_px']:.1e} px"
        )
    fr = bench_frame(args.repeat, module_at(args.against, "curbkit/algorithms/association.py"))
    print(f"association of one frame, one core: {fr['points']:,} points (two 64-channel sweeps), two cameras")
    for k, v in fr["steps_ms"].items():
        print(f"  {k:<26} {v:6.1f} ms")
    print(
        f"  {'total':<26} {fr['frame_ms']:6.1f} ms   (OpenCV projectPoints alone for both cameras: "
        f"{fr['opencv_projectPoints_both_cameras_ms']:.1f} ms)\n"
        f"  {'previous (' + args.against + ')':<26} {fr['previous_frame_ms']:6.1f} ms   "
        f"({fr['speedup_over_previous']:.2f}x; same candidates: {fr['same_candidates_as_previous']})"
    )
    result = {"projection": {str(k): v for k, v in proj.items()}, "frame": fr}
    write_result("associate", result)
    return result


if __name__ == "__main__":
    main()
