"""Sparse pseudo-labels of a camera image from what a drive has without label images: the HD map's
curbs, the lidar, and the segmenter's own confident predictions.

A user's recording has no curb-labelled images, but it usually has an HD map (perhaps stale), poses,
extrinsics and lidar.  :func:`pseudo_labels` turns them into a label image in which most pixels are
*unlabeled* (class 0, which the training loss ignores) and the rest are labels one can trust:

1. **curb**: the map's curb top edges (sampled every ``sample_m``, :func:`map_curb_samples`) within
   ``max_range_m`` of the camera, projected with the pose and the extrinsics, each stretch between two
   samples of one curb filled as a quad from the top edge down to ``curb_height_m`` below it (the
   face) and back to ``curb_top_m`` behind it (the stone's top); samples hidden behind a closer
   lidar return (a z-buffer of the frame's points spread over ``zbuffer_window_px``, the
   association stage's depth test) are dropped; and the lidar curb detector's points (discs of
   ``lidar_px``), which see curbs the map may lack;
2. **road**: a strip on the trajectory's side of every visible curb sample, ``road_gap_m`` to
   ``road_gap_m + road_strip_m`` from the edge, at road level (a curb's road side is the side the
   vehicle drove on; round an island that is the outside);
3. **everything else the model is sure of**: the segmenter's own prediction where its probability is
   at least ``confidence`` and it is not curb (self-training keeps what the model already knows);
4. **the model's own extent** (``agree_px``): where the model sees a curb within ``agree_px`` of the
   map's, the pseudo-curb is the model's pixels there, not the drawn face and top (wider than a stone
   seen at a distance); the map's drawing stays where the model sees no curb within ``missed_px``
   (it missed the curb: what fine-tuning must teach it);
5. **unlabeled** within ``band_px`` of a curb pixel (where pose, calibration and map errors land:
   neither curb nor not-curb is certain there) and wherever the model is unsure; a predicted curb
   away from the map's curbs stays unlabeled too (it may be a curb the map lacks).

Everything here is pure (arrays in, a label image out); :mod:`curbkit.segmentation.adapt` reads the
drive, runs the model and fine-tunes it on these labels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from curbkit.algorithms.association import depth_buffer, pixels, project
from curbkit.algorithms.evaluation import sample_curbs
from curbkit.camera.base import CameraModel
from curbkit.classes import CLASS_ID, CURB
from curbkit.config import check_ranges

__all__ = ["PseudoLabelParams", "MapCurbSamples", "map_curb_samples", "pseudo_labels"]

ROAD, EGO = CLASS_ID["road"], CLASS_ID["ego_vehicle"]


@dataclass(frozen=True)
class PseudoLabelParams:
    sample_m: float = 0.1  # spacing of the map's curb samples
    max_range_m: float = 15.0  # map curbs farther from the camera are left unlabeled (a few pixels, pose errors)
    curb_height_m: float = 0.10  # the face drawn below the map's top edge (curbs stand 0.10-0.18 m)
    curb_top_m: float = 0.15  # the curbstone's top drawn behind the edge (a common curbstone width)
    road_gap_m: float = 0.1  # the road strip starts this far from the curb's edge ...
    road_strip_m: float = 0.8  # ... and is this wide
    band_px: int = 1  # unlabeled band round the curb pixels, at the label image's resolution
    lidar_px: int = 1  # radius of a lidar curb point's disc
    confidence: float = 0.9  # the model's own labels where its probability is at least this
    agree_px: int = 3  # > 0: where the model sees a curb within this of the map's, its curb is taken (0: the map's)
    missed_px: int = 8  # ... and the map's curb stays where the model sees none within this (it missed it)
    zbuffer_window_px: int = 2
    zbuffer_margin_m: float = 0.5
    zbuffer_rel: float = 0.05

    def __post_init__(self) -> None:
        check_ranges(
            self,
            sample_m="> 0",
            max_range_m="> 0",
            curb_height_m=">= 0",
            curb_top_m=">= 0",
            road_gap_m=">= 0",
            road_strip_m=">= 0",
            band_px=">= 0",
            lidar_px=">= 0",
            confidence="in [0, 1]",
            agree_px=">= 0",
            missed_px=">= 0",
            zbuffer_window_px=">= 0",
            zbuffer_margin_m=">= 0",
            zbuffer_rel=">= 0",
        )


@dataclass(frozen=True)
class MapCurbSamples:
    """Points along the map's curb top edges, in UTM, with the ground-plane unit vector from each
    towards the road and the index of its curb (quads never join two curbs)."""

    points: np.ndarray  # (N, 3) float64
    to_road: np.ndarray  # (N, 3) float64, z = 0
    curb: np.ndarray  # (N,) int


def map_curb_samples(curbs: list, trajectory_utm: np.ndarray, sample_m: float = 0.1) -> MapCurbSamples:
    """Samples of the map's curbs (``CurbLine``) and their road side: the side of the normal that
    faces the nearest trajectory point."""
    pts, ids, _ = sample_curbs(curbs, sample_m)
    if len(pts) == 0:
        return MapCurbSamples(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int))
    tangent = np.zeros_like(pts)
    for i in np.unique(ids):
        rows = np.flatnonzero(ids == i)
        tangent[rows, :2] = np.gradient(pts[rows, :2], axis=0) if len(rows) > 1 else (1.0, 0.0)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0], np.zeros(len(pts))])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-9)
    _, nearest = cKDTree(trajectory_utm[:, :2]).query(pts[:, :2])
    side = np.sign(np.einsum("ij,ij->i", normal[:, :2], trajectory_utm[nearest, :2] - pts[:, :2]))
    return MapCurbSamples(pts, normal * np.where(side == 0, 1.0, side)[:, None], ids)


def _quads(a: np.ndarray, b: np.ndarray, ok: np.ndarray, curb: np.ndarray) -> np.ndarray:
    """(Q, 4, 2) int32 pixel quads between consecutive samples of one curb, both ends valid."""
    j = np.flatnonzero(ok[:-1] & ok[1:] & (curb[:-1] == curb[1:]))
    quads = np.stack([a[j], a[j + 1], b[j + 1], b[j]], axis=1)
    return np.round(quads).astype(np.int32)


def pseudo_labels(
    shape: tuple[int, int],
    model: CameraModel,
    T_base_cam: np.ndarray,
    samples_base: np.ndarray,
    to_road_base: np.ndarray,
    curb_id: np.ndarray,
    cloud_base: np.ndarray,
    lidar_curb: np.ndarray,
    prediction: np.ndarray,
    probability: np.ndarray,
    params: PseudoLabelParams = PseudoLabelParams(),
) -> np.ndarray:
    """(H, W) uint8 pseudo-labels of one image (module docstring).  ``samples_base`` /
    ``to_road_base``: the map's curb samples and road directions in the base frame at the image's
    time; ``cloud_base``: the frame's lidar points there, ``lidar_curb`` the indices of those the
    lidar curb detector marks; ``prediction`` / ``probability``: the model's arg-max and its
    probability at ``shape``; the camera model projects at its own resolution, scaled to ``shape``."""
    p = params
    h, w = shape
    scale = np.array([w / model.width, h / model.height])
    labels = np.where((probability >= p.confidence) & (prediction != CURB), prediction, 0).astype(np.uint8)
    uv_c, rng_c, ok_c = project(cloud_base, T_base_cam, model)
    zbuf = depth_buffer(uv_c * scale, rng_c, ok_c, shape, p.zbuffer_window_px)

    def seen(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels of ``points`` at ``shape`` and whether each is in view, in range and not behind a lidar return."""
        uv, rng, ok = project(points, T_base_cam, model)
        uv = uv * scale
        ok &= rng <= p.max_range_m
        iu, iv = pixels(uv[ok], shape)
        ok[np.flatnonzero(ok)] = rng[ok] <= zbuf[iv, iu].astype(np.float64) * (1 + p.zbuffer_rel) + p.zbuffer_margin_m
        return uv, ok

    level = samples_base - [0.0, 0.0, p.curb_height_m]  # the road in front of the face
    uv_top, ok_top = seen(samples_base)
    uv_bot, ok_bot = seen(level)
    visible = ok_top & ok_bot
    curb = np.zeros(shape, np.uint8)
    cv2.fillPoly(curb, list(_quads(uv_top, uv_bot, visible, curb_id)), 1)
    if p.curb_top_m > 0:  # the stone's top, away from the road
        uv_back, ok_back = seen(samples_base - to_road_base * p.curb_top_m)
        cv2.fillPoly(curb, list(_quads(uv_top, uv_back, ok_top & ok_back, curb_id)), 1)
    iu, iv = pixels(uv_top[visible], shape)  # isolated samples (a curb seen for one step) too
    curb[iv, iu] = 1
    if len(lidar_curb):
        uv_l, ok_l = seen(cloud_base[lidar_curb])
        for u, v in np.round(uv_l[ok_l]).astype(int):
            cv2.circle(curb, (int(u), int(v)), p.lidar_px, 1, -1)

    road = np.zeros(shape, np.uint8)
    if p.road_strip_m > 0:  # a parked car over the strip hides it: the depth test drops those samples
        uv_n, ok_n = seen(level + to_road_base * p.road_gap_m)
        uv_f, ok_f = seen(level + to_road_base * (p.road_gap_m + p.road_strip_m))
        cv2.fillPoly(road, list(_quads(uv_n, uv_f, visible & ok_n & ok_f, curb_id)), 1)

    if p.agree_px > 0:
        curb = _agreed(curb, prediction == CURB, p.agree_px, p.missed_px)
    return _combine(labels, curb, road, p.band_px)


def _agreed(curb: np.ndarray, model_curb: np.ndarray, agree_px: int, missed_px: int) -> np.ndarray:
    """The curb mask where a good model and the map meet: the model's curb pixels within
    ``agree_px`` of the map's, and the map's own pixels only where the model sees no curb within
    ``missed_px`` (a curb it missed, which adaptation must teach it); the map's pixels between
    are left out (the map's drawn face and top are wider than a stone seen at a distance)."""

    def near(mask, r):
        return cv2.dilate(mask.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0

    mc = model_curb.astype(bool)
    return ((mc & near(curb, agree_px)) | ((curb > 0) & ~near(mc, missed_px))).astype(np.uint8)


def _combine(labels: np.ndarray, curb: np.ndarray, road: np.ndarray, band_px: int) -> np.ndarray:
    """The confident predictions ``labels`` with the curb and road masks drawn over them, and a band
    of ``band_px`` round the curb left unlabeled; the vehicle's own body stays what the model said."""
    k = 2 * band_px + 1
    band = cv2.dilate(curb, np.ones((k, k), np.uint8)) > 0
    ego = labels == EGO  # the vehicle's own body hides whatever the map puts behind it
    labels[band] = 0
    labels[(road > 0) & ~band] = ROAD
    labels[curb > 0] = CURB
    labels[ego] = EGO
    return labels
