"""Every CLI verb, through ``curbkit.cli.main`` and once through ``python -m curbkit``."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from curbkit.cli import main
from curbkit.io.layout import RunLayout
from curbkit.io.records import Combination

#: cv2.fisheye.projectPoints throughput (1M points, best of 5) on the machine where the main job's
#: budget was set (docs/measurements.md "Projection and semantic association": 8.1 M points/s, the job 195 s)
REFERENCE_PTS_PER_S = 8.1e6


def machine_factor() -> float:
    """How much slower this machine is than the budget's (at least 1): the same OpenCV reference,
    measured now, so a budget means the same on a slower machine ("ratios against a reference")."""
    import time

    import cv2

    rng, n = np.random.default_rng(0), 1_000_000  # the points of benchmarks/bench_camera.py
    theta, phi = np.arccos(rng.uniform(np.cos(np.radians(89.0)), 1.0, n)), rng.uniform(-np.pi, np.pi, n)
    pts = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)
    pts = (pts * rng.uniform(0.5, 80.0, (n, 1))).reshape(-1, 1, 3)
    K, D, zero = np.array([[310.0, 0, 511.5], [0, 310.0, 319.5], [0, 0, 1]]), np.zeros(4), np.zeros(3)
    best = np.inf
    for _ in range(5):
        t = time.perf_counter()
        cv2.fisheye.projectPoints(pts, zero, zero, K, D)
        best = min(best, time.perf_counter() - t)
    return max(1.0, REFERENCE_PTS_PER_S * best / len(pts))


def _rrd_verify(path: Path) -> None:
    rerun = Path(sys.executable).with_name("rerun")
    exe = str(rerun) if rerun.exists() else shutil.which("rerun")
    out = subprocess.run([exe, "rrd", "verify", str(path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_generate_info_visualize(tmp_path, tiny_overrides, capsys):
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(tiny_overrides))
    out = tmp_path / "drive"
    assert main(["generate", "--preset", "ci", "--config", str(cfg), "--out", str(out), "--no-progress"]) == 0
    assert (out / "drive.yaml").is_file() and (out / "bag" / "metadata.yaml").is_file()
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "lidar_fl" in text and "camera_fr" in text and "hd map" in text
    rrd = tmp_path / "drive.rrd"
    assert main(["visualize", str(out), "--out", str(rrd), "--max-frames", "2", "--no-progress"]) == 0
    _rrd_verify(rrd)


def test_bad_input_exits_2_with_a_message(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("route: {lenght_m: 3}\n")
    assert main(["generate", "--preset", "ci", "--config", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "did you mean 'length_m'" in capsys.readouterr().err
    assert main(["info", str(tmp_path)]) == 2
    assert "drive.yaml is missing" in capsys.readouterr().err


def test_run_the_main_job_on_the_ci_drive(ci_drive_dir, tmp_path, capsys):
    """The main job end to end: every output, one recording with every stage, within the ci
    drive's 2-minute budget; a re-run (here through --data) reuses every finished stage."""
    import json
    import time

    import rerun.chunk as rrc

    from curbkit.algorithms.optics import optics_ordering
    from curbkit.lidar import detect_curbs
    from curbkit.sim.scans import street_scan

    # the numba kernels compile once per machine (about 15 s, then cached): not part of the job's time
    detect_curbs(*street_scan(channels=16)[:2])
    budget = 120.0 * machine_factor()
    optics_ordering(np.random.default_rng(0).normal(size=(50, 3)), 5, 1.0)
    t = time.perf_counter()
    assert main(["run", "--preset", "ci", "--out", str(tmp_path), "--no-progress"]) == 0
    first = time.perf_counter() - t
    # four semantic sources x four methods x three filters (48 combinations): 195 s on this 2-core
    # machine before the speed work, 49-56 s after it (bench_pipeline)
    assert first < budget, f"the main job took {first:.0f} s on the ci drive (budget {budget:.0f} s = 120 s x machine)"
    printed = capsys.readouterr().out
    assert "frames read" in printed and "model/dbscan/delaunay" in printed
    for name in (
        "table2.md",
        "table2.json",
        "metrics.json",
        "curbs.geojson",
        "curbs_utm.geojson",
        "curbs.osm",
        "report.md",
        "report/fig1_map.png",
        "report/segment_error.png",
        "report/pr_tolerance.png",
        "pipeline.rrd",
    ):
        assert (tmp_path / name).is_file(), name
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert len(m["combinations"]) == 4 * 4 * 3  # model, oracle, lidar, fused x four methods x three filters
    assert "| lidar | dbscan | delaunay |" in (tmp_path / "table2.md").read_text()
    assert (m["main_combination"]["semantics"], m["main"]["filter"]) == ("model", "delaunay")
    assert m["summary"]["frames"]["model"]["frames_read"] > 0
    # the segmenter's class images are stored by its association (the recording shows those)
    stored = sorted((tmp_path / "stages" / "associate-model" / "labels").glob("camera_*/*.png"))
    assert len(stored) == 2 * m["summary"]["frames"]["model"]["frames_read"]
    report = (tmp_path / "report.md").read_text()
    assert "report/fig1_map.png" in report and "| ★ model | dbscan | delaunay |" in report
    _rrd_verify(tmp_path / "pipeline.rrd")
    chunks = list(rrc.RrdReader(tmp_path / "pipeline.rrd").stream())
    paths = {ch.entity_path for ch in chunks}
    for ch in chunks:  # every plot series on its own timeline: none inherits another's time
        if ch.entity_path.startswith("/evaluation/"):
            own = "route_m" if "segment_error" in ch.entity_path else "tolerance_cm"
            assert set(ch.timeline_names) - {"log_time", "log_tick"} == {own}, ch.entity_path
    assert "/world/curbs/candidates_by_source/model" not in paths  # the main source's are /world/curbs/candidates
    # one copy of each point set: the candidates per frame carry their curb's colour (no separate clusters
    # layer), the main combination's points once (its filter's layer; the error colouring apart, thinned)
    assert "/world/curbs/clusters" not in paths and "/world/evaluation/detections" not in paths
    for p in (
        "/world/hdmap/curbs",
        "/world/trajectory",
        "/world/curbs/candidates",
        "/world/curbs/candidates_by_source/lidar",
        "/world/curbs/candidates_by_source/fused",
        "/world/ego/camera_fl/image/rgb",
        "/world/ego/camera_fl/image/semantics",
        "/world/curbs/clusters_final/optics",
        "/world/curbs/filtered/delaunay/curves",
        "/world/curbs/filtered/ransac/points",
        "/world/evaluation/error",
        "/evaluation/segment_error/delaunay",
        "/evaluation/precision/ransac",
        "/evaluation/recall/none",
    ):
        assert p in paths, p
    # the same drive given as --data: the finished stages are reused
    t = time.perf_counter()
    assert main(["run", "--data", str(ci_drive_dir), "--out", str(tmp_path), "--no-progress"]) == 0
    assert time.perf_counter() - t < first / 2


def _refused(argv: list[str], capsys=None) -> None:
    """The command line is refused by argparse (exit 2) before any work, naming the choices."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    if capsys is not None:
        assert "invalid choice" in capsys.readouterr().err


def test_the_cli_follows_conventions(ci_candidates, tmp_path, capsys, monkeypatch):
    from curbkit import __version__

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"curbkit {__version__}"
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = capsys.readouterr().out
    assert "(default: 2)" in text and "(default: default)" in text and "examples:" in text  # defaults, examples
    _refused(["run", "--preset", "ci", "--method", "dbscn", "--out", str(tmp_path / "never")], capsys)
    assert not (tmp_path / "never").exists()  # refused before the drive is generated or anything written
    # drive names resolve, from any directory
    monkeypatch.chdir(tmp_path)
    assert main(["info", "ci-seed0"]) == 0 and "preset     ci seed 0" in capsys.readouterr().out
    from curbkit.paths import shipped_model

    assert shipped_model().is_file()  # the shipped model found from elsewhere too
    # the stage verbs chain in the layout `run` writes:
    # stages/associate-<sem>/ -> stages/cluster-<sem>-<method>/ -> stages/cluster-<sem>-<method>-<filter>/
    run = RunLayout(tmp_path / "run")
    run.association_dir("oracle").mkdir(parents=True)
    shutil.copy(ci_candidates, run.candidates("oracle"))
    assert main(["cluster", str(run.candidates("oracle")), "--no-progress"]) == 0
    assert run.curbs("oracle", "dbscan").is_file()
    assert main(["filter", str(run.curbs("oracle", "dbscan")), "--method", "ransac", "--no-progress"]) == 0
    assert run.filtered(Combination("oracle", "dbscan", "ransac")).is_file()
    assert RunLayout.of_artifact(run.curbs("oracle", "dbscan")) == RunLayout(run.root.resolve())


def test_module_entry_point():
    out = subprocess.run([sys.executable, "-m", "curbkit", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "generate" in out.stdout and "run" in out.stdout


def test_associate_verb(ci_drive_dir, tmp_path):
    from curbkit.stages.association import Candidates

    out = tmp_path / "assoc"
    rrd = tmp_path / "assoc.rrd"
    assert (
        main(
            [
                "associate",
                str(ci_drive_dir),
                "--semantics",
                "degraded",
                "--radius-px",
                "2",
                "--out",
                str(out),
                "--rrd",
                str(rrd),
                "--no-progress",
            ]
        )
        == 0
    )
    c = Candidates.load(out / "candidates.npz")
    assert len(c) > 1000 and c.meta["config"]["semantics"] == "degraded" and c.meta["config"]["radius_px"] == 2.0
    _rrd_verify(rrd)
    import rerun.chunk as rrc

    paths = {ch.entity_path for ch in rrc.RrdReader(rrd).stream()}
    for p in (
        "/world/ego/camera_fl/image/rgb",
        "/world/ego/camera_fl/image/semantics",
        "/world/ego/camera_fl/image/lidar",
        "/world/ego/camera_fr/image/candidates",
        "/world/ego/candidates",
        "/world/curbs/candidates",
        "/world/curbs/candidates_accumulated",
    ):
        assert p in paths, p
    _refused(["associate", str(ci_drive_dir), "--semantics", "psychic", "--out", str(out)])


def test_cluster_verb(ci_candidates, tmp_path, capsys):
    from curbkit.stages.clustering import CurbClusters

    rrd = tmp_path / "cluster.rrd"
    assert (
        main(
            [
                "cluster",
                str(ci_candidates),
                "--method",
                "birch",
                "--out",
                str(tmp_path / "cl"),
                "--rrd",
                str(rrd),
                "--no-progress",
            ]
        )
        == 0
    )
    c = CurbClusters.load(tmp_path / "cl" / "curbs.npz")
    assert len(c) >= 5 and c.meta["config"]["method"] == "birch"
    _rrd_verify(rrd)
    import rerun.chunk as rrc

    paths = {ch.entity_path for ch in rrc.RrdReader(rrd).stream()}
    for p in (
        "/world/curbs/clusters",
        "/world/curbs/clusters/boundary",
        "/world/curbs/clusters_final",
        "/events/merges",
    ):
        assert p in paths, p
    _refused(["cluster", str(ci_candidates), "--method", "kmeans", "--out", str(tmp_path / "x")], capsys)
    assert not (tmp_path / "x").exists()


def test_filter_verb(ci_candidates, tmp_path, capsys):
    from curbkit.stages.filtering import FilteredCurbs

    assert main(["cluster", str(ci_candidates), "--out", str(tmp_path / "cl"), "--no-progress"]) == 0
    rrd = tmp_path / "filter.rrd"
    assert (
        main(
            [
                "filter",
                str(tmp_path / "cl" / "curbs.npz"),
                "--method",
                "delaunay",
                "--out",
                str(tmp_path / "f"),
                "--rrd",
                str(rrd),
                "--no-progress",
            ]
        )
        == 0
    )
    f = FilteredCurbs.load(tmp_path / "f" / "filtered.npz")
    assert f.meta["method"] == "delaunay" and len(f) > 0
    _rrd_verify(rrd)
    _refused(["filter", str(tmp_path / "cl" / "curbs.npz"), "--method", "kalman", "--out", str(tmp_path / "x")], capsys)


def test_every_user_facing_error_is_a_curbkit_error(tmp_path, capsys):
    from curbkit.algorithms.clustering import ClusteringError
    from curbkit.algorithms.filtering import FilterError
    from curbkit.camera import CameraModelError
    from curbkit.config import ConfigError
    from curbkit.errors import CurbkitError
    from curbkit.io.artifacts import ArtifactError, CandidatesError
    from curbkit.io.av2 import AV2Error
    from curbkit.io.bag import BagError
    from curbkit.io.drive import DriveError
    from curbkit.io.hdmap import HDMapError
    from curbkit.io.rig import CalibrationError
    from curbkit.segmentation import SegmenterError

    for cls in (ClusteringError, FilterError, CameraModelError, ConfigError, ArtifactError, CandidatesError):
        assert issubclass(cls, CurbkitError)
    for cls in (AV2Error, BagError, DriveError, HDMapError, CalibrationError, SegmenterError):
        assert issubclass(cls, CurbkitError)
    assert issubclass(ConfigError, ValueError) and issubclass(DriveError, RuntimeError)  # older bases kept
    (tmp_path / "map.shp").write_text("")
    drive = tmp_path / "d"
    drive.mkdir()
    (drive / "drive.yaml").write_text("t0_ns: 0\n")
    assert main(["run", "--data", str(drive), "--map", str(tmp_path / "map.shp"), "--out", str(tmp_path / "o")]) == 2
    assert "curbkit run: error:" in capsys.readouterr().err
