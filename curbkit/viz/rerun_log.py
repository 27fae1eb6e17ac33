"""rerun logging: one ``log_<thing>(rec, ...)`` per thing, on an explicit ``RecordingStream``.

Entity paths follow the transform tree (after rerun's nuScenes example) and live here as
constants.  3D content is logged in the drive's *local* frame (UTM minus
``drive.local_origin_utm``, which is logged as a text document at ``world/origin``),
because rerun stores positions as float32 and UTM northings would lose decimetres.
rerun has no fisheye camera model (rerun issue 2315), so fisheye images are 2D entities and
lidar points projected by curbkit are overlaid as ``Points2D`` in pixels.
Nothing here spawns a viewer: recordings are written to ``.rrd`` files.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import matplotlib
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from curbkit.algorithms.association import project
from curbkit.classes import CLASSES, curb_colors
from curbkit.io.drive import CameraImage, Drive, LidarSweep
from curbkit.io.files import atomic_path
from curbkit.io.hdmap import CurbLine
from curbkit.io.rig import Rig

__all__ = [
    "WORLD",
    "EGO",
    "HDMAP_CURBS",
    "TRAJECTORY",
    "CANDIDATES",
    "CLUSTERS",
    "FILTERED",
    "AXIS",
    "sensor_path",
    "image_path",
    "log_origin",
    "log_points_world",
    "depth_colors",
    "log_association",
    "log_accumulated_candidates",
    "log_training_step",
    "curb_colors",
    "log_tracker_frame",
    "log_curbs",
    "log_filtered",
    "log_filtered_curb",
    "recording",
    "default_blueprint",
    "log_annotation_context",
    "log_rig",
    "log_pose",
    "log_trajectory",
    "log_sweep",
    "log_camera_image",
    "log_hdmap_curbs",
    "log_drive_static",
]

WORLD = "world"
EGO = "world/ego"
HDMAP_CURBS = "world/hdmap/curbs"
TRAJECTORY = "world/trajectory"
ORIGIN_DOC = "world/origin"
CANDIDATES = "world/curbs/candidates"
CLUSTERS = "world/curbs/clusters"
FILTERED = "world/curbs/filtered"
AXIS = "world/curbs/axis"


def sensor_path(name: str) -> str:
    return f"{EGO}/{name}"


def image_path(camera: str) -> str:
    """Root of a camera's 2D entities: ``.../image/rgb``, ``.../image/labels``, ``.../image/lidar``."""
    return f"{EGO}/{camera}/image"


@contextmanager
def recording(
    path: str | Path, application_id: str = "curbkit", blueprint: rrb.Blueprint | None = None, sink=None
) -> Iterator[rr.RecordingStream]:
    """A recording streamed to ``path`` (written atomically: to a partial file unique to the process,
    renamed on success, removed on failure) and, with ``sink``, to a viewer as well: ``"spawn"``
    starts one, any other string is the gRPC URL of a running one ("" its default)."""
    with atomic_path(path, ".rrd") as tmp:
        rec = rr.RecordingStream(application_id)
        if sink is None:
            rec.save(tmp, default_blueprint=blueprint)
        else:
            if sink == "spawn":
                rr.spawn(connect=False)
            viewer = rr.GrpcSink(sink) if sink not in ("spawn", "") else rr.GrpcSink()
            rec.set_sinks(rr.FileSink(tmp), viewer, default_blueprint=blueprint)
        try:
            yield rec
            rec.flush()
        finally:
            rec.disconnect()


def default_blueprint(cameras: list[str]) -> rrb.Blueprint:
    views = [rrb.Spatial2DView(name=c, origin=image_path(c)) for c in cameras]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="world", origin=WORLD),
            rrb.Vertical(*views),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def pipeline_blueprint(cameras: list[str], hidden=()) -> rrb.Blueprint:
    """The main job's recording: the world, the cameras, and the evaluation plots; the entities
    ``hidden`` start switched off in the 3-D view (one click in the viewer's tree shows them)."""
    views = [rrb.Spatial2DView(name=c, origin=image_path(c)) for c in cameras]
    plots = rrb.Tabs(
        rrb.TimeSeriesView(name="error per segment along the route", origin="evaluation/segment_error"),
        rrb.TimeSeriesView(name="precision", origin="evaluation/precision"),
        rrb.TimeSeriesView(name="recall", origin="evaluation/recall"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                name="world", origin=WORLD, overrides={p: rrb.EntityBehavior(visible=False) for p in hidden}
            ),
            rrb.Vertical(*views, plots),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def log_annotation_context(rec: rr.RecordingStream) -> None:
    """The 24 semantic classes, for SegmentationImages and class_ids of points (static, at the root)."""
    rec.log("/", rr.AnnotationContext([(c.id, c.name, c.color) for c in CLASSES]), static=True)


def log_rig(rec: rr.RecordingStream, rig: Rig) -> None:
    """Static sensor extrinsics under ``world/ego`` and the vehicle body as a box."""
    rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for name, s in {**rig.cameras, **rig.lidars}.items():
        T = s.T_base_sensor
        rec.log(sensor_path(name), rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
    v = rig.vehicle
    center = (v.box_min + v.box_max) / 2
    rec.log(
        f"{EGO}/body",
        rr.Boxes3D(centers=[center], half_sizes=[(v.box_max - v.box_min) / 2], colors=[(200, 30, 30)]),
        static=True,
    )


def log_origin(rec: rr.RecordingStream, origin_utm: np.ndarray, epsg: int | None) -> None:
    rec.log(
        ORIGIN_DOC,
        rr.TextDocument(
            f"3D positions are UTM minus the local origin E={origin_utm[0]:.3f} N={origin_utm[1]:.3f} (EPSG:{epsg})"
        ),
        static=True,
    )


def log_pose(rec: rr.RecordingStream, T_utm_base: np.ndarray, origin_utm: np.ndarray) -> None:
    rec.log(EGO, rr.Transform3D(translation=T_utm_base[:3, 3] - origin_utm, mat3x3=T_utm_base[:3, :3]))


def log_trajectory(rec: rr.RecordingStream, T_utm_base: np.ndarray, origin_utm: np.ndarray) -> None:
    rec.log(
        TRAJECTORY,
        rr.LineStrips3D([T_utm_base[:, :3, 3] - origin_utm], colors=[(0, 200, 255)], radii=0.05),
        static=True,
    )


def log_sweep(rec: rr.RecordingStream, sweep: LidarSweep) -> None:
    """Raw points in the lidar frame (as recorded, with motion distortion), coloured by class
    when the drive carries ground-truth labels, else by intensity."""
    path = f"{sensor_path(sweep.sensor)}/points"
    if sweep.label is not None:
        rec.log(path, rr.Points3D(sweep.points, class_ids=sweep.label, radii=0.03))
    else:
        i = np.zeros(len(sweep)) if sweep.intensity is None else np.clip(sweep.intensity / 100.0, 0, 1)
        colors = (np.stack([i, i, i], 1) * 255).astype(np.uint8)
        rec.log(path, rr.Points3D(sweep.points, colors=colors, radii=0.03))


def log_camera_image(rec: rr.RecordingStream, image: CameraImage, jpeg_quality: int = 85) -> None:
    root = image_path(image.sensor)
    rec.log(f"{root}/rgb", rr.Image(image.image).compress(jpeg_quality=jpeg_quality))
    if image.labels is not None:
        rec.log(f"{root}/labels", rr.SegmentationImage(image.labels, opacity=0.4))


def log_hdmap_curbs(rec: rr.RecordingStream, curbs: list[CurbLine], origin_utm: np.ndarray) -> None:
    strips = [c.points_utm - origin_utm for c in curbs]
    colors = [(250, 200, 0) if c.properties.get("lowered") else (0, 220, 60) for c in curbs]
    rec.log(
        HDMAP_CURBS,
        rr.LineStrips3D(strips, colors=colors, radii=0.04, labels=[c.id for c in curbs], show_labels=False),
        static=True,
    )


def log_points_world(
    rec: rr.RecordingStream, path: str, points_utm: np.ndarray, origin_utm: np.ndarray, static: bool = False, **kwargs
) -> None:
    rec.log(path, rr.Points3D(np.asarray(points_utm, dtype=np.float64) - origin_utm, **kwargs), static=static)


def depth_colors(rng: np.ndarray, near: float = 2.0, far: float = 40.0) -> np.ndarray:
    """RGB uint8 per range, turbo colour map (near red, far blue)."""
    t = np.clip((np.log(np.maximum(rng, near)) - np.log(near)) / (np.log(far) - np.log(near)), 0, 1)
    return (matplotlib.colormaps["turbo_r"](t)[:, :3] * 255).astype(np.uint8)


def log_association(
    rec: rr.RecordingStream,
    frame,
    drive: Drive,
    cloud,
    result,
    semantics: dict,
    candidates_utm: np.ndarray,
    images: bool = True,
    max_points_2d: int = 20000,
) -> None:
    """One frame of the association stage: per camera (when ``images``) the image, its
    semantics, the projected lidar points coloured by range (at most ``max_points_2d``, an
    even subsample) and the candidates; the candidates in 3D in the base frame (under
    ``world/ego``) and in the world."""

    rec.set_time("frame", sequence=frame.index)
    rec.set_time("sensor_time", timestamp=drive.t0_ns * 1e-9 + frame.stamp)
    log_pose(rec, drive.poses.at(frame.stamp), drive.local_origin_utm)
    for ci, (name, cam) in enumerate(drive.rig.cameras.items() if images else ()):
        if name not in frame.images or name not in semantics:
            continue
        root = image_path(name)
        rec.log(f"{root}/rgb", rr.Image(frame.images[name].image).compress(jpeg_quality=85))
        rec.log(f"{root}/semantics", rr.SegmentationImage(semantics[name], opacity=0.35))
        uv, rng, ok = project(cloud.points, cam.T_base_sensor, cam.model)
        idx = np.flatnonzero(ok)
        idx = idx[:: max(1, len(idx) // max_points_2d)]
        rec.log(f"{root}/lidar", rr.Points2D(uv[idx], colors=depth_colors(rng[idx]), radii=1.0))
        mine = result.camera == ci
        rec.log(f"{root}/candidates", rr.Points2D(result.uv[mine], colors=[(0, 90, 255)], radii=2.5))
    rec.log(f"{EGO}/candidates", rr.Points3D(cloud.points[result.index], colors=[(0, 90, 255)], radii=0.05))
    log_points_world(rec, CANDIDATES, candidates_utm, drive.local_origin_utm, colors=[(0, 90, 255)], radii=0.05)


def log_accumulated_candidates(rec: rr.RecordingStream, candidates) -> None:
    origin = np.asarray(candidates.meta["local_origin_utm"])
    rec.log(
        f"{CANDIDATES}_accumulated",
        rr.Points3D(candidates.points_utm - origin, colors=[(0, 90, 255)], radii=0.04),
        static=True,
    )


def log_tracker_frame(
    rec: rr.RecordingStream,
    frame: int,
    tracker,
    roots: list[int],
    points_utm: np.ndarray,
    origin_utm: np.ndarray,
    events: list[dict],
) -> None:
    """One frame of the curb tracker: the frame's clusters coloured by the curb they joined,
    their boundary points, and merge events as text on the timeline."""
    rec.set_time("frame", sequence=frame)
    lab = tracker.labels_by_frame.get(frame)
    if lab is None or len(lab) == 0:
        return
    curb = np.where(lab >= 0, np.asarray(roots + [-1])[np.where(lab >= 0, lab, len(roots))], -1)
    log_points_world(rec, CLUSTERS, points_utm, origin_utm, colors=curb_colors(curb), radii=0.05)
    new = tracker.clusters[len(tracker.clusters) - len(roots) :]
    bnd = [c.boundary for c in new if len(c.boundary)]
    if bnd:
        log_points_world(
            rec, f"{CLUSTERS}/boundary", np.concatenate(bnd), origin_utm, colors=[(255, 0, 255)], radii=0.25
        )
    for e in events:
        rec.log("events/merges", rr.TextLog(f"frame {frame}: {e['kind']} of curbs {e['curbs']}", level="INFO"))


def log_curbs(rec: rr.RecordingStream, clusters) -> None:
    """The final curbs of the clustering stage, one stable colour per curb (static)."""
    origin = np.asarray(clusters.meta["local_origin_utm"])
    log_points_world(
        rec, f"{CLUSTERS}_final", clusters.points_utm, origin, colors=curb_colors(clusters.curb), radii=0.05
    )


def log_filtered(
    rec: rr.RecordingStream, filtered, name: str, origin_utm: np.ndarray, static: bool = True, keep=None
) -> None:
    """A filter's result: every curb's kept points in its colour (the rows ``keep`` of them, when
    given: a thinned view) and the curves (the axes)."""
    keep = slice(None) if keep is None else keep
    log_points_world(
        rec,
        f"{FILTERED}/{name}/points",
        filtered.points_utm[keep],
        origin_utm,
        colors=curb_colors(filtered.curb[keep]),
        radii=0.04,
        static=static,
    )
    strips = [c - origin_utm for pieces in filtered.curves() for c in pieces if len(c) >= 2]
    rec.log(f"{FILTERED}/{name}/curves", rr.LineStrips3D(strips, colors=[(255, 200, 0)], radii=0.06), static=static)


def log_filtered_curb(
    rec: rr.RecordingStream,
    curb: int,
    points_utm: np.ndarray,
    result,
    method: str,
    origin_utm: np.ndarray,
    max_edges: int = 20000,
) -> None:
    """One curb through a filter: its unfiltered points, inliers (green) and outliers (red),
    the axis (the medial axis or the fitted curve), and for Delaunay filtering the kept
    simplices' edges (subsampled to ``max_edges``) and the Voronoi subgraph (static)."""
    root = f"{FILTERED}/{method}/curb_{curb:04d}"
    colors = np.where(result.inliers[:, None], np.array([[40, 200, 60]]), np.array([[230, 40, 40]])).astype(np.uint8)
    rec.log(f"{root}/points", rr.Points3D(points_utm - origin_utm, colors=colors, radii=0.03), static=True)
    axis = result.axis - origin_utm
    if result.closed and len(axis) > 2:
        axis = np.vstack([axis, axis[:1]])
    strips = [axis] + [pc - origin_utm for pc in result.pieces]
    rec.log(f"{root}/axis", rr.LineStrips3D(strips, colors=[(255, 200, 0)], radii=0.05), static=True)
    d = result.diagnostics
    if method == "delaunay" and "kept" in d and d.get("dim") == 2:
        # kept triangles' edges and the Voronoi subgraph in the xy plane, at the points' median height
        tri = d["simplices"][d["kept"]]
        tri = tri[:: max(1, len(tri) * 3 // max_edges)]
        xy = d["coords"]
        off = np.array([*d["coords_origin"][:2], np.median(points_utm[:, 2])]) - origin_utm
        strips = [np.column_stack([xy[t[[0, 1, 2, 0]]], np.zeros(4)]) + off for t in tri]
        rec.log(f"{root}/simplices", rr.LineStrips3D(strips, colors=[(120, 120, 255)], radii=0.005), static=True)
        cc = d["circumcentres"]
        e = d["edges"][:max_edges]
        seg = [np.column_stack([cc[[a, b]], np.zeros(2)]) + off for a, b in e]
        rec.log(f"{root}/voronoi", rr.LineStrips3D(seg, colors=[(200, 0, 200)], radii=0.008), static=True)


def log_training_step(rec: rr.RecordingStream, entry: dict) -> None:
    """Training curves: the loss per step, validation IoUs when evaluated."""
    rec.set_time("step", sequence=entry["step"])
    rec.log("train/loss", rr.Scalars(entry["loss"]))
    rec.log("train/lr", rr.Scalars(entry["lr"]))
    if "val" in entry:
        rec.log("val/curb_iou", rr.Scalars(entry["val"]["curb_iou"]))
        rec.log("val/miou", rr.Scalars(entry["val"]["miou"]))


def log_drive_static(rec: rr.RecordingStream, drive: Drive) -> None:
    """What does not change over a drive: classes, rig, local origin, trajectory, HD-map curbs."""
    log_annotation_context(rec)
    log_rig(rec, drive.rig)
    log_origin(rec, drive.local_origin_utm, drive.epsg)
    log_trajectory(rec, drive.poses.T_world_base, drive.local_origin_utm)
    if drive.curbs:
        log_hdmap_curbs(rec, drive.curbs, drive.local_origin_utm)


FLEET = "world/fleet"
FLEET_OLD_MAP = "world/hdmap/old"
CHANGE_COLOURS = {"added": (40, 200, 60), "removed": (190, 60, 220), "moved": (255, 150, 0)}


def log_fleet_drive(rec: rr.RecordingStream, name: str, curves: list[np.ndarray], path: np.ndarray, origin_utm) -> None:
    """One drive of a fleet: its path and its own curves (what the single-drive job exported)."""
    root = f"{FLEET}/drives/{name}"
    rec.log(f"{root}/path", rr.LineStrips3D([path - origin_utm], colors=[(0, 150, 255)], radii=0.05), static=True)
    if curves:
        rec.log(f"{root}/curbs", rr.LineStrips3D([c - origin_utm for c in curves], radii=0.04), static=True)


def log_fleet_curbs(rec: rr.RecordingStream, curbs: list[CurbLine], origin_utm: np.ndarray) -> None:
    """The merged curbs, coloured by support (viridis over 1..max), labelled with their id and support."""
    support = np.array([c.properties["support"] for c in curbs], dtype=float)
    top = max(support.max(initial=1.0), 1.0)
    colours = (matplotlib.colormaps["viridis"](support / top)[:, :3] * 255).astype(np.uint8)
    labels = [f"{c.properties['curb_id']} ({c.properties['support']})" for c in curbs]
    strips = [c.points_utm - origin_utm for c in curbs]
    rec.log(f"{FLEET}/curbs", rr.LineStrips3D(strips, colors=colours, radii=0.08, labels=labels), static=True)


def log_changes(rec: rr.RecordingStream, changes: list[CurbLine], origin_utm: np.ndarray, path: str) -> None:
    """Changes (found or true) by kind, each a thick strip labelled with its kind and ids."""
    for kind, colour in CHANGE_COLOURS.items():
        mine = [c for c in changes if c.properties["change"] == kind]
        if mine:
            labels = [c.id for c in mine]
            strips = [c.points_utm - origin_utm for c in mine]
            rec.log(f"{path}/{kind}", rr.LineStrips3D(strips, colors=[colour], radii=0.25, labels=labels), static=True)


def fleet_blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(rrb.Spatial3DView(name="fleet", origin=WORLD), collapse_panels=True)
