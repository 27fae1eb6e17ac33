"""The association stage and its artifact: curb candidates in UTM with their provenance.

``run_associate(cfg, drive, out_dir)`` runs :func:`curbkit.algorithms.association.associate_frame` on every
frame of a drive and writes ``out_dir/candidates.npz`` (format: :class:`curbkit.io.artifacts.Candidates`) and
``out_dir/association.yaml`` (resolved config, drive, per-step counts).  Work is written in
parts of ``cfg.chunk_frames`` frames under ``out_dir/parts/``; an interrupted run resumes at
the first missing part, and a finished one is skipped unless ``overwrite``.
"""

from __future__ import annotations

import functools
import hashlib
import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import yaml
from tqdm.auto import tqdm

from curbkit.algorithms.association import (
    FrameAssociation,
    FusedCloud,
    associate_frame,
    fuse,
    fuse_camera_lidar,
    lidar_curbs,
)
from curbkit.algorithms.semantics import DegradedOracle, Oracle, Remembered, SemanticSource, frame_semantics
from curbkit.classes import CURB
from curbkit.config import ConfigError, check_ranges, to_dict
from curbkit.geometry.transforms import transform_points
from curbkit.io.artifacts import Candidates, CandidatesError, read_key, stage_key
from curbkit.io.drive import Drive, DriveIdentity, drive_key
from curbkit.io.files import atomic_write_text
from curbkit.io.parts import ResumableParts
from curbkit.lidar import LidarCurbParams
from curbkit.observer import NULL_OBSERVER, StageObserver
from curbkit.paths import project_root

SEMANTICS = ("oracle", "degraded", "model", "lidar", "fused")  # every semantic source of the association

__all__ = [
    "SEMANTICS",
    "Candidates",
    "CandidatesError",
    "run_associate",
    "semantics_for",
    "make_semantics",
    "association_summary",
    "event_counts",
    "AssociationConfig",
    "association_key",
]

log = logging.getLogger(__name__)
#: bumped whenever the stage's results change (2: pose gaps, skip events, non-finite counts)
ASSOCIATION_VERSION = 2


@dataclass(frozen=True)
class AssociationConfig:
    """Projection and semantic association (issue 3).  Defaults measured on the ci drive
    (notebook 02): 3 px is the paper's radius; beyond ~12 m a 3 px band on a fisheye covers
    decimetres of road at grazing angles, so farther points are left to later frames; the
    sweeps of one camera period around each trigger (each sweep serves its two nearest
    frames, motion-corrected to each) fill in what a single sweep's rings miss."""

    semantics: str = "oracle"  # oracle | degraded | model | lidar (the lidar curb detector, no camera) | fused
    model_checkpoint: str = "data/models/segmenter.pt"  # semantics 'model'; relative to the project root
    radius_px: float = 3.0
    max_range_m: float = 12.0  # from the camera; 0 disables the limit
    sweep_window_s: float = -1.0  # sweeps whose mid-time is within this of the trigger; < 0: one camera period
    zbuffer: bool = True
    zbuffer_window_px: int = 2
    zbuffer_margin_m: float = 0.3
    zbuffer_rel: float = 0.05
    max_height_m: float = 0.5  # candidates higher above the lowest return within ~1.5 m are dropped (0: keep all)
    degraded_k_px: int = 2  # semantics 'degraded': curb boundary shift (px, > 0 dilates)
    degraded_fp_blobs: float = 2.0  # semantics 'degraded': false-positive curb blobs per image
    seed: int = 0
    chunk_frames: int = 20  # frames per resumable part
    lidar: LidarCurbParams = LidarCurbParams()  # semantics 'lidar' and 'fused': the detector's parameters
    lidar_range_m: float = 20.0  # semantics 'lidar': detections up to this far from the sensor (0: no limit)
    fused_corridor_px: float = 10.0  # semantics 'fused': lidar curb points within this of a model curb pixel, ...
    fused_confirm_m: float = 0.3  # ... and model candidates (within radius_px) unless the lidar saw a flat surface:
    fused_flat_m: float = 0.02  # a ring-wise step under this and no lidar curb point within fused_confirm_m

    def __post_init__(self) -> None:
        check_ranges(
            self,
            semantics="one of " + "|".join(SEMANTICS),
            radius_px="> 0",
            max_range_m=">= 0",
            zbuffer_window_px=">= 0",
            zbuffer_margin_m=">= 0",
            zbuffer_rel=">= 0",
            max_height_m=">= 0",
            degraded_fp_blobs=">= 0",
            chunk_frames="> 0",
            lidar_range_m=">= 0",
            fused_corridor_px=">= 0",
            fused_confirm_m=">= 0",
            fused_flat_m=">= 0",
        )

    @property
    def range_limit_m(self) -> float | None:
        """The association's range limit, None when switched off (``max_range_m`` 0)."""
        return self.max_range_m if self.max_range_m > 0 else None


def _model_source(checkpoint: str, **params) -> SemanticSource:
    from curbkit.segmentation.infer import Segmenter  # torch is imported only when a model is asked for

    return Segmenter.load(checkpoint, **params)


SEMANTIC_SOURCES = {"oracle": Oracle, "degraded": DegradedOracle, "model": _model_source}


def make_semantics(name: str, **params) -> SemanticSource:
    if name not in SEMANTIC_SOURCES:
        raise ConfigError(f"unknown semantics {name!r}; choose one of {sorted(SEMANTIC_SOURCES)}")
    return SEMANTIC_SOURCES[name](**params)


def _checkpoint(cfg: AssociationConfig) -> Path:
    p = Path(cfg.model_checkpoint)
    return p if p.is_absolute() else project_root() / p


def semantics_for(cfg: AssociationConfig):
    """The semantic source ``cfg.semantics`` names; None for ``lidar`` (no camera semantics)."""
    if cfg.semantics == "lidar":
        return None
    if cfg.semantics == "degraded":
        return make_semantics("degraded", k_px=cfg.degraded_k_px, fp_blobs=cfg.degraded_fp_blobs, seed=cfg.seed)
    if cfg.semantics in ("model", "fused"):  # fused: the shipped segmenter's curbs, checked by the lidar
        path = _checkpoint(cfg)
        return _shared_model(str(path), path.stat().st_mtime_ns if path.is_file() else 0)
    return make_semantics(cfg.semantics)


@functools.lru_cache(maxsize=2)
def _shared_model(checkpoint: str, mtime_ns: int) -> SemanticSource:
    """The segmenter of ``checkpoint`` (as of ``mtime_ns``), loaded once per process and
    remembering its label images: within one process the ``model`` and ``fused`` passes and the
    recording of one run segment every image once (with ``jobs`` > 1 the passes run in a worker
    process, and the recording segments the images it shows again)."""
    return Remembered(make_semantics("model", checkpoint=checkpoint))


def _deduplicate(c: Candidates) -> Candidates:
    """One row per lidar point.  A sweep serves the two frames nearest to it (one camera
    period of sweeps per frame), so a point can be a candidate twice, at the same UTM position
    up to rounding; keep the row with the smallest pixel distance."""
    if len(c) == 0:
        return c
    ident = np.column_stack(
        [
            c.lidar.astype(np.int64),
            np.round(c.point_time * 1e9).astype(np.int64),
            np.round(c.points_utm[:, :2] * 1000).astype(np.int64),
        ]
    )
    order = np.lexsort((c.pixel_dist, *ident.T[::-1]))
    ident = ident[order]
    first = np.concatenate([[True], np.any(ident[1:] != ident[:-1], axis=1)])
    keep = np.sort(order[first])
    return c.select(keep)


def association_key(cfg: AssociationConfig, drive: Drive | DriveIdentity, semantics_key: str = "") -> str:
    """The stage key: the config, the stage's version and what it reads: the drive (its bag and
    the config it was generated with), the segmenter checkpoint (``model``: a retrained model
    invalidates the candidates) and a given semantic source's key."""
    model = ""
    if cfg.semantics in ("model", "fused") and _checkpoint(cfg).is_file():
        model = hashlib.sha256(_checkpoint(cfg).read_bytes()).hexdigest()[:16]
    return stage_key(
        "associate", cfg, (ASSOCIATION_VERSION, Candidates.FORMAT_VERSION), [drive_key(drive), model, semantics_key]
    )


def _semantics_key(semantics) -> str:
    """A given semantic source's key: its ``cache_key``, else its module and qualified name (a
    function's own, an instance's class's)."""
    if semantics is None:
        return ""
    named = semantics if hasattr(semantics, "__qualname__") else type(semantics)
    return getattr(semantics, "cache_key", None) or f"{named.__module__}.{named.__qualname__}"


def run_associate(
    cfg: AssociationConfig,
    drive: Drive,
    out_dir: str | Path,
    observer: StageObserver = NULL_OBSERVER,
    progress: bool = True,
    overwrite: bool = False,
    max_frames: int | None = None,
    semantics=None,
) -> Path:
    """Curb candidates of every frame of ``drive`` -> ``out_dir/candidates.npz``.

    ``semantics`` overrides the source named by ``cfg.semantics`` (any callable
    ``CameraImage -> (H, W) class ids``, e.g. a trained segmenter); its ``cache_key`` attribute,
    or its qualified name, keys the cached parts and result.  ``observer`` sees every frame's
    association and the candidates (a finished stage: the candidates only)."""
    out = Path(out_dir)
    result, summary = out / "candidates.npz", out / "association.yaml"
    key = association_key(cfg, drive, _semantics_key(semantics)) + ("" if max_frames is None else f"-first{max_frames}")
    if result.exists() and summary.exists() and not overwrite and read_key(result) == key:
        log.info("candidates %s already computed with this config; skipping", result)
        observer.candidates(result)
        return result
    parts = ResumableParts(out / "parts", key, Candidates.load, fresh=overwrite)
    window = cfg.sweep_window_s if cfg.sweep_window_s >= 0 else drive.frame_period_s
    meta = {
        "key": key,
        "cameras": list(drive.rig.cameras),
        "lidars": list(drive.rig.lidars),
        "epsg": drive.epsg,
        "local_origin_utm": [float(x) for x in drive.local_origin_utm],
        "t0_ns": drive.t0_ns,
        "drive": str(drive.bag_path.parent),
        "config": to_dict(cfg),
        "sweep_window_s": window,
    }
    step = _FrameStep(drive, semantics if semantics is not None else semantics_for(cfg), cfg, observer)
    _associate_parts(drive, cfg, parts, meta, step, window, max_frames, progress)
    parts_done = parts.load_all()
    meta["events"] = [e for p in parts_done for e in p.meta.get("events", [])]
    cands = _deduplicate(Candidates.concatenate(parts_done, meta))
    cands.save(result)
    observer.candidates(result)
    atomic_write_text(summary, yaml.safe_dump(_stats(cands, key, cfg, drive), sort_keys=False))
    parts.clear()
    return result


def _associate_parts(
    drive: Drive,
    cfg: AssociationConfig,
    parts: ResumableParts,
    meta: dict,
    step: _FrameStep,
    window: float,
    max_frames: int | None,
    progress: bool,
) -> None:
    """Every frame from the first missing part on, written part by part (``cfg.chunk_frames``
    frames each); the drive is read to its end (its frame count is what ``frames()`` yields)."""
    chunk = max(1, cfg.chunk_frames)
    first = parts.first_missing()
    total = len(drive) if max_frames is None else min(max_frames, len(drive))
    bar = tqdm(
        total=total,
        initial=min(first * chunk, total),
        desc=f"associate ({cfg.semantics})",
        unit="frame",
        disable=not progress,
    )
    seen = [len(drive.skipped)]  # the drive may have been read before (another semantics)
    later: list[dict] = []  # messages of frames after the part being written, kept for their part
    buf, k_buf, events = [], None, []

    def flush(last: bool = False) -> None:
        # the messages the drive left out, each in the part of its frame (so each is counted once,
        # also when a run resumes: those of frames before its first part are not its own)
        if k_buf is None:
            return
        later.extend(e for e in drive.skipped[seen[0] :] if e["frame"] >= first * chunk)
        seen[0] = len(drive.skipped)
        hi = (k_buf + 1) * chunk
        mine = [e for e in later if last or e["frame"] < hi]
        later[:] = [e for e in later if not (last or e["frame"] < hi)]
        if parts.done(k_buf):
            return
        messages = [
            {"frame": e["frame"], "camera": e["sensor"], "kind": e["kind"], "reason": e["reason"]}
            | ({"stamp_ns": e["stamp_ns"]} if "stamp_ns" in e else {})
            for e in mine
        ]
        parts.write(k_buf, Candidates.concatenate(buf, {**meta, "events": messages + events}))

    for frame in drive.frames(
        start=first * chunk, stop=max_frames, with_labels=cfg.semantics in ("oracle", "degraded"), sweep_window_s=window
    ):
        if frame.index // chunk != k_buf:
            flush()
            buf, k_buf, events = [], frame.index // chunk, []
        if not parts.done(k_buf):
            step(frame, buf, events)
        bar.update(1)
    flush(last=True)
    bar.close()


def _stats(cands: Candidates, key: str, cfg: AssociationConfig, drive: Drive) -> dict:
    """``association.yaml``: the key, counts per step, the events, the config."""
    fr, events = cands.frames, cands.meta["events"]
    return {
        "key": key,
        "frames": int(len(fr["index"])),
        "candidates": int(len(cands)),
        "candidates_per_frame_median": float(np.median(fr["candidates"])) if len(fr["index"]) else 0.0,
        "points": int(fr["points"].sum()),
        "in_view": int(fr["in_view"].sum()),
        "occluded": int(fr["occluded"].sum()),
        "dropped_time": int(fr["dropped_time"].sum()),
        "dropped_nonfinite": int(fr["dropped_nonfinite"].sum()),
        **event_counts(events),
        "events": [
            f"frame {e['frame']}{' ' + e['camera'] if 'camera' in e else ''}: {e['kind']}: {e['reason']}"
            for e in events
            if e["kind"] != "no curb pixels"
        ][:50],
        "config": to_dict(cfg),
        "drive": str(drive.bag_path.parent),
    }


def _decode_drops(frame, drive: Drive) -> int:
    """Non-finite points the reader left out of this frame's sweeps, each sweep counted once: by
    the frame nearest its middle (a window sweep serves two frames)."""
    half = 0.5 * drive.frame_period_s
    n = 0
    for s in frame.sweeps_in_window():
        mid = s.stamp + 0.5 * drive.rig.lidars[s.sensor].period
        if -half <= mid - frame.stamp < half:
            n += int(getattr(s, "dropped_nonfinite", 0))
    return n


def association_summary(candidates_path: str | Path, frames_in_drive: int) -> dict:
    """The association's counts as ``metrics.json`` records them per semantic source: frames read
    and skipped, images skipped or without curb pixels, points dropped, candidates, skip reasons."""
    c = Candidates.load(candidates_path)
    fr, events = c.frames, c.meta.get("events", [])
    return {
        "frames_in_drive": frames_in_drive,
        "frames_read": int(len(fr["index"])),
        **event_counts(events),
        "candidates": int(len(c)),
        "points_dropped_outside_poses": int(fr["dropped_time"].sum()),
        "points_dropped_nonfinite": int(fr["dropped_nonfinite"].sum()),
        "frames_with_nonfinite_points": int((fr["dropped_nonfinite"] > 0).sum()),
        "skip_reasons": sorted({e["reason"] for e in events if e["kind"] != "no curb pixels"})[:20],
    }


def event_counts(events: list[dict]) -> dict:
    """The association's skipped frames, skipped images and images without curb pixels, counted."""
    n = lambda kind: sum(e["kind"] == kind for e in events)  # noqa: E731
    return {
        "frames_skipped": n("frame skipped"),
        "images_skipped": n("image skipped"),
        "images_without_curb_pixels": n("no curb pixels"),
        "images_dropped_stamp": n("image dropped"),  # a camera stamp repeated or earlier than the previous
        "sweeps_dropped": n("sweep dropped"),  # a lidar stamp repeated, or implausible point times
        "sweeps_reordered": n("sweep reordered"),  # a lidar stamp earlier than the previous: put in order
    }


class _FrameStep:
    """One frame of the association: skipped (with its reason) when the poses do not cover it,
    else its candidates appended to the part's buffer."""

    def __init__(self, drive: Drive, semantics, cfg: AssociationConfig, observer: StageObserver):
        self.drive, self.semantics, self.cfg, self.observer = drive, semantics, cfg, observer
        self.T_base_lidar = {n: sensor.T_base_sensor for n, sensor in drive.rig.lidars.items()}
        self.lidars = list(drive.rig.lidars)

    def __call__(self, frame, buf: list, events: list) -> None:
        poses = self.drive.poses
        if not poses.covers(frame.stamp):
            why = poses.why_not(frame.stamp)
            log.warning("frame %d at %.3f s: %s; skipped", frame.index, frame.stamp, why)
            events.append({"frame": int(frame.index), "kind": "frame skipped", "reason": f"camera time {why}"})
            return
        buf.append(
            _frame_candidates(
                frame, self.drive, self.semantics, self.cfg, self.T_base_lidar, self.lidars, self.observer, events
            )
        )


def _frame_candidates(
    frame, drive: Drive, semantics, cfg: AssociationConfig, T_base_lidar, lids, observer: StageObserver, events: list
) -> Candidates:
    cloud = fuse(frame.sweeps_in_window(), T_base_lidar, lids, drive.poses, frame.stamp)
    if cfg.semantics == "lidar":
        res, sem = _lidar_association(cloud, cfg), {}
    elif cfg.semantics == "fused":
        sem = frame_semantics(semantics, frame.images)
        wide = _camera_association(cloud, drive, sem, replace(cfg, radius_px=cfg.fused_corridor_px), frame, events)
        found, steps = lidar_curbs(cloud, cfg.range_limit_m, cfg.lidar)
        res = fuse_camera_lidar(wide, found, steps, cfg.radius_px, cfg.fused_confirm_m, cfg.fused_flat_m)
    else:
        sem = frame_semantics(semantics, frame.images)
        res = _camera_association(cloud, drive, sem, cfg, frame, events)
    return _frame_artifact(frame, drive, cloud, res, sem, observer)


def _lidar_association(cloud: FusedCloud, cfg: AssociationConfig) -> FrameAssociation:
    """Semantics ``lidar``: the candidates are the lidar curb detector's points (no camera; the
    camera fields hold 255 / NaN, ``range_m`` is the distance from the sweep's sensor)."""
    index, _ = lidar_curbs(cloud, cfg.lidar_range_m if cfg.lidar_range_m > 0 else None, cfg.lidar)
    n = len(index)
    rng = np.linalg.norm(cloud.points[index, :2] - cloud.sweep_origin[cloud.sweep[index], :2], axis=1) if n else []
    stats = {
        "points": int(len(cloud.points)),
        "dropped_time": cloud.dropped_time,
        "dropped_nonfinite": cloud.dropped_nonfinite,
        "candidates": n,
    }
    return FrameAssociation(
        cloud,
        index,
        np.full(n, 255, np.uint8),
        np.full(n, np.nan, np.float32),
        np.full((n, 2), np.nan, np.float32),
        np.asarray(rng, np.float32),
        stats,
    )


def _camera_association(
    cloud, drive: Drive, sem: dict, cfg: AssociationConfig, frame, events: list
) -> FrameAssociation:
    """Semantics from the cameras: lidar points within ``radius_px`` of a curb pixel."""
    for name, labels in sem.items():
        if not (labels == CURB).any():
            events.append(
                {
                    "frame": int(frame.index),
                    "camera": name,
                    "kind": "no curb pixels",
                    "reason": "the semantics mark no curb in this image",
                }
            )
    return associate_frame(
        cloud,
        drive.rig.cameras,
        sem,
        radius_px=cfg.radius_px,
        zbuffer=cfg.zbuffer,
        window_px=cfg.zbuffer_window_px,
        margin_m=cfg.zbuffer_margin_m,
        rel=cfg.zbuffer_rel,
        max_range_m=cfg.range_limit_m,
        max_height_m=cfg.max_height_m or None,
    )


def _frame_artifact(
    frame, drive: Drive, cloud: FusedCloud, res: FrameAssociation, sem: dict, observer: StageObserver
) -> Candidates:
    """One frame's candidates and counts as an artifact part."""
    i = res.index
    T_utm_base = drive.poses.at(frame.stamp)
    n = len(i)
    pts = {
        "points_utm": transform_points(T_utm_base, cloud.points[i]),
        "points_base": cloud.points[i].astype(np.float32),
        "frame": np.full(n, frame.index, np.int32),
        "stamp": np.full(n, frame.stamp),
        "point_time": cloud.times[i],
        "camera": res.camera,
        "lidar": cloud.lidar[i],
        "pixel_dist": res.pixel_dist,
        "uv": res.uv,
        "range_m": res.range_m,
        "label": cloud.label[i] if cloud.label is not None else np.full(n, 255, np.uint8),
    }
    s = res.stats
    names = list(drive.rig.cameras)
    frames = {
        "index": np.array([frame.index], np.int32),
        "stamp": np.array([frame.stamp]),
        "points": np.array([s["points"]], np.int64),
        "in_view": np.array([sum(s.get(f"{c}/in_view", 0) for c in names)], np.int64),
        "occluded": np.array([sum(s.get(f"{c}/occluded", 0) for c in names)], np.int64),
        "candidates": np.array([n], np.int64),
        "dropped_time": np.array([s["dropped_time"]], np.int64),
        "dropped_nonfinite": np.array([s["dropped_nonfinite"] + _decode_drops(frame, drive)], np.int64),
    }
    observer.association_frame(frame, drive, cloud, res, sem, pts["points_utm"])
    return Candidates(pts, frames)
