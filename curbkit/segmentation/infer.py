"""Inference: camera images -> class images at the camera's resolution.

``Segmenter.load(checkpoint)`` builds the network from a checkpoint (``weights_only=True``);
``segmenter.predict(images)`` resizes a batch to the network's input size (area filter), runs
the network (``engine``: ONNX Runtime on the CPU, PyTorch with bfloat16 autocast on CUDA, by
default; ``load`` keeps the ONNX graph of a checkpoint in :func:`curbkit.paths.cache_dir`),
upsamples the logits bilinearly back to the images' resolution and takes the arg-max.  A
``Segmenter`` is also a semantic source for the association stage (``segmenter(camera_image)``;
semantics ``model``).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from numba import njit, prange
from tqdm.auto import tqdm

from curbkit.algorithms.semantics import SemanticSource
from curbkit.classes import NUM_CLASSES
from curbkit.io.drive import CameraImage
from curbkit.segmentation.runtime import OnnxForward, onnx_cache_path
from curbkit.segmentation.train import _device, _to_tensor, autocast, confusion, load_model, scores

__all__ = ["Segmenter", "evaluate_on_drive"]


#: the engines that run the network: PyTorch, or ONNX Runtime (CPU only); "auto" picks ONNX
#: Runtime on the CPU and PyTorch on CUDA (see :mod:`curbkit.segmentation.runtime`)
ENGINES = ("auto", "torch", "onnxruntime")


class Segmenter(SemanticSource):
    name = "model"

    def __init__(
        self,
        model: torch.nn.Module,
        input_size: tuple[int, int],
        device=None,
        batch_size: int = 4,
        engine: str = "auto",
        onnx_cache: Path | None = None,
    ):
        h, w = input_size
        if h % 32 or w % 32:
            raise ValueError(f"Segmenter: input size {h}x{w} must be divisible by 32")
        if engine not in ENGINES:
            raise ValueError(f"Segmenter: engine {engine!r}: expected one of {ENGINES}")
        self.device = torch.device(device) if device else _device()
        if engine == "onnxruntime" and self.device.type != "cpu":
            raise ValueError(f"Segmenter: engine 'onnxruntime' runs on the CPU, not on {self.device}")
        self.model = model.to(self.device).eval()
        self.input_size = (int(h), int(w))
        self.batch_size = batch_size
        self.engine = ("onnxruntime" if self.device.type == "cpu" else "torch") if engine == "auto" else engine
        onnx = self.engine == "onnxruntime"
        self._forward = OnnxForward(self.model, self.input_size, cache=onnx_cache) if onnx else self.model

    @classmethod
    def load(
        cls,
        checkpoint: str | Path,
        input_size: tuple[int, int] | None = None,
        device=None,
        batch_size: int = 4,
        engine: str = "auto",
    ) -> Segmenter:
        model, state = load_model(checkpoint)
        size = input_size or tuple(json.loads(state["train_config"])["image_size"])
        return cls(model, size, device, batch_size, engine, onnx_cache_path(checkpoint, size))

    def predict(self, images: np.ndarray | list[np.ndarray]) -> np.ndarray:
        """(B, H, W, 3) uint8 RGB -> (B, H, W) uint8 class ids."""
        images = np.asarray(images)
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"Segmenter.predict: expected (B, H, W, 3) RGB images, got shape {images.shape}")
        H, W = images.shape[1:3]
        h, w = self.input_size
        out = np.empty(images.shape[:3], np.uint8)
        with torch.inference_mode():
            for i in range(0, len(images), self.batch_size):
                batch = images[i : i + self.batch_size]
                small = np.stack([cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) for im in batch])
                with autocast(self.device):
                    logits = self._forward(_to_tensor(small, self.device)).float()
                out[i : i + len(batch)] = _classes(logits, (H, W))
        return out

    def frame(self, images: dict[str, CameraImage]) -> dict[str, np.ndarray]:
        """The class images of one frame's cameras, as one batch when they share a size."""
        shapes = {im.image.shape for im in images.values()}
        if len(shapes) != 1:
            return super().frame(images)
        return dict(zip(images, self.predict(np.stack([im.image for im in images.values()]))))

    def __call__(self, image: CameraImage) -> np.ndarray:
        return self.predict(image.image[None])[0]


def _classes(logits: torch.Tensor, size: tuple[int, int]) -> np.ndarray:
    """(B, H, W) uint8 arg-max classes of (B, C, h, w) logits upsampled bilinearly to ``size``
    (``align_corners=False``, as ``F.interpolate``).  On the CPU one compiled pass
    (:func:`_upsample_argmax`) that never holds the (B, C, H, W) upsampled logits: at 640x1024
    from 320x512 those are 63 MB an image, and writing then reading them took longer than the
    network's forward pass."""
    if logits.device.type != "cpu":
        if tuple(logits.shape[2:]) != size:
            logits = F.interpolate(logits, size=size, mode="bilinear", align_corners=False)
        return logits.argmax(1).to(torch.uint8).cpu().numpy()
    x = np.ascontiguousarray(logits.numpy(), dtype=np.float32)
    if tuple(logits.shape[2:]) == size:
        return _argmax(x)
    return _upsample_argmax(x, size[0], size[1])


@njit(cache=True, parallel=True)
def _argmax(x):  # pragma: no cover - compiled
    """(B, H, W) uint8 arg-max over the channels of (B, C, H, W) float32 logits (ties to the lower
    class, as ``torch.argmax``; a NaN logit is never the maximum, as in :func:`_upsample_argmax`,
    where torch takes it for one), one row per task: torch's arg-max over the channel dimension of
    NCHW logits took 120-130 ms per 640x1024 image of 24 classes on this CPU, a third of
    ``predict`` at that input size."""
    B, C, H, W = x.shape
    out = np.empty((B, H, W), np.uint8)
    for r in prange(B * H):
        b, Y = r // H, r % H
        best = x[b, 0, Y].copy()
        arg = np.zeros(W, np.uint8)
        for c in range(1, C):
            row = x[b, c, Y]
            for X in range(W):
                if row[X] > best[X]:
                    best[X] = row[X]
                    arg[X] = c
        out[b, Y] = arg
    return out


#: output rows per task of :func:`_upsample_argmax` (their source rows, interpolated along x, stay in cache)
_ROWS_PER_BLOCK = 32


@njit(cache=True, parallel=True)
def _upsample_argmax(x, H, W):  # pragma: no cover - compiled
    """Bilinear upsampling (PyTorch's ``align_corners=False`` source coordinates and weights, in
    float32) fused with the arg-max over channels (ties to the lower class).  Separable: per block
    of output rows, the source rows it reads are interpolated along x once (``lx0 * a + lx1 * b``,
    the inner term of the two-dimensional formula, so the same bits), then each output row is
    ``ly0 * top + ly1 * bottom`` of two of them: 6.5x faster than the four taps per pixel and
    class (78 -> 12 ms per 640x1024 image of 24 classes on one core)."""
    B, C, h, w = x.shape
    out = np.empty((B, H, W), np.uint8)
    x0, x1, lx = _bilinear_taps(w, W)
    y0, y1, ly = _bilinear_taps(h, H)
    blocks = (H + _ROWS_PER_BLOCK - 1) // _ROWS_PER_BLOCK
    for r in prange(B * blocks):
        b, k = r // blocks, r % blocks
        first, last = k * _ROWS_PER_BLOCK, min(H, (k + 1) * _ROWS_PER_BLOCK)
        base = y0[first]
        rows = np.empty((y1[last - 1] - base + 1, C, W), np.float32)
        for i in range(rows.shape[0]):
            for c in range(C):
                src = x[b, c, base + i]
                for X in range(W):
                    rows[i, c, X] = (np.float32(1.0) - lx[X]) * src[x0[X]] + lx[X] * src[x1[X]]
        best = np.empty(W, np.float32)
        arg = np.empty(W, np.uint8)
        for Y in range(first, last):
            ly1 = ly[Y]
            ly0 = np.float32(1.0) - ly1
            top, bot = rows[y0[Y] - base], rows[y1[Y] - base]
            best[:] = -np.inf
            arg[:] = 0
            for c in range(C):
                t, u = top[c], bot[c]
                for X in range(W):
                    v = ly0 * t[X] + ly1 * u[X]
                    if v > best[X]:
                        best[X] = v
                        arg[X] = c
            out[b, Y] = arg
    return out


@njit(cache=True)
def _bilinear_taps(n, N):  # pragma: no cover - compiled
    """For each of ``N`` output positions over ``n`` inputs: the two source indices and the second's
    weight (float32), as PyTorch's bilinear ``align_corners=False``."""
    i0 = np.empty(N, np.int64)
    i1 = np.empty(N, np.int64)
    weight = np.empty(N, np.float32)
    scale = np.float32(n / N)
    for X in range(N):
        src = max((np.float32(X) + np.float32(0.5)) * scale - np.float32(0.5), np.float32(0.0))
        i0[X] = min(int(src), n - 1)
        i1[X] = i0[X] + 1 if i0[X] < n - 1 else i0[X]
        weight[X] = src - np.float32(i0[X])
    return i0, i1, weight


def evaluate_on_drive(segmenter: Segmenter, drive, step: int = 1, progress: bool = True) -> dict:
    """Pixel accuracy, per-class accuracy and IoU, and mIoU over the classes present, at the
    cameras' full resolution, over every ``step``-th image of a drive with label images."""

    conf = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    n = 0
    for k, im in enumerate(tqdm(drive.images(), desc="evaluate", disable=not progress)):
        if k % step:
            continue
        if im.labels is None:
            raise ValueError(f"camera {im.sensor} image at {im.stamp:.3f} s has no label image to evaluate against")
        conf += confusion(segmenter(im), im.labels)
        n += 1
    out = scores(conf)
    out["images"] = n
    return out
