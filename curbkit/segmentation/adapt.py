"""Self-training on a user's own drive, without labels: ``python -m curbkit adapt --data DIR --out CKPT``.

:func:`adapt` adapts a segmenter (the shipped one by default) to the images of one drive, without labels:

0. **The drive's look** (``recalibrate_bn``, :func:`recalibrate_batchnorm`): every batch-norm layer's
   running mean and variance re-estimated on up to ``bn_images`` of the drive's own images, the
   weights untouched (AdaBN).  A change of look (rain, dusk, another camera's response) moves the
   features' statistics first; this needs no labels and takes under a minute.
1. **Pseudo-labels** for every image (:func:`curbkit.algorithms.pseudo_labels.pseudo_labels`): the drive's
   HD-map curbs projected with the pose and the extrinsics (stretches hidden behind closer lidar returns
   dropped), the lidar curb detector's points (:mod:`curbkit.lidar`), road strips beside the curbs, the
   starting model's own confident predictions elsewhere, and everything else unlabeled (ignored by the
   loss).  The drive's label images are never read (``with_labels=False``).  They are cached with the
   images at ``cfg.image_size`` in ``<CKPT>.work/pseudo-<H>x<W>/`` (written atomically; a re-run with the
   same drive, start model and config reuses them, and the fine-tuning resumes; with another, the work
   directory starts afresh).
2. **Fine-tuning** with the training loss and augmentation (:func:`curbkit.segmentation.train.fit`):
   ``cfg.iterations`` steps from ``cfg.lr`` (warm-up, cosine decay), class weights from the pseudo-labels,
   checkpoints in ``<CKPT>.work/`` (a re-run resumes).
3. **The checkpoint** ``CKPT`` (model only, as shipped) with its provenance in the field ``adapted`` (the
   starting checkpoint, the drive, the config, the pseudo-labels' counts, the time) and ``CKPT.json`` beside it.

Scores before and after on the drive's label images, when it has them, are a separate step
(``python -m curbkit evaluate-segmenter DRIVE --checkpoint CKPT``, or ``adapt --evaluate``).

A drive without an HD map with curbs, without lidar or without cameras gets an :class:`AdaptError` that
says what is missing.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm.auto import tqdm

from curbkit.algorithms.association import fuse, lidar_curbs
from curbkit.algorithms.pseudo_labels import PseudoLabelParams, map_curb_samples, pseudo_labels
from curbkit.classes import CURB
from curbkit.config import apply_overrides, check_ranges, to_dict
from curbkit.geometry.transforms import invert, transform_points
from curbkit.io.drive import Drive
from curbkit.io.files import atomic_write_text
from curbkit.lidar import LidarCurbParams
from curbkit.paths import shipped_model
from curbkit.segmentation import SegmenterError
from curbkit.segmentation.train import (
    TrainConfig,
    _class_weights,
    _device,
    _to_tensor,
    fit,
    load_model,
    save_checkpoint,
)

__all__ = ["AdaptConfig", "AdaptError", "adapt", "build_pseudo_labels"]

log = logging.getLogger(__name__)


class AdaptError(SegmenterError):
    """The drive lacks what the pseudo-labels are made of (an HD map with curbs, lidar, cameras)."""


@dataclass(frozen=True)
class AdaptConfig:
    recalibrate_bn: bool = True  # first re-estimate the batch-norm statistics on the drive's own images (AdaBN)
    bn_images: int = 200  # ... from at most this many of them, evenly spread
    iterations: int = 0  # then this many fine-tuning steps on the pseudo-labels (0: none; 300 measured, see docs)
    lr: float = 2e-4  # a tenth of training's: the model is already trained
    freeze_bn: bool = True  # the batch-norm statistics stay as they are during fine-tuning (a few images, batches of 4)
    loss: str = ""  # "" : the starting model's training loss; "ce": plain cross-entropy (no class weights, no Dice)
    warmup: int = 20
    batch_size: int = 4
    image_size: tuple[int, int] = (320, 512)  # (H, W) of the pseudo-labels and the fine-tuning
    crop: tuple[int, int] = (256, 384)
    step: int = 1  # every step-th frame
    seed: int = 0
    threads: int = 0  # torch threads; 0 keeps torch's default
    labels: PseudoLabelParams = field(default_factory=PseudoLabelParams)
    lidar: LidarCurbParams = field(default_factory=LidarCurbParams)

    def __post_init__(self) -> None:
        check_ranges(
            self,
            iterations=">= 0",
            bn_images="> 0",
            lr="> 0",
            warmup=">= 0",
            batch_size="> 0",
            step="> 0",
            threads=">= 0",
            loss="one of |ce|weighted_ce+dice",
        )


def _check_drive(drive: Drive, where: Path) -> None:
    if not drive.curbs:
        raise AdaptError(
            f"{where}: adapt needs an HD map with curbs (hdmap_curbs.geojson; `import --map FILE` stores one): "
            "the pseudo-labels are "
            "the map's curbs projected into the images; this drive has none"
        )
    if not drive.rig.lidars:
        raise AdaptError(f"{where}: adapt needs lidar (the depth test and the lidar curbs); the rig has none")
    if not drive.rig.cameras:
        raise AdaptError(f"{where}: adapt needs camera images; the rig has no camera")


def _predict(model, images: np.ndarray, device) -> tuple[np.ndarray, np.ndarray]:
    """Arg-max and its softmax probability of a batch at the images' size."""
    with torch.inference_mode():
        p = torch.softmax(model(_to_tensor(images, device)), 1)
        prob, cls = p.max(1)
    return cls.to(torch.uint8).cpu().numpy(), prob.cpu().numpy()


def _drive_images(drive: Drive, size: tuple[int, int], count: int) -> np.ndarray:
    """About ``count`` of the drive's camera images, the same share of each camera's, evenly spread
    in time, at ``size`` (H, W); an image that does not decode is skipped (as :meth:`Drive.frames` does)."""
    h, w = size
    names = list(drive.rig.cameras)
    out = [
        cv2.resize(im.image, (w, h), interpolation=cv2.INTER_AREA)
        for name in names
        for im in drive.images(
            name, with_labels=False, every=max(1, -(-drive.count(name) * len(names) // count)), skip_undecodable=True
        )
    ]
    return np.stack(out) if out else np.zeros((0, h, w, 3), np.uint8)


def recalibrate_batchnorm(model: torch.nn.Module, images: np.ndarray, batch: int = 4, seed: int = 0) -> int:
    """Re-estimate every batch-norm layer's running mean and variance on ``images`` (N, H, W, 3)
    uint8, the weights untouched (AdaBN, Li et al. 2016: the statistics carry most of a change of
    look, and need no labels); the images in a shuffled order (``seed``), so a batch is no run of
    near-identical frames.  The model is left in eval mode; returns how many layers."""
    layers = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    model.eval()
    if not layers or not len(images):
        return 0
    device = next(model.parameters()).device
    momenta = [m.momentum for m in layers]
    for m in layers:
        m.reset_running_stats()
        m.momentum = None  # a cumulative average over every batch
        m.train()
    order = np.random.default_rng(seed).permutation(len(images))
    with torch.no_grad():
        for i in range(0, len(images), batch):
            model(_to_tensor(np.ascontiguousarray(images[order[i : i + batch]]), device))
    for m, momentum in zip(layers, momenta):
        m.momentum = momentum
    model.eval()
    return len(layers)


def build_pseudo_labels(drive_dir: Path, model, cfg: AdaptConfig, out: Path, progress: bool = True) -> Path:
    """Images and pseudo-labels of every ``cfg.step``-th frame of a drive at ``cfg.image_size`` ->
    ``out`` (``images.npy``, ``labels.npy``, ``meta.json`` with the counts); reused when it exists."""
    if (out / "meta.json").exists():
        return out
    h, w = cfg.image_size
    tmp = out.with_name(out.name + ".partial")
    tmp.mkdir(parents=True, exist_ok=True)
    device = _device()
    model = model.to(device).eval()
    with Drive.open(drive_dir) as d:
        _check_drive(d, Path(drive_dir))
        cams, lids = list(d.rig.cameras), list(d.rig.lidars)
        T_base_lidar = {n: s.T_base_sensor for n, s in d.rig.lidars.items()}
        samples = map_curb_samples(d.curbs, d.poses.T_world_base[:, :3, 3], cfg.labels.sample_m)
        # frames open on any camera's image: bound the slots by the camera with the most images
        n = -(-max(d.count(c) for c in cams) // cfg.step) * len(cams)
        images = np.lib.format.open_memmap(tmp / "images.npy", "w+", np.uint8, (n, h, w, 3))
        labels = np.lib.format.open_memmap(tmp / "labels.npy", "w+", np.uint8, (n, h, w))
        k, counts = 0, {"images": 0, "labelled": 0, "curb": 0, "frames_skipped": 0}
        frames = d.frames(step=cfg.step, with_labels=False, sweep_window_s=d.frame_period_s)
        for frame in tqdm(frames, total=n // len(cams), desc="pseudo-labels", unit="frame", disable=not progress):
            if not d.poses.covers(frame.stamp):
                counts["frames_skipped"] += 1
                continue
            cloud = fuse(frame.sweeps_in_window(), T_base_lidar, lids, d.poses, frame.stamp)
            found, _ = lidar_curbs(cloud, cfg.labels.max_range_m, cfg.lidar)
            T_base_world = invert(d.poses.at(frame.stamp))
            pts = transform_points(T_base_world, samples.points)
            to_road = samples.to_road @ T_base_world[:3, :3].T
            names = [c for c in cams if c in frame.images][: n - k]
            if not names:  # no image decoded (or no slot left)
                counts["frames_skipped"] += 1
                continue
            small = np.stack([cv2.resize(frame.images[c].image, (w, h), interpolation=cv2.INTER_AREA) for c in names])
            pred, prob = _predict(model, small, device)
            for j, name in enumerate(names):
                cam = d.rig.cameras[name]
                lab = pseudo_labels(
                    (h, w), cam.model, cam.T_base_sensor, pts, to_road, samples.curb, cloud.points, found,
                    pred[j], prob[j], cfg.labels,
                )  # fmt: skip
                images[k], labels[k] = small[j], lab
                counts["labelled"] += int((lab > 0).sum())
                counts["curb"] += int((lab == CURB).sum())
                k += 1
        images.flush()
        labels.flush()
        del images, labels
    counts["images"] = k
    counts["labelled_fraction"] = counts["labelled"] / max(k * h * w, 1)
    counts["curb_fraction"] = counts["curb"] / max(k * h * w, 1)
    (tmp / "meta.json").write_text(json.dumps({"drive": str(drive_dir), "size": [h, w], "count": k, **counts}))
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
    return out


def _claim_work_dir(work: Path, drive_dir: Path, start: Path, cfg: AdaptConfig) -> None:
    """``work`` holds the pseudo-labels and the fine-tuning of one (drive, start model, config): a
    re-run with the same resumes there, one with another (or a work directory that does not say
    which it was made for) starts it afresh."""
    key = {
        "drive": str(drive_dir.resolve()),
        "start_sha256": hashlib.sha256(start.read_bytes()).hexdigest(),
        "config": to_dict(cfg),
    }
    path = work / "key.json"
    if work.is_dir() and any(work.iterdir()) and (not path.is_file() or json.loads(path.read_text()) != key):
        log.info("%s: made for another (or an unrecorded) drive, start model or config; starting afresh", work)
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(key, indent=1))


def _fine_tune(model, state: dict, tcfg: TrainConfig, cfg: AdaptConfig, drive_dir: Path, work: Path, progress: bool):
    """``cfg.iterations`` steps of fine-tuning on the drive's pseudo-labels (built by ``model``) ->
    (model, its checkpoint state, the pseudo-labels' counts); none: ``model`` as it is."""
    if cfg.iterations == 0:
        return model, state, {}
    h, w = cfg.image_size
    cache = build_pseudo_labels(drive_dir, model, cfg, work / f"pseudo-{h}x{w}", progress)
    meta = json.loads((cache / "meta.json").read_text())
    if meta["count"] == 0:
        raise AdaptError(f"{drive_dir}: no frame with poses and images to build pseudo-labels from")
    images = np.load(cache / "images.npy", mmap_mode="r")[: meta["count"]]
    labels = np.load(cache / "labels.npy", mmap_mode="r")[: meta["count"]]
    cw = _class_weights(labels)
    weights = torch.tensor(cw, dtype=torch.float32, device=_device()) if tcfg.loss != "ce" else None
    extra = {"class_weights": torch.tensor(cw)}
    ckpt = fit(model, tcfg, work, images, labels, weights, None, extra, progress, freeze_bn=cfg.freeze_bn)
    tuned, tstate = load_model(ckpt)
    return tuned, tstate, meta


def _fine_tune_config(cfg: AdaptConfig, drive_dir: Path, model_cfg, started: dict) -> TrainConfig:
    """The training loop's config of a fine-tuning: ``cfg``'s schedule on the drive, no validation,
    the starting model's loss unless ``cfg.loss`` names one (``started``: its training config)."""
    return TrainConfig(
        train_drives=(str(drive_dir),),
        val_drives=(),
        image_size=cfg.image_size,
        crop=cfg.crop,
        batch_size=cfg.batch_size,
        iterations=cfg.iterations,
        lr=cfg.lr,
        warmup=cfg.warmup,
        seed=cfg.seed,
        eval_every=cfg.iterations,
        checkpoint_every=25,
        threads=cfg.threads,
        model=model_cfg,
        loss=cfg.loss or started.get("loss", TrainConfig.loss),
    )


def adapt(
    drive_dir: str | Path,
    out: str | Path,
    cfg: AdaptConfig = AdaptConfig(),
    checkpoint: str | Path | None = None,
    progress: bool = True,
) -> Path:
    """Adapt ``checkpoint`` (default: the shipped model) to ``drive_dir``'s own images: its
    batch-norm statistics and, with ``cfg.iterations``, fine-tuning on pseudo-labels (module
    docstring) -> the model-only checkpoint ``out``; a re-run resumes."""
    drive_dir, out = Path(drive_dir), Path(out)
    start = Path(checkpoint) if checkpoint else shipped_model()
    with Drive.open(drive_dir) as d:  # the named errors before minutes of work
        _check_drive(d, drive_dir)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    t0 = time.time()
    model, state = load_model(start)
    work = out.with_name(out.name + ".work")
    _claim_work_dir(work, drive_dir, start, cfg)
    started = json.loads(state["train_config"])
    # no fine-tuning: the start's own training config (its input size) goes with the checkpoint
    tcfg = (
        _fine_tune_config(cfg, drive_dir, model.cfg, started)
        if cfg.iterations
        else apply_overrides(TrainConfig(), started)
    )
    if cfg.recalibrate_bn:  # the drive's look first: better predictions, better pseudo-labels
        with Drive.open(drive_dir) as d:
            recalibrate_batchnorm(model, _drive_images(d, tuple(tcfg.image_size), cfg.bn_images), seed=cfg.seed)
    tuned, tstate, meta = _fine_tune(model, state, tcfg, cfg, drive_dir, work, progress)
    provenance = {
        "adapted_from": str(start),
        "adapted_from_step": int(state["step"]),
        "drive": str(drive_dir),
        "config": to_dict(cfg),
        "pseudo_labels": {k: v for k, v in meta.items() if k not in ("drive", "size")},
        "seconds": round(time.time() - t0, 1),
        "label_images_read": False,
    }
    save_checkpoint(out, tuned, tcfg, int(tstate["step"]), json.loads(tstate["history"]), None,
                    {"adapted": json.dumps(provenance)})  # fmt: skip
    atomic_write_text(out.with_suffix(".json"), json.dumps(provenance, indent=2))
    return out
