"""A built-in city and the fleet job over it: the drives, the aged map, the merged map with stable
ids, the changes found, the local and the Ray engine, and a re-run with one more drive.

The city (``data/cities/ci-seed0``, 3 drives) and its fleet run (``outputs/fleet/ci-seed0``) are
made once per session, where notebook 07 finds them."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import yaml
from scipy.spatial import cKDTree
from shapely.geometry import LinearRing, LineString

from curbkit.algorithms.changes import score_changes
from curbkit.algorithms.evaluation import evaluate_points, sample_polylines
from curbkit.cli import main
from curbkit.config import ConfigError
from curbkit.fleet import FleetConfig, drive_pipeline, fleet_layout, map_drive, run_fleet
from curbkit.geometry.polyline import resample
from curbkit.io.hdmap import read_curbs_geojson
from curbkit.paths import city_dir, fleet_dir
from curbkit.report.fleet import id_stability
from curbkit.sim.city import CityConfig, generate_city
from curbkit.sim.config import load_drive_config
from curbkit.sim.world import build_world
from curbkit.stages.merge import DriveOutputs, MergeStageConfig, run_merge

CITY = CityConfig(drives=3)


@pytest.fixture(scope="session")
def city():
    return generate_city(load_drive_config("ci", seed=0), CITY, city_dir("ci", 0), progress=False)


@pytest.fixture(scope="session")
def drives(city):
    return sorted((city / "drives").iterdir())


@pytest.fixture(scope="session")
def fleet(city, drives):
    out = fleet_dir(city)
    run_fleet(drives, out, FleetConfig(engine="local"), old_map=city / "hdmap_old.geojson", progress=False)
    return out


def _paths(drives) -> list[np.ndarray]:
    return [np.load(d / "ground_truth" / "trajectory.npz")["T_utm_base"][:, :3, 3] for d in drives]


def test_a_reverse_pass_drives_the_other_lanes_backwards():
    world = build_world(load_drive_config("ci").route, np.random.default_rng(0))
    plan = world.plan
    fwd, rev = plan.ego_path(10.0, 40.0), plan.ego_path(10.0, 40.0, reverse=True)
    i = plan.index(plan.drive_start + 30.0)
    side = lambda p: float(np.dot(p - plan.xy[i], plan.normal[i]))  # noqa: E731
    assert side(fwd[len(fwd) // 2]) < 0 < side(rev[len(rev) // 2])  # right of the route, and left of it
    assert np.linalg.norm(rev[0] - plan.xy[plan.index(plan.drive_start + 50.0)]) < 6.0  # starts at the far end
    with pytest.raises(ValueError, match="not on the route"):
        plan.ego_path(plan.drive_length + 5.0, 30.0)


def test_the_city_has_drives_an_old_map_and_true_changes(city, drives):
    manifest = yaml.safe_load((city / "city.yaml").read_text())
    assert len(drives) == CITY.drives and set(manifest["drives"]) == {d.name for d in drives}
    for d in drives:  # each a normal drive with its own pass and error draw
        cfg = yaml.safe_load((d / "drive.yaml").read_text())["config"]
        assert cfg["drive_pass"]["reverse"] == d.name.endswith("-rev")
    draws = {yaml.safe_load((d / "drive.yaml").read_text())["config"]["drive_pass"]["realisation"] for d in drives}
    assert len(draws) == len(drives)
    now, _ = read_curbs_geojson(city / "hdmap_current.geojson")
    old, _ = read_curbs_geojson(city / "hdmap_old.geojson")
    truth, _ = read_curbs_geojson(city / "changes_truth.geojson")
    kinds = [t.properties["change"] for t in truth]
    ways = [t for t in truth if t.properties["what"] == "driveway"]
    assert kinds.count("moved") == CITY.moved and kinds.count("added") == CITY.added + len(ways)
    assert 1 <= kinds.count("removed") <= CITY.removed and len(ways) == CITY.driveways
    now_ids, old_ids = {c.id for c in now}, {c.id for c in old}
    old_by_id = {c.id: c.points_utm for c in old}
    now_props, old_props = {c.id: c.properties for c in now}, {c.id: c.properties for c in old}
    paths = _paths(drives)
    for t in truth:
        cid, kind = t.properties["curb_id"], t.properties["change"]
        if t.properties["what"] == "driveway":  # lowered now, a full curb of the same line in the old map
            assert kind == "added" and now_props[cid]["lowered"] and not old_props[cid]["lowered"]
            assert np.allclose(old_by_id[cid][:, :2], t.points_utm[:, :2], rtol=0, atol=0.01)
            assert old_props[cid]["height_m"] > now_props[cid]["height_m"] + 0.05
            continue
        assert (cid in now_ids, cid in old_ids) == {"added": (True, False), "removed": (False, True)}.get(
            kind, (True, True)
        )
        if kind == "moved":  # the old map has it 0.3-2 m away, every vertex
            d = np.linalg.norm(old_by_id[cid][:, :2] - t.points_utm[:, :2], axis=1)
            assert np.allclose(d, t.properties["offset_m"], atol=0.01)
            assert CITY.move_m[0] <= t.properties["offset_m"] <= CITY.move_m[1]
        # observable: half of its length within range of a path (sampled every 0.25 m, here every 0.05 m)
        s = resample(t.points_utm, 0.05)[:, :2]
        near = np.min([cKDTree(p[:, :2]).query(s)[0] for p in paths], axis=0) <= CITY.range_m
        assert t.properties["observable_share"] == pytest.approx(near.mean(), abs=0.02)
        if abs(near.mean() - CITY.observable_share) > 0.02:
            assert t.properties["observable"] == (near.mean() >= CITY.observable_share)


def test_the_fleet_maps_the_city_with_ids_support_and_changes(city, drives, fleet):
    summary = json.loads((fleet / "fleet.json").read_text())
    assert set(summary["drives"]) == {d.name for d in drives}
    curbs, epsg = read_curbs_geojson(fleet / "curbs.geojson")
    assert epsg == 32633 and len(curbs) == summary["merge"]["curbs"]
    ids = [c.properties["curb_id"] for c in curbs]
    assert len(set(ids)) == len(ids) and all(i.startswith("fc_") for i in ids)
    support = [c.properties["support"] for c in curbs]
    assert min(support) >= 1 and max(support) >= 2 and max(support) <= len(drives)
    assert all(0 < c.properties["confidence"] <= 1 for c in curbs)
    for c in curbs:
        shape = LinearRing(c.points_utm[:-1, :2]) if c.properties["closed"] else LineString(c.points_utm[:, :2])
        assert shape.is_simple, c.id
    # the merged map against the world as it is now, near the drives
    now, _ = read_curbs_geojson(city / "hdmap_current.geojson")
    m = evaluate_points(sample_polylines([c.points_utm for c in curbs]), now, np.concatenate(_paths(drives)))
    assert m["precision@0.2"] >= 0.85 and m["completeness"] >= 0.7, m
    # ... and, like for like, where each drive drove (the report's evaluation of the built-in city)
    ev = summary["evaluation"]
    assert ev["merged"]["precision@0.2"] == pytest.approx(m["precision@0.2"], abs=0.01)
    for name, r in ev["drives"].items():
        assert r["merged_here"]["precision@0.2"] >= 0.85 and r["merged_here"]["completeness"] >= 0.7, (name, r)
    assert "merged here" in (fleet / "report.md").read_text()
    found, _ = read_curbs_geojson(fleet / "changes.geojson")
    truth, _ = read_curbs_geojson(city / "changes_truth.geojson")
    score = score_changes(found, truth)
    assert score["precision"] >= 0.6 and score["recall"] >= 0.5, score


def _seed(out, fleet, names):
    """A fleet directory holding the shared run's per-drive outputs of ``names`` (so they are reused)."""
    for n in names:
        shutil.copytree(fleet / "drives" / n, out / "drives" / n)


def test_one_more_drive_on_ray_runs_only_that_drive_and_keeps_the_ids(city, drives, fleet, tmp_path):
    out = tmp_path / "fleet"
    _seed(out, fleet, [d.name for d in drives[:2]])
    first = run_fleet(drives[:1], out, FleetConfig(engine="local"), progress=False)
    assert first["merge"]["version"] == 1
    v1 = {c.properties["curb_id"]: c.points_utm for c in read_curbs_geojson(out / "curbs.geojson")[0]}
    second = run_fleet(drives[:2], out, FleetConfig(engine="ray", workers=2), progress=False)
    assert second["engine"] == "ray" and second["merge"]["version"] == 2
    assert max(r["seconds_stages"] for r in second["drives"].values()) < 10  # both drives were cached
    registry = json.loads((out / "curb_ids.json").read_text())
    kept = set(registry["versions"][-1]["kept"])
    assert len(kept) >= 0.8 * len(v1), (len(kept), len(v1))
    shutil.copy(out / "curbs.geojson", tmp_path / "v2.geojson")
    v2 = {c.properties["curb_id"]: c for c in read_curbs_geojson(out / "curbs.geojson")[0]}
    for cid in kept:  # a kept id names the same curb
        d = cKDTree(v1[cid][:, :2]).query(v2[cid].points_utm[:, :2])[0]
        assert np.mean(d <= 1.0) >= 0.5
    assert all(c.properties["curb_id"] > max(v1) for cid, c in v2.items() if cid in registry["versions"][-1]["new"])
    third = run_fleet(drives, out, FleetConfig(engine="local"), progress=False)
    stable = id_stability(tmp_path / "v2.geojson", out / "curbs.geojson")
    assert stable["stable"] >= 0.9, stable  # one more drive: the curbs keep their ids (issue 20: 95 %)
    assert id_stability(out / "curbs.geojson", out / "curbs.geojson")["stable"] == 1.0
    new = drives[2].name
    assert third["drives"][new]["seconds_stages"] > 5 * max(
        r["seconds_stages"] for n, r in third["drives"].items() if n != new
    )


def test_the_fleet_verbs(city, drives, fleet, tmp_path, capsys):
    out = tmp_path / "cli"
    _seed(out, fleet, [d.name for d in drives])
    broken = tmp_path / "broken-drive"  # a drive whose manifest is not YAML: reported, the others mapped
    broken.mkdir()
    (broken / "drive.yaml").write_text("format_version: [2\n")
    args = ["fleet", *map(str, drives), str(broken), "--map", str(city / "hdmap_old.geojson"), "--out", str(out)]
    assert main([*args, "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert "3 drives" in captured.out and (out / "changes.geojson").is_file()
    assert "broken-drive FAILED" in captured.err and "drive.yaml" in captured.err
    assert "broken-drive" in json.loads((out / "fleet.json").read_text())["failed"]
    assert main(["fleet", str(drives[0]), str(drives[0]), "--out", str(out)]) == 2
    assert "share the name" in capsys.readouterr().err
    assert main(["generate-city", "--drives", "0", "--out", str(tmp_path / "c")]) == 2
    assert "drives" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="engine"):
        FleetConfig(engine="spark")


def test_a_drive_without_cameras_is_mapped_from_its_lidars(drives, tmp_path):
    src = drives[0]
    nocam = tmp_path / "lidar-only"
    nocam.mkdir()
    for f in ("bag", "drive.yaml", "ground_truth", "hdmap_curbs.geojson"):
        (nocam / f).symlink_to(src / f)
    rig = yaml.safe_load((src / "rig.yaml").read_text())
    rig["sensors"] = {k: v for k, v in rig["sensors"].items() if v["type"] != "camera"}
    (nocam / "rig.yaml").write_text(yaml.safe_dump(rig))
    cfg = FleetConfig()
    assert drive_pipeline(src, cfg.pipeline) == cfg.pipeline
    assert drive_pipeline(nocam, cfg.pipeline).main == ("lidar", *cfg.pipeline.main[1:])
    res = map_drive(str(nocam), str(tmp_path / "out"), cfg.pipeline, cfg.coverage)
    assert "error" not in res, res
    assert res["semantics"] == "lidar" and read_curbs_geojson(res["curves"])[0]
    assert res["metrics"]["curve_precision@0.2"] > 0.5


def test_the_merge_counts_coverage_in_batches_with_the_same_map(city, drives, fleet, tmp_path):
    outputs = [
        DriveOutputs(
            d.name,
            fleet / "drives" / d.name / "curbs_utm.geojson",
            fleet_layout(fleet, d.name).stages / "coverage" / "coverage.npz",
        )
        for d in drives
    ]
    maps = []
    for batch in (1, 2, 32):
        out = tmp_path / f"b{batch}"
        run_merge(MergeStageConfig(coverage_batch=batch), outputs, out, city / "hdmap_old.geojson")
        maps.append(((out / "curbs.geojson").read_text(), (out / "changes.geojson").read_text()))
    assert maps[0] == maps[1] == maps[2]
    with pytest.raises(ValueError, match="no drives"):
        run_merge(MergeStageConfig(), [], tmp_path / "none")
    with pytest.raises(ConfigError, match="coverage_batch"):
        MergeStageConfig(coverage_batch=0)
