"""Training, checkpoints and evaluation of the segmenter.

``train(cfg, out_dir)`` trains :class:`~curbkit.segmentation.model.CurbSegNet` on the cached
images of ``cfg.train_drives`` and evaluates on ``cfg.val_drives`` (other routes).  It is
deterministic under ``cfg.seed``: the batch of step ``k`` is drawn from
``numpy.random.default_rng([seed, k])`` and torch is re-seeded per step, so a run resumed from
a checkpoint continues exactly as an uninterrupted one.  ``out_dir/checkpoint.pt`` is written
atomically every ``checkpoint_every`` steps with the config, the optimizer and the history.

Loss (class imbalance: curbs are ~2 % of the pixels): cross-entropy weighted per class by
``1 / ln(1.02 + f_c)`` of the training set's class frequencies (ENet's weighting, normalised to
mean 1 over the classes present), plus ``curb_dice_weight`` times a soft Dice loss on the curb
class, which optimises the overlap measure directly.  ``loss: ce`` trains the plain
cross-entropy baseline for comparison.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from curbkit.classes import CLASSES, CURB, NUM_CLASSES
from curbkit.config import apply_overrides, to_dict
from curbkit.io.files import atomic_path, atomic_write_text
from curbkit.observer import NULL_OBSERVER, StageObserver
from curbkit.paths import outputs_dir, resolve_drive
from curbkit.segmentation import SegmenterError
from curbkit.segmentation.data import Augment, build_cache, class_frequencies, load_cache
from curbkit.segmentation.model import (
    BACKBONES,
    CurbSegNet,
    ModelConfig,
    imagenet_lite0_path,
    load_imagenet_lite0,
)

__all__ = [
    "TrainConfig",
    "SegmenterError",
    "train",
    "save_checkpoint",
    "load_model",
    "confusion",
    "scores",
    "export",
    "fit",
    "CHECKPOINT_FORMAT",
]

log = logging.getLogger(__name__)
CHECKPOINT_FORMAT = "curbkit-segmenter-v1"


@dataclass(frozen=True)
class TrainConfig:
    train_drives: tuple[str, ...] = ("default-seed0",)  # drive directories, or names under data/drives
    val_drives: tuple[str, ...] = ("ci-seed0",)
    image_size: tuple[int, int] = (320, 512)  # (H, W) the images are cached and evaluated at
    crop: tuple[int, int] = (256, 384)  # random training crops at native scale
    batch_size: int = 8
    iterations: int = 1500
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup: int = 50
    loss: str = "weighted_ce+dice"  # or "ce"
    curb_dice_weight: float = 1.0
    seed: int = 0
    eval_every: int = 250
    eval_images: int = 40  # validation images per evaluation during training
    checkpoint_every: int = 25
    threads: int = 0  # torch threads; 0 keeps torch's default
    pretrained: bool = False  # start the backbone from ImageNet weights (model.backbone 'lite0' only)
    model: ModelConfig = field(default_factory=ModelConfig)


def _device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def autocast(device: torch.device):
    """Mixed precision where it pays: bfloat16 autocast on a CUDA device (no loss scaling needed),
    nothing on the CPU (where float32 is as fast and exactly what the shipped numbers used)."""
    return torch.autocast("cuda", dtype=torch.bfloat16) if device.type == "cuda" else contextlib.nullcontext()


def confusion(pred: np.ndarray, target: np.ndarray, num_classes: int = NUM_CLASSES) -> np.ndarray:
    """(C, C) counts, rows = ground truth, columns = prediction; unlabeled (id 0) pixels ignored."""
    m = target != 0
    idx = target[m].astype(np.int64) * num_classes + pred[m].astype(np.int64)
    return np.bincount(idx, minlength=num_classes * num_classes).reshape(num_classes, num_classes)


def scores(conf: np.ndarray) -> dict:
    """Pixel accuracy, per-class accuracy and IoU, mIoU over the classes present in the ground truth."""
    tp = np.diag(conf).astype(float)
    gt = conf.sum(1).astype(float)
    pr = conf.sum(0).astype(float)
    present = gt > 0
    iou = np.where(present, tp / np.maximum(gt + pr - tp, 1), np.nan)
    acc = np.where(present, tp / np.maximum(gt, 1), np.nan)
    return {
        "pixel_accuracy": float(tp.sum() / max(conf.sum(), 1)),
        "miou": float(np.nanmean(iou[present])) if present.any() else float("nan"),
        "curb_iou": float(iou[CURB]),
        "curb_accuracy": float(acc[CURB]),
        "iou": {CLASSES[i].name: float(iou[i]) for i in np.flatnonzero(present)},
        "accuracy": {CLASSES[i].name: float(acc[i]) for i in np.flatnonzero(present)},
    }


def _to_tensor(images: np.ndarray, device) -> torch.Tensor:
    """(B, H, W, 3) uint8 -> (B, 3, H, W) float 0..255 (the network scales its input)."""
    return torch.from_numpy(np.array(images, dtype=np.uint8)).to(device).permute(0, 3, 1, 2).float()  # a copy


def _loss(logits: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None, cfg: TrainConfig):
    ce = F.cross_entropy(logits, target, weight=weights, ignore_index=0)
    if cfg.loss == "ce":
        return ce
    p = torch.softmax(logits, 1)[:, CURB]
    t = (target == CURB).float()
    valid = (target != 0).float()
    inter = (p * t * valid).sum()
    dice = 1 - (2 * inter + 1) / ((p * valid).sum() + (t * valid).sum() + 1)
    return ce + cfg.curb_dice_weight * dice


def save_checkpoint(
    path: Path,
    model: torch.nn.Module,
    cfg: TrainConfig,
    step: int,
    history: list,
    optimizer=None,
    extra: dict | None = None,
) -> None:
    state = {
        "format": CHECKPOINT_FORMAT,
        "model": model.state_dict(),
        "model_config": to_dict(model.cfg),
        "classes": [c.name for c in CLASSES],
        "train_config": json.dumps(to_dict(cfg)),
        "step": step,
        "history": json.dumps(history),
    }
    if optimizer is not None:
        state["optimizer"] = optimizer.state_dict()
    if extra:
        state.update(extra)
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def _read(path: Path) -> dict:
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise SegmenterError(f"{path}: checkpoint not found") from None
    except Exception as e:  # corrupt or foreign files: unpickling / zip errors of many kinds
        raise SegmenterError(f"{path}: not a readable torch checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise SegmenterError(f"{path}: field 'format': expected {CHECKPOINT_FORMAT!r}, found {found!r}")
    return state


def _check_classes(path: Path, state: dict, mcfg: ModelConfig) -> None:
    """The checkpoint's classes are curbkit's (:mod:`curbkit.classes`): their number, and their names
    where the checkpoint records them (older checkpoints record only the number)."""
    names = [c.name for c in CLASSES]
    try:
        size = json.loads(state.get("train_config", "{}")).get("image_size")
    except (TypeError, ValueError):
        size = None
    what = f"a {mcfg.num_classes}-class segmenter (CurbSegNet, {mcfg.backbone} backbone, trained at {size} H x W)"
    if mcfg.num_classes != NUM_CLASSES:
        raise SegmenterError(
            f"{path}: field 'model_config.num_classes': expected {NUM_CLASSES} classes {names}, got {what}"
        )
    found = state.get("classes")
    if found is not None and list(found) != names:
        raise SegmenterError(f"{path}: field 'classes': expected {names} (curbkit.classes), got {list(found)}")


def load_model(path: str | Path, device=None) -> tuple[CurbSegNet, dict]:
    """The network of a checkpoint (``torch.load(..., weights_only=True)``), checked tensor by tensor."""
    path = Path(path)
    state = _read(path)
    try:
        mcfg = apply_overrides(ModelConfig(), state["model_config"])
    except Exception as e:
        raise SegmenterError(f"{path}: field 'model_config': {e}") from None
    _check_classes(path, state, mcfg)
    model = CurbSegNet(mcfg)
    expected = model.state_dict()
    found = state["model"]
    has_se = any(".reduce.weight" in k for k in found)  # squeeze-and-excitation: b0's, never lite0's
    if has_se != (BACKBONES[mcfg.backbone]["se_ratio"] > 0):
        raise SegmenterError(
            f"{path}: field 'model_config.backbone' says '{mcfg.backbone}', but the tensors are those of a "
            f"backbone {'with' if has_se else 'without'} squeeze-and-excitation "
            f"({'b0' if has_se else 'lite0'}); expected tensors of a '{mcfg.backbone}' backbone"
        )
    for k, v in expected.items():
        if k not in found:
            raise SegmenterError(f"{path}: tensor '{k}' missing (expected shape {tuple(v.shape)})")
        if tuple(found[k].shape) != tuple(v.shape):
            raise SegmenterError(
                f"{path}: tensor '{k}': expected shape {tuple(v.shape)}, found {tuple(found[k].shape)}"
            )
    extra = sorted(set(found) - set(expected))
    if extra:
        raise SegmenterError(f"{path}: unexpected tensor(s) {extra[:3]}{'...' if len(extra) > 3 else ''}")
    model.load_state_dict(found)
    return model.to(device or "cpu").eval(), state


def _evaluate(model, images, labels, device, batch: int = 4) -> dict:
    model.eval()
    conf = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    with torch.inference_mode():
        for i in range(0, len(images), batch):
            pred = model(_to_tensor(images[i : i + batch], device)).argmax(1).cpu().numpy()
            for p, t in zip(pred, labels[i : i + batch]):
                conf += confusion(p, np.asarray(t))
    model.train()
    return scores(conf)


def _load_images(cfg: TrainConfig, progress: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Training and validation images and labels from the caches of ``cfg``'s drives (built if missing)."""
    cache = outputs_dir() / "segmentation" / "cache"
    train_sets = [load_cache(build_cache(resolve_drive(n), cache, cfg.image_size, progress)) for n in cfg.train_drives]
    val_sets = [load_cache(build_cache(resolve_drive(n), cache, cfg.image_size, progress)) for n in cfg.val_drives]
    tr_img = np.concatenate([s[0] for s in train_sets])
    tr_lab = np.concatenate([s[1] for s in train_sets])
    va_img = np.concatenate([s[0] for s in val_sets])
    va_lab = np.concatenate([s[1] for s in val_sets])
    return tr_img, tr_lab, va_img, va_lab


def _class_weights(labels: np.ndarray) -> np.ndarray:
    """ENet class weights ``1 / ln(1.02 + f_c)``, zero for unlabeled and absent classes, mean 1 over the present."""
    freq = class_frequencies(labels, NUM_CLASSES)
    w = np.where(freq > 0, 1.0 / np.log(1.02 + freq), 0.0)
    w[0] = 0.0
    return w / w[freq > 0].mean()


def _resume(ckpt: Path, cfg: TrainConfig, model: torch.nn.Module, opt) -> tuple[int, list]:
    """Load the model and optimizer state of ``ckpt`` if it exists; the step and history to continue from."""
    step, history = 0, []
    if ckpt.exists():
        _, state = load_model(ckpt)
        saved = apply_overrides(TrainConfig(), json.loads(state["train_config"]))  # fields added since: defaults
        if to_dict(saved) != to_dict(cfg):
            raise SegmenterError(f"{ckpt}: was trained with a different config; use another output directory")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        step, history = int(state["step"]), json.loads(state["history"])
        log.info("resuming %s at step %d", ckpt, step)
    return step, history


def _lr_at(cfg: TrainConfig, k: int) -> float:
    """Learning rate of step ``k``: linear warm-up, then cosine decay to zero at ``cfg.iterations``."""
    if k < cfg.warmup:
        return cfg.lr * (k + 1) / cfg.warmup
    return 0.5 * cfg.lr * (1 + math.cos(math.pi * (k - cfg.warmup) / max(1, cfg.iterations - cfg.warmup)))


def _train_step(
    model, opt, cfg: TrainConfig, step: int, images, labels, aug: Augment, weights: torch.Tensor | None, device
) -> torch.Tensor:
    """One optimizer step on the batch of step ``step`` (drawn and seeded from ``cfg.seed`` and ``step``); its loss."""
    rng = np.random.default_rng([cfg.seed, step])
    torch.manual_seed(cfg.seed * 1_000_003 + step)
    idx = rng.integers(0, len(images), cfg.batch_size)
    pairs = [aug(images[i], labels[i], rng) for i in idx]
    x = _to_tensor(np.stack([p[0] for p in pairs]), device)
    y = torch.from_numpy(np.stack([p[1] for p in pairs]).astype(np.int64)).to(device)
    for g in opt.param_groups:
        g["lr"] = _lr_at(cfg, step)
    opt.zero_grad(set_to_none=True)
    with autocast(device):
        logits = model(x)
    loss = _loss(logits.float(), y, weights, cfg)
    loss.backward()
    opt.step()
    return loss


def train(
    cfg: TrainConfig, out_dir: str | Path, progress: bool = True, observer: StageObserver = NULL_OBSERVER
) -> Path:
    """Train (or resume) into ``out_dir``; returns the checkpoint path.  ``observer`` sees every step."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = _device()
    if cfg.pretrained:  # before minutes of caching: the weights exist and fit the backbone
        if cfg.model.backbone != "lite0":
            raise SegmenterError(
                f"pretrained: ImageNet weights are for the 'lite0' backbone, not '{cfg.model.backbone}'"
            )
        imagenet_lite0_path()
    tr_img, tr_lab, va_img, va_lab = _load_images(cfg, progress)
    w = _class_weights(tr_lab)
    weights = torch.tensor(w, dtype=torch.float32, device=device) if cfg.loss != "ce" else None

    torch.manual_seed(cfg.seed)
    model = CurbSegNet(cfg.model)
    if cfg.pretrained:  # overwritten below when resuming
        load_imagenet_lite0(model.backbone)
    extra = {"class_weights": torch.tensor(w)}
    return fit(model, cfg, out, tr_img, tr_lab, weights, (va_img, va_lab), extra, progress, observer)


def _train_mode(model: torch.nn.Module, freeze_bn: bool) -> None:
    model.train()
    if freeze_bn:
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.eval()


def fit(
    model: CurbSegNet,
    cfg: TrainConfig,
    out: Path,
    images: np.ndarray,
    labels: np.ndarray,
    weights: torch.Tensor | None,
    val: tuple[np.ndarray, np.ndarray] | None = None,
    extra: dict | None = None,
    progress: bool = True,
    observer: StageObserver = NULL_OBSERVER,
    freeze_bn: bool = False,
) -> Path:
    """The optimisation loop of :func:`train` (and of :func:`curbkit.segmentation.adapt.adapt`):
    ``cfg.iterations`` steps on ``images`` / ``labels`` (class 0 ignored) from ``model``'s weights,
    resumed from ``out/checkpoint.pt`` when it holds the same config, scored on ``val`` every
    ``eval_every`` steps when given; ``extra`` goes into every checkpoint.  ``freeze_bn`` keeps the
    batch-norm statistics as they are (fine-tuning on a few images in small batches would otherwise
    overwrite what the statistics learned from many).  Returns the checkpoint."""
    ckpt = out / "checkpoint.pt"
    device = _device()
    model = model.to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, history = _resume(ckpt, cfg, model, opt)
    (out / "config.json").write_text(json.dumps(to_dict(cfg), indent=2))
    aug = Augment(crop=tuple(cfg.crop))
    va_img, va_lab = val if val is not None else (images[:0], labels[:0])
    eval_idx = np.linspace(0, len(va_img) - 1, min(cfg.eval_images, len(va_img))).astype(int)

    _train_mode(model, freeze_bn)
    bar = tqdm(total=cfg.iterations, initial=step, desc="train", disable=not progress)
    t0 = time.time()
    while step < cfg.iterations:
        loss = _train_step(model, opt, cfg, step, images, labels, aug, weights, device)
        step += 1
        entry = {"step": step, "loss": float(loss.item()), "lr": _lr_at(cfg, step - 1), "time_s": time.time() - t0}
        if len(eval_idx) and (step % cfg.eval_every == 0 or step == cfg.iterations):
            entry["val"] = _evaluate(model, va_img[eval_idx], va_lab[eval_idx], device)
            _train_mode(model, freeze_bn)
            log.info(
                "step %d: loss %.3f, val curb IoU %.3f, mIoU %.3f",
                step,
                entry["loss"],
                entry["val"]["curb_iou"],
                entry["val"]["miou"],
            )
        history.append(entry)
        observer.training_step(entry)
        bar.update(1)
        bar.set_postfix(loss=f"{entry['loss']:.3f}")
        if step % cfg.checkpoint_every == 0 or step == cfg.iterations:
            save_checkpoint(ckpt, model, cfg, step, history, opt, extra)
    bar.close()
    return ckpt


def export(checkpoint: str | Path, dest: str | Path, metrics: dict | None = None) -> Path:
    """A model-only copy of a training checkpoint (what the repository ships), with metrics JSON beside."""
    model, state = load_model(checkpoint)
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    cfg = apply_overrides(TrainConfig(), json.loads(state["train_config"]))
    save_checkpoint(dest, model, cfg, int(state["step"]), json.loads(state["history"]))
    if metrics is not None:
        atomic_write_text(dest.with_suffix(".json"), json.dumps(metrics, indent=2))
    return dest
