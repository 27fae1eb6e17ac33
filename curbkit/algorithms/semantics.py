"""Semantic sources: a per-pixel class image for each camera image, behind one interface.

* ``oracle`` - the drive's ground-truth label images.
* ``degraded`` - the oracle's curb mask made worse in a controlled way: its boundary moved
  by ``k_px`` (dilated for k > 0, eroded for k < 0) and random false-positive curb blobs
  added, deterministic per seed and image stamp.
* ``model`` - the trained segmenter (:class:`curbkit.segmentation.infer.Segmenter`), loaded
  from a checkpoint, through the same ``__call__``.

``make_semantics(name, **params)`` picks one by name (the config's ``semantics`` string).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from curbkit.classes import CLASS_ID, CURB
from curbkit.io.drive import CameraImage

__all__ = ["SemanticSource", "Oracle", "DegradedOracle", "Remembered", "frame_semantics"]


class SemanticSource:
    """Callable: ``source(image: CameraImage) -> (H, W) uint8`` class ids."""

    name = "base"

    def __call__(self, image: CameraImage) -> np.ndarray:  # pragma: no cover - interface
        raise TypeError(f"{type(self).__name__} does not implement __call__")

    def frame(self, images: dict[str, CameraImage]) -> dict[str, np.ndarray]:
        """The class images of one frame's cameras (a network runs them as one batch)."""
        return {name: self(im) for name, im in images.items()}


@dataclass(frozen=True)
class Oracle(SemanticSource):
    name = "oracle"

    def __call__(self, image: CameraImage) -> np.ndarray:
        if image.labels is None:
            raise ValueError(
                f"semantics 'oracle': camera {image.sensor} image at {image.stamp:.3f} s has no label "
                "image (only built-in drives carry them; use semantics 'model' on real data)"
            )
        return image.labels


@dataclass(frozen=True)
class DegradedOracle(SemanticSource):
    k_px: int = 2  # boundary shift: > 0 dilates the curb mask, < 0 erodes it
    fp_blobs: float = 2.0  # mean number of false-positive curb blobs per image (Poisson)
    blob_radius_px: tuple[int, int] = (4, 12)
    seed: int = 0
    name = "degraded"

    def __call__(self, image: CameraImage) -> np.ndarray:
        labels = Oracle()(image).copy()
        curb = (labels == CURB).astype(np.uint8)
        if self.k_px:
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(self.k_px) + 1,) * 2)
            curb = cv2.dilate(curb, kernel) if self.k_px > 0 else cv2.erode(curb, kernel)
        rng = np.random.default_rng([self.seed, image.stamp_ns % (2**63)])
        inside = labels != CLASS_ID["unlabeled"]
        ys, xs = np.nonzero(inside)
        for _ in range(rng.poisson(self.fp_blobs)):
            if len(xs) == 0:
                break
            i = rng.integers(len(xs))
            r = int(rng.integers(self.blob_radius_px[0], self.blob_radius_px[1] + 1))
            cv2.circle(curb, (int(xs[i]), int(ys[i])), r, 1, thickness=-1)
        was_curb = labels == CURB
        labels[was_curb & (curb == 0)] = CLASS_ID["road"]  # eroded curb pixels become road
        labels[(curb == 1) & inside] = CURB
        return labels


def frame_semantics(source, images: dict[str, CameraImage]) -> dict[str, np.ndarray]:
    """One frame's class images from ``source``: a :class:`SemanticSource` (batched where it can)
    or any callable ``source(image) -> class image``."""
    if isinstance(source, SemanticSource):
        return source.frame(images)
    return SemanticSource.frame(source, images)  # one image at a time, as the base class does


def _digest(image: np.ndarray) -> bytes:
    return hashlib.blake2b(np.ascontiguousarray(image).data, digest_size=16).digest()


class Remembered(SemanticSource):
    """A semantic source that remembers what it computed: label images kept PNG-compressed in memory
    (about 20 KB each), keyed by a digest of the image's pixels, the ``max_images`` most recent.
    The shipped segmenter's curbs then serve the ``model`` and ``fused`` passes and the recording
    from one inference per image."""

    def __init__(self, source: SemanticSource, max_images: int = 4096):
        self.source, self.max_images = source, max_images
        self.name = getattr(source, "name", type(source).__name__)
        self._memo: OrderedDict[bytes, np.ndarray] = OrderedDict()
        self.hits = self.misses = 0

    @property
    def cache_key(self) -> str | None:
        return getattr(self.source, "cache_key", None)

    def __call__(self, image: CameraImage) -> np.ndarray:
        return self.frame({"image": image})["image"]

    def frame(self, images: dict[str, CameraImage]) -> dict[str, np.ndarray]:
        """The remembered class images, and the others from the source in one call (one batch)."""
        keys = {n: _digest(im.image) for n, im in images.items()}
        out = {}
        for name, key in keys.items():
            if key in self._memo:
                self._memo.move_to_end(key)
                self.hits += 1
                out[name] = cv2.imdecode(self._memo[key], cv2.IMREAD_UNCHANGED)
        missing = {n: im for n, im in images.items() if n not in out}
        for name, labels in (frame_semantics(self.source, missing) if missing else {}).items():
            self.misses += 1
            ok, png = cv2.imencode(".png", np.ascontiguousarray(labels, np.uint8))
            if ok:
                self._memo[keys[name]] = png
                if len(self._memo) > self.max_images:
                    self._memo.popitem(last=False)
            out[name] = labels
        return {n: out[n] for n in images}
