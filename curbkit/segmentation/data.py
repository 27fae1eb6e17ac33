"""Training data for the segmenter: fisheye images and label images of generated drives.

:func:`build_cache` decodes a drive's camera images once, resizes them to the training
resolution (area filter for RGB, nearest for labels) and stores them as ``.npy`` arrays
(``images`` (N, H, W, 3) uint8, ``labels`` (N, H, W) uint8, ``cameras`` (N,) uint8) under
``<cache>/<drive name>-<H>x<W>/``, written atomically; a re-run reuses them.  Train,
validation and test sets are whole drives with different seeds, so no frame of a test route
is seen in training.

:class:`Augment` suits fisheye images: photometric jitter (gain, contrast, colour balance,
gamma), Gaussian blur, sensor noise, a horizontal flip (no class is left/right specific in
:mod:`curbkit.classes`, so the flip implies no label swap; a flipped left image looks like
a right one), and random crops at the native scale (no rescaling, which would change the
lens's projection).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm.auto import tqdm

from curbkit.io.drive import Drive

__all__ = ["build_cache", "load_cache", "Augment", "class_frequencies"]


def build_cache(drive_dir: str | Path, cache_dir: str | Path, size: tuple[int, int], progress: bool = True) -> Path:
    """Images and labels of every camera frame of a drive at ``size = (H, W)``."""
    drive_dir = Path(drive_dir)
    h, w = size
    out = Path(cache_dir) / f"{drive_dir.name}-{h}x{w}"
    if (out / "meta.json").exists():
        return out
    tmp = out.with_name(out.name + ".partial")
    tmp.mkdir(parents=True, exist_ok=True)
    with Drive.open(drive_dir) as d:
        cams = list(d.rig.cameras)
        n = len(d) * len(cams)
        images = np.lib.format.open_memmap(tmp / "images.npy", "w+", np.uint8, (n, h, w, 3))
        labels = np.lib.format.open_memmap(tmp / "labels.npy", "w+", np.uint8, (n, h, w))
        cam_idx = np.zeros(n, np.uint8)
        k = 0
        for im in tqdm(d.images(), total=n, desc=f"cache {drive_dir.name}", disable=not progress):
            if im.labels is None:
                raise ValueError(f"{drive_dir}: camera {im.sensor} image at {im.stamp:.3f} s has no label image")
            images[k] = cv2.resize(im.image, (w, h), interpolation=cv2.INTER_AREA)
            labels[k] = cv2.resize(im.labels, (w, h), interpolation=cv2.INTER_NEAREST)
            cam_idx[k] = cams.index(im.sensor)
            k += 1
        images.flush()
        labels.flush()
        del images, labels
    np.save(tmp / "cameras.npy", cam_idx[:k])
    (tmp / "meta.json").write_text(json.dumps({"drive": str(drive_dir), "size": [h, w], "count": k, "cameras": cams}))
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
    return out


def load_cache(path: str | Path) -> tuple[np.ndarray, np.ndarray, dict]:
    path = Path(path)
    meta = json.loads((path / "meta.json").read_text())
    n = meta["count"]
    return (np.load(path / "images.npy", mmap_mode="r")[:n], np.load(path / "labels.npy", mmap_mode="r")[:n], meta)


def class_frequencies(labels: np.ndarray, num_classes: int) -> np.ndarray:
    counts = np.zeros(num_classes, np.int64)
    for lab in labels:
        counts += np.bincount(lab.ravel(), minlength=num_classes)[:num_classes]
    return counts / max(counts.sum(), 1)


@dataclass(frozen=True)
class Augment:
    crop: tuple[int, int] | None = None  # (H, W) random crop at native scale, divisible by 32
    flip: bool = True
    jitter: float = 0.25  # gain / contrast / colour-balance strength
    blur_prob: float = 0.3
    noise_std: float = 4.0  # grey levels

    def __call__(self, image: np.ndarray, label: np.ndarray, rng: np.random.Generator):
        img = image.astype(np.float32)
        if self.crop is not None:
            ch, cw = self.crop
            y = int(rng.integers(0, img.shape[0] - ch + 1))
            x = int(rng.integers(0, img.shape[1] - cw + 1))
            img, label = img[y : y + ch, x : x + cw], label[y : y + ch, x : x + cw]
        if self.flip and rng.random() < 0.5:
            img, label = img[:, ::-1], label[:, ::-1]
        j = self.jitter
        gain = np.exp(rng.normal(0, j / 2))
        balance = np.exp(rng.normal(0, j / 6, 3)).astype(np.float32)
        mean = img.mean()
        img = (img - mean) * np.exp(rng.normal(0, j / 2)) + mean
        img = img * gain * balance
        img = 255.0 * np.clip(img / 255.0, 0, 1) ** np.exp(rng.normal(0, j / 3))
        if rng.random() < self.blur_prob:
            img = cv2.GaussianBlur(np.ascontiguousarray(img), (0, 0), rng.uniform(0.4, 1.2))
        img = img + rng.normal(0, self.noise_std, img.shape).astype(np.float32)
        return np.ascontiguousarray(np.clip(img, 0, 255)), np.ascontiguousarray(label)
