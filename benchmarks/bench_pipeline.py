"""The whole main job, stage by stage, against a stored previous run, so a regression shows.

    python benchmarks/bench_pipeline.py [--preset ci] [--seed 0] [--jobs 2] [--previous FILE] [--store]

Generates the drive when it is missing (timed on its own), then runs the main job from nothing into a
fresh ``outputs/benchmarks/pipeline-<drive>/`` (the user's ``outputs/<drive>`` is never touched) and
prints, for the drive generation, each group of stages (the sums of ``associate-*`` (every source),
``cluster-*``, ``filter-*``, ``evaluate-*``, the report and the recording), the main job's wall time
and the peak memory, the time now, the previous run's and their ratio (now / before: above 1 is
slower), and the main combination's Table II metrics beside the previous run's.  The previous run is
``benchmarks/baselines/pipeline-<drive>.json`` (or ``--previous FILE``); ``--store`` writes this run
there.  The result goes to ``outputs/benchmarks/pipeline-<drive>.json``.  Compare runs of one
machine only.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import shutil
import time
from collections import defaultdict
from pathlib import Path

from common import write_result

from curbkit import __version__
from curbkit.io.files import atomic_write_json
from curbkit.paths import drive_dir, outputs_dir
from curbkit.pipeline import PipelineConfig, run_pipeline
from curbkit.sim.config import load_drive_config
from curbkit.sim.drive import generate_drive

BASELINES = Path(__file__).resolve().parent / "baselines"
#: the main combination's Table II metrics compared between runs (3 significant digits)
METRICS = ("chamfer_m2", "normalized_l2_m", "precision@0.2", "completeness", "curve_lateral_median_m")


def stage_groups(seconds_per_stage: dict[str, float]) -> dict[str, float]:
    """The stages summed by kind: ``associate`` (every source's, in its tasks), the clustering,
    filtering and evaluation branches, the report, the recording."""
    groups: dict[str, float] = defaultdict(float)
    for name, s in seconds_per_stage.items():
        groups[name.split("-", 1)[0]] += s
    return dict(groups)


def peak_rss_gb() -> float:
    """Peak resident memory of this process and of its finished worker processes, GiB (Linux: KiB)."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, children) / 2**20


def run(preset: str, seed: int, jobs: int) -> dict:
    drive = drive_dir(preset, seed)
    t = time.perf_counter()
    generated = not (drive / "drive.yaml").is_file()
    generate_drive(load_drive_config(preset, seed=seed), drive)
    generation = time.perf_counter() - t
    out = outputs_dir() / "benchmarks" / f"pipeline-{drive.name}"
    shutil.rmtree(out, ignore_errors=True)  # from nothing: no stage cached
    t = time.perf_counter()
    result = run_pipeline(drive, out, PipelineConfig(jobs=jobs))
    wall = time.perf_counter() - t
    summary = result.metrics["summary"]
    main = result.metrics["main"]
    return {
        "drive": drive.name,
        "curbkit_version": __version__,
        "machine": f"{platform.machine()}, {platform.processor() or 'cpu'}",
        "date": time.strftime("%Y-%m-%d"),
        "jobs": jobs,
        "times_s": {
            **({"generate": round(generation, 1)} if generated else {}),
            **{k: round(v, 1) for k, v in stage_groups(summary["seconds_per_stage"]).items()},
            "main job": round(wall, 1),
        },
        "peak_rss_gb": round(peak_rss_gb(), 2),
        "main": {k: main[k] for k in METRICS if k in main},
    }


def compare(now: dict, before: dict | None) -> str:
    """The table of times (with ratios) and of the main combination's metrics, as text."""
    prev_t = stage_groups((before or {}).get("times_s", {}))  # a run stored before the grouping changed
    lines = [f"{'stage':<24}{'now s':>10}{'before s':>10}{'ratio':>8}"]
    for name, s in now["times_s"].items():
        b = prev_t.get(name)
        ratio = f"{s / b:8.2f}" if b else f"{'':>8}"
        lines.append(f"{name:<24}{s:>10.1f}{(f'{b:.1f}' if b else '-'):>10}{ratio}")
    b = (before or {}).get("peak_rss_gb")
    lines.append(f"{'peak memory GiB':<24}{now['peak_rss_gb']:>10.2f}{(f'{b:.2f}' if b else '-'):>10}")
    lines.append("")
    lines.append(f"{'main combination':<24}{'now':>10}{'before':>10}")
    prev_m = (before or {}).get("main", {})
    for k, v in now["main"].items():
        b = prev_m.get(k)
        flag = "" if b is None or f"{v:.3g}" == f"{b:.3g}" else "  (differs at 3 significant digits)"
        lines.append(f"{k:<24}{v:>10.3g}{(f'{b:.3g}' if b is not None else '-'):>10}{flag}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="ci")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--previous", type=Path, default=None, help="a stored run (default: benchmarks/baselines/)")
    ap.add_argument("--store", action="store_true", help="store this run as the baseline to compare against")
    args = ap.parse_args()
    now = run(args.preset, args.seed, args.jobs)
    prev_path = args.previous or BASELINES / f"pipeline-{now['drive']}.json"
    before = json.loads(prev_path.read_text()) if prev_path.is_file() else None
    print(f"{now['drive']}: now against {prev_path if before else 'no stored run'}")
    print(compare(now, before))
    write_result(f"pipeline-{now['drive']}", {**now, "previous": before})
    if args.store:
        BASELINES.mkdir(exist_ok=True)
        atomic_write_json(BASELINES / f"pipeline-{now['drive']}.json", now)
        print(f"stored as {BASELINES / ('pipeline-' + now['drive'] + '.json')}")


if __name__ == "__main__":
    main()
