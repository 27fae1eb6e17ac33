"""``python -m curbkit <verb>``: the command-line front end.

Verbs: ``generate`` (a built-in drive), ``info`` (what a drive holds), ``visualize``
(a drive as a rerun recording), ``associate`` (curb candidates in UTM), ``cluster`` (curbs
from candidates), ``filter`` (outlier removal per curb), ``run`` (the main
job on the built-in drive), ``train``, ``evaluate-segmenter`` and ``adapt`` (the fisheye segmenter;
``adapt`` adapts it to a drive's own images without labels),
``kalibr`` (a Kalibr camchain into a rig file), ``import`` (a real ROS 2 bag into a drive directory),
``generate-city`` (one world, several drives through it and an old map of it) and ``fleet`` (many
drives into one map with stable ids and its changes against an old map, locally or on Ray).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from curbkit import __version__
from curbkit.algorithms.clustering import ClusterConfig
from curbkit.config import apply_overrides, load_overrides
from curbkit.errors import CurbkitError
from curbkit.fleet import ENGINES, FleetConfig, run_fleet
from curbkit.io.av2 import import_av2, is_av2_log
from curbkit.io.drive import Drive, DriveError
from curbkit.io.files import OutputLock, atomic_write_json
from curbkit.io.kalibr import rig_from_camchain
from curbkit.io.layout import RunLayout
from curbkit.io.recording import import_bag
from curbkit.io.rig import CalibrationError, Rig
from curbkit.observer import NULL_OBSERVER
from curbkit.paths import city_dir, drive_dir, outputs_dir, project_root, resolve_drive, shipped_model
from curbkit.pipeline import FILTERS, MAIN, METHODS, PipelineConfig, run_pipeline
from curbkit.sim.city import CityConfig, generate_city
from curbkit.sim.config import PRESETS, load_drive_config
from curbkit.sim.drive import generate_drive
from curbkit.sim.style import STYLES
from curbkit.stages.association import SEMANTICS, AssociationConfig, run_associate
from curbkit.stages.clustering import run_cluster
from curbkit.stages.filtering import FilterConfig, run_filter
from curbkit.viz.observer import RerunObserver, add_recording_args, recording_sink
from curbkit.viz.recordings import write_drive_recording
from curbkit.viz.rerun_log import default_blueprint

__all__ = ["main"]


def _config(args):
    cfg = load_drive_config(args.preset, args.config, seed=args.seed)
    if args.style is not None or args.style_seed is not None:
        look = {
            "style": cfg.render.style if args.style is None else args.style,
            "style_seed": cfg.render.style_seed if args.style_seed is None else args.style_seed,
        }
        cfg = apply_overrides(cfg, {"render": look})
    return cfg


def _drive_path(cfg) -> Path:
    """Where the built-in drive of ``cfg`` lives (a styled one under its own name)."""
    return drive_dir(cfg.preset, cfg.seed, cfg.render.style, cfg.render.style_seed)


def cmd_generate(args) -> int:
    cfg = _config(args)
    out = Path(args.out) if args.out else _drive_path(cfg)
    generate_drive(cfg, out, overwrite=args.overwrite, progress=not args.no_progress)
    print(out)
    return 0


def cmd_generate_city(args) -> int:
    city = CityConfig(drives=args.drives, styles=tuple(args.styles))
    out = Path(args.out) if args.out else city_dir(args.preset, args.seed)
    generate_city(
        load_drive_config(args.preset, args.config, seed=args.seed),
        city,
        out,
        args.overwrite,
        progress=not args.no_progress,
    )
    print(out)
    return 0


def cmd_fleet(args) -> int:
    cfg = FleetConfig(engine=args.engine, workers=args.workers, address=args.address)
    drives = [resolve_drive(d) for d in args.drives]
    summary = run_fleet(drives, Path(args.out), cfg, old_map=args.map, progress=not args.no_progress)
    m = summary["merge"]
    print(
        f"{m['drives']} drives, {m['curves_in']} curves -> {m['curbs']} curbs (version {m['version']}); "
        f"support histogram {m['support_histogram']}; changes {m['changes']}; "
        f"{summary['seconds']:.0f} s ({summary['seconds_drives']:.0f} s drives, {m['seconds']:.1f} s merge)"
    )
    for name, why in summary["failed"].items():
        print(f"drive {name} FAILED (left out; a re-run retries it): {why}", file=sys.stderr)
    files = "curbs.geojson, curb_ids.json, fleet.json" + (", changes.geojson" if args.map else "")
    print(f"outputs in {args.out}: {files}")
    return 0


def cmd_info(args) -> int:
    args.drive = resolve_drive(args.drive)
    with Drive.open(args.drive) as d:
        m = d.manifest
        print(f"drive      {args.drive}")
        if m:
            print(
                f"preset     {m.get('preset')} seed {m.get('seed')}  route {m.get('route_length_m')} m  "
                f"{m.get('intersections')} intersections, {m.get('islands')} islands, "
                f"{m.get('parked_cars')} parked cars"
            )
        print(f"poses      {len(d.poses)} over {d.poses.end - d.poses.start:.2f} s (EPSG:{d.epsg})")
        for name in [*d.rig.cameras, *d.rig.lidars]:
            print(f"{name:<10} {d.count(name):6d} messages on {d.rig.sensor(name).topic}")
        print(f"hd map     {len(d.curbs)} curbs, {sum(c.length for c in d.curbs):.0f} m")
    return 0


def cmd_visualize(args) -> int:
    args.drive = resolve_drive(args.drive)
    with Drive.open(args.drive) as d:
        out = Path(args.out) if args.out else outputs_dir() / f"{Path(args.drive).name}.rrd"
        write_drive_recording(d, out, max_frames=args.max_frames, progress=not args.no_progress)
    print(out)
    return 0


def _association_config(args):
    cfg = AssociationConfig()
    if getattr(args, "association_config", None):
        cfg = load_overrides(cfg, args.association_config)
    overrides = {}
    if getattr(args, "semantics", None):
        overrides["semantics"] = args.semantics
    if getattr(args, "radius_px", None) is not None:
        overrides["radius_px"] = args.radius_px
    return apply_overrides(cfg, overrides)


def cmd_associate(args) -> int:
    cfg = _association_config(args)
    args.drive = resolve_drive(args.drive)
    with Drive.open(args.drive) as d:
        run = RunLayout(outputs_dir() / Path(args.drive).name)
        out = Path(args.out) if args.out else run.association_dir(cfg.semantics)
        with OutputLock(out), recording_sink(args, blueprint=default_blueprint(list(d.rig.cameras))) as rec:
            path = run_associate(
                cfg, d, out, observer=_observer(rec), progress=not args.no_progress, overwrite=args.overwrite
            )
    print(path)
    return 0


def _observer(rec):
    """The stages' observer: rerun logging when the verb records, else none."""
    return NULL_OBSERVER if rec is None else RerunObserver(rec)


def _cluster_config(args):
    cfg = ClusterConfig()
    if getattr(args, "cluster_config", None):
        cfg = load_overrides(cfg, args.cluster_config)
    return apply_overrides(cfg, {"method": args.method} if getattr(args, "method", None) else {})


def cmd_cluster(args) -> int:
    cfg = _cluster_config(args)
    cands = Path(args.candidates)
    sem = cands.parent.name.removeprefix("associate-") if cands.parent.name.startswith("associate-") else ""
    out = Path(args.out) if args.out else cands.parent.parent / "-".join(["cluster", *filter(None, [sem]), cfg.method])
    with OutputLock(out), recording_sink(args) as rec:
        path = run_cluster(
            cfg, cands, out, observer=_observer(rec), progress=not args.no_progress, overwrite=args.overwrite
        )
    print(path)
    return 0


def cmd_filter(args) -> int:
    cfg = load_overrides(FilterConfig(), args.filter_config) if args.filter_config else FilterConfig()
    cfg = apply_overrides(cfg, {"method": args.method} if args.method else {})
    cfg.method_params()  # an unknown method stops here, named
    curbs = Path(args.curbs)
    out = Path(args.out) if args.out else curbs.parent.parent / f"{curbs.parent.name}-{cfg.method}"
    with OutputLock(out), recording_sink(args) as rec:
        path = run_filter(
            cfg, curbs, out, observer=_observer(rec), progress=not args.no_progress, overwrite=args.overwrite
        )
    print(path)
    return 0


def cmd_train(args) -> int:
    from curbkit.segmentation.train import TrainConfig, train

    cfg = load_overrides(TrainConfig(), args.config) if args.config else TrainConfig()
    out = Path(args.out) if args.out else outputs_dir() / "segmentation" / "run"
    print(train(cfg, out, progress=not args.no_progress))
    return 0


def cmd_evaluate_segmenter(args) -> int:
    from curbkit.segmentation.infer import Segmenter, evaluate_on_drive

    checkpoint = args.checkpoint or shipped_model()
    seg = Segmenter.load(checkpoint)
    args.drive = resolve_drive(args.drive)
    with Drive.open(args.drive) as d:
        result = evaluate_on_drive(seg, d, step=args.step, progress=not args.no_progress)
    result = {"checkpoint": str(checkpoint), "drive": str(args.drive), **result}
    text = json.dumps(result, indent=2)
    if args.out:
        Path(args.out).write_text(text)
    print(text)
    return 0


def cmd_adapt(args) -> int:
    from curbkit.segmentation.adapt import AdaptConfig, adapt
    from curbkit.segmentation.infer import Segmenter, evaluate_on_drive

    cfg = load_overrides(AdaptConfig(), args.config) if args.config else AdaptConfig()
    drive = resolve_drive(args.data)
    start = Path(args.checkpoint) if args.checkpoint else shipped_model()
    if args.evaluate:  # before minutes of adapting
        with Drive.open(drive) as d:
            if d.labels_dir is None or not d.labels_dir.is_dir():
                raise DriveError(f"{drive}: --evaluate scores on the drive's label images (labels/); it has none")
    out = adapt(drive, args.out, cfg, start, progress=not args.no_progress)
    if args.evaluate:  # after adapt, which never reads them: the drive's label images score both models
        scores = {}
        with Drive.open(drive) as d:
            for name, ckpt in (("before", start), ("after", out)):
                scores[name] = evaluate_on_drive(Segmenter.load(ckpt), d, step=args.evaluate_step, progress=False)
        meta = json.loads(out.with_suffix(".json").read_text())
        atomic_write_json(out.with_suffix(".json"), {**meta, "evaluation": scores})
        print(f"curb IoU before {scores['before']['curb_iou']:.3f}, after {scores['after']['curb_iou']:.3f}")
    print(out)
    return 0


def cmd_run(args) -> int:
    """The main job: the drive (generated, cached), segmentation with the shipped model, association,
    clustering (every method), both filters, evaluation, export, report and one recording."""
    cfg = _config(args)
    drive_path = Path(args.data) if args.data else _drive_path(cfg)
    out_dir = Path(args.out) if args.out else outputs_dir() / drive_path.name
    fmt = _data_format(drive_path, args.format) if args.data else "drive"  # a missing --data stops here
    config = PipelineConfig(
        semantics=(args.semantics,) if args.semantics else (),
        methods=(args.method,) if args.method else METHODS,
        filters=FILTERS,
        main=((args.semantics or MAIN[0]), (args.method or MAIN[1]), MAIN[2]),
        jobs=args.jobs,
        association=_association_config(args),  # a bad config file stops the run here, named
        cluster=_cluster_config(args),
        hdmap=Path(args.map) if args.map else None,
        viewer="spawn" if args.spawn else args.connect,
    )  # every name and value checked before anything is written
    with OutputLock(out_dir, "the main job"):  # from the import on: one run per output directory
        return _run_main(args, cfg, config, fmt, drive_path, out_dir)


def _run_main(args, cfg, config: PipelineConfig, fmt: str, drive_path: Path, out_dir: Path) -> int:
    progress = not args.no_progress
    if fmt == "bag":
        drive_path = _bag_drive(args, out_dir)
    elif fmt == "av2":  # lidar semantics alone: a lidar-only drive, every sweep a frame
        lidar_only = args.semantics == "lidar"
        drive_path = import_av2(
            drive_path,
            out_dir / ("drive-lidar" if lidar_only else "drive"),
            not args.no_progress,
            cameras=not lidar_only,
        )
    t0 = time.perf_counter()
    if args.data:  # a drive on disk (a converted recording or a generated drive): nothing to generate
        Drive.open(drive_path).close()  # a missing or malformed drive stops the run here, named
        logging.info("drive %s (given)", drive_path)
    else:
        logging.info("drive -> %s", drive_path)
        generate_drive(cfg, drive_path, progress=progress)
    result = run_pipeline(drive_path, out_dir, config, progress=progress)
    _print_run(result, config)
    names = [p.name for p in result.layout.deliverables if p.exists()]
    print(f"{time.perf_counter() - t0:.0f} s; outputs in {out_dir}: {', '.join(names)}")
    return 0


def cmd_import(args) -> int:
    """A real ROS 2 bag (curbkit.io.recording) or an Argoverse 2 log (curbkit.io.av2) into a drive directory."""
    if _data_format(Path(args.bag), args.format) == "av2":
        out = import_av2(args.bag, args.out, progress=not args.no_progress)
    else:
        if not args.rig:
            raise DriveError(f"{args.bag}: a ROS 2 bag needs its rig: --rig RIG.yaml")
        out = import_bag(args.bag, args.rig, args.out, hdmap=args.map, epsg=args.epsg, imu_topic=args.imu_topic)
    with Drive.open(out) as d:
        print(
            f"drive -> {out}: {len(d.rig.cameras)} cameras, {len(d.rig.lidars)} lidars, "
            f"{d.poses.times[-1] - d.poses.times[0]:.1f} s of poses in EPSG:{d.epsg}, "
            f"{len(d.curbs)} map curbs; run it with: python -m curbkit run --data {out}"
        )
    return 0


def _bag_drive(args, out_dir: Path) -> Path:
    """``run --data BAG --rig RIG``: the bag imported into ``<out>/drive`` first."""
    if not args.rig:
        raise DriveError(f"{args.data}: a ROS 2 bag needs its rig: --rig RIG.yaml (or import it first)")
    return import_bag(args.data, args.rig, out_dir / "drive", epsg=args.epsg, imu_topic=args.imu_topic)


def _is_bag(path: Path) -> bool:
    return path.suffix in (".mcap", ".db3") or (path.is_dir() and (path / "metadata.yaml").is_file())


#: what ``--data`` may be: a drive directory, a ROS 2 bag (with ``--rig``), an Argoverse 2 sensor log
DATA_FORMATS = ("drive", "bag", "av2")


def _data_format(path: Path, given: str | None) -> str:
    """``--format``, or what the path looks like (DATA_FORMATS)."""
    if given:
        return given
    if (path / "drive.yaml").is_file():
        return "drive"
    if is_av2_log(path):
        return "av2"
    if _is_bag(path):
        return "bag"
    raise DriveError(
        f"{path}: not a drive directory (no drive.yaml), an Argoverse 2 log (city_SE3_egovehicle.feather and "
        "sensors/lidar/) or a ROS 2 bag (metadata.yaml, .mcap, .db3); name it with --format drive|bag|av2"
    )


def cmd_kalibr(args) -> int:
    """A Kalibr camchain's cameras into a rig file (curbkit.io.kalibr)."""
    names = {}
    for item in args.names or []:
        key, sep, value = item.partition("=")
        if not sep or not key or not value:
            raise CalibrationError(f"--names {item!r}: expected CAMCHAIN_NAME=RIG_CAMERA, e.g. cam0=camera_fl")
        names[key] = value
    base = args.rig or project_root() / "data" / "rig.yaml"
    rig = rig_from_camchain(args.camchain, Rig.load(base), names=names, imu_is_base=args.imu_is_base)
    rig.save(args.out)
    for cam in rig.cameras.values():
        print(
            f"{cam.name}: {cam.model.kalibr_name} {cam.model.width}x{cam.model.height}, "
            f"fov {cam.model.fov_deg:.1f} deg, topic {cam.topic}"
        )
    print(f"rig -> {args.out}")
    return 0


def _print_run(result, config) -> None:
    """The counts per semantic source and the main method's rows."""
    for sem, fr in result.metrics["summary"]["frames"].items():
        print(
            f"{sem}: {fr['frames_read']} of {fr['frames_in_drive']} frames read, {fr['frames_skipped']} skipped, "
            f"{fr['images_skipped']} images skipped, {fr['images_without_curb_pixels']} images without curb pixels, "
            f"{fr['images_dropped_stamp']} images and {fr['sweeps_dropped']} sweeps dropped and "
            f"{fr['sweeps_reordered']} sweeps reordered for their stamps, "
            f"{fr['points_dropped_nonfinite']:,} non-finite points dropped "
            f"({fr['frames_with_nonfinite_points']} frames), "
            f"{fr['candidates']:,} candidates"
        )
        for reason in fr["skip_reasons"][:5]:
            print(f"  skipped: {reason}")
    for r in result.rows:
        if r.combination.clustering != config.main[1]:
            continue
        head = f"{r.combination.name}: {r.curbs_found} curbs, {r.detections:,} points"
        if not r.evaluated:
            print(f"{head}, {r.curve_length_m:.0f} m of curves (no HD map: not evaluated)")
            continue
        print(
            f"{head}, Chamfer {r.chamfer_auto_mean_m2:.4f} m² (median {r.chamfer_auto_median_m2:.4f}), "
            f"L2 {r.normalized_l2_m:.3f} m, precision@0.2 {r.points.at(0.2).precision:.3f}, "
            f"completeness {r.points.completeness:.3f}, filter outcomes {r.filter_status or '-'}"
        )


class _Help(argparse.RawDescriptionHelpFormatter):
    """Help with every real default shown (``(default: ...)``; not for flags and unset options)
    and the epilog's examples kept as written."""

    def _get_help_string(self, action) -> str:
        text = action.help or ""
        unset = action.default is None or action.default is False or action.default == argparse.SUPPRESS
        if "%(default)" in text or unset or not action.option_strings:
            return text
        return f"{text} (default: %(default)s)"


#: examples at the end of every verb's help, as a user would type them (from the repository root or anywhere)
EXAMPLES = {
    "generate-city": "python -m curbkit generate-city --preset ci --seed 0 --drives 4 --out data/cities/ci-seed0",
    "fleet": "python -m curbkit fleet data/cities/ci-seed0/drives/* --map data/cities/ci-seed0/hdmap_old.geojson "
    "--engine ray --workers 2 --out outputs/fleet/ci-seed0",
    "generate": "python -m curbkit generate --preset ci --seed 0\n"
    "python -m curbkit generate --preset ci --seed 3 --style dusk --style-seed 1   # -> data/drives/ci-seed3-dusk1",
    "info": "python -m curbkit info ci-seed0\npython -m curbkit info /path/to/drive",
    "visualize": "python -m curbkit visualize ci-seed0 --max-frames 20   # then: rerun outputs/ci-seed0.rrd",
    "associate": "python -m curbkit associate ci-seed0 --semantics oracle\n"
    "python -m curbkit associate ci-seed0 --semantics model --radius-px 3",
    "cluster": "python -m curbkit cluster outputs/ci-seed0/stages/associate-oracle/candidates.npz --method dbscan\n"
    "   # -> outputs/ci-seed0/stages/cluster-oracle-dbscan, the layout `run` uses",
    "filter": "python -m curbkit filter outputs/ci-seed0/stages/cluster-oracle-dbscan/curbs.npz --method delaunay\n"
    "python -m curbkit filter outputs/ci-seed0/stages/cluster-oracle-dbscan/curbs.npz --method ransac "
    "--filter-config ransac.yaml   # ransac.yaml: 'ransac: {residual_m: 0.1}'",
    "train": "python -m curbkit train --config my_train.yaml   # e.g. 'iterations: 200' and 'model: {backbone: lite0}'",
    "evaluate-segmenter": "python -m curbkit evaluate-segmenter ci-seed0 --step 2",
    "adapt": "python -m curbkit adapt --data data/drives/mine --out outputs/mine-segmenter.pt\n"
    "python -m curbkit adapt --data ci-seed11-evening-rain0 --out adapted.pt --evaluate   # scores before/after",
    "import": "python -m curbkit import run.mcap --rig rig.yaml --map curbs.geojson --out data/drives/mine\n"
    "python -m curbkit import /data/av2/sensor/val/<log_id> --out data/drives/av2-log",
    "kalibr": "python -m curbkit kalibr camchain.yaml --out my_rig.yaml --names cam0=camera_fl cam1=camera_fr",
    "run": "python -m curbkit run --preset ci --seed 0          # the main job on the ci drive (minutes)\n"
    "python -m curbkit run                                # the default drive (make run)\n"
    "python -m curbkit run --data data/drives/mine --semantics lidar --method dbscan\n"
    "python -m curbkit run --preset ci --spawn                # and watch pipeline.rrd in a rerun viewer",
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="curbkit",
        description=__doc__.splitlines()[0],
        epilog="python -m curbkit <verb> --help shows each verb's options, defaults and examples",
        formatter_class=_Help,
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging; errors with their traceback")
    p.add_argument("--version", action="version", version=f"curbkit {__version__}")
    sub = p.add_subparsers(dest="verb", required=True)

    def verb(name: str, **kw) -> argparse.ArgumentParser:
        examples = "examples:\n  " + EXAMPLES[name].replace("\n", "\n  ")
        return sub.add_parser(name, formatter_class=_Help, epilog=examples, **kw)

    def drive_config(sp):
        sp.add_argument("--preset", default="default", choices=sorted(PRESETS), help="named preset")
        sp.add_argument("--seed", type=int, default=None, help="random seed (route, sensors, noise)")
        sp.add_argument(
            "--style", default=None, choices=sorted(STYLES), help="the look (curbkit.sim.style; default: default)"
        )
        sp.add_argument("--style-seed", type=int, default=None, help="which look of the style (default 0)")
        sp.add_argument(
            "--config", default=None, help="YAML file of overrides, e.g. 'errors: {camera_time_offset_s: 0.01}'"
        )
        sp.add_argument("--no-progress", action="store_true")

    g = verb("generate", help="generate a built-in drive")
    drive_config(g)
    g.add_argument("--out", default=None, help="output directory (default data/drives/<preset>-seed<seed>)")
    g.add_argument("--overwrite", action="store_true", help="replace an existing drive")
    g.set_defaults(func=cmd_generate)

    i = verb("info", help="summarise a drive")
    i.add_argument("drive", help="a drive directory, or a name under data/drives (ci-seed0)")
    i.set_defaults(func=cmd_info)

    v = verb("visualize", help="write a drive as a rerun recording (.rrd)")
    v.add_argument("drive", help="a drive directory, or a name under data/drives (ci-seed0)")
    v.add_argument("--out", default=None, help="the recording (default outputs/<drive>.rrd)")
    v.add_argument("--max-frames", type=int, default=None, help="only the first N camera frames (default all)")
    v.add_argument("--no-progress", action="store_true")
    v.set_defaults(func=cmd_visualize)

    def association_options(sp):
        sp.add_argument(
            "--semantics",
            default=None,
            choices=SEMANTICS,
            help="model: the shipped segmenter | oracle: the label images | degraded: labels with errors | "
            "lidar: the lidar curb detector | fused: model checked by the lidar (associate: default oracle; "
            "run: default model, plus oracle when the drive has label images)",
        )
        sp.add_argument("--radius-px", type=float, default=None, help="association radius (default 3 px)")
        sp.add_argument("--association-config", default=None, help="YAML overrides of AssociationConfig")

    a = verb("associate", help="curb candidates: lidar points on curb pixels, in UTM")
    a.add_argument("drive", help="a drive directory, or a name under data/drives (ci-seed0)")
    association_options(a)
    a.add_argument(
        "--out", default=None, help="output directory (default outputs/<drive>/stages/associate-<semantics>)"
    )
    add_recording_args(a)
    a.add_argument("--overwrite", action="store_true")
    a.add_argument("--no-progress", action="store_true")
    a.set_defaults(func=cmd_associate)

    def cluster_options(sp):
        sp.add_argument(
            "--method", default=None, choices=METHODS, help="clustering method (cluster: default dbscan; run: all four)"
        )
        sp.add_argument("--cluster-config", default=None, help="YAML overrides of ClusterConfig")

    c = verb("cluster", help="curbs: clustering and frame-to-frame association of candidates")
    c.add_argument("candidates", help="a candidates.npz of the associate stage")
    cluster_options(c)
    c.add_argument(
        "--out", default=None, help="output directory (default: cluster-<semantics>-<method> beside the candidates')"
    )
    add_recording_args(c)
    c.add_argument("--overwrite", action="store_true")
    c.add_argument("--no-progress", action="store_true")
    c.set_defaults(func=cmd_cluster)

    f = verb("filter", help="outlier removal per curb: Delaunay (medial axis) or RANSAC")
    f.add_argument("curbs", help="a curbs.npz of the cluster stage")
    f.add_argument(
        "--method", default=None, choices=[m for m in FILTERS if m != "none"], help="filter (default: delaunay)"
    )
    f.add_argument(
        "--filter-config",
        default=None,
        help="YAML overrides of FilterConfig, e.g. 'method: ransac' and 'ransac: {residual_m: 0.1}'",
    )
    f.add_argument("--out", default=None, help="output directory (default: <curbs' directory>-<method> beside it)")
    add_recording_args(f)
    f.add_argument("--overwrite", action="store_true")
    f.add_argument("--no-progress", action="store_true")
    f.set_defaults(func=cmd_filter)

    t = verb("train", help="train the fisheye segmenter")
    t.add_argument("--config", default=None, help="YAML overrides of TrainConfig (curbkit/segmentation/train.py)")
    t.add_argument("--out", default=None, help="run directory (default outputs/segmentation/run); resumes if present")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=cmd_train)

    e = verb("evaluate-segmenter", help="pixel accuracy, per-class IoU and mIoU on a drive")
    e.add_argument("drive", help="a drive directory, or a name under data/drives (ci-seed0)")
    e.add_argument("--checkpoint", default=None, help="a segmenter checkpoint (default: the shipped model)")
    e.add_argument("--step", type=int, default=1, help="every step-th image")
    e.add_argument("--out", default=None, help="also write the JSON here")
    e.add_argument("--no-progress", action="store_true")
    e.set_defaults(func=cmd_evaluate_segmenter)

    ad = verb(
        "adapt",
        help="adapt the segmenter to a drive's own images without labels (batch-norm statistics; "
        "with 'iterations: N' in --config, fine-tuning on pseudo-labels from its HD map and lidar)",
    )
    ad.add_argument("--data", required=True, help="a drive directory with an HD map and lidar, or a name (ci-seed0)")
    ad.add_argument("--out", required=True, help="the adapted checkpoint (.pt; its provenance in .json beside it)")
    ad.add_argument("--checkpoint", default=None, help="the model to start from (default: the shipped model)")
    ad.add_argument("--config", default=None, help="YAML overrides of AdaptConfig (e.g. 'iterations: 100')")
    ad.add_argument("--evaluate", action="store_true", help="afterwards, score both models on the drive's label images")
    ad.add_argument("--evaluate-step", type=int, default=2, help="every step-th image for --evaluate")
    ad.add_argument("--no-progress", action="store_true")
    ad.set_defaults(func=cmd_adapt)

    def recording_options(sp):
        sp.add_argument("--format", choices=DATA_FORMATS, default=None, help="what --data is (default: detected)")
        sp.add_argument("--epsg", type=int, default=None, help="the UTM CRS of Odometry poses (e.g. 32633)")
        sp.add_argument("--imu-topic", default=None, help="orientation for NavSatFix poses (sensor_msgs/Imu)")

    im = verb(
        "import", help="a real ROS 2 bag or an Argoverse 2 log into a drive directory (topics, extrinsics, poses, CRS)"
    )
    im.add_argument("bag", help="rosbag2 directory, .mcap or .db3; or an Argoverse 2 sensor log directory")
    im.add_argument("--rig", default=None, help="a bag's rig YAML (missing topics and extrinsics are found in the bag)")
    im.add_argument("--map", default=None, help="HD map (GeoJSON or Lanelet2 .osm) to score against")
    im.add_argument("--out", required=True, help="the drive directory to write")
    im.add_argument("--no-progress", action="store_true")
    recording_options(im)
    im.set_defaults(func=cmd_import)

    k = verb("kalibr", help="import a Kalibr camchain YAML (any camera model) into a rig file")
    k.add_argument("camchain", help="Kalibr's camchain.yaml or camchain-imucam.yaml")
    k.add_argument(
        "--rig", default=None, help="the rig whose cameras it replaces or extends (default: the built-in rig)"
    )
    k.add_argument("--out", required=True, help="the new rig file")
    k.add_argument(
        "--names", nargs="*", default=None, help="CAMCHAIN=RIG pairs (cam0=camera_fl) where rostopics differ"
    )
    k.add_argument("--imu-is-base", action="store_true", help="the IMU frame is the base frame (uses T_cam_imu)")
    k.set_defaults(func=cmd_kalibr)

    gc = verb("generate-city", help="one world, several drives through it, and an older HD map of it")
    gc.add_argument("--preset", default="ci", choices=sorted(PRESETS), help="named preset of each drive")
    gc.add_argument("--seed", type=int, default=0, help="the world's seed")
    gc.add_argument("--drives", type=int, default=4, help="how many drives")
    gc.add_argument(
        "--styles", nargs="+", default=["default"], choices=sorted(STYLES), help="the drives' looks, in turn"
    )
    gc.add_argument("--config", default=None, help="YAML file of drive-config overrides")
    gc.add_argument("--out", default=None, help="the city directory (default data/cities/<preset>-seed<seed>)")
    gc.add_argument("--overwrite", action="store_true", help="replace drives generated with another config")
    gc.add_argument("--no-progress", action="store_true")
    gc.set_defaults(func=cmd_generate_city)

    fl = verb("fleet", help="many drives into one curb map with stable ids, and its changes against an old map")
    fl.add_argument("drives", nargs="+", help="drive directories (or names under data/drives)")
    fl.add_argument("--map", default=None, help="the old HD map (GeoJSON or Lanelet2 .osm) to detect changes against")
    fl.add_argument("--engine", default="local", choices=ENGINES, help="local: in this process; ray: Ray tasks")
    fl.add_argument("--workers", type=int, default=2, help="CPUs of the local Ray instance (one drive task each)")
    fl.add_argument("--address", default=None, help="an existing Ray cluster's address instead of a local instance")
    fl.add_argument("--out", required=True, help="the fleet's output directory (re-runs keep its curb ids)")
    fl.add_argument("--no-progress", action="store_true")
    fl.set_defaults(func=cmd_fleet)

    r = verb("run", help="the main job on the built-in drive (or --data DIR)")
    drive_config(r)
    r.add_argument(
        "--data",
        default=None,
        help="a drive directory, or a ROS 2 bag (with --rig), to run on instead of generating the preset's",
    )
    r.add_argument("--rig", default=None, help="the rig of a bag given as --data")
    recording_options(r)
    association_options(r)
    cluster_options(r)
    r.add_argument("--out", default=None, help="output directory (default outputs/<preset>-seed<seed>)")
    r.add_argument("--jobs", type=int, default=2, help="worker processes for the clustering / filtering branches")
    r.add_argument(
        "--map",
        default=None,
        help="your own HD map as ground truth: GeoJSON (LineString [Z], WGS84 or a named UTM CRS) or "
        "Lanelet2 .osm (curbstone / road_border ways); checked for a shift first",
    )
    add_recording_args(r, to_file=False, what="pipeline.rrd as it is written")
    r.set_defaults(func=cmd_run)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(message)s")

    try:
        return args.func(args)
    except (CurbkitError, FileExistsError) as e:  # a user's problem: the message, no traceback (-v: both)
        if args.verbose:
            raise
        print(f"curbkit {args.verb}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a file the user named or gave us to write: which file and why, not a traceback
        if args.verbose or e.filename is None:
            raise
        print(f"curbkit {args.verb}: error: {e.filename}: {e.strerror}", file=sys.stderr)
        return 2
