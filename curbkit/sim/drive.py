"""The generation stage: a built-in drive on disk, in the format real recordings come in.

``generate_drive(cfg, out_dir)`` writes::

    out_dir/
      drive.yaml            manifest: resolved config, UTM zone and local origin, counts (written last)
      rig.yaml              the NOMINAL calibration (what a user would have)
      hdmap_curbs.geojson   ground-truth curbs, UTM, LineString with z, 0.5 m sampling
      bag/                  ROS 2 bag (MCAP): PointCloud2 per lidar, CompressedImage per camera,
                            nav_msgs/Odometry (GNSS/INS, UTM), /tf_static
      labels/<camera>/<stamp_ns>.png   ground-truth label images, named by the image's header stamp
      ground_truth/trajectory.npz      true T_utm_base at 100 Hz (times in s since t0, float64)

The directory is built under ``<out_dir>.partial`` and renamed when complete, so an
interrupted run leaves no half drive behind; re-running with the same config skips.
"""

from __future__ import annotations

import heapq
import logging
import os
import shutil
import time
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from functools import partial
from pathlib import Path

import cv2
import numpy as np
import yaml
from pyproj import Transformer
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from curbkit.config import ConfigError, apply_overrides, to_dict
from curbkit.geometry.transforms import make_T
from curbkit.io.bag import BagWriter, compressed_image_msg, odometry_msg, pointcloud2_msg, tf_static_msg
from curbkit.io.hdmap import CurbLine, utm_epsg, write_curbs_geojson
from curbkit.io.rig import default_rig, perturb_extrinsics
from curbkit.sim.config import DriveConfig
from curbkit.sim.sensors import FisheyeRenderer, LidarSimulator, gnss_measurements, make_scene, make_trajectory
from curbkit.sim.style import appearance
from curbkit.sim.world import CurbSegment, World, build_world

__all__ = ["generate_drive", "drive_world", "hdmap_lines", "DRIVE_FORMAT_VERSION", "T0_NS", "utm_origin"]

log = logging.getLogger(__name__)

DRIVE_FORMAT_VERSION = 2  # bump when the generator's output changes for the same config
T0_NS = 1_780_000_000 * 10**9  # 2026-05-28T20:26:40Z: sensor time of t = 0 in every built-in drive
IMAGE_LATENCY_S = 0.03  # camera driver latency between exposure and bag log time


def utm_origin(cfg: DriveConfig) -> np.ndarray:
    """UTM (E, N, 0) of the route start, rounded to the metre: the local frame's origin."""
    tr = Transformer.from_crs("EPSG:4326", f"EPSG:{utm_epsg(cfg.utm_zone)}", always_xy=True)
    e, n = tr.transform(cfg.origin_lat_lon[1], cfg.origin_lat_lon[0])
    return np.array([round(e), round(n), 0.0])


def _stamp(t: float) -> int:
    return T0_NS + int(round(t * 1e9))


def _twist(T: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame linear and angular velocity by finite differences."""
    v_w = np.gradient(T[:, :3, 3], times, axis=0)
    v_b = np.einsum("nji,nj->ni", T[:, :3, :3], v_w)
    dR = np.einsum("nji,njk->nik", T[:-1, :3, :3], T[1:, :3, :3])
    w = Rotation.from_matrix(dR).as_rotvec() / np.diff(times)[:, None]
    return v_b, np.vstack([w, w[-1:]])


def generate_drive(
    cfg: DriveConfig, out_dir: str | Path, overwrite: bool = False, progress: bool = True, world: World | None = None
) -> Path:
    """Write the drive of ``cfg`` to ``out_dir`` (see the module docstring); ``world``: the world
    ``cfg`` builds, when the caller has built it already (a city's drives share one)."""
    out = Path(out_dir)
    if _drive_is_current(out, cfg, overwrite):
        return out
    work = out.with_name(out.name + ".partial")
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    t_wall = time.time()

    rng_world, rng_err, rng_gnss, rng_lidar, rng_cam = _rngs(cfg)
    world = world if world is not None else build_world(cfg.route, rng_world)
    nominal = default_rig(
        cfg.sensors.lidar_columns, cfg.sensors.camera_rate_hz, cfg.sensors.lidar_model, cfg.sensors.camera_model
    )
    true_rig = perturb_extrinsics(nominal, cfg.errors.extrinsic_rot_deg, cfg.errors.extrinsic_trans_m, rng_err)
    try:
        truth = make_trajectory(world, cfg.sensors, rate_hz=nominal.gnss.rate_hz, drive_pass=cfg.drive_pass)
    except ValueError as e:
        raise ConfigError(f"field 'drive_pass': {e}") from None
    T_gnss_local = gnss_measurements(truth, cfg.errors, rng_gnss)

    origin = utm_origin(cfg)
    T_utm_local = make_T(t=origin)
    epsg = utm_epsg(cfg.utm_zone)

    _write_ground_truth(work, world, truth, nominal, origin, T_utm_local, epsg)
    counts = _write_bag(
        cfg, world, truth, T_gnss_local, T_utm_local, nominal, true_rig, work, rng_lidar, rng_cam, progress
    )

    manifest = _manifest(cfg, world, truth, true_rig, origin, epsg, counts, t_wall)
    (work / "drive.yaml").write_text(yaml.safe_dump(manifest, sort_keys=False))
    if out.exists():
        shutil.rmtree(out)
    work.rename(out)
    log.info("wrote drive %s in %.1f s", out, time.time() - t_wall)
    return out


def _rngs(cfg: DriveConfig) -> list[np.random.Generator]:
    """World, extrinsic errors, GNSS, lidar and camera generators.  The world comes from the seed
    alone; the others from the seed and ``drive_pass.realisation`` (0: the seed's own, as before)."""
    seeds = np.random.SeedSequence(cfg.seed).spawn(5)
    if cfg.drive_pass.realisation:
        seeds = seeds[:1] + np.random.SeedSequence([cfg.seed, cfg.drive_pass.realisation]).spawn(4)
    return [np.random.default_rng(s) for s in seeds]


def drive_world(cfg: DriveConfig) -> World:
    """The world ``cfg`` builds (from its seed alone: a city's drives share one)."""
    return build_world(cfg.route, _rngs(cfg)[0])


def _recorded_config(recorded) -> dict | None:
    """A drive's recorded config with the fields it predates at their defaults (a field added later
    defaults to what older drives did, so they stay current); None when it does not parse."""
    try:
        return to_dict(apply_overrides(DriveConfig(), recorded)) if isinstance(recorded, dict) else None
    except ConfigError:
        return None


def _drive_is_current(out: Path, cfg: DriveConfig, overwrite: bool) -> bool:
    """Whether ``out`` already holds this drive at this format version; raise if it may not be replaced."""
    manifest_path = out / "drive.yaml"
    if out.exists():
        if manifest_path.exists() and not overwrite:
            manifest = yaml.safe_load(manifest_path.read_text())
            if _recorded_config(manifest.get("config")) != to_dict(cfg):
                raise FileExistsError(
                    f"{out}: a drive generated with a different config is there; "
                    "pass overwrite=True (--overwrite) to replace it"
                )
            if manifest.get("format_version") == DRIVE_FORMAT_VERSION:
                log.info("drive %s already generated with this config; skipping", out)
                return True
            log.warning(
                "drive %s was made by generator version %s; regenerating with version %s",
                out,
                manifest.get("format_version"),
                DRIVE_FORMAT_VERSION,
            )
            overwrite = True
        if not overwrite and any(out.iterdir()):
            raise FileExistsError(f"{out}: exists and is not a complete drive; pass overwrite=True to replace it")
    return False


def hdmap_lines(curbs: list[CurbSegment], origin: np.ndarray) -> list[CurbLine]:
    """The HD map's curbs of a world (local frame) in UTM, with their properties."""
    return [
        CurbLine(
            c.id, c.points + origin, {"kind": c.kind, "height_m": c.height, "lowered": c.lowered, "closed": c.closed}
        )
        for c in curbs
    ]


def _write_ground_truth(
    work: Path, world: World, truth, nominal, origin: np.ndarray, T_utm_local: np.ndarray, epsg: int
) -> None:
    """Write the nominal rig, the HD-map curbs (UTM) and the true trajectory into ``work``."""
    nominal.save(work / "rig.yaml")
    write_curbs_geojson(work / "hdmap_curbs.geojson", hdmap_lines(world.curbs, origin), epsg)
    (work / "ground_truth").mkdir()
    np.savez_compressed(
        work / "ground_truth" / "trajectory.npz",
        times=truth.times,
        T_utm_base=T_utm_local @ truth.T_world_base,
        t0_ns=T0_NS,
    )


def _manifest(
    cfg: DriveConfig,
    world: World,
    truth,
    true_rig,
    origin: np.ndarray,
    epsg: int,
    counts: dict[str, int],
    t_wall: float,
) -> dict:
    """The ``drive.yaml`` manifest: format, config, UTM frame, counts and the true extrinsics."""
    return {
        "format_version": DRIVE_FORMAT_VERSION,
        "generator": "curbkit built-in drive",
        "preset": cfg.preset,
        "seed": cfg.seed,
        "utm_zone": cfg.utm_zone,
        "epsg": epsg,
        "local_origin_utm": origin.tolist(),
        "t0_ns": T0_NS,
        "duration_s": round(float(truth.end), 3),
        "route_length_m": round(float(np.linalg.norm(np.diff(truth.T_world_base[:, :2, 3], axis=0), axis=1).sum()), 1),
        "intersections": len(world.plan.intersections),
        "islands": sum(c.kind == "island" for c in world.curbs),
        "curb_segments": len(world.curbs),
        "parked_cars": world.parked_cars,
        "mesh_triangles": int(len(world.faces)),
        "messages": counts,
        "appearance": appearance(cfg.render.style, cfg.render.style_seed).to_dict(),
        "true_extrinsics": {
            name: np.round(s.T_base_sensor, 9).tolist() for name, s in {**true_rig.cameras, **true_rig.lidars}.items()
        },
        "generation_seconds": round(time.time() - t_wall, 1),
        "config": to_dict(cfg),
    }


def _write_bag(
    cfg: DriveConfig,
    world: World,
    truth,
    T_gnss_local,
    T_utm_local,
    nominal,
    true_rig,
    work: Path,
    rng_lidar,
    rng_cam,
    progress: bool,
) -> dict[str, int]:
    scene = make_scene(world)
    lidars = {n: LidarSimulator(scene, world.face_class, lid, true_rig.vehicle) for n, lid in true_rig.lidars.items()}
    look = appearance(cfg.render.style, cfg.render.style_seed)
    cams = {
        n: FisheyeRenderer(scene, world, c, true_rig.vehicle, cfg.render, look) for n, c in true_rig.cameras.items()
    }
    for n in cams:
        (work / "labels" / n).mkdir(parents=True)

    events = _sensor_events(truth, nominal)
    end = truth.end
    T_utm_gnss = T_utm_local @ T_gnss_local
    quats = Rotation.from_matrix(T_utm_gnss[:, :3, :3]).as_quat()  # x, y, z, w, all poses at once
    v_b, w_b = _twist(truth.T_world_base, truth.times)
    cov = _pose_covariance(cfg.errors)
    counts = {"poses": 0, **{n: 0 for n in lidars}, **{n: 0 for n in cams}}
    gnss = nominal.gnss
    bar = tqdm(
        total=round(end, 1),
        unit="s",
        desc=f"drive {cfg.preset} seed {cfg.seed}",
        disable=not progress,
        bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s sim [{elapsed}<{remaining}]",
    )
    shown = 0.0
    order = sorted(events)  # the order the loop takes them in
    with (
        threadpool_limits(1, user_api="blas"),  # one BLAS thread per caller: concurrent callers of a threaded one wait
        ThreadPoolExecutor(max_workers=max(1, min(len(cams), os.cpu_count() or 1))) as cam_pool,
        ThreadPoolExecutor(max_workers=1) as lidar_pool,  # one thread: the sweeps draw from rng_lidar in order
        ThreadPoolExecutor(max_workers=1) as draw_pool,  # one thread: the frames' draws from rng_cam in order
        BagWriter(work / "bag", compression="zstd") as writer,
        _Writes(writer) as bag,  # the bag's encoding, compression and checksums on a thread of its own
    ):
        captures = (payload for _, _, kind, payload in order if kind == "cameras")
        draws = _FrameDraws(draw_pool, rng_cam, cams)
        frames = _Ahead(cam_pool, _camera_tasks(cams, cfg, truth, work, captures, draws), ahead=2)
        sweeps = _Ahead(
            lidar_pool,
            (
                ((kind, t), [partial(_sweep_msg, lidars[kind], truth, t, rng_lidar, kind)])
                for _, _, kind, t in order
                if kind in lidars
            ),
            ahead=4,
        )
        bag.write(
            "/tf_static",
            T0_NS,
            tf_static_msg(
                [
                    (nominal.base_frame, name, s.T_base_sensor)
                    for name, s in {**nominal.cameras, **nominal.lidars, gnss.name: gnss}.items()
                ],
                stamp_ns=T0_NS,
            ),
        )
        while events:
            t_log, _, kind, payload = heapq.heappop(events)
            if kind == "pose":
                i = payload
                bag.write(
                    gnss.topic,
                    _stamp(t_log),
                    odometry_msg(
                        _stamp(truth.times[i]),
                        "utm",
                        nominal.base_frame,
                        T_utm_gnss[i],
                        twist_linear=v_b[i],
                        twist_angular=w_b[i],
                        pose_cov=cov,
                        quat=quats[i],
                    ),
                )
                counts["poses"] += 1
            elif kind == "cameras":
                for name, msg in zip(cams, frames.take(payload)):
                    bag.write(nominal.cameras[name].topic, _stamp(t_log), msg)
                    counts[name] += 1
            else:
                (msg,) = sweeps.take((kind, payload))
                bag.write(nominal.lidars[kind].topic, _stamp(t_log), msg)
                counts[kind] += 1
            if t_log - shown >= 0.5:
                bar.update(round(t_log - shown, 1))
                shown = round(t_log, 1)
    bar.update(max(0.0, round(end - shown, 1)))
    bar.close()
    return counts


def _sensor_events(truth, nominal) -> list[tuple[float, int, str, object]]:
    """The heap of events in log-time order: ``(log_time, priority, kind, payload)``."""
    events: list[tuple[float, int, str, object]] = []
    end = truth.end
    for i, t in enumerate(truth.times):
        events.append((t, 0, "pose", i))
    for k, (name, lid) in enumerate(nominal.lidars.items()):
        period = lid.period
        phase = 0.5 * period * k  # the lidars are phase-locked half a turn apart
        t = phase
        while t + period <= end:
            events.append((t + period, 1, name, t))
            t += period
    rate = nominal.cameras[next(iter(nominal.cameras))].rate_hz
    t = 0.5 / rate
    while t + IMAGE_LATENCY_S < end - 0.2:
        events.append((t + IMAGE_LATENCY_S, 2, "cameras", t))
        t += 1.0 / rate
    heapq.heapify(events)
    return events


def _pose_covariance(g) -> np.ndarray:
    """The 6x6 pose covariance the odometry messages report, from the GNSS error config ``g``."""
    return np.diag(
        [
            g.gnss_pos_std_m**2,
            g.gnss_pos_std_m**2,
            (1.5 * g.gnss_pos_std_m) ** 2,
            np.radians(0.5 * g.gnss_rot_std_deg) ** 2,
            np.radians(0.5 * g.gnss_rot_std_deg) ** 2,
            np.radians(g.gnss_rot_std_deg) ** 2,
        ]
    )


class _FrameDraws:
    """The camera frames' random draws, in capture order, on a pool of one thread: per frame its
    exposure step and its cameras' sensor noise (a frame's only draws from ``rng``), each frame's
    submitted as its tasks are made, so the stream is drawn in the order of a serial loop and the
    images are those of one, bit for bit, whichever thread renders them (numpy's generator releases
    the GIL while it fills the noise arrays: the draws overlap the loop's other work)."""

    def __init__(self, pool: ThreadPoolExecutor, rng: np.random.Generator, cams: dict) -> None:
        self.pool, self.rng, self.cams = pool, rng, cams
        self.log_exposure = 0.0

    def _draw(self) -> tuple[float, dict]:
        self.log_exposure = 0.8 * self.log_exposure + 0.08 * self.rng.standard_normal()
        exposure = float(np.exp(self.log_exposure)) * 1.05
        return exposure, {n: r.sensor_noise(self.rng) for n, r in self.cams.items()}

    def next(self) -> Future:
        """The next frame's ``(exposure, {camera: noise})``, as a future."""
        return self.pool.submit(self._draw)


def _camera_frame(renderer: FisheyeRenderer, T_wb, draws: Future, stamp: int, name: str, label_png: Path):
    """One camera's frame (a worker thread's task): rendered with its frame's draws, its label PNG
    written, its JPEG message."""
    exposure, noise = draws.result()
    rgb, labels = renderer.render(T_wb, None, exposure=exposure, noise=noise[name])
    cv2.imwrite(str(label_png), labels, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    return compressed_image_msg(stamp, name, rgb, fmt="jpeg", quality=renderer.jpeg_quality)


def _camera_tasks(
    cams: dict, cfg: DriveConfig, truth, work: Path, captures, draws: _FrameDraws
) -> Iterator[tuple[float, list]]:
    """Per capture time, one task per camera, with that frame's draws (:class:`_FrameDraws`)."""
    for t_cap in captures:
        stamp = _stamp(t_cap + cfg.errors.camera_time_offset_s)
        T_wb = truth.at(t_cap)
        frame = draws.next()
        yield (
            t_cap,
            [
                partial(_camera_frame, r, T_wb, frame, stamp, n, work / "labels" / n / f"{stamp}.png")
                for n, r in cams.items()
            ],
        )


class _Writes:
    """``write(topic, time, msg)`` of a :class:`BagWriter` on a thread of its own, in call order;
    at most ``ahead`` writes wait, and the first failure is raised by the next call or on exit."""

    def __init__(self, writer: BagWriter, ahead: int = 64) -> None:
        self.writer, self.ahead = writer, ahead
        self.pool = ThreadPoolExecutor(max_workers=1)
        self.queue: deque = deque()

    def write(self, topic: str, log_time_ns: int, msg) -> None:
        self.queue.append(self.pool.submit(self.writer.write, topic, log_time_ns, msg))
        while self.queue and (self.queue[0].done() or len(self.queue) > self.ahead):
            self.queue.popleft().result()

    def __enter__(self) -> _Writes:
        return self

    def __exit__(self, *exc) -> None:
        try:
            while self.queue:
                self.queue.popleft().result()
        finally:
            self.pool.__exit__(None, None, None)  # its own exit: waits for its thread


def _sweep_msg(lidar: LidarSimulator, truth, t_start: float, rng, name: str):
    """One lidar revolution from ``t_start`` as its ``PointCloud2`` message."""
    return pointcloud2_msg(_stamp(t_start), name, lidar.sweep(truth, t_start, rng))


class _Ahead:
    """Tasks run in worker threads, at most ``ahead`` steps ahead of a loop that takes their
    results in order.  ``tasks`` yields ``(key, [callable, ...])`` and is advanced only by the loop's
    thread, so whatever it draws from a random stream is drawn in order; a pool of one thread also
    runs its tasks in order (the lidars' sweeps, which draw as they run).  numpy's array loops, the
    numba kernels, OpenCV's encoders and zstd release the GIL, so the cameras' shading, the lidars
    and the bag's encoding overlap (open3d's casts, each multithreaded itself, take turns)."""

    def __init__(self, pool: ThreadPoolExecutor, tasks, ahead: int) -> None:
        self.pool, self.tasks = pool, iter(tasks)
        self.queue: deque = deque()
        for _ in range(ahead):
            self._submit()

    def _submit(self) -> None:
        step = next(self.tasks, None)
        if step is not None:
            key, jobs = step
            self.queue.append((key, [self.pool.submit(j) for j in jobs]))

    def take(self, key) -> list:
        """The results of step ``key`` (waiting for them), the next step submitted."""
        if not self.queue or self.queue[0][0] != key:
            raise RuntimeError(f"generator step {key} taken out of order")
        _, futures = self.queue.popleft()
        self._submit()
        return [f.result() for f in futures]
