"""Generation of the built-in drive: wall time and size against the budgets, and the
generator's ray throughput against open3d's raw ``cast_rays`` on the same scene in the same run.

    python benchmarks/bench_generate.py [--preset ci|default] [--seed 0] [--keep DIR]

Budgets (issue 2): the ci drive in at most 60 s and 150 MB, the default drive in at most
10 min and 4 GB on this machine (2 cores).  The reference throughput is ``cast_rays`` alone on
camera-like rays from the first camera position; "efficiency" is the rays the generator
casts per second of its wall time (lidar + camera rays, shadow rays not counted) divided
by that: the share of time spent casting rather than in shading, noise, encoding and I/O.
Results are printed and written to ``outputs/benchmarks/generate_<preset>.json``.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from common import write_result

from curbkit.io.rig import default_rig
from curbkit.sim.config import load_drive_config
from curbkit.sim.drive import generate_drive
from curbkit.sim.sensors import cast, make_scene, make_trajectory
from curbkit.sim.world import build_world

BUDGETS = {"ci": (60.0, 150e6), "default": (600.0, 4e9)}


def raw_cast_rate(preset: str, seed: int, n: int = 1_000_000, repeat: int = 3) -> float:
    cfg = load_drive_config(preset, seed=seed)
    world = build_world(cfg.route, np.random.default_rng(np.random.SeedSequence(seed).spawn(5)[0]))
    scene = make_scene(world)
    truth = make_trajectory(world, cfg.sensors)
    cam = default_rig().cameras["camera_fl"]
    T = truth.at(truth.end / 2) @ cam.T_base_sensor
    rays, valid = cam.model.pixel_rays()
    d = rays[valid] @ T[:3, :3].T
    d = np.resize(d, (n, 3))
    o = np.broadcast_to(T[:3, 3], d.shape)
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        cast(scene, o, d)
        best = min(best, time.perf_counter() - t)
    return n / best


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="ci", choices=sorted(BUDGETS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", default=None, help="write the drive here instead of a temporary folder")
    args = ap.parse_args(argv)

    ref = raw_cast_rate(args.preset, args.seed)
    tmp = Path(tempfile.mkdtemp(prefix="curbkit-bench-"))
    out = Path(args.keep) if args.keep else tmp / "drive"
    try:
        cfg = load_drive_config(args.preset, seed=args.seed)
        t = time.perf_counter()
        generate_drive(cfg, out, overwrite=True, progress=True)
        wall = time.perf_counter() - t
        size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
        m = yaml.safe_load((out / "drive.yaml").read_text())
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    rig = default_rig(cfg.sensors.lidar_columns, cfg.sensors.camera_rate_hz)
    msgs = m["messages"]
    lidar_rays = sum(msgs[n] * lid.beam.columns * lid.beam.channels for n, lid in rig.lidars.items())
    cam_rays = sum(msgs[n] * int(c.model.pixel_rays()[1].sum()) for n, c in rig.cameras.items())
    rate = (lidar_rays + cam_rays) / wall
    budget_s, budget_b = BUDGETS[args.preset]
    result = {
        "preset": args.preset,
        "seed": args.seed,
        "route_length_m": m["route_length_m"],
        "duration_s": m["duration_s"],
        "wall_s": round(wall, 1),
        "size_mb": round(size / 1e6, 1),
        "wall_vs_budget": round(wall / budget_s, 3),
        "size_vs_budget": round(size / budget_b, 3),
        "sim_seconds_per_wall_second": round(m["duration_s"] / wall, 3),
        "rays_cast": lidar_rays + cam_rays,
        "generator_rays_per_s": round(rate),
        "raw_cast_rays_per_s": round(ref),
        "efficiency_vs_raw_cast": round(rate / ref, 3),
        "messages": msgs,
    }
    print(f"{args.preset}: {result['route_length_m']} m, {result['duration_s']} s of driving")
    print(f"  wall   {wall:7.1f} s   ({result['wall_vs_budget']:.2f} of the {budget_s:.0f} s budget)")
    print(f"  size   {size / 1e6:7.1f} MB  ({result['size_vs_budget']:.2f} of the {budget_b / 1e6:.0f} MB budget)")
    print(
        f"  rays   {rate / 1e6:7.2f} M/s generator vs {ref / 1e6:.2f} M/s raw cast_rays "
        f"(ratio {result['efficiency_vs_raw_cast']:.2f})"
    )
    write_result(f"generate_{args.preset}", result)
    return result


if __name__ == "__main__":
    main()
