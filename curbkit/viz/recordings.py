"""Whole recordings: a drive as it was recorded, and the main job's stages from their artifacts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
from tqdm.auto import tqdm

from curbkit.algorithms.ground_truth import CurbIndex
from curbkit.algorithms.route import route_position
from curbkit.classes import palette
from curbkit.geometry.arrays import group_rows
from curbkit.io.artifacts import Candidates, CurbClusters, FilteredCurbs
from curbkit.io.drive import Drive
from curbkit.io.hdmap import read_curbs_geojson
from curbkit.io.layout import RunLayout
from curbkit.io.records import Combination, EvaluationRow
from curbkit.viz.rerun_log import (
    CANDIDATES,
    CLUSTERS,
    FILTERED,
    FLEET,
    FLEET_OLD_MAP,
    curb_colors,
    default_blueprint,
    fleet_blueprint,
    image_path,
    log_camera_image,
    log_changes,
    log_drive_static,
    log_filtered,
    log_fleet_curbs,
    log_fleet_drive,
    log_points_world,
    log_pose,
    log_sweep,
    pipeline_blueprint,
    recording,
)

__all__ = ["write_drive_recording", "write_pipeline_recording", "write_fleet_recording", "log_evaluation"]


def write_drive_recording(drive: Drive, path: str | Path, max_frames: int | None = None, progress: bool = True) -> Path:
    """The drive as a recording: rig, trajectory, HD map, and per frame the pose, both
    sweeps and all camera images with their labels."""
    origin = drive.local_origin_utm
    cams = list(drive.rig.cameras)
    n = len(drive) if max_frames is None else min(max_frames, len(drive))
    t0 = drive.t0_ns * 1e-9
    with recording(path, "curbkit", default_blueprint(cams)) as rec:
        log_drive_static(rec, drive)
        for frame in tqdm(drive.frames(stop=n), total=n, desc="rerun", disable=not progress):
            rec.set_time("frame", sequence=frame.index)
            rec.set_time("sensor_time", timestamp=t0 + frame.stamp)
            if drive.poses.covers(frame.stamp):
                log_pose(rec, drive.poses.at(frame.stamp), origin)
            for sweep in frame.sweeps.values():
                log_sweep(rec, sweep)
            for image in frame.images.values():
                log_camera_image(rec, image)
    return Path(path)


def log_evaluation(
    rec: rr.RecordingStream, rows: list[EvaluationRow], curbs, trajectory: np.ndarray, combo: Combination
) -> None:
    """The evaluation as plots: per filter of the main semantics and method, the normalized L2 of every
    ground-truth segment against its position along the route (timeline ``route_m``) and precision
    and recall against the tolerance (timeline ``tolerance_cm``)."""
    pos = dict(zip([c.id for c in curbs], route_position(curbs, trajectory)))
    for r in rows:
        if (r.combination.semantics, r.combination.clustering) != (combo.semantics, combo.clustering):
            continue
        rec.reset_time()  # each series on its own timeline, none carrying another's time
        for seg in sorted(r.per_segment, key=lambda k: pos.get(k, 0.0)):
            if seg in pos:
                rec.set_time("route_m", sequence=int(round(pos[seg])))
                rec.log(
                    f"evaluation/segment_error/{r.combination.filter}",
                    rr.Scalars(r.per_segment[seg]["normalized_l2_m"]),
                )
        rec.reset_time()
        for at in r.pr_curve:
            rec.set_time("tolerance_cm", sequence=int(round(at.tolerance_m * 100)))
            rec.log(f"evaluation/precision/{r.combination.filter}", rr.Scalars(at.precision))
            rec.log(f"evaluation/recall/{r.combination.filter}", rr.Scalars(at.recall))
    rec.reset_time()


#: colours of the semantic sources' candidates (``world/curbs/candidates_by_source/<source>``)
#: the other clustering methods' final curbs in the recording: every n-th point (they are there to compare)
OTHERS_EVERY = 4
#: the static point layers keep one point per cell of this size (spheres of radius 0.04 m: the same picture)
VIEW_VOXEL_M = 0.08
#: class id -> RGB for the semantics images (256 entries: 255, unlabeled, and unused ids black)
PALETTE = np.zeros((256, 3), np.uint8)
PALETTE[: len(palette())] = palette()

SOURCE_COLORS = {"model": (0, 90, 255), "oracle": (40, 200, 60), "lidar": (255, 140, 0), "fused": (200, 0, 200)}


def view_thin(points_utm: np.ndarray, voxel_m: float) -> np.ndarray:
    """Row indices of one point per occupied ``voxel_m`` cell (the first): what a viewer draws with
    spheres of about that diameter looks the same, in a fraction of the bytes."""
    if len(points_utm) == 0 or voxel_m <= 0:
        return np.arange(len(points_utm))
    keys = np.floor((points_utm - points_utm.min(0)) / voxel_m).astype(np.int64)
    n = keys.max(0) + 1
    if float(np.prod(n.astype(np.float64))) < 2**62:  # one integer per cell: 10x faster than rows
        packed = keys[:, 0].copy()
        for k in range(1, keys.shape[1]):
            packed = packed * n[k] + keys[:, k]
        return np.sort(np.unique(packed, return_index=True)[1])
    return np.sort(np.unique(keys, axis=0, return_index=True)[1])


def _log_frames(
    rec, drive: Drive, cands: Candidates, clusters: CurbClusters, progress: bool, sources: dict | None = None
) -> None:
    """Per frame: the pose, the candidates coloured by the curb they joined (blue: in none), and the
    other semantic sources' candidates (``sources``: name -> Candidates; every :data:`OTHERS_EVERY`-th)."""
    origin, t0 = drive.local_origin_utm, drive.t0_ns * 1e-9
    n = int(cands.frame.max(initial=-1)) + 1
    rows_of = group_rows(cands.frame, n)
    colors = np.tile(np.array([[0, 90, 255]], np.uint8), (len(cands), 1))
    colors[clusters.points["candidate"]] = curb_colors(clusters.curb)[:, :3]
    by_source = {k: (c, group_rows(c.frame, n)) for k, c in (sources or {}).items()}
    stamps = dict(zip(cands.frames["index"].tolist(), cands.frames["stamp"].tolist()))
    for f in tqdm(sorted(stamps), desc="pipeline.rrd", unit="frame", disable=not progress):
        rec.set_time("frame", sequence=int(f))
        rec.set_time("sensor_time", timestamp=t0 + stamps[f])
        log_pose(rec, drive.poses.at(stamps[f]), origin)
        rows = rows_of[f] if f < n else np.zeros(0, int)
        log_points_world(rec, CANDIDATES, cands.points_utm[rows], origin, colors=colors[rows], radii=0.05)
        for name, (c, rows_of_c) in by_source.items():
            r = (rows_of_c[f] if f < n else np.zeros(0, int))[::OTHERS_EVERY]
            color = SOURCE_COLORS.get(name, (128, 128, 128))
            log_points_world(rec, f"{CANDIDATES}_by_source/{name}", c.points_utm[r], origin, colors=[color], radii=0.04)


def _log_images(rec, drive: Drive, cands: Candidates, semantics, with_labels: bool, image_every: int) -> None:
    """Every ``image_every``-th frame: the camera images, their semantics, the candidates' pixels."""
    cams = list(drive.rig.cameras)
    n = int(cands.frame.max(initial=-1)) + 1
    rows_of = group_rows(cands.frame, n)
    stamps = set(cands.frames["index"].tolist())
    for frame in drive.frames(step=image_every, with_labels=with_labels):
        if frame.index not in stamps:
            continue
        rec.set_time("frame", sequence=frame.index)
        rows = rows_of[frame.index] if frame.index < n else np.zeros(0, int)
        for name, im in frame.images.items():
            root = image_path(name)
            rec.log(f"{root}/rgb", rr.Image(im.image).compress(jpeg_quality=85))
            labels = im.labels if semantics is None else semantics(im)
            if labels is not None:  # coloured by class and JPEG-encoded: a tenth of the raw class image
                rec.log(f"{root}/semantics", rr.Image(PALETTE[labels]).compress(jpeg_quality=80))
            mine = rows[cands.camera[rows] == cams.index(name)] if name in cams else rows[:0]
            rec.log(f"{root}/candidates", rr.Points2D(cands.uv[mine], colors=[(0, 90, 255)], radii=2.5))


def _log_results(
    rec, drive: Drive, layout: RunLayout, combo: Combination, clusters: CurbClusters, methods
) -> np.ndarray:
    """Static results: every method's final curbs, the main method's filtered points and curves per
    filter, the main combination's points over the HD map and coloured by their error (returned)."""
    origin, sem, method = drive.local_origin_utm, combo.semantics, combo.clustering
    for m in methods:
        p = layout.curbs(sem, m)
        if p.exists():
            cl = clusters if m == method else CurbClusters.load(p)
            keep = view_thin(cl.points_utm, VIEW_VOXEL_M)
            every = 1 if m == method else OTHERS_EVERY  # the other methods for comparison: thinned further
            keep = keep[::every]
            log_points_world(
                rec,
                f"{CLUSTERS}_final/{m}",
                cl.points_utm[keep],
                origin,
                colors=curb_colors(cl.curb[keep]),
                radii=0.04 * np.sqrt(every),
                static=True,
            )
    pts = clusters.points_utm  # the main combination's points
    for fname in ("delaunay", "ransac"):
        p = layout.filtered(Combination(sem, method, fname))
        if not p.exists():
            continue
        fc = FilteredCurbs.load(p)
        if fname == combo.filter:
            pts = fc.points_utm
        log_filtered(rec, fc, fname, origin, keep=view_thin(fc.points_utm, VIEW_VOXEL_M))
    if drive.curbs and len(pts):
        shown = pts[view_thin(pts, VIEW_VOXEL_M)]
        d, _ = CurbIndex(drive.curbs).query(shown)
        palette = np.array([[40, 200, 60], [240, 220, 0], [255, 140, 0], [230, 30, 30]], np.uint8)
        colors = palette[np.digitize(d, [0.1, 0.2, 0.3], right=True)]
        log_points_world(rec, "world/evaluation/error", shown, origin, colors=colors, radii=0.04, static=True)
    return pts


def write_pipeline_recording(
    drive: Drive,
    layout: RunLayout,
    combo: Combination,
    rows: list[EvaluationRow] | None,
    methods=("dbscan",),
    semantics=None,
    sources=(),
    image_every: int = 10,
    progress: bool = True,
    path: str | Path | None = None,
    sink=None,
) -> Path:
    """Every stage of the main job in one recording (``pipeline.rrd``), from the artifacts of the
    run (so it is complete however many stages a re-run reused); ``sink`` also streams it to a
    viewer (:func:`curbkit.viz.observer.recording`).  Only the main combination shows in the 3-D
    view at first: the other methods' curbs, the other filter, the candidates by source and the error
    colouring are one click away.  Each point set is logged once; the static layers keep one point per
    :data:`VIEW_VOXEL_M` cell (the other methods' curbs every :data:`OTHERS_EVERY`-th of those), the other
    sources' candidates every :data:`OTHERS_EVERY`-th; images and semantics are JPEGs.

    * static: rig, trajectory, HD-map curbs (green);
    * per frame (timeline ``frame``): the pose, the main semantics' candidates coloured by the main
      method's curb they joined (blue: none), the candidates of every other semantic source in
      ``sources`` (``world/curbs/candidates_by_source/<source>``, colours :data:`SOURCE_COLORS`);
      every ``image_every``-th frame the camera images with the semantics (``semantics``, a semantic
      source run again on them; None: the drive's label images) and the candidates' pixels;
    * static results: every method's final curbs, the main method's filtered points (inliers)
      and curves per filter over the green HD map (the paper's Fig. 1), and the main combination's
      points coloured by their distance to the ground truth (green within 0.1 m, yellow 0.2,
      orange 0.3, red beyond);
    * with ``rows`` (Table II), the per-segment error along the route and precision / recall
      against the tolerance as plots (:func:`log_evaluation`).
    """
    cands = Candidates.load(layout.candidates(combo.semantics))
    clusters = CurbClusters.load(layout.curbs(combo.semantics, combo.clustering))
    path = Path(path) if path else layout.recording
    hidden = [f"{CLUSTERS}_final/{m}" for m in methods if m != combo.clustering]
    hidden += [f"{FILTERED}/{f}" for f in ("delaunay", "ransac") if f != combo.filter]
    hidden += [f"{CANDIDATES}_by_source", "world/evaluation/error"]
    with recording(path, "curbkit", pipeline_blueprint(list(drive.rig.cameras), hidden), sink=sink) as rec:
        log_drive_static(rec, drive)
        others = {  # the main semantics' candidates are CANDIDATES already
            k: Candidates.load(layout.candidates(k))
            for k in sources
            if k != combo.semantics and layout.candidates(k).exists()
        }
        _log_frames(rec, drive, cands, clusters, progress, others)
        if drive.rig.cameras:
            _log_images(rec, drive, cands, semantics, combo.semantics == "oracle", image_every)
        rec.reset_time()
        pts = _log_results(rec, drive, layout, combo, clusters, methods)
        if drive.curbs and len(pts) and rows:
            log_evaluation(rec, rows, drive.curbs, drive.poses.T_world_base[:, :3, 3], combo)
    return path


def write_fleet_recording(
    out: str | Path, paths: dict[str, np.ndarray], old_map: list | None = None, truth: list | None = None
) -> Path:
    """``out/fleet.rrd``: the old map, every drive's path and own curves, the merged curbs (coloured by
    support) and the changes found (and, on a built-in city, the true ones), all static, in UTM
    minus a local origin (the first path's start, rounded to 100 m)."""
    out = Path(out)
    origin = np.round(next(iter(paths.values()))[0], -2) * [1, 1, 0]
    with recording(out / "fleet.rrd", "curbkit-fleet", fleet_blueprint()) as rec:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if old_map:
            strips = [c.points_utm - origin for c in old_map]
            rec.log(FLEET_OLD_MAP, rr.LineStrips3D(strips, colors=[(150, 150, 150)], radii=0.03), static=True)
        for name, path in paths.items():
            curves = [c.points_utm for c in read_curbs_geojson(out / "drives" / name / "curbs_utm.geojson")[0]]
            log_fleet_drive(rec, name, curves, path, origin)
        log_fleet_curbs(rec, read_curbs_geojson(out / "curbs.geojson")[0], origin)
        if (out / "changes.geojson").is_file():
            log_changes(rec, read_curbs_geojson(out / "changes.geojson")[0], origin, f"{FLEET}/changes")
        if truth:
            log_changes(rec, truth, origin, f"{FLEET}/changes_truth")
    return out / "fleet.rrd"
