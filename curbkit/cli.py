"""``python -m curbkit <verb>``: the command-line front end.

Verbs: ``generate`` (a built-in drive), ``info`` (what a drive holds), ``visualize``
(a drive as a rerun recording), ``run`` (the main job on the built-in drive).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from .paths import drive_dir, outputs_dir

__all__ = ["main"]


def _config(args):
    from .config import load_drive_config

    return load_drive_config(args.preset, args.config, seed=args.seed)


def cmd_generate(args) -> int:
    from .sim.drive import generate_drive

    cfg = _config(args)
    out = Path(args.out) if args.out else drive_dir(cfg.preset, cfg.seed)
    generate_drive(cfg, out, overwrite=args.overwrite, progress=not args.no_progress)
    print(out)
    return 0


def cmd_info(args) -> int:
    from .dataset import Drive

    with Drive.open(args.drive) as d:
        m = d.manifest
        print(f"drive      {args.drive}")
        if m:
            print(f"preset     {m.get('preset')} seed {m.get('seed')}  route {m.get('route_length_m')} m  "
                  f"{m.get('intersections')} intersections, {m.get('islands')} islands, "
                  f"{m.get('parked_cars')} parked cars")
        print(f"poses      {len(d.poses)} over {d.poses.end - d.poses.start:.2f} s (EPSG:{d.epsg})")
        for name in [*d.rig.cameras, *d.rig.lidars]:
            print(f"{name:<10} {d.count(name):6d} messages on {d.rig.sensor(name).topic}")
        print(f"hd map     {len(d.curbs)} curbs, {sum(c.length for c in d.curbs):.0f} m")
    return 0


def cmd_visualize(args) -> int:
    from .dataset import Drive
    from .viz import write_drive_recording

    with Drive.open(args.drive) as d:
        out = Path(args.out) if args.out else outputs_dir() / f"{Path(args.drive).name}.rrd"
        write_drive_recording(d, out, max_frames=args.max_frames, progress=not args.no_progress)
    print(out)
    return 0


def cmd_run(args) -> int:
    """The main job.  Stages so far: generate the built-in drive, write its recording."""
    from .dataset import Drive
    from .sim.drive import generate_drive
    from .viz import write_drive_recording

    cfg = _config(args)
    drive_path = drive_dir(cfg.preset, cfg.seed)
    out_dir = Path(args.out) if args.out else outputs_dir() / drive_path.name
    out_dir.mkdir(parents=True, exist_ok=True)
    progress = not args.no_progress
    logging.info("stage 1/2: drive -> %s", drive_path)
    generate_drive(cfg, drive_path, progress=progress)
    rrd = out_dir / "drive.rrd"
    logging.info("stage 2/2: recording -> %s", rrd)
    with Drive.open(drive_path) as d:
        write_drive_recording(d, rrd, progress=progress)
    print(rrd)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="curbkit", description=__doc__.splitlines()[0])
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="verb", required=True)

    def drive_config(sp):
        sp.add_argument("--preset", default="default", help="named preset: ci or default")
        sp.add_argument("--seed", type=int, default=None, help="random seed (route, sensors, noise)")
        sp.add_argument("--config", default=None, help="YAML file of overrides, e.g. 'errors: {camera_time_offset_s: 0.01}'")
        sp.add_argument("--no-progress", action="store_true")

    g = sub.add_parser("generate", help="generate a built-in drive")
    drive_config(g)
    g.add_argument("--out", default=None, help="output directory (default data/drives/<preset>-seed<seed>)")
    g.add_argument("--overwrite", action="store_true", help="replace an existing drive")
    g.set_defaults(func=cmd_generate)

    i = sub.add_parser("info", help="summarise a drive")
    i.add_argument("drive")
    i.set_defaults(func=cmd_info)

    v = sub.add_parser("visualize", help="write a drive as a rerun recording (.rrd)")
    v.add_argument("drive")
    v.add_argument("--out", default=None)
    v.add_argument("--max-frames", type=int, default=None)
    v.add_argument("--no-progress", action="store_true")
    v.set_defaults(func=cmd_visualize)

    r = sub.add_parser("run", help="the main job on the built-in drive")
    drive_config(r)
    r.add_argument("--out", default=None, help="output directory (default outputs/<preset>-seed<seed>)")
    r.set_defaults(func=cmd_run)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(message)s")
    from .config import ConfigError
    from .dataset import DriveError
    from .io.bag import BagError
    from .rig import CalibrationError

    try:
        return args.func(args)
    except (ConfigError, DriveError, BagError, CalibrationError, FileExistsError) as e:
        print(f"curbkit {args.verb}: error: {e}", file=sys.stderr)
        return 2
