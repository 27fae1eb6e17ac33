"""Open a drive (bag + rig + HD map) and iterate its time-ordered frames.

The same reader serves the built-in drive and real recordings::

    drive = Drive.open("data/drives/ci-seed0")                 # a generated drive directory
    drive = Drive(bag="run.mcap", rig="rig.yaml", hdmap="curbs.geojson")  # a real recording
    for frame in drive.frames():
        frame.images["camera_fl"].image        # (H, W, 3) uint8 RGB
        frame.sweeps["lidar_fl"].points        # (N, 3) float32, lidar frame, each point at its own time
        frame.sweeps["lidar_fl"].times         # (N,) float64 seconds since drive.t0_ns
        drive.poses.at(frame.stamp)            # T_utm_base (4, 4) float64

Times in this API are float64 seconds since ``drive.t0_ns`` (the first pose's stamp, or
the built-in drive's documented t0), which keeps sub-microsecond resolution.  A frame is
one camera trigger: the images of all cameras whose stamps agree within ``group_tol_s``,
and for each lidar the sweep whose time span contains the trigger (else the nearest one).
"""

from __future__ import annotations

import hashlib
import json
import logging
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from curbkit.config import read_yaml
from curbkit.errors import CurbkitError
from curbkit.geometry.transforms import PoseStream
from curbkit.io.bag import BagError, BagReader, header_stamp_ns, image_from_msg, pointcloud2_arrays, pose_from_odometry
from curbkit.io.files import atomic_path
from curbkit.io.hdmap import CurbLine, read_curbs_geojson
from curbkit.io.rig import Rig
from curbkit.io.sync import FrameSync, SyncedFrame
from curbkit.paths import cache_dir

__all__ = [
    "DriveError",
    "ImageDecodeError",
    "LidarSweep",
    "CameraImage",
    "Frame",
    "Drive",
    "DriveIdentity",
    "read_manifest",
    "drive_key",
]

log = logging.getLogger(__name__)
#: GNSS/INS poses further apart than this (or five of the rig's GNSS periods) are an outage:
#: nothing is interpolated across it
MAX_POSE_GAP_S = 0.5
LIDAR_TIMEOUT_S = 2.0  # frames() stops waiting for a silent lidar after this much image time

IMAGE_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
POSE_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped")


class DriveError(CurbkitError, RuntimeError):
    """A drive that cannot be read as asked; the message names the file, topic or field."""


class ImageDecodeError(DriveError):
    """One camera message that cannot be decoded (corrupt data): ``frames`` goes on without it."""


@dataclass(frozen=True)
class LidarSweep:
    sensor: str
    stamp: float  # header stamp (sweep start), s since t0
    points: np.ndarray  # (N, 3) float32 in the lidar frame, each at its own firing time
    times: np.ndarray  # (N,) float64 per-point time, s since t0
    stamp_ns: int = 0  # header stamp, integer nanoseconds
    intensity: np.ndarray | None = None
    ring: np.ndarray | None = None
    label: np.ndarray | None = None  # ground-truth class per point (built-in drive only)
    dropped_nonfinite: int = 0  # points of the message with a NaN/inf coordinate, left out (no return)

    def __len__(self) -> int:
        return len(self.points)


@dataclass(frozen=True)
class CameraImage:
    sensor: str
    stamp: float  # header stamp, s since t0
    stamp_ns: int
    image: np.ndarray  # (H, W, 3) uint8 RGB
    labels: np.ndarray | None = None  # (H, W) uint8 ground-truth classes, when the drive has them


@dataclass(frozen=True)
class Frame:
    index: int
    stamp: float  # camera trigger time (mean of the image stamps), s since t0
    images: dict[str, CameraImage]
    sweeps: dict[str, LidarSweep] = field(default_factory=dict)  # per lidar, the sweep covering the trigger
    window: tuple[LidarSweep, ...] = ()  # every sweep whose mid-time lies in [stamp - w, stamp + w), when asked for

    def sweeps_in_window(self) -> list[LidarSweep]:
        """The window's sweeps when the frame has one, else the covering sweeps."""
        return list(self.window) if self.window else list(self.sweeps.values())


def _point_times(fields: dict[str, np.ndarray], stamp_ns: int, t0_ns: int, topic: str) -> np.ndarray:
    base = (stamp_ns - t0_ns) / 1e9
    if "t" in fields:  # Ouster-style uint32 nanoseconds since the sweep stamp
        return base + fields["t"].astype(np.float64) * 1e-9
    if "time" in fields:  # Velodyne-style float seconds relative to the sweep stamp
        return base + fields["time"].astype(np.float64)
    if "timestamp" in fields:  # absolute float64 seconds
        return fields["timestamp"].astype(np.float64) - t0_ns * 1e-9
    raise DriveError(
        f"topic {topic}: PointCloud2 has no per-point time field "
        f"(expected one of 't' [ns offset], 'time' [s offset], 'timestamp' [s]); fields: {sorted(fields)}"
    )


MAX_SPEED_MPS = 80.0  # a pose implying more than this from both its neighbours is a jump (dropped)


def _pose_jumps(stamps_ns: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Poses that jump: reached from the previous pose and left to the next one faster than
    ``MAX_SPEED_MPS`` while the two neighbours agree with each other (a lone outlier of the
    GNSS/INS solution, not a gap in it)."""
    n = len(stamps_ns)
    out = np.zeros(n, bool)
    if n < 3:
        return out
    dt = np.diff(stamps_ns) * 1e-9
    v = np.linalg.norm(np.diff(xyz, axis=0), axis=1) / dt
    across = np.linalg.norm(xyz[2:] - xyz[:-2], axis=1) / (dt[1:] + dt[:-1])
    out[1:-1] = (v[:-1] > MAX_SPEED_MPS) & (v[1:] > MAX_SPEED_MPS) & (across <= MAX_SPEED_MPS)
    return out


MAX_SWEEP_PERIODS = 3.0  # a sweep whose points span more than this many lidar periods is not one sweep


def _implausible_duration(sweep: LidarSweep, period_s: float) -> str | None:
    """Why a sweep's per-point times cannot be one sweep's (a span over ``MAX_SWEEP_PERIODS``
    periods, or points more than that before the sweep's stamp: a rig's rate may be a guess), else None."""
    if len(sweep.times) == 0:
        return None
    lo, hi = float(sweep.times.min()), float(sweep.times.max())
    if hi - lo > MAX_SWEEP_PERIODS * period_s:
        return f"its points span {hi - lo:.3f} s, more than {MAX_SWEEP_PERIODS:g} lidar periods ({period_s:.3f} s each)"
    if lo < sweep.stamp - MAX_SWEEP_PERIODS * period_s:  # a stamp at the sweep's end: points a period before it
        return (
            f"points {sweep.stamp - lo:.3f} s before the sweep's stamp (more than {MAX_SWEEP_PERIODS:g} lidar periods)"
        )
    return None


def read_manifest(path: str | Path) -> dict:
    """A drive directory's ``drive.yaml``, checked (what :meth:`Drive.open` reads first; no bag opened)."""
    path = Path(path)
    manifest_path = path / "drive.yaml"
    if not manifest_path.is_file():
        partial = path.with_name(path.name + ".partial")
        hint = f" ({partial} exists: generation was interrupted; re-run it)" if partial.exists() else ""
        raise DriveError(f"{path}: not a drive directory: {manifest_path.name} is missing{hint}")
    manifest = read_yaml(manifest_path, DriveError, "drive manifest")
    if not isinstance(manifest, dict):
        raise DriveError(f"{manifest_path}: expected a mapping of fields, got {type(manifest).__name__}")
    for key in ("t0_ns", "local_origin_utm"):
        if key not in manifest:
            raise DriveError(f"{manifest_path}: missing field '{key}'")
    return manifest


@dataclass(frozen=True)
class DriveIdentity:
    """What a stage's key reads of a drive (:func:`curbkit.stages.association.association_key`): its
    bag and its manifest, without opening the bag (a :class:`Drive` has both too)."""

    bag_path: Path
    manifest: dict

    @classmethod
    def of(cls, path: str | Path) -> DriveIdentity:
        manifest = read_manifest(path)
        return cls(Path(path) / manifest.get("bag", "bag"), manifest)


def drive_key(drive: Drive | DriveIdentity) -> str:
    """What a stage's cache key reads of a drive: its bag's path and the config it was generated with."""
    return json.dumps([str(drive.bag_path.resolve()), drive.manifest.get("config")], sort_keys=True, default=str)


def _pose_cache(bag: Path, topic: str, base_frame: str) -> Path:
    """Where the odometry of ``topic`` in ``bag`` is kept (:func:`curbkit.paths.cache_dir`), named by
    the bag's path, its files' names, sizes and modification times, the topic and the base frame:
    a bag written again is another file."""
    files = sorted(bag.iterdir()) if bag.is_dir() else [bag]
    ident = [str(bag.resolve()), topic, base_frame, POSE_CACHE_VERSION]
    ident += [(f.name, f.stat().st_size, f.stat().st_mtime_ns) for f in files if f.is_file()]
    digest = hashlib.sha256(json.dumps(ident).encode()).hexdigest()[:20]
    return cache_dir() / "poses" / f"{digest}.npz"


#: bumped when what the pose cache holds changes
POSE_CACHE_VERSION = 1


class Drive:
    """A recording: its rig, GNSS/INS poses, HD-map curbs (optional) and sensor messages."""

    def __init__(
        self,
        bag: str | Path,
        rig: str | Path | Rig,
        hdmap: str | Path | None = None,
        labels_dir: str | Path | None = None,
        t0_ns: int | None = None,
        local_origin_utm: np.ndarray | None = None,
        manifest: dict | None = None,
        poses: tuple[np.ndarray, np.ndarray] | None = None,
    ):
        self.bag_path = Path(bag)
        self._given_poses = poses  # (stamps ns, T_utm_base): converted from NavSatFix + IMU at import
        # messages left out of frames or reordered, with the reason: undecodable images, stamps out of
        # order or repeated (curbkit.io.sync), sweeps whose point times are implausible
        self.skipped: list[dict] = []
        self.rig = rig if isinstance(rig, Rig) else Rig.load(rig)
        self.labels_dir = Path(labels_dir) if labels_dir else None
        self.manifest = manifest or {}
        self.curbs: list[CurbLine] = []
        self.epsg: int | None = self.manifest.get("epsg")
        if hdmap is not None:
            self.curbs, epsg = read_curbs_geojson(hdmap)
            if self.epsg is not None and epsg is not None and epsg != self.epsg:  # never overridden by the map
                raise DriveError(
                    f"{hdmap}: field 'crs': the map is in EPSG:{epsg} but the drive (drive.yaml 'epsg') is in "
                    f"EPSG:{self.epsg}; reproject the map, or give it to run as --map (which reprojects)"
                )
            self.epsg = self.epsg if self.epsg is not None else epsg
        try:
            self._reader = BagReader(self.bag_path)
        except BagError as e:
            raise DriveError(str(e)) from None
        expected = {c.topic: IMAGE_TYPES for c in self.rig.cameras.values()}
        expected.update({lid.topic: CLOUD_TYPE for lid in self.rig.lidars.values()})
        if poses is None:
            expected[self.rig.gnss.topic] = POSE_TYPES
        try:
            self._reader.require(expected)
        except BagError as e:
            raise DriveError(f"{e} (topics come from the rig's 'rostopic' fields)") from None
        self._topic_sensor = {s.topic: name for name, s in {**self.rig.cameras, **self.rig.lidars}.items()}
        self.poses, self.t0_ns = self._load_poses(t0_ns)
        self.local_origin_utm = (
            np.asarray(local_origin_utm, dtype=np.float64)
            if local_origin_utm is not None
            else np.round(self.poses.T_world_base[0, :3, 3], -2) * [1, 1, 0]
        )

    @classmethod
    def open(cls, path: str | Path) -> Drive:
        """Open a drive directory in the built-in layout (see ``data/README.md``)."""
        path = Path(path)
        manifest = read_manifest(path)
        hdmap = path / "hdmap_curbs.geojson"  # optional: a recording without a map is mapped, not scored
        poses = None
        if "poses" in manifest:  # an imported recording whose poses were converted (curbkit.io.recording)
            poses_path = path / manifest["poses"]
            try:
                with np.load(poses_path) as z:
                    poses = (z["stamps_ns"].astype(np.int64), z["T_utm_base"].astype(np.float64))
            except (OSError, KeyError, ValueError) as e:
                raise DriveError(f"{poses_path}: field 'poses' of drive.yaml: cannot read the poses: {e}") from None
        return cls(
            bag=path / manifest.get("bag", "bag"),  # an imported recording names its bag where it lies
            rig=path / "rig.yaml",
            hdmap=hdmap if hdmap.is_file() else None,
            labels_dir=path / "labels",
            t0_ns=int(manifest["t0_ns"]),
            local_origin_utm=manifest["local_origin_utm"],
            manifest=manifest,
            poses=poses,
        )

    # ------------------------------------------------------------------ poses
    def _odometry(self, topic: str) -> tuple[list[int], list[np.ndarray]]:
        """The odometry messages' stamps and poses, from :func:`_pose_cache` when it holds this bag's
        (reading them decompresses the whole bag: 8 s of the default drive, in every process that
        opens it)."""
        cache = _pose_cache(self.bag_path, topic, self.rig.base_frame)
        try:
            with np.load(cache) as z:
                return list(z["stamps_ns"]), list(z["T"])
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):  # none yet, or damaged: read again
            pass
        stamps, Ts = self._read_odometry(topic)
        if stamps:
            try:
                with atomic_path(cache, ".npz") as tmp:
                    np.savez(tmp, stamps_ns=np.asarray(stamps, np.int64), T=np.asarray(Ts, np.float64))
            except OSError as e:  # a read-only cache: the poses are read from the bag each time
                log.warning("the poses of %s are not cached: %s", self.bag_path, e)
        return stamps, Ts

    def _read_odometry(self, topic: str) -> tuple[list[int], list[np.ndarray]]:
        stamps, Ts = [], []
        for _, _, msg in self._reader.messages([topic]):
            child = getattr(msg, "child_frame_id", None)
            if child is not None and child not in ("", self.rig.base_frame):
                raise DriveError(
                    f"{self.bag_path}: topic {topic}: child_frame_id is {child!r}, expected the rig's "
                    f"base frame {self.rig.base_frame!r}"
                )
            stamp, T = pose_from_odometry(msg)
            stamps.append(stamp)
            Ts.append(T)
        return stamps, Ts

    def _load_poses(self, t0_ns: int | None) -> tuple[PoseStream, int]:
        if self._given_poses is not None:
            (stamps, Ts), topic = self._given_poses, "the converted poses"
        else:
            topic = self.rig.gnss.topic
            stamps, Ts = self._odometry(topic)
        if len(stamps) < 2:
            raise DriveError(f"{self.bag_path}: topic {topic}: needs at least 2 poses, found {len(stamps)}")
        stamps = np.asarray(stamps, dtype=np.int64)
        order = np.argsort(stamps, kind="stable")
        stamps, Ts = stamps[order], np.asarray(Ts)[order]
        keep = np.concatenate([[True], np.diff(stamps) > 0])
        jumps = _pose_jumps(stamps[keep], Ts[keep, :3, 3])
        self.pose_checks = {
            "poses": len(stamps),
            "out_of_order": int((np.diff(order) < 0).sum()),  # sorted by stamp
            "duplicates_dropped": int((~keep).sum()),
            "jumps_dropped": int(jumps.sum()),
        }
        if any(v for k, v in self.pose_checks.items() if k != "poses"):
            log.warning("%s: poses %s", topic, self.pose_checks)
        stamps, Ts = stamps[keep][~jumps], Ts[keep][~jumps]
        t0 = int(stamps[0]) if t0_ns is None else int(t0_ns)
        gap = max(MAX_POSE_GAP_S, 5.0 / self.rig.gnss.rate_hz)  # five missed messages, at least 0.5 s
        return PoseStream((stamps - t0) * 1e-9, Ts, max_gap_s=gap), t0

    def time(self, stamp_ns: int) -> float:
        return (int(stamp_ns) - self.t0_ns) / 1e9

    # ------------------------------------------------------------------ messages
    def _sweep(self, topic: str, msg) -> LidarSweep:
        name = self._topic_sensor[topic]
        try:
            f = pointcloud2_arrays(msg)
        except ValueError as e:
            raise DriveError(f"{self.bag_path}: topic {topic}: {e}") from None
        missing = [k for k in ("x", "y", "z") if k not in f]
        if missing:
            raise DriveError(f"{self.bag_path}: topic {topic}: PointCloud2 lacks field(s) {missing}")
        stamp_ns = header_stamp_ns(msg)
        pts = np.column_stack([f["x"], f["y"], f["z"]]).astype(np.float32)
        ok = np.isfinite(pts).all(1)
        sel = (lambda a: a[ok]) if not ok.all() else (lambda a: a)
        times = _point_times(f, stamp_ns, self.t0_ns, topic)
        return LidarSweep(
            name,
            self.time(stamp_ns),
            sel(pts),
            sel(times),
            stamp_ns=stamp_ns,
            intensity=sel(f["intensity"]) if "intensity" in f else None,
            ring=sel(f["ring"]) if "ring" in f else None,
            label=sel(f["label"]) if "label" in f else None,
            dropped_nonfinite=int((~ok).sum()),
        )

    def _image(self, topic: str, msg, with_labels: bool) -> CameraImage:
        name = self._topic_sensor[topic]
        try:
            img = image_from_msg(msg)
        except ValueError as e:
            raise ImageDecodeError(f"{self.bag_path}: topic {topic}: {e}") from None
        model = self.rig.cameras[name].model
        if img.shape[:2] != (model.height, model.width):
            raise DriveError(
                f"{self.bag_path}: topic {topic}: image is {img.shape[1]}x{img.shape[0]} but the rig's "
                f"camera '{name}' field 'resolution' says {model.width}x{model.height}"
            )
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        stamp_ns = header_stamp_ns(msg)
        labels = None
        if with_labels and self.labels_dir is not None:
            p = self.labels_dir / name / f"{stamp_ns}.png"
            if p.is_file():
                labels = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
                if labels is None or labels.shape != img.shape[:2]:
                    raise DriveError(
                        f"{p}: label image unreadable or of shape "
                        f"{None if labels is None else labels.shape}, expected {img.shape[:2]}"
                    )
        return CameraImage(name, self.time(stamp_ns), stamp_ns, img, labels)

    def sweeps(self, sensor: str | None = None) -> Iterator[LidarSweep]:
        topics = [lid.topic for n, lid in self.rig.lidars.items() if sensor in (None, n)]
        if not topics:
            raise DriveError(f"rig has no lidar {sensor!r}; lidars: {sorted(self.rig.lidars)}")
        for topic, _, msg in self._reader.messages(topics):
            yield self._sweep(topic, msg)

    def images(
        self, camera: str | None = None, with_labels: bool = True, every: int = 1, skip_undecodable: bool = False
    ) -> Iterator[CameraImage]:
        """The images of ``camera`` (None: every camera's, in bag order), every ``every``-th message
        decoded; with ``skip_undecodable`` an image that does not decode is logged and skipped (as
        :meth:`frames` does) instead of raising :class:`ImageDecodeError`."""
        topics = [c.topic for n, c in self.rig.cameras.items() if camera in (None, n)]
        if not topics:
            raise DriveError(f"rig has no camera {camera!r}; cameras: {sorted(self.rig.cameras)}")
        for k, (topic, _, msg) in enumerate(self._reader.messages(topics)):
            if k % every:
                continue
            try:
                yield self._image(topic, msg, with_labels)
            except ImageDecodeError as e:
                if not skip_undecodable:
                    raise
                log.warning("%s; image skipped", e)

    def count(self, sensor: str) -> int:
        return self._reader.count(self.rig.sensor(sensor).topic)

    def __len__(self) -> int:
        """Number of frames: triggers of the first camera (a rig without cameras: sweeps of the first lidar)."""
        return self.count(next(iter(self.rig.cameras or self.rig.lidars)))

    @property
    def frame_period_s(self) -> float:
        """Time between frames: the first camera's period (no cameras: the first lidar's)."""
        if self.rig.cameras:
            return 1.0 / next(iter(self.rig.cameras.values())).rate_hz
        return next(iter(self.rig.lidars.values())).period

    def frames(
        self,
        start: int = 0,
        stop: int | None = None,
        step: int = 1,
        with_labels: bool = True,
        group_tol_s: float = 0.02,
        sweep_window_s: float = 0.0,
    ) -> Iterator[Frame]:
        """Time-ordered frames ``start:stop:step`` in one pass over the bag.

        A frame closes when every camera has delivered its image or a later trigger has begun
        (a dropped image gives a frame without that camera, with a warning), and once every
        lidar has a sweep starting after the frame's window.  With ``sweep_window_s > 0`` each
        frame also carries (``Frame.window``) every sweep whose mid-time lies in
        ``[stamp - w, stamp + w)``, decided in integer nanoseconds; ``w`` = half the camera
        period uses every sweep exactly once, for the frame nearest in time.  The rules are
        those of :class:`curbkit.io.sync.FrameSync`; only the frames asked for are decoded.
        """
        sync = FrameSync(
            list(self.rig.cameras),
            self._periods_ns(),
            group_tol_ns=int(round(group_tol_s * 1e9)),
            window_ns=int(round(sweep_window_s * 1e9)),
            timeout_ns=int(LIDAR_TIMEOUT_S * 1e9),
            start=start,
            stop=stop,
            step=step,
        )
        topics = [c.topic for c in self.rig.cameras.values()] + [lidar.topic for lidar in self.rig.lidars.values()]
        for topic, _, msg in self._reader.messages(topics):
            event = self._event(sync, topic, msg, with_labels)
            if event is not None:
                sync.push(*event)
            self._take_events(sync)
            for out in sync.drain():
                yield self._frame(out)
            if sync.finished:
                return
        sync.finish()
        for out in sync.drain():
            yield self._frame(out)

    def _take_events(self, sync: FrameSync) -> None:
        """The synchronizer's dropped and reordered messages into :attr:`skipped`, logged."""
        for e in sync.events:
            self.skipped.append(e)
            log.warning("frame %d: %s %s at %d ns: %s", e["frame"], e["sensor"], e["kind"], e["stamp_ns"], e["reason"])
        sync.events.clear()

    def _periods_ns(self) -> dict[str, int]:
        return {n: int(round(lidar.period * 1e9)) for n, lidar in self.rig.lidars.items()}

    def _event(self, sync: FrameSync, topic: str, msg, with_labels: bool) -> tuple[str, int, object] | None:
        """``(sensor, stamp_ns, payload)`` of one message; images decoded only for a wanted frame;
        None for a sweep whose point times are implausible (recorded in :attr:`skipped`)."""
        name = self._topic_sensor[topic]
        if name in self.rig.lidars:
            sweep = self._sweep(topic, msg)
            why = _implausible_duration(sweep, self.rig.lidars[name].period)
            if why:
                self.skipped.append(
                    {"frame": sync.frame_of(name, sweep.stamp_ns), "sensor": name, "stamp_ns": sweep.stamp_ns}
                    | {"kind": "sweep dropped", "reason": why}
                )
                log.warning("%s sweep at %d ns dropped: %s", name, sweep.stamp_ns, why)
                return None
            return name, sweep.stamp_ns, sweep
        ns = header_stamp_ns(msg)
        index = sync.frame_of(name, ns)
        if not sync.wants(index):
            return name, ns, None  # a placeholder: the stamp is all the synchronizer needs
        try:
            return name, ns, self._image(topic, msg, with_labels)
        except ImageDecodeError as e:  # skipped and counted; the frame goes on without it
            self.skipped.append(
                {"frame": index, "sensor": name, "stamp_ns": ns, "kind": "image skipped", "reason": str(e)}
            )
            log.warning("frame %d: %s; image skipped", index, e)
            return name, ns, None

    def _frame(self, out: SyncedFrame) -> Frame:
        """The ``Frame`` of a closed synchronizer frame, logging what it lacks."""
        t = self.time(out.stamp_ns)
        if out.missing:
            log.warning("frame %d at %.3f s has no image from %s", out.index, t, list(out.missing))
        for n in out.nearest:
            period_ns = self._periods_ns()[n]
            log.warning(
                "frame %d: no %s sweep spans the trigger; using the nearest (%.3f s away)",
                out.index,
                n,
                abs(out.sweeps[n].stamp + period_ns * 5e-10 - t),
            )
        return Frame(out.index, t, out.images, out.sweeps, out.window)

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> Drive:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
