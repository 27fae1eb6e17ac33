"""The sim-to-real experiment, in sim: a drive in the held-out style on an unseen route, where the shipped
segmenter loses accuracy, and what ``adapt`` recovers there without labels.

    python benchmarks/sim_to_real.py [--seed 11] [--checkpoint CKPT ...] [--baseline CKPT ...] [--ship]

The drive is the ci preset's seed ``--seed`` in :data:`curbkit.sim.style.HELD_OUT` (generated when
missing).  Each ``--checkpoint`` (default: the shipped model) is scored on the drive's label images (every
``--step``-th, at the cameras' resolution), then adapted to the drive (``curbkit.segmentation.adapt``
with its defaults: the batch-norm statistics of the drive's images, never its label images) and
scored again; the default look's ``ci-seed1`` is scored too (does adapting to the rain forget the
sun?).  Each ``--baseline``
(the previous shipped model, say) is only scored, on both.  Results and times go to
``outputs/benchmarks/sim_to_real.json``; ``--ship`` also writes them to ``data/models/sim_to_real.json``,
which notebook 01 plots.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from common import write_result

from curbkit.io.drive import Drive
from curbkit.io.files import atomic_write_json
from curbkit.paths import drive_dir, outputs_dir, project_root, shipped_model
from curbkit.segmentation.adapt import AdaptConfig, adapt
from curbkit.segmentation.infer import Segmenter, evaluate_on_drive
from curbkit.sim.config import load_drive_config
from curbkit.sim.drive import generate_drive
from curbkit.sim.style import HELD_OUT

KEYS = ("curb_iou", "miou", "pixel_accuracy", "curb_accuracy")


def _score(ckpt: Path, drive: Path, step: int) -> dict:
    with Drive.open(drive) as d:
        r = evaluate_on_drive(Segmenter.load(ckpt), d, step=step, progress=False)
    return {k: r[k] for k in KEYS} | {"images": r["images"]}


def _scored(ckpt: Path, drives: tuple[Path, Path], step: int) -> dict:
    """A run's row: the checkpoint (relative to the project where it lies there) and its scores on
    the held-out drive and the default look, before any adapting."""
    name = ckpt.relative_to(project_root()) if ckpt.is_relative_to(project_root()) else ckpt
    return {
        "checkpoint": str(name),
        "before": _score(ckpt, drives[0], step),
        "before_default_look": _score(ckpt, drives[1], step),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--checkpoint", nargs="*", default=None, help="models to compare (default: the shipped one)")
    ap.add_argument("--baseline", nargs="*", default=(), help="models scored as they are, not adapted")
    ap.add_argument("--step", type=int, default=2, help="every step-th image scored")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--ship", action="store_true")
    args = ap.parse_args()

    target = drive_dir("ci", args.seed, HELD_OUT)
    generate_drive(load_drive_config("ci", {"render": {"style": HELD_OUT}}, seed=args.seed), target)
    default_look = drive_dir("ci", 1)
    generate_drive(load_drive_config("ci", seed=1), default_look)
    out = outputs_dir() / "benchmarks" / "sim_to_real"
    results = []
    for ckpt in [Path(c) for c in args.baseline]:
        results.append(row := _scored(ckpt, (target, default_look), args.step))
        print(f"{row['checkpoint']}: curb IoU on {target.name} {row['before']['curb_iou']:.3f}, on "
              f"{default_look.name} {row['before_default_look']['curb_iou']:.3f} (not adapted)")  # fmt: skip
    for ckpt in [Path(c) for c in (args.checkpoint or [shipped_model()])]:
        row = _scored(ckpt, (target, default_look), args.step)
        t = time.perf_counter()
        adapted = adapt(target, out / f"{ckpt.stem}-adapted.pt", AdaptConfig(threads=args.threads), ckpt)
        row["adapt_seconds"] = round(time.perf_counter() - t, 1)
        row["after"] = _score(adapted, target, args.step)
        row["after_default_look"] = _score(adapted, default_look, args.step)
        row["pseudo_labels"] = json.loads(adapted.with_suffix(".json").read_text())["pseudo_labels"]
        results.append(row)
        print(
            f"{row['checkpoint']}: curb IoU on {target.name} {row['before']['curb_iou']:.3f} -> "
            f"{row['after']['curb_iou']:.3f} after adapt ({row['adapt_seconds']:.0f} s); on {default_look.name} "
            f"{row['before_default_look']['curb_iou']:.3f} -> {row['after_default_look']['curb_iou']:.3f}"
        )
    summary = {
        "drive": target.name,
        "default_look_drive": default_look.name,
        "held_out_style": HELD_OUT,
        "adapt_config": "AdaptConfig() defaults",
        "runs": results,
        "hardware": f"{platform.machine()}, {os.cpu_count()} cores, {args.threads} torch threads",
        "command": f"python benchmarks/sim_to_real.py --seed {args.seed} --step {args.step}"
        + (f" --baseline {' '.join(args.baseline)}" if args.baseline else ""),
    }
    write_result("sim_to_real", summary)
    if args.ship:
        atomic_write_json(project_root() / "data" / "models" / "sim_to_real.json", summary)


if __name__ == "__main__":
    main()
