"""Inference: camera images -> class images at the camera's resolution.

``Segmenter.load(checkpoint)`` builds the network from a checkpoint (``weights_only=True``);
``segmenter.predict(images)`` resizes a batch to the network's input size (area filter), runs
it under ``torch.inference_mode()``, upsamples the logits bilinearly back to the images'
resolution and takes the arg-max.  A ``Segmenter`` is also a semantic source for the
association stage (``segmenter(camera_image)``; semantics ``model``).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from curbkit.algorithms.semantics import SemanticSource
from curbkit.classes import NUM_CLASSES
from curbkit.io.drive import CameraImage
from curbkit.segmentation.train import _device, _to_tensor, autocast, confusion, load_model, scores

__all__ = ["Segmenter", "evaluate_on_drive"]


class Segmenter(SemanticSource):
    name = "model"

    def __init__(self, model: torch.nn.Module, input_size: tuple[int, int], device=None, batch_size: int = 4):
        h, w = input_size
        if h % 32 or w % 32:
            raise ValueError(f"Segmenter: input size {h}x{w} must be divisible by 32")
        self.device = torch.device(device) if device else _device()
        self.model = model.to(self.device).eval()
        self.input_size = (int(h), int(w))
        self.batch_size = batch_size

    @classmethod
    def load(
        cls, checkpoint: str | Path, input_size: tuple[int, int] | None = None, device=None, batch_size: int = 4
    ) -> Segmenter:
        model, state = load_model(checkpoint)
        size = input_size or tuple(json.loads(state["train_config"])["image_size"])
        return cls(model, size, device, batch_size)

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
                    logits = self.model(_to_tensor(small, self.device)).float()
                if (h, w) != (H, W):
                    logits = F.interpolate(logits, size=(H, W), mode="bilinear", align_corners=False)
                out[i : i + len(batch)] = logits.argmax(1).to(torch.uint8).cpu().numpy()
        return out

    def __call__(self, image: CameraImage) -> np.ndarray:
        return self.predict(image.image[None])[0]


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
