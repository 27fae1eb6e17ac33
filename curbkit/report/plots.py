"""matplotlib figures for the notebooks (the notebooks define no functions of their own)."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection

from curbkit.algorithms.association import fuse, project
from curbkit.algorithms.route import route_position
from curbkit.classes import CLASSES, CURB, curb_colors, palette
from curbkit.geometry.transforms import transform_points
from curbkit.io.drive import Drive, Frame
from curbkit.io.records import EvaluationRow

__all__ = [
    "plot_route",
    "plot_sim_to_real",
    "plot_adaptation",
    "plot_frame",
    "plot_sweeps_bev",
    "plot_association",
    "plot_candidates_map",
    "plot_sweep_table",
    "plot_class_iou",
    "plot_predictions",
    "plot_curb_map",
    "plot_segment_errors",
    "plot_pr_tolerance",
    "plot_table2",
    "plot_lidar_curbs",
    "plot_lidar_features",
    "plot_range_scores",
]


def plot_route(drive: Drive, ax=None, title: str | None = None):
    """The driven trajectory and the HD-map curbs (local metres: UTM minus the drive's origin)."""
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 8))
    o = drive.local_origin_utm
    traj = drive.poses.T_world_base[:, :3, 3] - o
    for c in drive.curbs:
        p = c.points_utm - o
        kind = c.properties.get("kind", "curb")
        color = "tab:orange" if c.properties.get("lowered") else ("tab:purple" if kind == "island" else "tab:green")
        ax.plot(p[:, 0], p[:, 1], "-", color=color, lw=1.2)
    ax.plot(traj[:, 0], traj[:, 1], "-", color="tab:blue", lw=1.5)
    ax.plot(*traj[0, :2], "o", color="tab:blue")
    ax.plot([], [], color="tab:green", label="curb (HD map)")
    ax.plot([], [], color="tab:purple", label="island curb")
    ax.plot([], [], color="tab:orange", label="lowered curb")
    ax.plot([], [], color="tab:blue", label="bus trajectory (GNSS/INS)")
    ax.set_aspect("equal")
    ax.set_xlabel(f"easting - {o[0]:.0f} m")
    ax.set_ylabel(f"northing - {o[1]:.0f} m")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or f"{len(drive.curbs)} curb segments, {sum(c.length for c in drive.curbs):.0f} m of curb")
    return ax


def plot_frame(frame: Frame, alpha: float = 0.45):
    """Each camera's RGB image above its label image blended over it."""
    cams = list(frame.images)
    fig, axes = plt.subplots(2, len(cams), figsize=(6.5 * len(cams), 8.5), squeeze=False)
    pal = palette()
    for j, name in enumerate(cams):
        im = frame.images[name]
        axes[0, j].imshow(im.image)
        axes[0, j].set_title(f"{name}  t={frame.stamp:.2f} s")
        if im.labels is not None:
            blend = ((1 - alpha) * im.image + alpha * pal[im.labels]).astype(np.uint8)
            axes[1, j].imshow(blend)
            present = np.unique(im.labels)
            axes[1, j].set_title(", ".join(CLASSES[i].name for i in present if i), fontsize=7)
        for ax in axes[:, j]:
            ax.axis("off")
    fig.tight_layout()
    return fig


def plot_sweeps_bev(frame: Frame, drive: Drive, extent: float = 30.0, ax=None):
    """Bird's-eye view of the frame's sweeps in the base frame at the frame time, by class.

    Each point is moved with the pose at its own time (motion-corrected), which is why the
    curbs of both lidars line up."""
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 8))
    T_base_world = np.linalg.inv(drive.poses.at(frame.stamp))
    pal = palette() / 255.0
    for sweep in frame.sweeps.values():
        ok = drive.poses.covers(sweep.times)
        T = T_base_world[None] @ drive.poses.at(sweep.times[ok]) @ drive.rig.lidars[sweep.sensor].T_base_sensor
        p = transform_points(T, sweep.points[ok].astype(np.float64))
        c = pal[sweep.label[ok]] if sweep.label is not None else "k"
        ax.scatter(p[:, 0], p[:, 1], s=0.3, c=c)
    v = drive.rig.vehicle
    ax.add_patch(plt.Rectangle((v.box_min[0], v.box_min[1]), *(v.box_max - v.box_min)[:2], fill=False, color="r"))
    ax.set_xlim(-extent / 3, extent)
    ax.set_ylim(-extent / 1.5, extent / 1.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x forward (m)")
    ax.set_ylabel("y left (m)")
    ax.set_title("both sweeps, motion-corrected to the frame time, coloured by class")
    return ax


def plot_association(
    frame: Frame,
    drive: Drive,
    semantics: dict,
    candidates=None,
    camera: str | None = None,
    ax=None,
    max_range_m: float = 40.0,
):
    """The paper's Fig. 3 for one camera: the fisheye image, its curb pixels (red), every lidar
    point of the frame projected with the Kannala-Brandt model (coloured by range) and the
    curb candidates (blue)."""

    name = camera or next(iter(frame.images))
    im = frame.images[name]
    cam = drive.rig.cameras[name]
    if ax is None:
        _, ax = plt.subplots(figsize=(12, 7.5))
    img = im.image.copy()
    curb = semantics[name] == CURB
    img[curb] = (0.4 * img[curb] + 0.6 * np.array([255, 0, 0])).astype(np.uint8)
    ax.imshow(img)
    T_bl = {n: lid.T_base_sensor for n, lid in drive.rig.lidars.items()}
    cloud = fuse(frame.sweeps_in_window(), T_bl, list(drive.rig.lidars), drive.poses, frame.stamp)
    uv, rng, ok = project(cloud.points, cam.T_base_sensor, cam.model)
    ok &= rng < max_range_m
    ax.scatter(uv[ok, 0], uv[ok, 1], c=np.log(rng[ok]), cmap="turbo_r", s=0.15, alpha=0.6)
    if candidates is not None:
        sel = (candidates.frame == frame.index) & (np.asarray(candidates.meta["cameras"])[candidates.camera] == name)
        ax.scatter(candidates.uv[sel, 0], candidates.uv[sel, 1], s=2.0, c="#1f5cff")
    ax.set_xlim(0, cam.model.width)
    ax.set_ylim(cam.model.height, 0)
    ax.axis("off")
    ax.set_title(f"{name}, frame {frame.index}: curb pixels (red), lidar points by range, candidates (blue)")
    return ax


def plot_candidates_map(drive: Drive, candidates, ax=None, title: str | None = None):
    """Candidates (blue) over the HD-map curbs (green), in the drive's local frame."""
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 8))
    o = drive.local_origin_utm
    for c in drive.curbs:
        p = c.points_utm - o
        ax.plot(p[:, 0], p[:, 1], "-", color="tab:green", lw=1.0)
    q = candidates.points_utm - o
    ax.scatter(q[:, 0], q[:, 1], s=0.2, c="#1f5cff")
    ax.set_aspect("equal")
    ax.set_title(title or f"{len(candidates)} curb candidates (blue) and the HD map (green)")
    return ax


def plot_sweep_table(rows: list[dict], key: str):
    """Two panels: fraction within 0.3 m and candidate count against ``key``."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    x = [r[key] for r in rows]
    axes[0].plot(x, [r["within"] for r in rows], "o-", label="within 0.3 m of a curb")
    axes[0].plot(x, [r["coverage"] for r in rows], "s--", label="curb length covered")
    axes[0].set_ylim(0, 1.02)
    axes[0].set_xlabel(key)
    axes[0].legend()
    axes[1].plot(x, [r["points"] for r in rows], "o-")
    axes[1].set_xlabel(key)
    axes[1].set_ylabel("candidates")
    fig.tight_layout()
    return fig


def plot_class_iou(scores: dict, ax=None):
    """Per-class IoU (classes present in the ground truth), curb highlighted."""
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 3.5))
    names = list(scores["iou"])
    vals = [scores["iou"][n] for n in names]
    ax.bar(names, vals, color=["tab:red" if n == "curb" else "tab:blue" for n in names])
    ax.set_ylim(0, 1)
    ax.set_ylabel("IoU")
    ax.set_title(f"per-class IoU, mIoU {scores['miou']:.3f}, curb {scores['curb_iou']:.3f}")
    ax.tick_params(axis="x", rotation=60)
    return ax


def plot_predictions(images: list, predictions: np.ndarray, alpha: float = 0.5):
    """Each camera image with its ground-truth labels and the prediction, side by side."""
    pal = palette()
    fig, axes = plt.subplots(len(images), 2, figsize=(12, 3.8 * len(images)), squeeze=False)
    for i, (im, pred) in enumerate(zip(images, predictions)):
        for j, (lab, title) in enumerate(((im.labels, "ground truth"), (pred, "prediction"))):
            axes[i, j].imshow(((1 - alpha) * im.image + alpha * pal[lab]).astype(np.uint8))
            axes[i, j].set_title(f"{im.sensor} t={im.stamp:.2f} s: {title}")
            axes[i, j].axis("off")
    fig.tight_layout()
    return fig


def plot_adaptation(images: np.ndarray, pseudo: np.ndarray, before: np.ndarray, after: np.ndarray, alpha=0.5):
    """Per image (rows): the image, the pseudo-labels ``adapt`` trained on (unlabeled pixels left bare), the
    prediction of the model before and after adapting."""
    pal = palette()
    fig, axes = plt.subplots(len(images), 4, figsize=(20, 3.4 * len(images)), squeeze=False)
    for i, im in enumerate(images):
        lab = pseudo[i]
        overlay = np.where((lab > 0)[..., None], (1 - alpha) * im + alpha * pal[lab], im)
        panels = [(im, "image"), (overlay, "pseudo-labels (bare: ignored)")]
        panels += [((1 - alpha) * im + alpha * pal[p[i]], t) for p, t in ((before, "before adapt"), (after, "after"))]
        for ax, (img, title) in zip(axes[i], panels):
            ax.imshow(np.asarray(img).astype(np.uint8))
            ax.set_title(title)
            ax.axis("off")
    fig.tight_layout()
    return fig


def plot_clusters_map(
    points_utm: np.ndarray,
    labels: np.ndarray,
    curbs=None,
    origin_utm=None,
    ax=None,
    title: str | None = None,
    max_points: int = 200_000,
    boundary: np.ndarray | None = None,
):
    """Points in a random colour per cluster (noise grey), over the ground-truth curbs in thin
    black when given, like the paper's Fig. 4; ``boundary`` points as magenta crosses."""
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 8))
    o = np.asarray(points_utm.mean(0) if origin_utm is None else origin_utm)
    for c in curbs or []:
        p = c.points_utm - o
        ax.plot(p[:, 0], p[:, 1], "-", color="k", lw=0.5, alpha=0.6)
    idx = np.arange(len(points_utm))[:: max(1, len(points_utm) // max_points)]
    q = points_utm[idx] - o
    ax.scatter(q[:, 0], q[:, 1], s=0.5, c=curb_colors(labels[idx]) / 255.0)
    if boundary is not None and len(boundary):
        b = boundary - o
        ax.plot(b[:, 0], b[:, 1], "x", color="magenta", ms=9, mew=2)
    ax.set_aspect("equal")
    ax.set_title(title or f"{len(np.unique(labels[labels >= 0]))} clusters")
    return ax


def plot_score_sweep(values, rows: list[dict], xlabel: str, ax=None, target_ratio: tuple = (0.8, 1.2)):
    """Curbs found / ground-truth runs, purity and completeness against a parameter."""
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(values, [r["count_ratio"] for r in rows], "o-", label="curbs found / GT runs")
    ax.plot(values, [r["purity"] for r in rows], "s-", label="mean purity")
    ax.plot(values, [r["completeness"] for r in rows], "^-", label="mean completeness")
    ax.axhspan(*target_ratio, color="tab:blue", alpha=0.08)
    ax.set_xlabel(xlabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def plot_height_profile(
    s: np.ndarray, step: np.ndarray, gt_lowered: np.ndarray | None = None, low_m: float = 0.05, ax=None
):
    """The measured step height along a curb, the lowered threshold, and the ground truth's
    lowered sections shaded."""
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 2.8))
    ax.plot(s, step * 100, lw=1, label="measured step (cm)")
    ax.axhline(low_m * 100, color="tab:red", ls="--", lw=1, label="lowered below")
    if gt_lowered is not None:
        ax.fill_between(
            s,
            0,
            1,
            where=gt_lowered,
            color="tab:orange",
            alpha=0.3,
            transform=ax.get_xaxis_transform(),
            label="lowered in the HD map",
        )
    ax.set_xlabel("arc length along the curb (m)")
    ax.set_ylabel("cm")
    ax.legend(fontsize=8, loc="upper right")
    return ax


def markdown_table(rows: list[dict], floatfmt: str = ".3f") -> str:
    """A GitHub-flavoured markdown table of a list of dicts with the same keys."""
    if not rows:
        return ""
    keys = list(rows[0])
    fmt = lambda v: format(v, floatfmt) if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(keys) + " |", "|" + "|".join("---" for _ in keys) + "|"]
    lines += ["| " + " | ".join(fmt(r.get(k, "")) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def plot_ablation(result: dict, ax=None):
    """Curb IoU, curb accuracy and mIoU of the segmenter ablation runs (benchmarks/ablate_segmenter.py)."""
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 3.2))
    names = list(result["runs"])
    x = np.arange(len(names))
    for j, (key, label) in enumerate([("curb_iou", "curb IoU"), ("curb_accuracy", "curb accuracy"), ("miou", "mIoU")]):
        vals = [result["runs"][n][key] for n in names]
        bars = ax.bar(x + (j - 1) * 0.27, vals, 0.27, label=label)
        ax.bar_label(bars, fmt="%.2f", fontsize=7)
    ax.set_xticks(x, names, fontsize=8)
    ax.set_ylim(0, 1)
    ax.legend(loc="lower right", fontsize=8)
    h, w = result["image_size"]
    ax.set_title(f"test route {result['test_route']}, {result['iterations']} steps each, {h}x{w}")
    ax.figure.tight_layout()
    return ax


def plot_sim_to_real(result: dict, ax=None):
    """Curb IoU of each model on the held-out-style drive before and after ``adapt``, and on the default
    look before and after (benchmarks/sim_to_real.py; a baseline model only before)."""
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 3.4))
    runs = result["runs"]
    names = [Path(r["checkpoint"]).stem for r in runs]
    x = np.arange(len(runs))
    cols = [
        ("before", f"{result['drive']}, as shipped"),
        ("after", f"{result['drive']}, after adapt"),
        ("before_default_look", f"{result['default_look_drive']}, as shipped"),
        ("after_default_look", f"{result['default_look_drive']}, after adapt"),
    ]
    width = 0.8 / len(cols)
    for j, (key, label) in enumerate(cols):  # a baseline run (not adapted) has no "after" bars
        iou = [r[key]["curb_iou"] if key in r else np.nan for r in runs]
        bars = ax.bar(x + (j - 1.5) * width, iou, width, label=label)
        ax.bar_label(bars, labels=["" if np.isnan(v) else f"{v:.3f}" for v in iou], fontsize=7)
    ax.set_xticks(x, names, fontsize=8)
    ax.set_ylim(0, 1)
    ax.set_ylabel("curb IoU")
    ax.legend(loc="lower right", fontsize=7)
    ax.set_title(f"held-out style '{result['held_out_style']}' on an unseen route, and the default look")
    ax.figure.tight_layout()
    return ax


def plot_delaunay_steps(points_utm: np.ndarray, result, max_triangles: int = 6000):
    """The paper's Fig. 5 for one curb: the unfiltered cloud, the kept triangles, the Voronoi
    subgraph (circumcentres of kept simplices joined across shared faces) and the medial axis
    with the inliers.  Needs a 2D (``space="xy"``) Delaunay result."""

    d = result.diagnostics
    o = d["coords_origin"][:2]
    p = points_utm[:, :2] - o
    fig, axes = plt.subplots(1, 4, figsize=(18, 4.5), sharex=True, sharey=True)
    axes[0].scatter(p[:, 0], p[:, 1], s=1, c="0.3")
    axes[0].set_title(f"unfiltered: {len(p)} points")
    tri = d["simplices"][d["kept"]]
    tri = tri[:: max(1, len(tri) // max_triangles)]
    xy = d["coords"]
    segs = np.concatenate([xy[tri[:, [0, 1]]], xy[tri[:, [1, 2]]], xy[tri[:, [2, 0]]]])
    axes[1].add_collection(LineCollection(segs, colors="tab:blue", linewidths=0.2))
    axes[1].set_title(f"{len(d['kept'])} of {len(d['simplices'])} triangles under r = {d['radius_threshold']:.2f} m")
    cc = d["circumcentres"]
    e = d["edges"]
    axes[2].add_collection(LineCollection(cc[e], colors="tab:purple", linewidths=0.4))
    axes[2].set_title(f"Voronoi subgraph: {len(e)} edges")
    ax_xy = result.axis[:, :2] - o
    inl = result.inliers
    axes[3].scatter(p[~inl, 0], p[~inl, 1], s=2, c="tab:red", label=f"outliers ({(~inl).sum()})")
    axes[3].scatter(p[inl, 0], p[inl, 1], s=1, c="tab:green", label=f"inliers ({inl.sum()})")
    axes[3].plot(
        *(np.vstack([ax_xy, ax_xy[:1]]) if result.closed else ax_xy).T, "-", color="gold", lw=2, label="medial axis"
    )
    axes[3].legend(fontsize=7, markerscale=4)
    axes[3].set_title(f"kept within {d['keep_threshold']:.2f} m of the axis")
    for a in axes:
        a.set_aspect("equal")
        a.autoscale_view()
    fig.tight_layout()
    return fig


def plot_filter_comparison(points_utm: np.ndarray, delaunay, ransac, gt_lines=(), ax=None, origin=None, title=""):
    """The paper's Fig. 6: RANSAC inliers and Delaunay inliers against the ground-truth curve."""
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 5))
    o = points_utm[:, :2].mean(0) if origin is None else np.asarray(origin)[:2]
    p = points_utm[:, :2] - o
    ax.scatter(p[:, 0], p[:, 1], s=1, c="0.8", label="unfiltered")
    ax.scatter(
        p[ransac.inliers, 0], p[ransac.inliers, 1], s=2, c="tab:orange", label=f"RANSAC ({ransac.inliers.sum()})"
    )
    ax.scatter(
        p[delaunay.inliers, 0], p[delaunay.inliers, 1], s=1, c="tab:blue", label=f"Delaunay ({delaunay.inliers.sum()})"
    )
    for k, line in enumerate(gt_lines):
        q = line[:, :2] - o
        ax.plot(q[:, 0], q[:, 1], "-", color="tab:green", lw=1.5, label="ground truth" if k == 0 else None)
    ax.set_aspect("equal")
    ax.legend(fontsize=7, markerscale=4)
    ax.set_title(title)
    return ax


def summarise(
    rows: list[dict], by: str, method: str, key: str, shape: str | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Mean of ``key`` per value of ``by`` for one method (over the other axes, optionally one shape)."""
    sel = [r for r in rows if r["method"] == method and (shape is None or r["shape"] == shape)]
    xs = np.array(sorted({r[by] for r in sel}))
    ys = np.array([np.nanmean([r[key] for r in sel if r[by] == x]) for x in xs])
    return xs, ys


def plot_robustness(rows: list[dict], by: str, keys=("precision", "recall", "axis_error_m")):
    """Each method's mean precision / recall / axis error against noise or the outlier fraction."""
    methods = sorted({r["method"] for r in rows})
    colors = {m: f"C{i}" for i, m in enumerate(methods)}
    fig, axes = plt.subplots(1, len(keys), figsize=(5 * len(keys), 3.5))
    for ax, key in zip(axes, keys):
        for m in methods:
            xs, ys = summarise(rows, by, m, key)
            if np.isfinite(ys).any():
                ax.plot(xs * 100, ys, "o-", label=m, color=colors[m])
        ax.set_xlabel("lateral noise (cm)" if by == "noise_m" else "outliers (%)")
        ax.set_title(key.replace("_m", " (m)"))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_curb_map(
    curbs,
    trajectory: np.ndarray,
    points_utm: np.ndarray | None = None,
    lines=(),
    ax=None,
    title: str = "",
    max_points: int = 150_000,
    origin=None,
):
    """The paper's Fig. 1: the route (grey), the ground-truth curbs (green), the detected points
    (orange) and the exported curves (black) when given, local metres."""
    if ax is None:
        _, ax = plt.subplots(figsize=(11, 9))
    o = np.asarray(origin if origin is not None else np.round(trajectory[0], -2) * [1, 1, 0])
    t = np.asarray(trajectory) - o
    ax.plot(t[:, 0], t[:, 1], "-", color="0.75", lw=4, zorder=0, label="route")
    for k, c in enumerate(curbs):
        p = c.points_utm - o
        ax.plot(
            p[:, 0],
            p[:, 1],
            "-",
            color="tab:green",
            lw=1.6,
            zorder=1,
            label="ground truth (HD map)" if k == 0 else None,
        )
    if points_utm is not None and len(points_utm):
        q = points_utm[:: max(1, len(points_utm) // max_points)] - o
        ax.scatter(q[:, 0], q[:, 1], s=0.3, color="tab:orange", alpha=0.6, zorder=2, label="detected curb points")
    for k, line in enumerate(lines):
        p = np.asarray(line) - o
        ax.plot(p[:, 0], p[:, 1], "-", color="black", lw=0.9, zorder=3, label="exported curves" if k == 0 else None)
    ax.set_aspect("equal")
    ax.set_xlabel(f"easting - {o[0]:.0f} m")
    ax.set_ylabel(f"northing - {o[1]:.0f} m")
    ax.legend(loc="best", fontsize=8, markerscale=10)
    ax.set_title(title)
    return ax


def plot_segment_errors(per_filter: dict, curbs, trajectory: np.ndarray, ax=None, title: str = ""):
    """Normalized L2 (RMS distance, m) of every ground-truth segment against where along the
    route it lies, one series per filter (``per_filter``: name -> ``per_segment`` dict)."""
    if ax is None:
        _, ax = plt.subplots(figsize=(12, 4))
    pos = dict(zip([c.id for c in curbs], route_position(curbs, trajectory)))
    markers = {"none": "o", "delaunay": "s", "ransac": "^"}
    for name, per in per_filter.items():
        ids = [k for k in per if k in pos]
        if not ids:  # no segment of the map scored with this filter
            continue
        x = np.array([pos[k] for k in ids])
        y = np.array([per[k]["normalized_l2_m"] for k in ids])
        o = np.argsort(x)
        ax.plot(x[o], y[o], markers.get(name, "o") + "-", ms=3, lw=0.6, label=f"{name} (median {np.median(y):.3f} m)")
    ax.set_xlabel("position along the route (m)")
    ax.set_ylabel("normalized L2 per segment (m)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    ax.set_title(title)
    return ax


def plot_pr_tolerance(rows: list[EvaluationRow], ax=None, title: str = ""):
    """Precision (solid) and recall (dashed) of detected points against the distance tolerance,
    one colour per Table II row."""
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 4.5))
    for k, r in enumerate(rows):
        tol = [a.tolerance_m for a in r.pr_curve]
        color = f"C{k}"
        ax.plot(tol, [a.precision for a in r.pr_curve], "-", color=color, label=f"{r.combination.name} precision")
        ax.plot(tol, [a.recall for a in r.pr_curve], "--", color=color, label=f"{r.combination.name} recall")
    ax.axvline(0.2, color="0.6", lw=0.8)
    ax.set_xlabel("tolerance (m)")
    ax.set_ylabel("fraction")
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title)
    return ax


def plot_table2(
    rows: list[EvaluationRow],
    value=lambda r: r.chamfer_auto_median_m2,
    ax=None,
    title: str = "",
    ylabel: str = "Chamfer, median over curbs (m²)",
):
    """One bar per clustering method x filter of a metric of Table II (``value(row)``), per semantics."""
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 4))
    by = {(r.combination.semantics, r.combination.clustering, r.combination.filter): value(r) for r in rows}
    sems = list(dict.fromkeys(k[0] for k in by))
    methods = list(dict.fromkeys(k[1] for k in by))
    filters = list(dict.fromkeys(k[2] for k in by))
    width = 0.8 / (len(filters) * len(sems))
    for i, sem in enumerate(sems):
        for j, f in enumerate(filters):
            y = [by.get((sem, m, f), np.nan) for m in methods]
            x = np.arange(len(methods)) + (i * len(filters) + j) * width
            ax.bar(
                x,
                y,
                width,
                label=f"{sem} / {f}",
                color=f"C{j}",
                alpha=1.0 if i == 0 else 0.5,
                hatch="" if i == 0 else "//",
            )
    ax.set_xticks(np.arange(len(methods)) + 0.4 - width / 2)
    ax.set_xticklabels(methods)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(title or ylabel)
    return ax


def plot_lidar_curbs(points: np.ndarray, result, ax=None, extent: float = 25.0, title: str = ""):
    """Bird's-eye view of one sweep and the lidar curb detector's result: returns grey by height
    above the estimated ground, detections red, step candidates that were not kept orange."""
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 8))
    h = np.nan_to_num(result.height_m, nan=1.0)
    ax.scatter(points[:, 0], points[:, 1], s=0.3, c=np.clip(h, -0.2, 0.6), cmap="Greys", vmin=-0.3, vmax=0.8)
    cand = (result.score > 0) & ~result.mask
    ax.scatter(points[cand, 0], points[cand, 1], s=2, c="tab:orange", label="step, not kept")
    ax.scatter(points[result.mask, 0], points[result.mask, 1], s=3, c="tab:red", label="curb")
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=7, markerscale=4)
    ax.set_title(title or f"{int(result.mask.sum()):,} curb returns of {len(points):,} ({result.status})")
    return ax


def plot_lidar_features(points: np.ndarray, result, axs=None, extent: float = 25.0):
    """One sweep's ground and curb features in a bird's-eye view: the height above the estimated
    ground (left; grey where a cell has no ground) and the ring-wise height step (right; where a
    point is in the height band and has one), each with the detections outlined."""
    if axs is None:
        _, axs = plt.subplots(1, 2, figsize=(15, 7))
    h, step = result.height_m, result.step_m if result.step_m is not None else np.full(len(points), np.nan)
    panels = ((h, "height above ground (m)", -0.1, 0.5, "viridis"), (step, "ring-wise step (m)", 0.0, 0.3, "magma_r"))
    for ax, (v, label, lo, hi, cmap) in zip(axs, panels):
        ok = np.isfinite(v)
        ax.scatter(points[~ok, 0], points[~ok, 1], s=0.2, c="0.85")
        sc = ax.scatter(points[ok, 0], points[ok, 1], s=0.4, c=np.clip(v[ok], lo, hi), cmap=cmap, vmin=lo, vmax=hi)
        ax.scatter(points[result.mask, 0], points[result.mask, 1], s=6, facecolors="none", edgecolors="red", lw=0.5)
        plt.colorbar(sc, ax=ax, shrink=0.7, label=label)
        ax.set_xlim(-extent, extent)
        ax.set_ylim(-extent, extent)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(label + ", detections circled")
    return axs


def plot_range_scores(scores: dict, axs=None, title: str = ""):
    """Precision (by the points' range from their sensor) and recall (of the map's curb length, by
    distance from the route) per range bin, one line per source (``scores``: name ->
    :func:`curbkit.algorithms.ground_truth.range_scores`; its last, all-range entry left out)."""
    if axs is None:
        _, axs = plt.subplots(1, 2, figsize=(12, 4))
    for name, bins in scores.items():
        b = bins[:-1]
        x = [0.5 * (r["lo_m"] + r["hi_m"]) for r in b]
        axs[0].plot(x, [r["precision"] for r in b], "o-", label=name)
        axs[1].plot(x, [r["recall"] for r in b], "o-", label=name)
    for ax, what in zip(
        axs, ("precision (points by range from the sensor)", "recall (curb by distance from the route)")
    ):
        ax.set_xlabel("range (m), bin centres")
        ax.set_ylabel(what.split(" ")[0])
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"{title} {what}".strip())
    return axs


def plot_clustering_search(rows: list[dict], chosen: dict[str, dict] | None = None, ax=None):
    """The clustering search (:func:`curbkit.stages.tuning.search_clustering`): each parameter set's
    mean completeness of the ground-truth runs against the mean purity of its curbs, one colour per
    method, the marker size its count agreement; the chosen set of each method ringed."""
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 5))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for k, m in enumerate(methods):
        mine = [r for r in rows if r["method"] == m]
        agree = np.array([min(r["count_ratio"], 1 / r["count_ratio"]) if r["count_ratio"] > 0 else 0 for r in mine])
        ax.scatter(
            [r["purity"] for r in mine],
            [r["completeness"] for r in mine],
            s=20 + 120 * agree,
            color=f"C{k}",
            alpha=0.7,
            label=m,
        )
        if chosen and m in chosen:
            ax.scatter(chosen[m]["purity"], chosen[m]["completeness"], s=260, facecolors="none", edgecolors=f"C{k}")
    ax.set_xlabel("mean purity of the curbs")
    ax.set_ylabel("mean completeness of the ground-truth runs")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, title="size: count agreement", title_fontsize=8)
    return ax


def plot_seed_spread(per_seed: dict, metrics: list[str] | None = None, axes=None):
    """Table II's main rows across drives of several seeds (``benchmarks/bench_seeds.py``'s
    ``per_seed``: seed -> filter -> metric -> value): one panel per metric, one column of dots per
    filter (one dot per seed), the mean as a bar; Chamfer on a log scale."""
    seeds = list(per_seed)
    filters = list(next(iter(per_seed.values())))
    metrics = metrics or list(next(iter(next(iter(per_seed.values())).values())))
    if axes is None:
        _, axes = plt.subplots(1, len(metrics), figsize=(2.6 * len(metrics), 3.2))
    for ax, m in zip(np.atleast_1d(axes), metrics):
        for k, f in enumerate(filters):
            v = np.array([per_seed[s][f][m] for s in seeds], float)
            ax.bar(k, v.mean(), color=f"C{k}", alpha=0.35)
            ax.scatter(np.full(len(v), k) + np.linspace(-0.15, 0.15, len(v)), v, color=f"C{k}", s=14, zorder=3)
        ax.set_xticks(range(len(filters)), filters, rotation=30, fontsize=8)
        ax.set_title(m, fontsize=9)
        if m.startswith("chamfer"):
            ax.set_yscale("log")
        ax.grid(alpha=0.3, axis="y")
    return axes
