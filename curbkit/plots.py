"""matplotlib figures for the notebooks (the notebooks define no functions of their own)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .classes import CLASSES, palette
from .dataset import Drive, Frame
from .geometry import transform_points

__all__ = ["plot_route", "plot_frame", "plot_sweeps_bev"]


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
