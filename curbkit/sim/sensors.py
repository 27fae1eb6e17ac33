"""Simulated sensors over a :class:`~curbkit.sim.world.World`: motion, GNSS/INS, lidars, fisheyes.

All poses here are *true* poses in the local frame ``L`` (UTM minus the drive's origin,
float64).  The ray caster is open3d's ``RaycastingScene`` (Embree) in float32, which is
why the local frame exists: float32 UTM northings would be off by decimetres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

from curbkit.classes import CLASS_ID, NUM_CLASSES
from curbkit.geometry.transforms import PoseStream, make_T
from curbkit.io.rig import CameraSensor, LidarSensor, Vehicle
from curbkit.sim.config import ErrorConfig, PassConfig, RenderConfig, SensorConfig
from curbkit.sim.style import DEFAULT_LOOK, Appearance
from curbkit.sim.world import World

if TYPE_CHECKING:
    import open3d as o3d

__all__ = ["make_scene", "make_trajectory", "gnss_measurements", "LidarSimulator", "FisheyeRenderer"]

SKY = CLASS_ID["sky"]
EGO = CLASS_ID["ego_vehicle"]
UNLABELED = CLASS_ID["unlabeled"]


def make_scene(world: World) -> o3d.t.geometry.RaycastingScene:
    import open3d as o3d  # 1.2 s to import: only where a scene is built and rays are cast

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(world.vertices.astype(np.float32)), o3d.core.Tensor(world.faces.astype(np.uint32))
    )
    return scene


def _rays(origins: np.ndarray, dirs: np.ndarray) -> o3d.core.Tensor:
    import open3d as o3d

    rays = np.empty((len(dirs), 6), np.float32)
    if origins.shape == dirs.shape:
        _pack_rays(origins, dirs, rays)  # one pass: numpy's two strided copies took 20-30 ms a camera image
    else:
        rays[:, :3] = origins
        rays[:, 3:] = dirs
    return o3d.core.Tensor.from_numpy(rays)  # shares the array (no copy); it lives until the cast returns


@njit(cache=True, nogil=True)
def _pack_rays(origins, dirs, rays):  # pragma: no cover - compiled
    """``rays[:, :3] = origins``, ``rays[:, 3:] = dirs`` (as float32), any strides (a broadcast origin)."""
    for i in range(len(rays)):
        for k in range(3):
            rays[i, k] = origins[i, k]
            rays[i, 3 + k] = dirs[i, k]


def cast(scene: o3d.t.geometry.RaycastingScene, origins: np.ndarray, dirs: np.ndarray):
    """First hit of each ray: distance (inf where it misses), triangle id, triangle normal."""
    out = scene.cast_rays(_rays(origins, dirs))
    return out["t_hit"].numpy(), out["primitive_ids"].numpy(), out["primitive_normals"].numpy()


def occluded(scene: o3d.t.geometry.RaycastingScene, origins: np.ndarray, dirs: np.ndarray | None = None) -> np.ndarray:
    """Whether each ray hits anything (``isfinite`` of :func:`cast`'s distance, at half its cost:
    Embree stops at the first hit and computes no normal); ``dirs`` None: ``origins`` are the rays
    already packed, (N, 6) float32 (origin, direction)."""
    import open3d as o3d

    rays = o3d.core.Tensor.from_numpy(origins) if dirs is None else _rays(origins, dirs)
    return scene.test_occlusions(rays).numpy().astype(bool)


@njit(cache=True, nogil=True)
def _shadow_rays(p, n, lit, sun):  # pragma: no cover - compiled
    """(len(lit), 6) float32: from ``p + 0.02 n`` of the lit pixels towards the sun, in one pass (the
    array expression gathered both arrays first); float32 in numpy's order, so the same rays."""
    rays = np.empty((len(lit), 6), np.float32)
    off = np.float32(0.02)
    for j in range(len(lit)):
        i = lit[j]
        for k in range(3):
            rays[j, k] = p[i, k] + off * n[i, k]
            rays[j, 3 + k] = sun[k]
    return rays


def ray_box(origins: np.ndarray, dirs: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Entry distance of rays into an axis-aligned box (inf where they miss, 0 when they start inside)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        t0 = (lo - origins) * inv
        t1 = (hi - origins) * inv
    tmin = np.nanmax(np.minimum(t0, t1), axis=1)
    tmax = np.nanmin(np.maximum(t0, t1), axis=1)
    hit = (tmax >= tmin) & (tmax > 0)
    return np.where(hit, np.maximum(tmin, 0.0), np.inf)  # a ray starting inside hits at 0


# ----------------------------------------------------------------------------- motion
def make_trajectory(
    world: World, cfg: SensorConfig, rate_hz: float = 100.0, drive_pass: PassConfig | None = None
) -> PoseStream:
    """The bus's true motion: the rightmost lane of the route (of ``drive_pass``'s stretch and
    direction), a curvature-limited speed profile, pitch and roll from the terrain and a little
    body roll in curves."""
    p = drive_pass or PassConfig()
    path = world.plan.ego_path(p.start_m, p.length_m, p.reverse)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.arange(0.0, s[-1], 0.1)
    xy = np.column_stack([np.interp(q, s, path[:, 0]), np.interp(q, s, path[:, 1])])
    from scipy.signal import savgol_filter  # 1.3 s to import (it loads scipy.stats): only here

    # a smooth path (cubic fits over 5 m): headings and yaw rates without the polyline's kinks
    xy = savgol_filter(xy, 51, 3, axis=0, mode="interp")
    d = savgol_filter(xy, 51, 3, deriv=1, delta=0.1, axis=0, mode="interp")
    yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    kappa = np.gradient(yaw, 0.1)
    kappa = np.convolve(kappa, np.ones(21) / 21, mode="same")
    v = np.minimum(cfg.speed_mps, np.sqrt(cfg.lateral_accel_mps2 / np.maximum(np.abs(kappa), 1e-6)))
    for i in range(1, len(v)):  # acceleration limit
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * 0.8 * 0.1))
    for i in range(len(v) - 2, -1, -1):  # braking limit
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * 1.2 * 0.1))
    t_of_s = np.concatenate([[0.0], np.cumsum(0.1 / (0.5 * (v[1:] + v[:-1])))])
    times = np.arange(0.0, t_of_s[-1], 1.0 / rate_hz)
    sq = np.interp(times, t_of_s, q)
    p = np.column_stack([np.interp(sq, q, xy[:, 0]), np.interp(sq, q, xy[:, 1])])
    yaw_t = np.interp(sq, q, yaw)
    vel = np.interp(sq, q, v)
    kap = np.interp(sq, q, kappa)
    grad = world.terrain.gradient(p)
    fwd = np.stack([np.cos(yaw_t), np.sin(yaw_t)], 1)
    left = np.stack([-np.sin(yaw_t), np.cos(yaw_t)], 1)
    pitch = -np.arctan((grad * fwd).sum(1))
    roll = np.arctan((grad * left).sum(1)) + np.radians(0.4) * vel**2 * kap
    R = Rotation.from_euler("ZYX", np.stack([yaw_t, pitch, roll], 1)).as_matrix()
    z = world.terrain.height(p)
    return PoseStream(times, make_T(R, np.column_stack([p, z])))


def gnss_measurements(truth: PoseStream, cfg: ErrorConfig, rng: np.random.Generator) -> np.ndarray:
    """RTK-like GNSS/INS poses: the truth plus first-order Gauss-Markov errors (correlated in time)."""
    n = len(truth)
    dt = float(np.median(np.diff(truth.times)))
    a = np.exp(-dt / cfg.gnss_corr_time_s)
    sig = np.array([cfg.gnss_pos_std_m, cfg.gnss_pos_std_m, 1.5 * cfg.gnss_pos_std_m])
    rsig = np.radians(cfg.gnss_rot_std_deg) * np.array([0.5, 0.5, 1.0])
    w = rng.standard_normal((n, 6)) * np.sqrt(1 - a * a)
    e = np.zeros((n, 6))
    e[0] = rng.standard_normal(6)
    for i in range(1, n):
        e[i] = a * e[i - 1] + w[i]
    T = truth.T_world_base.copy()
    T[:, :3, 3] += e[:, :3] * sig
    T[:, :3, :3] = T[:, :3, :3] @ Rotation.from_rotvec(e[:, 3:] * rsig).as_matrix()
    return T


# ----------------------------------------------------------------------------- lidar
@njit(cache=True, nogil=True)
def _rotate_columns(R: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``out[c, k] = R[c] @ d[c, k]``: each firing column's beams into the world, 40x faster than
    ``np.einsum("cij,ckj->cki", R, d)`` and equal to it bit for bit (its sum order: the first and
    third products, then the second)."""
    out = np.empty(d.shape)
    for c in range(d.shape[0]):
        for k in range(d.shape[1]):
            for i in range(3):
                out[c, k, i] = (R[c, i, 0] * d[c, k, 0] + R[c, i, 2] * d[c, k, 2]) + R[c, i, 1] * d[c, k, 1]
    return out


@dataclass
class LidarSimulator:
    """A spinning lidar: each column fires at its own time from the pose the bus has then."""

    scene: o3d.t.geometry.RaycastingScene
    face_class: np.ndarray
    lidar: LidarSensor  # with the TRUE extrinsic
    vehicle: Vehicle

    def __post_init__(self) -> None:
        b = self.lidar.beam
        az = 2 * np.pi * np.arange(b.columns) / b.columns
        el = np.radians(np.asarray(b.vertical_angles_deg))
        ce = np.cos(el)
        self.dirs = np.stack(
            np.broadcast_arrays(ce[None] * np.cos(az)[:, None], ce[None] * np.sin(az)[:, None], np.sin(el)[None]), -1
        )  # (C, ch, 3) lidar frame
        T = self.lidar.T_base_sensor
        d_base = self.dirs.reshape(-1, 3) @ T[:3, :3].T
        o_base = np.broadcast_to(T[:3, 3], d_base.shape)
        self.self_hit = np.isfinite(ray_box(o_base, d_base, self.vehicle.box_min, self.vehicle.box_max))
        self.reflectivity = np.full(256, 0.25, dtype=np.float32)
        for name, r in (
            ("lane_marking", 0.8),
            ("crosswalk", 0.8),
            ("road", 0.12),
            ("curb", 0.3),
            ("sidewalk", 0.35),
            ("vegetation", 0.45),
            ("terrain", 0.4),
            ("traffic_sign", 0.95),
            ("car", 0.5),
            ("building", 0.3),
        ):
            self.reflectivity[CLASS_ID[name]] = r

    def sweep(self, truth: PoseStream, t_start: float, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """One revolution starting at ``t_start``; points in the lidar frame at their firing time."""
        b = self.lidar.beam
        C, ch = b.columns, b.channels
        t_col = t_start + b.period * np.arange(C) / C
        T_wl = truth.at(t_col) @ self.lidar.T_base_sensor  # (C, 4, 4)
        dirs_w = _rotate_columns(np.ascontiguousarray(T_wl[:, :3, :3]), self.dirs).reshape(-1, 3)
        origins = np.repeat(T_wl[:, :3, 3], ch, axis=0)
        t_hit, prim, normal = cast(self.scene, origins, dirs_w)
        r = t_hit.astype(np.float64) + b.range_noise_std * rng.standard_normal(t_hit.shape)
        cos_inc = np.abs((normal * dirs_w).sum(1))
        keep = np.isfinite(t_hit) & ~self.self_hit & (r >= b.min_range) & (r <= b.max_range)
        keep &= rng.random(len(r)) >= b.dropout_prob
        keep &= ~((cos_inc < 0.08) & (rng.random(len(r)) < 0.6))  # grazing returns are often lost
        idx = np.flatnonzero(keep)
        label = self.face_class[prim[idx]]
        refl = self.reflectivity[label]
        intensity = 255.0 * refl * (0.3 + 0.7 * cos_inc[idx]) * np.clip(20.0 / np.maximum(r[idx], 1.0), 0.3, 1.0)
        intensity *= np.exp(0.1 * rng.standard_normal(len(idx)))
        xyz = self.dirs.reshape(-1, 3)[idx] * r[idx, None]
        return {
            "x": xyz[:, 0].astype(np.float32),
            "y": xyz[:, 1].astype(np.float32),
            "z": xyz[:, 2].astype(np.float32),
            "intensity": np.clip(intensity, 0, 255).astype(np.float32),
            "t": np.round((t_col[idx // ch] - t_start) * 1e9).astype(np.uint32),
            "ring": (idx % ch).astype(np.uint16),
            "label": label.astype(np.uint8),
        }


# ----------------------------------------------------------------------------- camera
@njit(cache=True, nogil=True)
def _lattice(ix, iy, iz) -> np.float32:
    """Deterministic lattice noise in [0, 1) of one integer-valued lattice point."""
    h = np.uint64(
        np.int64(ix) * np.int64(73856093) ^ np.int64(iy) * np.int64(19349663) ^ np.int64(iz) * np.int64(83492791)
    )
    h ^= h >> np.uint64(13)
    h *= np.uint64(0x5BD1E995)
    h ^= h >> np.uint64(15)
    return np.float32(h & np.uint64(0xFFFFFF)) / np.float32(2**24)


@njit(cache=True, nogil=True)
def _hash_kernel(ix, iy, iz) -> np.ndarray:
    out = np.empty(len(ix), np.float32)
    for j in range(len(ix)):
        out[j] = _lattice(ix[j], iy[j], iz[j])
    return out


@njit(cache=True, nogil=True)
def _grain_at(x, y, z, scale) -> np.float32:  # pragma: no cover - compiled
    """The lattice noise of one point (float32 coordinates and ``scale``)."""
    return _lattice(np.floor(x / scale), np.floor(y / scale), np.floor(z / scale))


@njit(cache=True, nogil=True)
def _smooth_at(x, y, z, scale) -> np.float32:  # pragma: no cover - compiled
    """The value noise of one point: the lattice noise blended trilinearly with the smoothstep weight."""
    one, two, three = np.float32(1), np.float32(2), np.float32(3)
    q0, q1, q2 = x / scale, y / scale, z / scale
    i0, i1, i2 = np.floor(q0), np.floor(q1), np.floor(q2)
    f0, f1, f2 = q0 - i0, q1 - i1, q2 - i2
    f0, f1, f2 = f0 * f0 * (three - two * f0), f1 * f1 * (three - two * f1), f2 * f2 * (three - two * f2)
    acc = np.float32(0)
    for dx in range(2):
        wx = f0 if dx else one - f0
        for dy in range(2):
            wy = f1 if dy else one - f1
            for dz in range(2):
                wz = f2 if dz else one - f2
                acc += wx * wy * wz * _lattice(i0 + dx, i1 + dy, i2 + dz)
    return acc


@njit(cache=True, nogil=True)
def _grain_kernel(p, scale) -> np.ndarray:
    out = np.empty(len(p), np.float32)
    for j in range(len(p)):
        out[j] = _grain_at(p[j, 0], p[j, 1], p[j, 2], scale)
    return out


@njit(cache=True, nogil=True)
def _smooth_kernel(p, scale) -> np.ndarray:
    out = np.empty(len(p), np.float32)
    for j in range(len(p)):
        out[j] = _smooth_at(p[j, 0], p[j, 1], p[j, 2], scale)
    return out


@njit(cache=True, nogil=True)
def _road_texture(p, k, tex) -> None:  # pragma: no cover - compiled
    """``tex[k] = 0.8 + 0.3 * grain(0.03 m) + 0.35 * (smooth(2 m) - 0.5)`` on every channel (the rows
    ``k`` of a fresh texture of ones), in one pass over the road's pixels: no gathered copies of
    their points (the array expression took 25 ms of a default-drive image); the same float32
    operations in numpy's order, so the same bits."""
    g_scale, s_scale = np.float32(0.03), np.float32(2.0)
    for j in range(len(k)):
        i = k[j]
        x, y, z = p[i, 0], p[i, 1], p[i, 2]
        g = _grain_at(x, y, z, g_scale)
        s = _smooth_at(x, y, z, s_scale)
        v = (np.float32(0.8) + np.float32(0.3) * g) + np.float32(0.35) * (s - np.float32(0.5))
        for c in range(3):
            tex[i, c] *= v


def _hash(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray) -> np.ndarray:
    """Deterministic lattice noise in [0, 1) from integer-valued coordinates."""
    return _hash_kernel(np.ascontiguousarray(ix), np.ascontiguousarray(iy), np.ascontiguousarray(iz))


def _grain(p: np.ndarray, scale: float) -> np.ndarray:
    """Lattice noise constant over cells of ``scale`` (m); ``p`` (N, 3) in float32 arithmetic."""
    return _grain_kernel(np.ascontiguousarray(p, dtype=np.float32), np.float32(scale))


def _smooth_noise(p: np.ndarray, scale: float) -> np.ndarray:
    """Value noise of feature size ``scale`` (m): the lattice noise blended trilinearly with the
    smoothstep weight, in float32 arithmetic in numpy's order (the same images as the array
    version it replaced, bit for bit, at 4x its speed)."""
    return _smooth_kernel(np.ascontiguousarray(p, dtype=np.float32), np.float32(scale))


def _texture(cls: np.ndarray, p: np.ndarray, n: np.ndarray, look: Appearance = DEFAULT_LOOK) -> np.ndarray:
    """Per-pixel multiplicative texture (N, 3) by class, anchored to world positions so it
    moves with the scene, not with the image; ``look`` sets the materials (:mod:`curbkit.sim.style`)."""
    tex = np.ones((len(cls), 3), np.float32)

    def sel(name):
        return np.flatnonzero(cls == CLASS_ID[name])

    k = sel("road")
    if len(k):
        _road_texture(np.ascontiguousarray(p, dtype=np.float32), k, tex)
        if look.asphalt_wear > 0:  # worn and repaired patches, metres across
            patch = _smooth_noise(p[k], 7.0) - 0.5
            repair = _smooth_noise(p[k] + 31.0, 3.0) > 0.72
            tex[k] *= (1 + look.asphalt_wear * (0.9 * patch - 0.35 * repair))[:, None]
    for name in ("lane_marking", "crosswalk"):
        k = sel(name)
        if len(k):
            tex[k] *= (0.75 + 0.3 * _smooth_noise(p[k], 0.4) + 0.1 * _grain(p[k], 0.02))[:, None]
            if look.marking_wear > 0:  # the paint worn through to the asphalt in places
                gone = np.clip(look.marking_wear * (0.6 + 0.8 * _smooth_noise(p[k], 0.25)), 0, 1)
                tex[k] *= (1 - 0.7 * gone)[:, None]  # at most down to about the asphalt's level
    k = sel("curb")
    if len(k):
        tex[k] *= _curbstone(p[k], look)
    k = sel("sidewalk")
    if len(k):
        if look.tile_m > 0:
            q = p[k, :2] / look.tile_m
            joint = (np.abs(q - np.round(q)) < 0.05).any(1)
            tile = _hash(np.floor(q[:, 0]), np.floor(q[:, 1]), np.zeros(len(k)))
            tex[k] *= (0.85 + 0.2 * tile + 0.1 * _grain(p[k], 0.02) - look.joint_dark * joint)[:, None]
        else:  # poured asphalt or concrete
            tex[k] *= (0.85 + 0.2 * _grain(p[k], 0.02) + 0.2 * (_smooth_noise(p[k], 1.5) - 0.5))[:, None]
    k = sel("traffic_island")
    if len(k):
        q = p[k, :2] / 0.15
        tex[k] *= (0.6 + 0.6 * _hash(np.floor(q[:, 0]), np.floor(q[:, 1]), np.ones(len(k))))[:, None]
    k = sel("terrain")
    if len(k):
        s = _smooth_noise(p[k], 0.6) - 0.5
        tex[k] *= (0.8 + 0.4 * _grain(p[k], 0.05))[:, None] * (1 + np.outer(s, [0.6, 0.3, -0.2]))
    k = sel("vegetation")
    if len(k):
        tex[k] *= (0.45 + 1.0 * _grain(p[k], 0.12))[:, None]
    k = sel("building")
    if len(k):
        u = p[k, 0] * -n[k, 1] + p[k, 1] * n[k, 0]
        win = (
            ((u / 2.8) % 1 > 0.3) & ((u / 2.8) % 1 < 0.75) & ((p[k, 2] / 3.0) % 1 > 0.35) & ((p[k, 2] / 3.0) % 1 < 0.8)
        )
        win &= np.abs(n[k, 2]) < 0.5
        tex[k] *= (0.9 + 0.2 * _grain(p[k], 0.05))[:, None]
        tex[k[win]] = np.array([0.35, 0.4, 0.5], np.float32) / 0.6
    k = np.flatnonzero(np.isin(cls, [CLASS_ID["pole"], CLASS_ID["fence"], CLASS_ID["car"], CLASS_ID["traffic_sign"]]))
    if len(k):
        tex[k] *= (0.9 + 0.2 * _grain(p[k], 0.05))[:, None]
    if look.texture_contrast != 1.0:  # in log space: stronger or weaker, never negative
        tex = np.maximum(tex, np.float32(1e-3)) ** np.float32(look.texture_contrast)
    return tex


def _curbstone(p: np.ndarray, look: Appearance) -> np.ndarray:
    """(N, 3) texture of the curbstone's faces: concrete (fine speckle, joints every metre),
    granite (coarse dark and light grains) or painted (stripes of the paint colour, 1 m)."""
    along = (p[:, 0] + p[:, 1]) % 1.0 < 0.03  # stone joints
    if look.curb_material == "granite":
        coarse = _grain(p, 0.006) * 0.5 + _grain(p, 0.02) * 0.5
        return np.broadcast_to((0.55 + 0.9 * coarse - 0.3 * along)[:, None], (len(p), 3)).astype(np.float32)
    tex = np.broadcast_to((0.8 + 0.35 * _grain(p, 0.012) - 0.35 * along)[:, None], (len(p), 3)).astype(np.float32)
    if look.curb_material == "painted":
        stripe = (p[:, 0] + p[:, 1]) % 2.0 < 1.0
        tex[stripe] *= np.asarray(look.paint, np.float32) / np.float32(0.49)  # paint over the stone's grey
        tex[~stripe] *= np.float32(0.85 / 0.49)  # and white between
    return tex


def _sky(dirs_w: np.ndarray, sun: np.ndarray, look: Appearance = DEFAULT_LOOK) -> np.ndarray:
    el = np.clip(dirs_w[:, 2], 0.0, 1.0)[:, None]
    horizon = np.array([0.78, 0.82, 0.88], np.float32)
    zenith = np.array([0.30, 0.50, 0.85], np.float32)
    c = horizon + (zenith - horizon) * np.sqrt(el)
    glow = np.clip(dirs_w @ sun.astype(np.float32), 0, 1)[:, None] ** 32
    c = c + np.float32(0.6 * min(1.0, look.direct / 0.9)) * glow
    return c if look.sky_rgb == (1.0, 1.0, 1.0) else c * np.asarray(look.sky_rgb, np.float32)


@dataclass
class FisheyeRenderer:
    """Renders a camera (any model) by casting one ray per pixel: an RGB image and its labels,
    in the look ``appearance`` sets (:mod:`curbkit.sim.style`; the default: the built-in look)."""

    scene: o3d.t.geometry.RaycastingScene
    world: World
    camera: CameraSensor  # with the TRUE extrinsic
    vehicle: Vehicle
    cfg: RenderConfig
    appearance: Appearance = field(default_factory=Appearance)

    def __post_init__(self) -> None:
        look = self.appearance
        self.sun = look.sun_dir(self.world.sun_dir).astype(np.float32)
        self.gain = look.class_gain(max(NUM_CLASSES, int(self.world.face_class.max()) + 1)) if look.tint else None
        self.gamma_lut = (
            _GAMMA_LUT
            if look.gamma == 2.2
            else (np.linspace(0, 1, 4096) ** (1 / look.gamma) * 255.0).astype(np.float32)
        )
        self.noise_std = self.cfg.noise_std if look.noise_std is None else look.noise_std
        self.jpeg_quality = self.cfg.jpeg_quality if look.jpeg_quality is None else look.jpeg_quality
        rays, valid = self.camera.model.pixel_rays()
        self.valid = valid
        self.idx = np.flatnonzero(valid.ravel())
        self.rays_cam = rays.reshape(-1, 3)[self.idx].astype(np.float32)
        theta = np.arccos(np.clip(self.rays_cam[:, 2], -1, 1))
        self.vignette = (
            1.0 - look.vignetting * (theta / min(self.camera.model.theta_max, np.pi / 2 + 0.2)) ** 3
        ).astype(np.float32)[:, None]
        T = self.camera.T_base_sensor
        d_base = self.rays_cam @ T[:3, :3].T
        self.t_ego = ray_box(
            np.broadcast_to(T[:3, 3], d_base.shape), d_base, self.vehicle.box_min, self.vehicle.box_max
        )

    def sensor_noise(self, rng: np.random.Generator) -> np.ndarray:
        """The image noise of one frame (a unit normal per pixel and channel), the only draw a
        frame makes from ``rng``: drawn apart, in the stream's order, frames can render in parallel."""
        return rng.standard_normal((len(self.idx), 3), dtype=np.float32)

    def render(
        self,
        T_world_base: np.ndarray,
        rng: np.random.Generator | None,
        exposure: float = 1.0,
        noise: np.ndarray | None = None,
    ):
        """RGB (H, W, 3) uint8 and labels (H, W) uint8 for the bus at ``T_world_base`` (local frame);
        ``noise``: this frame's :meth:`sensor_noise` drawn beforehand (``rng`` is then not used)."""
        noise = self.sensor_noise(rng) if noise is None else noise
        cam = self.camera.model
        T_wc = (T_world_base @ self.camera.T_base_sensor).astype(np.float32)
        dirs = self.rays_cam @ T_wc[:3, :3].T
        origin = np.broadcast_to(T_wc[:3, 3], dirs.shape)
        t_hit, prim, normal = cast(self.scene, origin, dirs)
        hit = np.isfinite(t_hit)
        ego = self.t_ego < np.where(hit, t_hit, np.inf)
        hit &= ~ego
        cls = np.full(len(dirs), SKY, np.uint8)
        cls[hit] = self.world.face_class[prim[hit]]
        cls[ego] = EGO

        look = self.appearance
        color = np.empty((len(dirs), 3), np.float32)
        sky = np.flatnonzero(cls == SKY)
        color[sky] = _sky(dirs[sky], self.sun, look)
        h = np.flatnonzero(hit)
        if len(h):
            p, d, n = _hit_points(h, T_wc[:3, 3].copy(), dirs, t_hit, normal)
            color[h] = self._shade(h, cls[h], p, d, n, prim[h], t_hit[h])
        e = np.flatnonzero(ego)
        if len(e):
            color[e] = (
                np.array([0.55, 0.07, 0.05], np.float32) * (0.7 + 0.3 * np.clip(-self.rays_cam[e, 1], 0, 1))[:, None]
            )
        rgb = np.zeros((cam.height * cam.width, 3), np.uint8)
        self._camera_response(color, exposure, noise, rgb)
        labels = np.full(cam.height * cam.width, UNLABELED, np.uint8)
        labels[self.idx] = cls
        rgb = rgb.reshape(cam.height, cam.width, 3)
        if look.blur_px > 0:  # optics and motion: the labels stay sharp
            rgb = cv2.GaussianBlur(rgb, (0, 0), look.blur_px)
        return rgb, labels.reshape(cam.height, cam.width)

    def _shade(self, h, cls, p, d, n, prim, t) -> np.ndarray:
        """Linear RGB of the hit pixels (points ``p``, ray directions ``d``, normals ``n`` facing the
        camera): albedo x texture under sun, sky and ambient light, cast shadows, a wet road's
        darkening and sky reflection, distance haze."""
        look = self.appearance
        albedo = self.world.face_albedo[prim] * _texture(cls, p, n, look)
        if self.gain is not None:
            albedo *= self.gain[cls]
        sun = self.sun
        lambert = np.clip(n @ sun, 0, 1)
        if self.cfg.shadows and look.shadows:
            lit_idx = np.flatnonzero(lambert > 0)
            dark = occluded(self.scene, _shadow_rays(p, n, lit_idx, sun))
            lambert[lit_idx[dark]] = 0.0
        if look.light_rgb == (1.0, 1.0, 1.0):
            shade = (look.ambient + look.sky_light * np.clip(n[:, 2], 0, 1) + look.direct * lambert)[:, None]
        else:
            direct = (look.direct * lambert)[:, None] * np.asarray(look.light_rgb, np.float32)
            shade = (look.ambient + look.sky_light * np.clip(n[:, 2], 0, 1))[:, None] + direct
        color = albedo * shade
        if look.wet > 0:
            color = self._wet(color, cls, d, n, look.wet)
        fog = np.exp(-t / np.float32(350.0))[:, None]
        return color * fog + _HAZE * (1 - fog)

    def _wet(self, color, cls, d, n, wet: float) -> np.ndarray:
        """A wet ground: darker (water fills the pores) and mirroring the sky, more at grazing angles (Schlick)."""
        ground = np.isin(cls, [CLASS_ID[c] for c in ("road", "lane_marking", "crosswalk", "sidewalk", "curb")])
        k = np.flatnonzero(ground)
        if not len(k):
            return color
        color = color.copy()
        cos = np.clip(-(d[k] * n[k]).sum(1), 0, 1)
        fresnel = 0.04 + 0.96 * (1 - cos) ** 5
        refl = d[k] - 2 * (d[k] * n[k]).sum(1, keepdims=True) * n[k]
        color[k] = color[k] * np.float32(1 - 0.5 * wet) + (np.float32(wet) * fresnel)[:, None] * _sky(
            refl, self.sun, self.appearance
        )
        return color

    def _camera_response(self, color: np.ndarray, exposure: float, noise: np.ndarray, rgb: np.ndarray) -> None:
        """Linear RGB -> 8-bit levels of the image ``rgb`` (H * W, 3) at the valid pixels: vignetting,
        exposure, white balance, saturation, gamma, ``noise``."""
        look = self.appearance
        color *= self.vignette * np.float32(exposure * look.exposure)
        if look.white_balance != (1.0, 1.0, 1.0):
            color *= np.asarray(look.white_balance, np.float32)
        if look.saturation != 1.0:
            lum = color @ np.array([0.2126, 0.7152, 0.0722], np.float32)
            color = lum[:, None] + np.float32(look.saturation) * (color - lum[:, None])
        if noise.shape != color.shape or noise.dtype != np.float32:
            raise ValueError(f"camera noise: expected float32 {color.shape}, got {noise.dtype} {noise.shape}")
        _levels(color, self.gamma_lut, noise, np.float32(self.noise_std), self.idx, rgb)


@njit(cache=True, nogil=True)
def _hit_points(h, origin, dirs, t_hit, normal):  # pragma: no cover - compiled
    """The hit rays ``h``' points ``origin + d t``, directions and triangle normals turned to face
    the camera, in one pass (float32, numpy's order of operations: the same bits as the fancy
    indexing and array arithmetic it replaced, 51 ms an image of 643k rays, which copied each
    array once per expression)."""
    m = len(h)
    p = np.empty((m, 3), np.float32)
    d = np.empty((m, 3), np.float32)
    n = np.empty((m, 3), np.float32)
    eps = np.float32(1e-12)
    for j in range(m):
        i = h[j]
        t = t_hit[i]
        dot = normal[i, 0] * dirs[i, 0] + normal[i, 1] * dirs[i, 1]
        dot = dot + normal[i, 2] * dirs[i, 2]
        flip = -np.sign(dot + eps)
        for k in range(3):
            d[j, k] = dirs[i, k]
            p[j, k] = origin[k] + dirs[i, k] * t
            n[j, k] = normal[i, k] * flip
    return p, d, n


@njit(cache=True, nogil=True)
def _levels(color, lut, noise, noise_std, idx, rgb):  # pragma: no cover - compiled
    """``rgb[idx]`` = the 8-bit levels of linear ``color`` (N, 3): clipped to [0, 1], through the
    gamma table ``lut`` (4096 entries), plus ``noise_std * noise`` scaled by ``0.5 + level / 255``,
    clipped to [0, 255] and truncated; float32 in numpy's order (the same bits as the array
    expressions it replaced, 28 ms an image)."""
    top = np.float32(4095)
    for j in range(len(color)):
        for k in range(3):
            c = color[j, k]
            c = min(c, np.float32(1)) if c >= 0 else np.float32(0)  # below 0 and NaN: black, never out of the table
            v = lut[np.int32(c * top)]
            v = v + noise_std * noise[j, k] * (np.float32(0.5) + v / np.float32(255.0))
            rgb[idx[j], k] = np.uint8(min(max(v, np.float32(0)), np.float32(255)))


_HAZE = np.array([0.70, 0.74, 0.80], np.float32)
_GAMMA_LUT = (np.linspace(0, 1, 4096) ** (1 / 2.2) * 255.0).astype(np.float32)
