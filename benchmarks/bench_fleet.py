"""The fleet job at scale on this machine: throughput per worker count, memory per worker, the
merge's cost against the number of drives and curbs, and the accuracy of merged against single-drive maps.

    python benchmarks/bench_fleet.py [--preset ci] [--seed 1] [--drives 10] [--throughput-drives 4]
                                     [--replicas 1 10 30]

1. Generates the city when missing (``data/cities/<preset>-seed<seed>``).
2. Throughput: the first ``--throughput-drives`` drives, from nothing, on the Ray engine with 1 and
   with 2 workers (each into a fresh ``outputs/benchmarks/fleet-<city>/w<N>/``): drives per minute,
   each task's seconds and its worker's peak memory.
3. The whole fleet (every drive, 2 workers, reusing the 2-worker run's drives) with the old map:
   the merged map and every single drive's against the city as it is now, and the changes found
   against the true ones.
4. The merge alone against the number of drives (1, 2, 4, ... all) and, with ``--replicas``, against
   copies of the whole fleet's curves shifted by a few centimetres (the same city driven R times as
   often): seconds, curves in, curbs out.
5. The fleet's coverage grid for the same R copies of every drive's coverage: counted in batches
   (``CoverageGrid.of_drives`` per ``coverage_batch`` drives, then the parts summed pairwise, as
   the merge stage does) against one drive after another (``CoverageGrid.add`` as it was at revision
   0c19d95), in the same run (both grids are checked equal).

Writes ``outputs/benchmarks/fleet-<city>.json`` and prints the tables.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import time
from pathlib import Path

import numpy as np
from common import module_at, write_result

from curbkit import __version__
from curbkit.algorithms.coverage import CoverageGrid
from curbkit.algorithms.merge import DriveCurve, merge_curves
from curbkit.fleet import FleetConfig, run_fleet
from curbkit.io.artifacts import load_coverage
from curbkit.io.hdmap import read_curbs_geojson
from curbkit.paths import city_dir, outputs_dir
from curbkit.report.fleet import evaluate_fleet
from curbkit.sim.city import CityConfig, generate_city
from curbkit.sim.config import load_drive_config
from curbkit.stages.merge import DriveOutputs, MergeStageConfig, run_merge


def throughput(drives: list[Path], root: Path, workers: int) -> dict:
    out = root / f"w{workers}"
    shutil.rmtree(out, ignore_errors=True)
    t = time.perf_counter()
    s = run_fleet(drives, out, FleetConfig(engine="ray", workers=workers), progress=False)
    wall = time.perf_counter() - t
    return {
        "workers": workers,
        "drives": len(drives),
        "seconds": round(wall, 1),
        "drives_per_minute": round(60 * len(drives) / wall, 2),
        "task_seconds": [r["seconds"] for r in s["drives"].values()],
        "peak_rss_mb": max(r["peak_rss_mb"] for r in s["drives"].values()),
    }


def merge_scaling(out: Path, names: list[str], replicas: list[int]) -> list[dict]:
    rows = []
    counts = sorted({1, 2, *range(4, len(names), 4), len(names)})
    for n in counts:
        dest = out.parent / f"merge-{n}"
        shutil.rmtree(dest, ignore_errors=True)
        outputs = [
            DriveOutputs(
                d, out / "drives" / d / "curbs_utm.geojson", out / "drives" / d / "stages" / "coverage" / "coverage.npz"
            )
            for d in names[:n]
        ]
        t = time.perf_counter()
        m = run_merge(MergeStageConfig(), outputs, dest)
        rows.append(
            {
                "drives": n,
                "curves_in": m["curves_in"],
                "curbs": m["curbs"],
                "seconds": round(time.perf_counter() - t, 3),
            }
        )
    curves = []
    for d in names:
        for c in read_curbs_geojson(out / "drives" / d / "curbs_utm.geojson")[0]:
            ev = float(c.properties["support_points"]) / max(float(c.properties["length_m"]), 1e-3)
            curves.append(DriveCurve(d, c.points_utm, ev, bool(c.properties["closed"])))
    rng = np.random.default_rng(0)
    for r in replicas:
        copies = [
            DriveCurve(f"{c.drive}-{k}", c.points + np.r_[rng.normal(0, 0.03, 2), 0.0], c.evidence, c.closed)
            for k in range(r)
            for c in curves
        ]
        t = time.perf_counter()
        merged = merge_curves(copies)
        rows.append(
            {
                "drives": len(names) * r,
                "curves_in": len(copies),
                "curbs": len(merged),
                "seconds": round(time.perf_counter() - t, 3),
                "merge_curves_only": True,
            }
        )
    return rows


def coverage_scaling(
    out: Path, names: list[str], replicas: list[int], batch: int = 32, against: str = "0c19d95"
) -> list[dict]:
    """Seconds to build the coverage grid of R copies of every drive's coverage: batched as the
    merge stage does now, against ``CoverageGrid.add`` one drive after another as it was at
    revision ``against`` (the same run; keys, counts and steps checked equal)."""
    old = module_at(against, "curbkit/algorithms/coverage.py")
    before = old.CoverageGrid
    covs = [load_coverage(out / "drives" / d / "stages" / "coverage" / "coverage.npz") for d in names]
    drives = [(c.cells, c.steps) for c in covs]
    rows = []
    for r in replicas:
        many = drives * r
        t = time.perf_counter()
        parts = [CoverageGrid.of_drives(many[i : i + batch], covs[0].cell_m) for i in range(0, len(many), batch)]
        now = CoverageGrid.total(parts)
        batched = time.perf_counter() - t
        t = time.perf_counter()
        one = before.empty(covs[0].cell_m)
        for cells, steps in many:
            one.add(cells, steps)
        single = time.perf_counter() - t
        as_before = old._key(now.cells())  # the old grid's keys (they wrapped past 2^31 cells, the order differs)
        order = np.argsort(as_before)
        same = np.array_equal(as_before[order], one.keys) and all(
            np.array_equal(getattr(now, k)[order], getattr(one, k)) for k in ("counts", "stepped")
        )
        assert same, "the batched grid differs from the one built drive by drive"
        rows.append(
            {
                "drives": len(many),
                "cells_in": int(sum(len(c) for c, _ in many)),
                "cells": int(len(now.keys)),
                "batched_seconds": round(batched, 3),
                "one_by_one_seconds": round(single, 3),
                "speedup": round(single / batched, 1),
            }
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="ci")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--drives", type=int, default=10)
    ap.add_argument("--throughput-drives", type=int, default=4)
    ap.add_argument("--replicas", type=int, nargs="*", default=[1, 10, 30])
    args = ap.parse_args()
    city = city_dir(args.preset, args.seed)
    t = time.perf_counter()
    generate_city(load_drive_config(args.preset, seed=args.seed), CityConfig(drives=args.drives), city, progress=True)
    generation = time.perf_counter() - t
    drives = sorted((city / "drives").iterdir())
    root = outputs_dir() / "benchmarks" / f"fleet-{city.name}"
    runs = [throughput(drives[: args.throughput_drives], root, w) for w in (1, 2)]
    full = root / "w2"
    t = time.perf_counter()
    summary = run_fleet(
        drives, full, FleetConfig(engine="ray", workers=2), old_map=city / "hdmap_old.geojson", progress=True
    )
    full_seconds = time.perf_counter() - t
    evaluation = summary.get("evaluation") or evaluate_fleet(
        full, city / "hdmap_current.geojson", city / "changes_truth.geojson"
    )
    scaling = merge_scaling(full, [d.name for d in drives], args.replicas)
    coverage = coverage_scaling(full, [d.name for d in drives], args.replicas)
    result = {
        "curbkit_version": __version__,
        "machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores",
        "city": str(city),
        "generation_seconds": round(generation, 1),
        "throughput": runs,
        "full_fleet_seconds": round(full_seconds, 1),
        "merge": summary["merge"],
        "evaluation": evaluation,
        "merge_scaling": scaling,
        "coverage_scaling": coverage,
    }
    write_result(f"fleet-{city.name}", result)
    print(json.dumps({k: result[k] for k in ("throughput", "merge", "merge_scaling", "coverage_scaling")}, indent=1))
    print(json.dumps(evaluation, indent=1))


if __name__ == "__main__":
    main()
