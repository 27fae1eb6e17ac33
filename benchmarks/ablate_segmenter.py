"""Loss and skip-connection ablation of the segmenter, at a reduced schedule on this CPU.

Three runs with everything else equal (train route default-seed0, val ci-seed0, seed 0,
320x512 cache, 192x256 crops, batch 8, ``--iterations`` steps):

* ``weighted_ce+dice`` with skips (the shipped recipe),
* ``ce`` with skips (plain cross-entropy: does the imbalance-aware loss help the curb?),
* ``weighted_ce+dice`` without skips (stride-32 features only: do the skips help the curb?),

each evaluated on every image of the held-out test route ci-seed1 at 320x512.  Results go
to ``outputs/benchmarks/segmenter_ablation.json`` and a bar plot beside it; runs resume.
The shipped copy of the result is ``data/models/segmenter_ablation.json`` (notebook 01 shows it).

    python benchmarks/ablate_segmenter.py --iterations 600 --threads 1
"""

from __future__ import annotations

import argparse
import json

from common import write_result

from curbkit.paths import outputs_dir, resolve_drive
from curbkit.segmentation.data import build_cache, load_cache
from curbkit.segmentation.model import ModelConfig
from curbkit.segmentation.train import TrainConfig, _evaluate, load_model, train

RUNS = {
    "weighted_ce+dice, skips": dict(loss="weighted_ce+dice", model=ModelConfig(skips=True)),
    "ce, skips": dict(loss="ce", model=ModelConfig(skips=True)),
    "weighted_ce+dice, no skips": dict(loss="weighted_ce+dice", model=ModelConfig(skips=False)),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=600)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--test", default="ci-seed1")
    args = ap.parse_args()
    root = outputs_dir() / "segmentation" / "ablation"
    size = (320, 512)
    test_img, test_lab, _ = load_cache(
        build_cache(resolve_drive(args.test), outputs_dir() / "segmentation" / "cache", size)
    )
    result = {"iterations": args.iterations, "test_route": args.test, "image_size": size, "runs": {}}
    for name, over in RUNS.items():
        cfg = TrainConfig(
            image_size=size, crop=(192, 256), iterations=args.iterations, eval_every=100, threads=args.threads, **over
        )
        out = root / f"{args.iterations}" / name.replace(", ", "_").replace(" ", "-").replace("+", "-")
        ckpt = train(cfg, out)
        model, state = load_model(ckpt)
        s = _evaluate(model, test_img, test_lab, "cpu")
        hist = json.loads(state["history"])
        result["runs"][name] = {
            "curb_iou": s["curb_iou"],
            "curb_accuracy": s["curb_accuracy"],
            "miou": s["miou"],
            "pixel_accuracy": s["pixel_accuracy"],
            "train_seconds": hist[-1]["time_s"],
            "val_curb_iou": [(h["step"], h["val"]["curb_iou"]) for h in hist if "val" in h],
        }
        print(name, {k: round(v, 4) for k, v in result["runs"][name].items() if isinstance(v, float)})
    write_result("segmenter_ablation", result)
    plot(result, outputs_dir() / "benchmarks" / "segmenter_ablation.png")


def plot(result: dict, dest) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from curbkit.report.plots import plot_ablation

    plot_ablation(result).figure.savefig(dest, dpi=120)


if __name__ == "__main__":
    main()
