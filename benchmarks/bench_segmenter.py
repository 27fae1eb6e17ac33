"""Segmenter inference speed on this machine: images per second at 640x1024 and at the
reduced training size, ``Segmenter.predict`` (resize, forward, bilinear upsampling to the
camera's 640x1024, arg-max) with each CPU engine (PyTorch, ONNX Runtime: the default) and the
share of class pixels they agree on, against the bare network forward at the same size in the same run,
on the input layout ``predict`` feeds it (channels-last: the images' HWC bytes permuted, no copy)
and on a plain contiguous NCHW tensor, and against ``Segmenter.predict`` as it was at git
revision ``--against`` (default ``85109cd``, when issue 19 measured 2.1 images/s: PyTorch on
NCHW input, torch's upsampling and arg-max) in the same run.  (An earlier version timed the bare forward on NCHW zeros
only and found it slower than the whole of ``predict``: oneDNN's convolutions run about 1.7x faster
on channels-last input on this CPU, which ``predict`` got for free.)

    python benchmarks/bench_segmenter.py [--batch 4] [--repeat 3] [--checkpoint CKPT] [--against REV]

Results go to ``outputs/benchmarks/segmenter.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch
from common import best_of, module_at, write_result

from curbkit.paths import project_root
from curbkit.segmentation.infer import ENGINES, Segmenter
from curbkit.segmentation.model import CurbSegNet
from curbkit.segmentation.train import _to_tensor


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--checkpoint", default=str(project_root() / "data" / "models" / "segmenter.pt"))
    ap.add_argument("--against", default="85109cd", help="the git revision of the previous Segmenter.predict")
    args = ap.parse_args(argv)
    previous = module_at(args.against, "curbkit/segmentation/infer.py").Segmenter
    model = Segmenter.load(args.checkpoint).model if Path(args.checkpoint).is_file() else CurbSegNet().eval()
    images = np.random.default_rng(0).integers(0, 255, (args.batch, 640, 1024, 3), dtype=np.uint8)
    result = {"threads": torch.get_num_threads(), "batch": args.batch, "device": "cpu"}
    for size in ((640, 1024), (320, 512)):
        cpu = torch.device("cpu")
        seg = {e: Segmenter(model, size, device=cpu, batch_size=args.batch, engine=e) for e in ENGINES[1:]}
        small = np.stack([cv2.resize(im, (size[1], size[0]), interpolation=cv2.INTER_AREA) for im in images])
        x = _to_tensor(small, "cpu")  # what predict feeds the network: channels-last
        x_nchw = x.contiguous()
        with torch.inference_mode():
            bare = best_of(lambda: model(x), args.repeat, warmup=True)
            bare_nchw = best_of(lambda: model(x_nchw), args.repeat, warmup=True)
            bare_ort = best_of(lambda: seg["onnxruntime"]._forward(x), args.repeat, warmup=True)
        full = {e: best_of(lambda s=s: s.predict(images), args.repeat, warmup=True) for e, s in seg.items()}
        old = previous(model, size, device=cpu, batch_size=args.batch)
        t_old = best_of(lambda: old.predict(images), args.repeat, warmup=True)
        same = float(np.mean(seg["torch"].predict(images) == seg["onnxruntime"].predict(images)))
        key = f"{size[0]}x{size[1]}"
        result[key] = {
            "images_per_s": {e: args.batch / t for e, t in full.items()},
            "forward_only_images_per_s": {"torch": args.batch / bare, "onnxruntime": args.batch / bare_ort},
            "forward_only_nchw_images_per_s": args.batch / bare_nchw,
            "channels_last_speedup": bare_nchw / bare,
            "onnxruntime_over_torch": full["torch"] / full["onnxruntime"],
            "previous_images_per_s": args.batch / t_old,
            "onnxruntime_over_previous": t_old / full["onnxruntime"],
            "same_class_pixels": same,
        }
        print(
            f"input {key}, end to end (to 640x1024 class images): torch {args.batch / full['torch']:5.2f}, "
            f"onnxruntime {args.batch / full['onnxruntime']:5.2f} images/s "
            f"({full['torch'] / full['onnxruntime']:.2f}x, "
            f"{same:.6%} of pixels the same); forward only: torch {args.batch / bare:5.2f} (NCHW "
            f"{args.batch / bare_nchw:5.2f}), onnxruntime {args.batch / bare_ort:5.2f} images/s; "
            f"previous ({args.against}) {args.batch / t_old:5.2f} images/s end to end "
            f"(onnxruntime {t_old / full['onnxruntime']:.2f}x)"
        )
    if torch.cuda.is_available():  # the GPU path (PyTorch, bfloat16 autocast), when a GPU is here
        gpu = Segmenter(model, (640, 1024), device=torch.device("cuda"), batch_size=16)
        batch = np.repeat(images, max(1, 32 // len(images)), axis=0)
        t = best_of(lambda: gpu.predict(batch), args.repeat, warmup=True)
        result["cuda_640x1024_images_per_s"] = len(batch) / t
        print(f"CUDA ({torch.cuda.get_device_name()}), 640x1024, batch 16: {len(batch) / t:.1f} images/s end to end")
    write_result("segmenter", result)
    return result


if __name__ == "__main__":
    main()
