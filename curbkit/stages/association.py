"""The association stage and its artifact: curb candidates in UTM with their provenance.

``run_associate(cfg, drive, out_dir)`` runs :func:`curbkit.algorithms.association.associate_frame` on every
frame of a drive and writes ``out_dir/candidates.npz`` (format: :class:`curbkit.io.artifacts.Candidates`) and
``out_dir/association.yaml`` (resolved config, drive, per-step counts), and for semantics
``model`` the segmenter's class image of every camera image (``out_dir/labels/<camera>/<stamp_ns>.png``,
for review and the recording: :func:`stored_labels`).  Work is written in parts of
``cfg.chunk_frames`` frames under ``out_dir/parts/``; an interrupted run resumes at the first
missing part, and a finished one is skipped unless ``overwrite``.  :class:`AssociationJob` runs
several sources in one pass over the frames (the main job's way: the cloud and its projections
are computed once for all), in ranges of parts that separate processes can take at once.
"""

from __future__ import annotations

import functools
import hashlib
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import yaml
from tqdm.auto import tqdm

from curbkit.algorithms.association import (
    FrameAssociation,
    FusedCloud,
    associate_frame,
    camera_views,
    fuse,
    fuse_camera_lidar,
    lidar_curbs,
    project_cameras,
    within_sensor_range,
)
from curbkit.algorithms.semantics import DegradedOracle, Oracle, Remembered, SemanticSource, frame_semantics
from curbkit.classes import CURB
from curbkit.config import ConfigError, check_ranges, to_dict
from curbkit.geometry.transforms import transform_points
from curbkit.io.artifacts import Candidates, CandidatesError, read_key, stage_key
from curbkit.io.drive import CameraImage, Drive, DriveIdentity, drive_key
from curbkit.io.files import atomic_write_bytes, atomic_write_text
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
    "AssociationJob",
    "semantics_for",
    "stored_labels",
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
    chunk_frames: int = 5  # frames per resumable part (and the grain of the main job's ranges of frames)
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
    remembering its label images: one pass of the ``model`` and ``fused`` sources (or separate
    passes in one process) segments every image once; the recording reads the class images the
    ``model`` pass stored (:func:`stored_labels`)."""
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
    job = AssociationJob([cfg], drive, [out_dir], overwrite=overwrite, max_frames=max_frames, semantics=[semantics])
    job.run_parts(progress=progress, observer=observer)
    return job.finish(observer)[0]


class AssociationJob:
    """The association of one or more semantic sources of one drive in one pass over its frames.

    Each frame is read, motion-corrected (:func:`fuse`) and projected into the cameras once for
    every source (each is the same work for all: most of a camera source's time), each source's
    candidates written in its own ``out_dir`` exactly as :func:`run_associate` writes them alone.
    ``run_parts(lo, hi)`` computes the parts ``lo:hi`` (``cfg.chunk_frames`` frames each) that are
    missing: the pipeline runs contiguous ranges of parts in worker processes at once, each opening
    the drive itself; ``finish()`` then concatenates each source's parts into its result (a source
    whose result is current is left as it is, and no part is computed for it).  Every config must
    share ``sweep_window_s`` and ``chunk_frames``."""

    def __init__(
        self,
        cfgs: list[AssociationConfig],
        drive: Drive,
        out_dirs: list[str | Path],
        overwrite: bool = False,
        max_frames: int | None = None,
        semantics: list | None = None,
    ) -> None:
        if len({(c.sweep_window_s, c.chunk_frames) for c in cfgs}) > 1:
            raise ConfigError("AssociationJob: every source's sweep_window_s and chunk_frames must be the same")
        self.cfgs, self.drive, self.max_frames = list(cfgs), drive, max_frames
        self.out_dirs = [Path(d) for d in out_dirs]
        self.semantics = list(semantics) if semantics is not None else [None] * len(cfgs)
        self.window = cfgs[0].sweep_window_s if cfgs[0].sweep_window_s >= 0 else drive.frame_period_s
        self.chunk = max(1, cfgs[0].chunk_frames)
        total = len(drive) if max_frames is None else min(max_frames, len(drive))
        self.n_parts = -(-total // self.chunk)
        self.keys = [
            association_key(c, drive, _semantics_key(s)) + ("" if max_frames is None else f"-first{max_frames}")
            for c, s in zip(self.cfgs, self.semantics)
        ]
        self.current = [
            (d / "candidates.npz").exists()
            and (d / "association.yaml").exists()
            and not overwrite
            and read_key(d / "candidates.npz") == k
            for d, k in zip(self.out_dirs, self.keys)
        ]
        self.parts = [
            None if done else ResumableParts(d / "parts", k, Candidates.load, fresh=overwrite)
            for d, k, done in zip(self.out_dirs, self.keys, self.current)
        ]

    @property
    def pending(self) -> list[str]:
        """The sources whose candidates are not current (computed by :meth:`run_parts`)."""
        return [c.semantics for c, done in zip(self.cfgs, self.current) if not done]

    def _meta(self, i: int) -> dict:
        drive = self.drive
        return {
            "key": self.keys[i],
            "cameras": list(drive.rig.cameras),
            "lidars": list(drive.rig.lidars),
            "epsg": drive.epsg,
            "local_origin_utm": [float(x) for x in drive.local_origin_utm],
            "t0_ns": drive.t0_ns,
            "drive": str(drive.bag_path.parent),
            "config": to_dict(self.cfgs[i]),
            "sweep_window_s": self.window,
        }

    def run_parts(self, lo: int = 0, hi: int | None = None, progress: bool = True, observer=NULL_OBSERVER) -> None:
        """Every missing part of ``lo:hi`` (all by default) of every pending source; the frames
        from the first part any of them misses to the end of the range are read once."""
        hi = self.n_parts if hi is None else min(hi, self.n_parts)
        todo = [i for i, p in enumerate(self.parts) if p is not None and not all(p.done(k) for k in range(lo, hi))]
        first = min((k for k in range(lo, hi) for i in todo if not self.parts[i].done(k)), default=None)
        if first is None:
            return
        passes = [
            _SourcePass(
                self.cfgs[i],
                self.parts[i],
                self._meta(i),
                _FrameStep(
                    self.drive,
                    self.semantics[i] if self.semantics[i] is not None else semantics_for(self.cfgs[i]),
                    self.cfgs[i],
                    observer,
                    self.out_dirs[i] / "labels" if self.cfgs[i].semantics == "model" else None,
                ),
            )
            for i in todo
        ]
        _associate_parts(
            self.drive, passes, self.chunk, range(first, hi), self.n_parts, self.max_frames, self.window, progress
        )

    def finish(self, observer=NULL_OBSERVER) -> list[Path]:
        """Every source's ``candidates.npz`` (and ``association.yaml``): the current ones as they
        are, the others from their parts, which must all be there (:meth:`run_parts`)."""
        out = []
        for i, (cfg, d, parts) in enumerate(zip(self.cfgs, self.out_dirs, self.parts)):
            result = d / "candidates.npz"
            if parts is not None:
                parts.rescan()
                missing = [k for k in range(self.n_parts) if not parts.done(k)]
                if missing:
                    raise RuntimeError(
                        f"association {cfg.semantics}: parts {missing} of {d / 'parts'} were not computed"
                    )
                meta = self._meta(i)
                done = parts.load_all()
                meta["events"] = [e for p in done for e in p.meta.get("events", [])]
                cands = _deduplicate(Candidates.concatenate(done, meta))
                cands.save(result)
                atomic_write_text(
                    d / "association.yaml",
                    yaml.safe_dump(_stats(cands, self.keys[i], cfg, self.drive), sort_keys=False),
                )
                parts.clear()
                self.current[i], self.parts[i] = True, None
            else:
                log.info("candidates %s already computed with this config; skipping", result)
            observer.candidates(result)
            out.append(result)
        return out


@dataclass
class _SourcePass:
    """One source in a pass over the frames: its config, parts, part metadata and frame step."""

    cfg: AssociationConfig
    parts: ResumableParts
    meta: dict
    step: _FrameStep
    buf: list = field(default_factory=list)
    events: list = field(default_factory=list)


class _PartWriter:
    """Writes each source's part ``k`` of a pass with the messages the drive left out, each in the
    part of its frame (so each is counted once, also when a run resumes: those of frames before the
    pass's first part are not its own; those after the drive's last frame go into its last part)."""

    def __init__(self, drive: Drive, passes: list[_SourcePass], chunk: int, parts: range, n_parts: int) -> None:
        self.drive, self.passes, self.chunk, self.parts = drive, passes, chunk, parts
        self.seen = len(drive.skipped)  # the drive may have been read before (another semantics)
        self.later: list[dict] = []  # messages of frames after the part being written, kept for their part
        self.last = parts.stop >= n_parts

    def flush(self, k: int) -> None:
        drive, everything = self.drive, self.last and k == self.parts.stop - 1
        self.later.extend(e for e in drive.skipped[self.seen :] if e["frame"] >= self.parts.start * self.chunk)
        self.seen = len(drive.skipped)
        hi = (k + 1) * self.chunk
        mine = [e for e in self.later if everything or e["frame"] < hi]
        self.later = [e for e in self.later if not (everything or e["frame"] < hi)]
        messages = [
            {"frame": e["frame"], "camera": e["sensor"], "kind": e["kind"], "reason": e["reason"]}
            | ({"stamp_ns": e["stamp_ns"]} if "stamp_ns" in e else {})
            for e in mine
        ]
        for p in self.passes:
            if not p.parts.done(k):
                p.parts.write(k, Candidates.concatenate(p.buf, {**p.meta, "events": messages + p.events}))
            p.buf, p.events = [], []


def _associate_parts(
    drive: Drive,
    passes: list[_SourcePass],
    chunk: int,
    parts: range,
    n_parts: int,
    max_frames: int | None,
    window: float,
    progress: bool,
) -> None:
    """The frames of ``parts`` (from its first on), each source's results written part by part;
    every part of the range is written, one whose frames the drive did not yield (every image of
    those triggers dropped) empty.  The last range reads to the drive's end (or ``max_frames``): a
    drive can yield more frames than its first camera has images (a dropped image, a late one
    opening a frame of its own), and those frames and the messages the drive leaves out after its
    last frame go into the last part."""
    last = parts.stop >= n_parts
    stop = max_frames if last else parts.stop * chunk
    bar = tqdm(
        total=(stop if stop is not None else n_parts * chunk) - parts.start * chunk,
        desc=f"associate ({', '.join(p.cfg.semantics for p in passes)})",
        unit="frame",
        disable=not progress,
    )
    writer, k_buf = _PartWriter(drive, passes, chunk, parts, n_parts), parts.start
    frames = drive.frames(
        start=parts.start * chunk,
        stop=stop,
        with_labels=any(p.cfg.semantics in ("oracle", "degraded") for p in passes),
        sweep_window_s=window,
    )
    for frame in frames:
        while min(frame.index // chunk, parts.stop - 1) > k_buf:
            writer.flush(k_buf)
            k_buf += 1
        todo = [p for p in passes if not p.parts.done(k_buf)]
        shared = _SharedFrame(frame, drive) if todo else None
        for p in todo:
            p.step(frame, p.buf, p.events, shared)
        bar.update(1)
    for k in range(k_buf, parts.stop):
        writer.flush(k)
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


class _SharedFrame:
    """What the sources of one pass share per frame, each computed when first asked for: the
    motion-corrected cloud, its projection into the cameras (per range limit), the lidar curb
    detector's output (per parameters) and each semantic source's class images."""

    def __init__(self, frame, drive: Drive) -> None:
        self.frame, self.drive = frame, drive
        self._memo: dict = {}

    def _get(self, key, compute):
        if key not in self._memo:
            self._memo[key] = compute()
        return self._memo[key]

    @functools.cached_property
    def cloud(self) -> FusedCloud:
        rig = self.drive.rig
        T_base_lidar = {n: sensor.T_base_sensor for n, sensor in rig.lidars.items()}
        return fuse(self.frame.sweeps_in_window(), T_base_lidar, list(rig.lidars), self.drive.poses, self.frame.stamp)

    def projected(self, max_range_m: float | None) -> dict:
        cams = self.drive.rig.cameras
        return self._get(("projected", max_range_m), lambda: project_cameras(self.cloud.points, cams, max_range_m))

    def lidar(self, params: LidarCurbParams) -> tuple[np.ndarray, np.ndarray]:
        """The detector's points at any range and every point's step (:func:`lidar_curbs`)."""
        return self._get(("lidar", params), lambda: lidar_curbs(self.cloud, None, params))

    def semantics(self, source) -> dict[str, np.ndarray]:
        return self._get(("semantics", id(source)), lambda: frame_semantics(source, self.frame.images))

    def views(self, source, cfg: AssociationConfig) -> dict:
        """:func:`camera_views` of ``source``'s class images (``model`` and ``fused`` share them)."""
        z = (cfg.zbuffer, cfg.zbuffer_window_px, cfg.zbuffer_margin_m, cfg.zbuffer_rel)
        key = ("views", id(source), cfg.range_limit_m, z)
        cams = self.drive.rig.cameras
        return self._get(key, lambda: camera_views(cams, self.semantics(source), self.projected(cfg.range_limit_m), *z))


class _FrameStep:
    """One frame of one source's association: skipped (with its reason) when the poses do not
    cover it, else its candidates appended to the part's buffer (and with ``labels_dir`` its
    class images written there, :func:`stored_labels`)."""

    def __init__(
        self, drive: Drive, semantics, cfg: AssociationConfig, observer: StageObserver, labels_dir: Path | None = None
    ):
        self.drive, self.semantics, self.cfg, self.observer = drive, semantics, cfg, observer
        self.labels_dir = labels_dir

    def __call__(self, frame, buf: list, events: list, shared: _SharedFrame | None = None) -> None:
        poses = self.drive.poses
        if not poses.covers(frame.stamp):
            why = poses.why_not(frame.stamp)
            log.warning("frame %d at %.3f s: %s; skipped", frame.index, frame.stamp, why)
            events.append({"frame": int(frame.index), "kind": "frame skipped", "reason": f"camera time {why}"})
            return
        shared = shared or _SharedFrame(frame, self.drive)
        buf.append(_frame_candidates(frame, shared, self.drive, self.semantics, self.cfg, self.observer, events))
        if self.labels_dir is not None:
            for name, labels in shared.semantics(self.semantics).items():
                ok, png = cv2.imencode(".png", np.ascontiguousarray(labels, np.uint8))
                if ok:
                    atomic_write_bytes(_label_path(self.labels_dir, frame.images[name]), png.tobytes())


def _label_path(directory: Path, image: CameraImage) -> Path:
    return directory / image.sensor / f"{image.stamp_ns}.png"


def stored_labels(out_dir: str | Path):
    """The class images an association stored (semantics ``model``: ``out_dir/labels/<camera>/<stamp_ns>.png``)
    as a semantic source: ``source(camera_image)`` -> (H, W) class ids, or None for an image it
    has none of; None when it stored none (another source, or a run of an earlier version)."""
    directory = Path(out_dir) / "labels"
    if not directory.is_dir():
        return None

    def labels(image: CameraImage) -> np.ndarray | None:
        path = _label_path(directory, image)
        return cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None

    return labels


def _frame_candidates(
    frame, shared: _SharedFrame, drive: Drive, semantics, cfg: AssociationConfig, observer: StageObserver, events: list
) -> Candidates:
    cloud = shared.cloud
    if cfg.semantics == "lidar":
        res, sem = _lidar_association(cloud, shared.lidar(cfg.lidar)[0], cfg), {}
    elif cfg.semantics == "fused":
        sem = shared.semantics(semantics)
        wide = _camera_association(
            shared, drive, semantics, replace(cfg, radius_px=cfg.fused_corridor_px), frame, events
        )
        found, steps = shared.lidar(cfg.lidar)
        found = within_sensor_range(cloud, found, cfg.range_limit_m)
        res = fuse_camera_lidar(wide, found, steps, cfg.radius_px, cfg.fused_confirm_m, cfg.fused_flat_m)
    else:
        sem = shared.semantics(semantics)
        res = _camera_association(shared, drive, semantics, cfg, frame, events)
    return _frame_artifact(frame, drive, cloud, res, sem, observer)


def _lidar_association(cloud: FusedCloud, found: np.ndarray, cfg: AssociationConfig) -> FrameAssociation:
    """Semantics ``lidar``: the candidates are the lidar curb detector's points ``found`` within
    ``cfg.lidar_range_m`` (no camera; the camera fields hold 255 / NaN, ``range_m`` is the
    distance from the sweep's sensor)."""
    index = within_sensor_range(cloud, found, cfg.lidar_range_m if cfg.lidar_range_m > 0 else None)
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
    shared: _SharedFrame, drive: Drive, source, cfg: AssociationConfig, frame, events: list
) -> FrameAssociation:
    """Semantics from the cameras (``source``'s class images): lidar points within ``radius_px`` of a curb pixel."""
    sem = shared.semantics(source)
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
        shared.cloud,
        drive.rig.cameras,
        sem,
        radius_px=cfg.radius_px,
        zbuffer=cfg.zbuffer,
        window_px=cfg.zbuffer_window_px,
        margin_m=cfg.zbuffer_margin_m,
        rel=cfg.zbuffer_rel,
        max_range_m=cfg.range_limit_m,
        max_height_m=cfg.max_height_m or None,
        projected=shared.projected(cfg.range_limit_m),
        views=shared.views(source, cfg),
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
