"""The README's picture, from a main job's outputs: ``python docs/figures.py [DRIVE] [RUN]``
(``make docs``; default: the default drive and ``outputs/default-seed0``, the output of ``make run``)."""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from curbkit.io.artifacts import FilteredCurbs
from curbkit.io.drive import Drive
from curbkit.io.layout import RunLayout
from curbkit.io.records import Combination
from curbkit.paths import outputs_dir, resolve_drive
from curbkit.pipeline import MAIN
from curbkit.report.plots import plot_curb_map

ZOOM = ((-300, -190), (-230, -140))  # an intersection with islands of the default drive (local metres)


def main() -> None:
    drive = resolve_drive(sys.argv[1] if len(sys.argv) > 1 else "default-seed0")
    run = Path(sys.argv[2]) if len(sys.argv) > 2 else outputs_dir() / drive.name
    with Drive.open(drive) as d:
        curbs, traj = d.curbs, d.poses.T_world_base[:, :3, 3].copy()
    f = FilteredCurbs.load(RunLayout(run).filtered(Combination(*MAIN)))
    lines = [c for pieces in f.curves() for c in pieces]
    fig, axes = plt.subplots(1, 2, figsize=(14, 6.2), gridspec_kw={"width_ratios": [1.25, 1]})
    origin = np.round(traj[0], -2) * [1, 1, 0]
    title = f"{drive.name}: {len(lines)} curves, {len(f.points_utm):,} curb points"
    plot_curb_map(curbs, traj, f.points_utm, lines, ax=axes[0], origin=origin, title=title)
    plot_curb_map(curbs, traj, f.points_utm, lines, ax=axes[1], origin=origin, title="zoom", max_points=400_000)
    axes[1].set_xlim(*ZOOM[0])
    axes[1].set_ylim(*ZOOM[1])
    fig.tight_layout()
    out = Path(__file__).parent / "images" / "curb_map.png"
    out.parent.mkdir(exist_ok=True)
    fig.savefig(out, dpi=80)
    print(out)


if __name__ == "__main__":
    main()
