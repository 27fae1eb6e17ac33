"""Semantic association of lidar points with fisheye curb pixels (paper section III-B.2).

Pure functions over numpy arrays, one per step:

1. :func:`motion_correct` - each point, with its own time, into the base frame at the camera
   time: ``p_B(t_cam) = T_world_base(t_cam)^-1 T_world_base(t_pt) T_base_lidar p_L``.
2. :func:`project` - into a fisheye camera with :class:`~curbkit.camera.KannalaBrandt`.
3. :func:`visible` - a z-buffer over small pixel neighbourhoods: a point behind a nearer
   projected point (a parked car, seen by the lidar from metres away) cannot take the pixel's class.
4. :func:`curb_distance` - pixel distance of each projection to the nearest curb pixel, from
   ``cv2.distanceTransform`` of the curb mask; points within ``radius_px`` are curb candidates.
5. :func:`height_above_ground` - a candidate more than ``max_height_m`` above the lowest return
   around it is not on a curb: a parked car's door or roof whose silhouette edge lies within a few
   pixels of the curb it hides (the z-buffer keeps such points, they are the nearer surface).  Near
   parking bays on the ci city, half of the exported curve length was off the curb by 0.2-1 m
   before this gate.

:func:`associate_frame` chains them for one frame (both lidars, every camera).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from curbkit.camera import CameraModel
from curbkit.classes import CLASS_ID, CURB
from curbkit.geometry.transforms import PoseStream, invert
from curbkit.lidar import LidarCurbParams, detect_curbs

EGO_VEHICLE = CLASS_ID["ego_vehicle"]
UNLABELED = CLASS_ID["unlabeled"]

__all__ = [
    "FusedCloud",
    "FrameAssociation",
    "motion_correct",
    "fuse",
    "lidar_curbs",
    "within_sensor_range",
    "project",
    "project_cameras",
    "pixels",
    "visible",
    "curb_distance_map",
    "CHAMFER_EXACT_RADII",
    "curb_distance",
    "camera_views",
    "associate_frame",
    "depth_buffer",
    "height_above_ground",
]


@dataclass(frozen=True)
class FusedCloud:
    """The points of several sweeps in the base frame at one reference time."""

    points: np.ndarray  # (N, 3) float64, base frame at t_ref
    times: np.ndarray  # (N,) float64 per-point time (s since t0)
    lidar: np.ndarray  # (N,) uint8 index into the lidar names
    label: np.ndarray | None  # (N,) uint8 ground-truth class (built-in drive) or None
    t_ref: float
    dropped_time: int  # points whose time lies outside the pose stream
    dropped_nonfinite: int  # NaN / inf coordinates or times
    ring: np.ndarray | None = None  # (N,) laser index per point, when every sweep reports it
    sweep: np.ndarray | None = None  # (N,) int32 which of the fused sweeps each point came from
    sweep_origin: np.ndarray | None = None  # (S, 3) each sweep's sensor position (mid-sweep), base frame at t_ref


@dataclass(frozen=True)
class FrameAssociation:
    """Curb candidates of one frame, indices into its :class:`FusedCloud`."""

    cloud: FusedCloud
    index: np.ndarray  # (M,) int64 candidate points
    camera: np.ndarray  # (M,) uint8 camera index giving the smallest pixel distance
    pixel_dist: np.ndarray  # (M,) float32
    uv: np.ndarray  # (M, 2) float32 pixel in that camera
    range_m: np.ndarray  # (M,) float32 distance from that camera
    stats: dict  # counts per step


def motion_correct(
    points: np.ndarray, times: np.ndarray, T_base_lidar: np.ndarray, poses: PoseStream, t_ref: float
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Points of one sweep (sensor frame, each at its own time) into the base frame at ``t_ref``.

    Returns ``(points_base (K, 3) float64, kept (N,) bool, dropped_time, dropped_nonfinite)``;
    points whose time is outside the pose stream are dropped and counted, never extrapolated.
    The pose is interpolated once per distinct firing time (a column of the sweep), not per point.
    """
    points = np.asarray(points)
    times = np.asarray(times, dtype=np.float64)
    finite = np.isfinite(points).all(axis=1) & np.isfinite(times)
    in_time = finite & poses.covers(times)
    kept = in_time
    dropped_nonfinite = int((~finite).sum())
    dropped_time = int((finite & ~in_time).sum())
    if not poses.covers(t_ref):
        raise ValueError(f"reference time {t_ref:.6f} s: {poses.why_not(t_ref)}")
    t = times[kept]
    if len(t) == 0:
        return np.zeros((0, 3)), kept, dropped_time, dropped_nonfinite
    if np.all(t[1:] >= t[:-1]):  # sweeps come in firing order: runs of equal times, no sort needed
        starts = np.flatnonzero(np.concatenate([[True], t[1:] != t[:-1]]))
        unique = t[starts]
        inverse = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, len(t))))
    else:
        unique, inverse = np.unique(t, return_inverse=True)
    T = invert(poses.at(t_ref))[None] @ poses.at(unique) @ T_base_lidar  # (U, 4, 4): base(t_ref) <- lidar(t)
    p = np.ascontiguousarray(points[kept], dtype=np.float64)
    return _apply_transforms(np.ascontiguousarray(T[:, :3]), inverse, p), kept, dropped_time, dropped_nonfinite


@njit(cache=True, nogil=True)
def _apply_transforms(T, which, p):  # pragma: no cover - compiled
    """``T[which[i]] @ [p_i, 1]`` for every point (T: (U, 3, 4)), without gathering a matrix per point."""
    out = np.empty_like(p)
    for i in range(len(p)):
        M = T[which[i]]
        for r in range(3):
            out[i, r] = M[r, 0] * p[i, 0] + M[r, 1] * p[i, 1] + M[r, 2] * p[i, 2] + M[r, 3]
    return out


def fuse(
    sweeps: list, T_base_lidar: dict[str, np.ndarray], lidar_names: list[str], poses: PoseStream, t_ref: float
) -> FusedCloud:
    """Motion-correct and concatenate sweeps (``LidarSweep``) into one cloud at ``t_ref``, with each
    point's ring and sweep and each sweep's sensor position (for the lidar curb detector)."""
    if not sweeps:
        return FusedCloud(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.uint8), None, t_ref, 0, 0)
    pts, times, lid, labels, rings, which, origins = [], [], [], [], [], [], []
    d_time = d_nonfinite = 0
    have_labels = all(s.label is not None for s in sweeps)
    have_rings = all(s.ring is not None for s in sweeps)
    T_ref_inv = invert(poses.at(t_ref))
    for k, s in enumerate(sweeps):
        p, kept, dt, dn = motion_correct(s.points, s.times, T_base_lidar[s.sensor], poses, t_ref)
        pts.append(p)
        times.append(s.times[kept])
        lid.append(np.full(len(p), lidar_names.index(s.sensor), np.uint8))
        which.append(np.full(len(p), k, np.int32))
        if have_labels:
            labels.append(s.label[kept])
        if have_rings:
            rings.append(s.ring[kept])
        t_mid = float(np.median(s.times[kept])) if kept.any() else t_ref
        t_mid = t_mid if poses.covers(t_mid) else t_ref
        origins.append((T_ref_inv @ poses.at(t_mid) @ T_base_lidar[s.sensor])[:3, 3])
        d_time += dt
        d_nonfinite += dn
    cat = np.concatenate
    return FusedCloud(
        cat(pts),
        cat(times),
        cat(lid),
        cat(labels) if have_labels else None,
        t_ref,
        d_time,
        d_nonfinite,
        cat(rings) if have_rings else None,
        cat(which),
        np.array(origins),
    )


def lidar_curbs(
    cloud: FusedCloud, max_range_m: float | None = None, params: LidarCurbParams | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The lidar curb detector (:mod:`curbkit.lidar`) on every sweep of ``cloud`` on its own (its
    rings, its sensor position): (indices of the points it marks within ``max_range_m`` of the
    sensor, the ring-wise height step of every point of ``cloud``, NaN where it has none)."""
    found, steps = _lidar_curbs(cloud, params)
    return within_sensor_range(cloud, found, max_range_m), steps


def within_sensor_range(cloud: FusedCloud, index: np.ndarray, max_range_m: float | None) -> np.ndarray:
    """The points ``index`` of ``cloud`` within ``max_range_m`` of their sweep's sensor in the
    ground plane (all with None): :func:`lidar_curbs` at a range from its output without one."""
    if max_range_m is None or not len(index):
        return index
    d = np.linalg.norm(cloud.points[index, :2] - cloud.sweep_origin[cloud.sweep[index], :2], axis=1)
    return index[d <= max_range_m]


def _lidar_curbs(cloud: FusedCloud, params: LidarCurbParams | None) -> tuple[np.ndarray, np.ndarray]:
    steps = np.full(len(cloud.points), np.nan, np.float32)
    if not len(cloud.points) or cloud.sweep is None:
        return np.zeros(0, np.int64), steps
    out = []
    for k in range(len(cloud.sweep_origin)):
        rows = np.flatnonzero(cloud.sweep == k)
        if len(rows) < 10:
            continue
        rings = cloud.ring[rows] if cloud.ring is not None else None
        res = detect_curbs(cloud.points[rows], rings, origin=cloud.sweep_origin[k], params=params)
        if res.step_m is not None:
            steps[rows] = res.step_m
        out.append(rows[res.mask])
    return (np.concatenate(out) if out else np.zeros(0, np.int64)), steps


def project(
    points_base: np.ndarray, T_base_cam: np.ndarray, model: CameraModel, max_range_m: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Base-frame points into a camera: ``(uv (N, 2), range (N,), valid (N,))``.

    ``valid`` is False outside the field of view, behind the lens beyond it, and outside the image,
    and with ``max_range_m`` beyond that range from the camera: those points are not projected
    (their ``uv`` is NaN; the lens model is most of the cost and a lidar reaches far beyond the
    association's range)."""
    R, t = T_base_cam[:3, :3], T_base_cam[:3, 3]
    p_cam = (points_base - t) @ R  # R^T (p - t) for every row
    rng = np.sqrt(np.einsum("ni,ni->n", p_cam, p_cam))
    if max_range_m is None:
        uv, valid = model.project(p_cam)
        return uv, rng, valid
    near = np.flatnonzero(rng <= max_range_m)
    uv = np.full((len(p_cam), 2), np.nan)
    valid = np.zeros(len(p_cam), bool)
    uv[near], valid[near] = model.project(p_cam[near])
    return uv, rng, valid


def project_cameras(
    points_base: np.ndarray, cameras: dict, max_range_m: float | None = None
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """:func:`project` into every camera, ``valid`` also False beyond ``max_range_m``: what
    :func:`associate_frame` computes first, computed once for the semantic sources of one cloud."""
    out = {}
    for name, cam in cameras.items():
        out[name] = project(points_base, cam.T_base_sensor, cam.model, max_range_m)
    return out


def pixels(uv: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Integer pixel (column, row) of each projection, clipped to the image."""
    # pixel k covers [k - 0.5, k + 0.5): floor(u + 0.5), not rint (which rounds ties to even)
    iu = np.clip(np.floor(uv[:, 0] + 0.5), 0, shape[1] - 1).astype(np.intp)
    iv = np.clip(np.floor(uv[:, 1] + 0.5), 0, shape[0] - 1).astype(np.intp)
    return iu, iv


def visible(
    uv: np.ndarray,
    rng: np.ndarray,
    valid: np.ndarray,
    shape: tuple[int, int],
    window_px: int = 2,
    margin_m: float = 0.3,
    rel: float = 0.05,
) -> np.ndarray:
    """Depth test against the projected cloud itself.

    The nearest range per pixel (a z-buffer) is spread over a ``(2 w + 1)^2`` neighbourhood
    with a morphological minimum (``cv2.erode``); a point is visible when its range is at
    most that minimum plus ``margin_m + rel * minimum``.  The neighbourhood matters because
    the lidar samples an occluder sparsely: the points of a parked car do not cover every
    pixel that the car covers in the image.
    """
    out = np.zeros(len(uv), bool)
    idx = np.flatnonzero(valid)
    if len(idx) == 0:
        return out
    zbuf = depth_buffer(uv, rng, valid, shape, window_px)
    iu, iv = pixels(uv[idx], shape)
    zmin = zbuf[iv, iu].astype(np.float64)
    out[idx] = rng[idx] <= zmin * (1.0 + rel) + margin_m
    return out


def depth_buffer(
    uv: np.ndarray, rng: np.ndarray, valid: np.ndarray, shape: tuple[int, int], window_px: int = 2
) -> np.ndarray:
    """(H, W) float32: the nearest range of the valid projections per pixel (inf where none), spread
    over a ``(2 w + 1)^2`` neighbourhood with a morphological minimum (the depth test of :func:`visible`)."""
    zbuf = np.full(shape, np.inf, np.float32)
    idx = np.flatnonzero(valid)
    if len(idx):
        iu, iv = pixels(uv[idx], shape)
        np.minimum.at(zbuf, (iv, iu), rng[idx].astype(np.float32))
    if window_px > 0:
        zbuf = cv2.erode(zbuf, np.ones((2 * window_px + 1, 2 * window_px + 1), np.uint8))
    return zbuf


def _sees_world(uv: np.ndarray, ok: np.ndarray, semantic: np.ndarray) -> np.ndarray:
    """False for points landing on the camera's own vehicle body or outside the image circle:
    the camera cannot see them, whatever lies there for the lidar (which sits elsewhere)."""
    out = ok.copy()
    idx = np.flatnonzero(ok)
    if len(idx):
        iu, iv = pixels(uv[idx], semantic.shape)
        cls = semantic[iv, iu]
        out[idx] = (cls != EGO_VEHICLE) & (cls != UNLABELED)
    return out


# Radii for which the 5x5 chamfer distance transform (a=1, b=1.4, c=2.1969) keeps exactly the
# pixels the Euclidean one keeps (checked over every offset by tests/test_associate.py); it is 4x
# faster than the exact algorithm and its distances are within 0.08 px of it there.
CHAMFER_EXACT_RADII = (1.0, 2.0, 3.0, 4.0, 5.0)


def curb_distance_map(semantic: np.ndarray, curb_class: int = CURB, radius_px: float | None = None) -> np.ndarray:
    """Per-pixel distance (float32, px) to the nearest curb pixel; inf without curb pixels.

    With ``radius_px`` in :data:`CHAMFER_EXACT_RADII` the faster 5x5 chamfer transform is used
    (same decisions ``d <= radius_px``), else OpenCV's exact Euclidean transform.  With
    ``radius_px`` the transform runs only over the curb pixels' bounding box grown by
    ``radius_px + 1`` (the distances there are those of the whole image: every curb pixel is
    inside, and both transforms' paths stay in the box of their two ends) and pixels outside it
    read inf: farther than the radius, which is all the association asks of them."""
    curb = semantic == curb_class
    rows, cols = np.flatnonzero(curb.any(1)), np.flatnonzero(curb.any(0))
    if not len(rows):
        return np.full(semantic.shape, np.inf, np.float32)
    mask = cv2.DIST_MASK_5 if radius_px in CHAMFER_EXACT_RADII else cv2.DIST_MASK_PRECISE
    if radius_px is None:
        return cv2.distanceTransform((~curb).astype(np.uint8), cv2.DIST_L2, mask)
    pad = int(np.ceil(radius_px)) + 1
    r0, r1 = max(rows[0] - pad, 0), min(rows[-1] + pad + 1, curb.shape[0])
    c0, c1 = max(cols[0] - pad, 0), min(cols[-1] + pad + 1, curb.shape[1])
    out = np.full(semantic.shape, np.inf, np.float32)
    out[r0:r1, c0:c1] = cv2.distanceTransform((~curb[r0:r1, c0:c1]).astype(np.uint8), cv2.DIST_L2, mask)
    return out


def curb_distance(uv: np.ndarray, ok: np.ndarray, dist_map: np.ndarray) -> np.ndarray:
    """Pixel distance to the nearest curb pixel for each projection (inf where not ``ok``)."""
    out = np.full(len(uv), np.inf, np.float32)
    idx = np.flatnonzero(ok)
    if len(idx):
        iu, iv = pixels(uv[idx], dist_map.shape)
        out[idx] = dist_map[iv, iu]
    return out


def height_above_ground(points: np.ndarray, query: np.ndarray, cell_m: float = 1.0) -> np.ndarray:
    """Height of each ``query`` point (M, 3) above the lowest of ``points`` (N, 3, the same frame,
    z up) in its ``cell_m`` grid cell and the 8 around it (a 3 x 3 cell window: the road or
    pavement beside a car reaches under its roof); NaN where that window holds no point.

    Only the returns within two cells of the queries' bounding box count (the cloud reaches far);
    the grid is anchored one cell below their lowest x and y.  One compiled pass
    (:func:`_height_kernel`): 2.9 against 38.7 ms per default-drive frame of 396k points for the
    same numbers as the numpy bincount-and-``minimum_filter`` version it replaced."""
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    q = np.ascontiguousarray(query, dtype=np.float64).reshape(-1, 3)
    return _height_kernel(pts, q, float(cell_m))


@njit(cache=True, nogil=True)
def _height_kernel(pts, q, cell_m):  # pragma: no cover - compiled
    """:func:`height_above_ground`: the query box, the floor grid (lowest z per cell) of the returns
    in it, each query's 3 x 3 cell minimum."""
    n, m = len(pts), len(q)
    out = np.full(m, np.nan)
    lqx, lqy, hqx, hqy = np.inf, np.inf, -np.inf, -np.inf
    for k in range(m):
        if np.isfinite(q[k, 0]) and np.isfinite(q[k, 1]):  # a query with no position has no ground (NaN)
            lqx, lqy = min(lqx, q[k, 0]), min(lqy, q[k, 1])
            hqx, hqy = max(hqx, q[k, 0]), max(hqy, q[k, 1])
    lqx, lqy, hqx, hqy = lqx - 2 * cell_m, lqy - 2 * cell_m, hqx + 2 * cell_m, hqy + 2 * cell_m
    keep = np.empty(n, np.bool_)
    lox, loy, kept = np.inf, np.inf, 0
    for i in range(n):
        x, y = pts[i, 0], pts[i, 1]
        keep[i] = x >= lqx and x <= hqx and y >= lqy and y <= hqy
        if keep[i]:
            kept += 1
            lox, loy = min(lox, x), min(loy, y)
    if kept == 0:
        return out
    lox, loy = lox - cell_m, loy - cell_m
    ix, iy = np.zeros(n, np.int64), np.zeros(n, np.int64)
    nx, ny = 0, 0
    for i in range(n):
        if keep[i]:
            ix[i] = np.int64(np.floor((pts[i, 0] - lox) / cell_m))
            iy[i] = np.int64(np.floor((pts[i, 1] - loy) / cell_m))
            nx, ny = max(nx, ix[i]), max(ny, iy[i])
    nx, ny = nx + 2, ny + 2
    floor = np.full((nx, ny), np.inf)
    for i in range(n):
        if keep[i] and pts[i, 2] < floor[ix[i], iy[i]]:
            floor[ix[i], iy[i]] = pts[i, 2]
    for k in range(m):
        a, b = np.floor((q[k, 0] - lox) / cell_m), np.floor((q[k, 1] - loy) / cell_m)
        if not (a >= 0 and b >= 0 and a < nx and b < ny):  # outside the grid, or NaN
            continue
        a, b = int(a), int(b)
        ground = np.inf
        for u in range(max(a - 1, 0), min(a + 2, nx)):
            for v in range(max(b - 1, 0), min(b + 2, ny)):
                ground = min(ground, floor[u, v])
        if np.isfinite(ground):
            out[k] = q[k, 2] - ground
    return out


def camera_views(
    cameras: dict,
    semantics: dict[str, np.ndarray],
    projected: dict,
    zbuffer: bool = True,
    window_px: int = 2,
    margin_m: float = 0.3,
    rel: float = 0.05,
) -> dict[str, tuple[np.ndarray, dict]]:
    """Per camera with a class image in ``semantics``: which points of ``projected``
    (:func:`project_cameras`) it sees (in its image where it sees the world, :func:`_sees_world`,
    and with ``zbuffer`` not behind a nearer return, :func:`visible`) and the counts
    ``<camera>/in_view``, ``<camera>/occluded``.  What the curb radius does not change: several
    associations of one frame with the same class images (semantics ``model`` and ``fused``'s
    wide corridor) share it."""
    out = {}
    for name, cam in cameras.items():
        if name not in semantics:
            continue
        uv, rng, ok = projected[name]
        ok = _sees_world(uv, ok, semantics[name])  # a copy: ok and where the camera sees the world
        stats = {f"{name}/in_view": int(ok.sum())}
        if zbuffer:
            vis = visible(uv, rng, ok, (cam.model.height, cam.model.width), window_px, margin_m, rel)
            stats[f"{name}/occluded"] = int((ok & ~vis).sum())
            ok = vis
        out[name] = (ok, stats)
    return out


def associate_frame(
    cloud: FusedCloud,
    cameras: dict,
    semantics: dict[str, np.ndarray],
    radius_px: float = 3.0,
    zbuffer: bool = True,
    window_px: int = 2,
    margin_m: float = 0.3,
    rel: float = 0.05,
    max_range_m: float | None = None,
    max_height_m: float | None = None,
    projected: dict | None = None,
    views: dict | None = None,
) -> FrameAssociation:
    """Curb candidates of one frame: points within ``radius_px`` of a curb pixel in any camera
    and, with ``max_height_m``, at most that far above the ground around them
    (:func:`height_above_ground` over the frame's cloud).  ``projected``:
    ``project_cameras(cloud.points, cameras, max_range_m)`` and ``views``: :func:`camera_views`
    of it with these semantics and z-buffer parameters, when the caller has them (several
    associations of one cloud; neither is modified).

    ``cameras``: name -> ``CameraSensor`` (extrinsic and model); ``semantics``: name -> class
    image ``(H, W)`` for the cameras of this frame.  A point seen as a candidate by two
    cameras is kept once, with the camera that puts it closest to a curb pixel.
    """
    names = list(cameras)
    best = np.full(len(cloud.points), np.inf, np.float32)
    best_cam = np.zeros(len(cloud.points), np.uint8)
    best_uv = np.zeros((len(cloud.points), 2), np.float32)
    best_rng = np.zeros(len(cloud.points), np.float32)
    stats = {
        "points": int(len(cloud.points)),
        "dropped_time": cloud.dropped_time,
        "dropped_nonfinite": cloud.dropped_nonfinite,
    }
    if projected is None:
        projected = project_cameras(cloud.points, cameras, max_range_m)
    if views is None:
        views = camera_views(cameras, semantics, projected, zbuffer, window_px, margin_m, rel)
    for ci, name in enumerate(names):
        if name not in semantics:
            continue
        uv, rng, _ = projected[name]
        ok, seen = views[name]
        stats.update(seen)
        d = curb_distance(uv, ok, curb_distance_map(semantics[name], radius_px=radius_px))
        better = d < best
        best[better] = d[better]
        best_cam[better] = ci
        best_uv[better] = uv[better]
        best_rng[better] = rng[better]
        stats[f"{name}/candidates"] = int((d <= radius_px).sum())
    index = np.flatnonzero(best <= radius_px)
    if max_height_m is not None and len(index):
        high = height_above_ground(cloud.points, cloud.points[index]) > max_height_m  # NaN: no ground seen, kept
        stats["above_ground"] = int(high.sum())
        index = index[~high]
    stats["candidates"] = int(len(index))
    return FrameAssociation(cloud, index, best_cam[index], best[index], best_uv[index], best_rng[index], stats)


def fuse_camera_lidar(
    camera: FrameAssociation,
    lidar_index: np.ndarray,
    step_m: np.ndarray,
    radius_px: float,
    confirm_m: float,
    flat_m: float,
) -> FrameAssociation:
    """Semantics ``fused``: the camera's candidates in a wide corridor (``camera`` associated with a
    radius larger than ``radius_px``) that the lidar detector marks, and those within ``radius_px``
    of a curb pixel unless the lidar saw a flat surface there (a ring-wise step under ``flat_m`` at the
    point and no lidar curb detection within ``confirm_m``: a curb-coloured stripe or shadow on the
    road).  Where the lidar saw nothing (occluded, out of its field) the camera's word stands."""
    cloud = camera.cloud
    marked = np.isin(camera.index, lidar_index)
    near = np.zeros(len(camera.index), bool)
    core = camera.pixel_dist <= radius_px
    if len(lidar_index) and core.any():
        d, _ = cKDTree(cloud.points[lidar_index]).query(cloud.points[camera.index[core]])
        near[core] = d <= confirm_m
    flat = step_m[camera.index] < flat_m  # NaN (no lidar feature there) is not flat
    keep = marked | (core & (near | ~flat))
    stats = {
        **camera.stats,
        "candidates": int(keep.sum()),
        "lidar/marked": int(marked.sum()),
        "lidar/flat_dropped": int((core & flat & ~near & ~marked).sum()),
    }
    return FrameAssociation(
        cloud,
        camera.index[keep],
        camera.camera[keep],
        camera.pixel_dist[keep],
        camera.uv[keep],
        camera.range_m[keep],
        stats,
    )
