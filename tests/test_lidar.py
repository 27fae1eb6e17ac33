"""The lidar curb detector on constructed streets (known curbs, 16 to 128 beams) and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from curbkit.algorithms.ground_truth import CurbIndex
from curbkit.classes import CLASS_ID
from curbkit.cli import main
from curbkit.io.artifacts import Candidates
from curbkit.lidar import LidarCurbParams, detect_curb_points, detect_curbs, rings_from_elevation
from curbkit.sim.scans import street_scan
from curbkit.stages.association import AssociationConfig, run_associate

HALF = 4.0  # the constructed street's curbs stand at y = +-4 m


def _scores(pts, rings, on_curb, mask, within_m=20.0):
    """Precision (detections within 0.2 m of a curb's top edge line, ground plane) and the share of
    (ring, side) curb crossings within ``within_m`` that got a detection."""
    d_edge = np.abs(np.abs(pts[:, 1]) - HALF)
    side = np.sign(pts[:, 1]).astype(int)
    truth = on_curb & (np.hypot(pts[:, 0], pts[:, 1]) < within_m)
    crossed = set(zip(rings[truth], side[truth]))
    found = set(zip(rings[truth & mask], side[truth & mask]))
    precision = float(np.mean(d_edge[mask] <= 0.2)) if mask.any() else 0.0
    return precision, len(found & crossed) / max(len(crossed), 1)


@pytest.mark.parametrize("channels, min_crossings", [(16, 0.6), (32, 0.8), (64, 0.9), (128, 0.95)])
def test_curbs_are_found_on_sparse_and_dense_lidars(channels, min_crossings):
    precisions, recalls = [], []
    for seed, (crown, slope, curb, height) in enumerate(
        ((0.0025, 0.02, 0.12, 1.9), (0.0015, 0.01, 0.08, 2.1), (0.0035, 0.03, 0.18, 2.3))
    ):
        pts, rings, on_curb = street_scan(
            channels=channels,
            columns=1024 if channels < 128 else 2048,
            seed=seed,
            crown=crown,
            sidewalk_slope=slope,
            curb_m=curb,
            height_m=height,
        )
        p, r = _scores(pts, rings, on_curb, detect_curb_points(pts, rings))
        precisions.append(p)
        recalls.append(r)
    assert min(precisions) >= 0.75 and np.mean(precisions) >= 0.9, precisions  # worst: an 18 cm curb, sensor 2.3 m high
    assert np.mean(recalls) >= min_crossings, recalls


def test_cars_walls_and_the_road_itself_are_not_curb():
    pts, rings, _ = street_scan(channels=64)
    mask = detect_curb_points(pts, rings)
    ay = np.abs(pts[:, 1])
    assert not mask[ay > 8.0].any(), "the walls' feet are not curbs"
    on_cars = (ay > 2.0) & (ay < 3.7) & (pts[:, 2] > -1.8)  # the parked cars' sides and fronts
    assert mask[on_cars].mean() < 0.01
    assert mask[ay < 3.0].sum() < 0.01 * mask.sum(), "the open road holds no detections"
    flat, flat_rings, _ = street_scan(channels=64, curb_m=0.0)  # the same street without the step
    assert detect_curb_points(flat, flat_rings).sum() < 0.05 * mask.sum()


def test_a_ramp_is_not_a_curb():
    """A 10 % ramp up from the road's edge (a driveway, a curb cut's flare) has no step: the window's
    side means differ by centimetres, but the sides' lines meet at the point."""
    for channels in (16, 64, 128):
        curb, rings_c, _ = street_scan(channels=channels, columns=1024 if channels < 128 else 2048)
        ramp, rings_r, _ = street_scan(
            channels=channels, columns=1024 if channels < 128 else 2048, curb_m=0.0, sidewalk_slope=0.10
        )
        n_curb, n_ramp = detect_curb_points(curb, rings_c).sum(), detect_curb_points(ramp, rings_r).sum()
        assert n_ramp < 0.1 * n_curb, (channels, n_ramp, n_curb)


def test_rings_from_elevation_match_the_sensor_rings():
    pts, rings, _ = street_scan(channels=32)
    derived = rings_from_elevation(pts)
    assert len(np.unique(derived)) == 32
    # the same ring partition, numbered from the lowest laser up
    pairs = np.unique(np.c_[rings, derived], axis=0)
    assert len(pairs) == 32
    assert np.array_equal(detect_curb_points(pts, rings), detect_curb_points(pts))


def test_bad_input_gets_a_status_not_a_crash():
    assert detect_curbs(np.zeros((0, 3))).status == "empty sweep"
    assert detect_curbs(np.full((200, 3), np.nan)).status == "too few finite points in range"
    sky = np.random.default_rng(0).normal(size=(500, 3)) * 30 + [0, 0, 40]
    assert detect_curbs(sky).status == "no ground found"
    pts, rings, _ = street_scan(channels=32)
    holes = pts.copy()
    holes[::7] = np.nan
    r = detect_curbs(holes, rings)
    assert r.status == "ok" and r.counts["nonfinite"] == len(pts[::7]) and not r.mask[::7].any()
    assert r.mask.sum() > 0.6 * detect_curb_points(pts, rings).sum()
    with pytest.raises(ValueError, match=r"points must be \(N, 3\)"):
        detect_curbs(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="rings must be"):
        detect_curbs(pts, rings[:-1])
    with pytest.raises(TypeError, match="unknown parameter"):
        detect_curbs(pts, rings, window=1.0)
    assert LidarCurbParams().min_step_m < LidarCurbParams().max_step_m


def test_lidar_semantics_in_the_association_stage(ci_drive, tmp_path):
    """``semantics: lidar``: candidates from the detector, no camera, most of them on the map's curbs."""
    c = Candidates.load(run_associate(AssociationConfig(semantics="lidar"), ci_drive, tmp_path, progress=False))
    assert len(c) > 5000 and (c.camera == 255).all() and np.isnan(c.pixel_dist).all()
    assert (c.range_m <= AssociationConfig().lidar_range_m + 1e-3).all()
    dist, _ = CurbIndex(ci_drive.curbs).query(c.points_utm)
    assert np.mean(dist <= 0.3) > 0.65  # measured 0.78 (0.73 within 0.2 m); the target is 0.9
    assert np.mean(c.label == CLASS_ID["curb"]) > 0.6


def test_the_main_job_runs_on_lidar_semantics(ci_drive_dir, tmp_path):
    assert (
        main(
            [
                "run",
                "--data",
                str(ci_drive_dir),
                "--semantics",
                "lidar",
                "--method",
                "dbscan",
                "--out",
                str(tmp_path),
                "--no-progress",
            ]
        )
        == 0
    )
    for name in ("table2.md", "metrics.json", "curbs.geojson", "curbs_utm.geojson", "curbs.osm", "pipeline.rrd"):
        assert (tmp_path / name).is_file(), name
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["main_combination"]["semantics"] == "lidar" and m["main"]["curbs_found"] > 5


def test_fused_semantics_drop_what_the_lidar_sees_flat(ci_drive, tmp_path):
    """``fused``: the shipped segmenter's candidates, less those the lidar sees on a flat surface, plus
    lidar curb points in the camera's curb corridor: more precise than ``model``, about as many."""
    index = CurbIndex(ci_drive.curbs)
    got = {}
    for sem in ("model", "fused"):
        c = Candidates.load(
            run_associate(AssociationConfig(semantics=sem), ci_drive, tmp_path / sem, progress=False, max_frames=12)
        )
        got[sem] = (len(c), float(np.mean(index.query(c.points_utm)[0] <= 0.2)))
    assert got["fused"][1] > got["model"][1], got
    assert got["fused"][0] > 0.7 * got["model"][0], got


def test_a_drive_without_cameras_is_mapped_with_the_lidar(tiny_drive_dir, tmp_path, capsys):
    """A rig with no camera at all: the first lidar clocks the frames, the main job picks the
    ``lidar`` semantics on its own and writes every output, Table II scored on the HD map."""
    import shutil

    import yaml

    from curbkit.io.bag import BagReader, BagWriter
    from curbkit.io.drive import Drive

    drive = tmp_path / "drive"
    shutil.copytree(tiny_drive_dir, drive, ignore=shutil.ignore_patterns("bag", "labels"))
    rig = yaml.safe_load((drive / "rig.yaml").read_text())
    cameras = {n: s["rostopic"] for n, s in rig["sensors"].items() if s["type"] == "camera"}
    rig["sensors"] = {n: s for n, s in rig["sensors"].items() if n not in cameras}
    (drive / "rig.yaml").write_text(yaml.safe_dump(rig))
    with BagReader(tiny_drive_dir / "bag") as r, BagWriter(drive / "bag") as w:
        for topic, (msgtype, _) in r.topics.items():
            if topic not in cameras.values():
                w.add_connection(topic, msgtype)
        for topic, t, msg in r.messages(None):
            if topic not in cameras.values():
                w.write(topic, t, msg)
    with Drive.open(drive) as d:
        assert not d.rig.cameras and len(d) > 0
        frames = list(d.frames(sweep_window_s=d.frame_period_s))
        assert len(frames) == len(d) and all(not f.images and f.window for f in frames)
    out = tmp_path / "out"
    assert main(["run", "--data", str(drive), "--out", str(out), "--method", "dbscan", "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["main_combination"]["semantics"] == "lidar"
    assert {c["semantics"] for c in m["combinations"]} == {"lidar"}
    assert m["summary"]["frames"]["lidar"]["candidates"] > 0
    for name in ("table2.md", "curbs.geojson", "report.md", "pipeline.rrd"):
        assert (out / name).is_file(), name
    assert "| ★ lidar | dbscan | delaunay |" in (out / "table2.md").read_text()  # the main combination, starred


def test_range_scores_per_bin():
    """Precision by the points' range, recall of the map's curb length by distance from the route."""
    from curbkit.algorithms.ground_truth import range_scores
    from curbkit.io.hdmap import CurbLine

    x = np.arange(0.0, 100.5, 0.5)
    near = CurbLine("near", np.c_[x, np.full_like(x, 4.0), np.zeros_like(x)])  # 4 m beside the route
    far = CurbLine("far", np.c_[x, np.full_like(x, -15.0), np.zeros_like(x)])  # 15 m beside it
    route = np.c_[x, np.zeros_like(x)]
    on_near = np.c_[x[:100], np.full(100, 4.05), np.zeros(100)]  # the first half of the near curb, 5 cm off
    clutter = np.c_[x[:50], np.full(50, 9.0), np.zeros(50)]  # 9 m out: no curb there
    pts = np.r_[on_near, clutter]
    rng = np.r_[np.full(100, 4.0), np.full(50, 9.0)]
    b = {
        (r["lo_m"], r["hi_m"]): r for r in range_scores(pts, rng, [near, far], route, bins=((0, 5), (5, 10), (10, 20)))
    }
    assert b[(0, 5)]["precision"] == 1.0 and b[(5, 10)]["precision"] == 0.0
    assert b[(0, 5)]["recall"] == pytest.approx(0.5, abs=0.01) and b[(10, 20)]["recall"] == 0.0
    assert np.isnan(b[(10, 20)]["precision"]) and np.isnan(b[(5, 10)]["recall"])
    assert b[(0, 20)]["precision"] == pytest.approx(100 / 150) and b[(0, 20)]["recall"] == pytest.approx(0.25, abs=0.01)
