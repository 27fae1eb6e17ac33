"""A user's own HD map (curbkit.io.maps: GeoJSON and Lanelet2) and the map-alignment check."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pyproj import Transformer
from shapely.geometry import LinearRing, LineString

from curbkit.algorithms.alignment import map_alignment
from curbkit.io.curbmap import export_curbs, load_curbs, rounded_simple
from curbkit.io.drive import Drive
from curbkit.io.hdmap import CurbLine, HDMapError, read_curbs_geojson
from curbkit.io.maps import read_map
from curbkit.pipeline import PipelineConfig, run_pipeline
from curbkit.stages.evaluation import GroundTruth, check_map_alignment

EPSG = 32633
TO_WGS84 = Transformer.from_crs(EPSG, 4326, always_xy=True)
TRAJ = np.column_stack([np.linspace(500_000.0, 500_100.0, 101), np.full(101, 5_000_000.0), np.full(101, 80.0)])
CURB = np.column_stack([np.linspace(500_000.0, 500_100.0, 201), np.full(201, 5_000_004.0), np.full(201, 80.15)])


def geojson(lines, crs=None, z=True):
    feats = [
        {
            "type": "Feature",
            "properties": {"id": f"c{i}"},
            "geometry": {"type": "LineString", "coordinates": (line if z else line[:, :2]).tolist()},
        }
        for i, line in enumerate(lines)
    ]
    doc = {"type": "FeatureCollection", "features": feats}
    if crs:
        doc["crs"] = {"type": "name", "properties": {"name": crs}}
    return json.dumps(doc)


def wgs84(line):
    lon, lat = TO_WGS84.transform(line[:, 0], line[:, 1])
    return np.column_stack([lon, lat, line[:, 2]])


def osm(lines_utm, types, shift=(0.0, 0.0)):
    """A Lanelet2 map: one way per line, nodes in WGS84 with ele."""
    nodes, ways, nid = [], [], 1
    for k, (line, kind) in enumerate(zip(lines_utm, types)):
        ll = wgs84(line + [*shift, 0.0])
        refs = []
        for lon, lat, ele in ll:
            nodes.append(f'<node id="{nid}" lat="{lat:.10f}" lon="{lon:.10f}"><tag k="ele" v="{ele:.3f}"/></node>')
            refs.append(nid)
            nid += 1
        nd = "".join(f'<nd ref="{r}"/>' for r in refs)
        ways.append(f'<way id="{100 + k}">{nd}<tag k="type" v="{kind}"/><tag k="subtype" v="high"/></way>')
    return f'<?xml version="1.0"?><osm version="0.6">{"".join(nodes)}{"".join(ways)}</osm>'


def test_geojson_in_wgs84_2d_and_in_utm_with_z(tmp_path):
    far = CURB + [0.0, 500.0, 0.0]  # 500 m away: clipped off
    (tmp_path / "ll.geojson").write_text(geojson([wgs84(CURB), wgs84(far)], z=False))
    curbs = read_map(tmp_path / "ll.geojson", EPSG, TRAJ)
    assert len(curbs) == 1 and curbs[0].properties["z_from"] == "trajectory"
    np.testing.assert_allclose(curbs[0].points_utm[:, :2], CURB[:, :2], atol=1e-4)
    np.testing.assert_allclose(curbs[0].points_utm[:, 2], 80.0)
    (tmp_path / "utm.geojson").write_text(geojson([CURB], crs="urn:ogc:def:crs:EPSG::32633"))
    utm = read_map(tmp_path / "utm.geojson", EPSG, TRAJ)
    np.testing.assert_allclose(utm[0].points_utm, CURB)
    (tmp_path / "z34.geojson").write_text(geojson([CURB], crs="urn:ogc:def:crs:EPSG::32634"))  # the next zone
    assert np.abs(read_map(tmp_path / "z34.geojson", EPSG, TRAJ, clip_m=1e7)[0].points_utm[0, 0] - CURB[0, 0]) > 1e3


def test_lanelet2_curbstones_and_road_borders(tmp_path):
    lane = CURB + [0.0, -8.0, 0.0]
    path = tmp_path / "map.osm"
    path.write_text(osm([CURB, CURB + [0.0, -12.0, 0.0], lane], ["curbstone", "road_border", "line_thin"]))
    curbs = read_map(path, EPSG, TRAJ)
    assert sorted(c.properties["lanelet2_type"] for c in curbs) == ["curbstone", "road_border"]
    np.testing.assert_allclose(curbs[0].points_utm, CURB, atol=1e-4)


def test_bad_maps_are_named(tmp_path):
    cases = {
        "crs.geojson": (geojson([CURB], crs="urn:ogc:def:crs:EPSG::999999"), r"field 'crs"),
        "nocrs.geojson": (geojson([CURB]), r"field 'crs': missing, and the coordinates are not WGS84"),
        "far.geojson": (geojson([wgs84(CURB + [0.0, 900.0, 0.0])]), r"none of its 1 curbs comes within 60 m"),
        "empty.osm": ('<osm version="0.6"></osm>', r"no way with tag type=curbstone or type=road_border"),
        "map.shp": ("", r"unknown map format '.shp'"),
    }
    for name, (text, pattern) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(HDMapError, match=pattern):
            read_map(tmp_path / name, EPSG, TRAJ)
    with pytest.raises(HDMapError, match="map file not found"):
        read_map(tmp_path / "missing.geojson", EPSG, TRAJ)


def test_map_alignment_finds_a_shift_and_a_turn():
    rng = np.random.default_rng(0)
    # an L-shaped street corner and an island: offsets are observable in both directions
    s = np.linspace(0, 60, 600)
    a = np.column_stack([s, np.zeros_like(s)])
    b = np.column_stack([np.zeros_like(s), s])
    ring = 20 + 3 * np.column_stack([np.cos(s), np.sin(s)])
    truth = np.vstack([a, b, ring])
    pts = truth[rng.integers(0, len(truth), 3000)] + rng.normal(0, 0.05, (3000, 2))
    clutter = rng.uniform(-5, 65, (600, 2))
    det = np.vstack([pts, clutter])
    ok = map_alignment(det, truth)
    assert not ok.shifted and np.hypot(*ok.offset_m) < 0.05 and abs(ok.yaw_deg) < 0.05
    yaw = np.radians(0.6)
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    moved_map = (truth - truth.mean(0)) @ R.T + truth.mean(0) + [1.8, -0.9]  # off by half a lane
    fit = map_alignment(det, moved_map)
    assert fit.shifted and "SHIFTED" in fit.message
    assert fit.yaw_deg == pytest.approx(0.6, abs=0.05)
    moved = (det[:3000] - fit.center) @ np.array(
        [
            [np.cos(np.radians(fit.yaw_deg)), -np.sin(np.radians(fit.yaw_deg))],
            [np.sin(np.radians(fit.yaw_deg)), np.cos(np.radians(fit.yaw_deg))],
        ]
    ).T
    moved += np.asarray(fit.center) + fit.offset_m
    expected = (pts - truth.mean(0)) @ R.T + truth.mean(0) + [1.8, -0.9]
    assert np.median(np.linalg.norm(moved - expected, axis=1)) < 0.05


def test_run_with_a_users_shifted_lanelet2_map(ci_drive_dir, ci_candidates, seeded_run, tmp_path):
    with Drive.open(ci_drive_dir) as d:
        curbs, traj = d.curbs, d.poses.T_world_base[:, :3, 3].copy()
    truth = GroundTruth(curbs, traj, 12.0)
    assert not check_map_alignment(ci_candidates, truth).shifted  # the drive's own map sits on its curbs
    path = tmp_path / "city.osm"
    path.write_text(osm([c.points_utm for c in curbs], ["curbstone"] * len(curbs), shift=(1.2, -0.6)))
    out = seeded_run
    config = PipelineConfig(
        semantics=("oracle",),
        methods=("dbscan",),
        main=("oracle", "dbscan", "delaunay"),
        recording=False,
        report=False,
        hdmap=path,
    )
    result = run_pipeline(ci_drive_dir, out, config, progress=False)
    fit = result.metrics["map_alignment"]
    assert fit["shifted"] and fit["offset_m"] == pytest.approx([1.2, -0.6], abs=0.15)
    assert result.evaluated and result.metrics["reference"]["hdmap"] == str(path)
    assert result.row(("oracle", "dbscan", "delaunay")).points.at(0.2).precision < 0.5  # scored against the shifted map


def test_rounding_to_the_survey_unit_keeps_a_curb_simple(tmp_path):
    """Four vertices a few millimetres off a 1 cm grid: simple as they are, crossing once rounded to
    1 cm (what a densely sampled curb did in curbs_utm.geojson).  The export cuts the crossing and
    keeps every file's lines simple, each vertex within the unit of the original line."""
    zig = np.array([[0.144, 0.234], [0.126, 0.150], [0.134, 0.176], [0.154, 0.094]])
    xy = np.vstack([zig[0] + [0.0, 0.3], zig, zig[-1] + [0.0, -0.3]]) + CURB[0, :2]
    line = np.column_stack([xy, np.full(len(xy), 80.15)])
    assert LineString(line[:, :2]).is_simple and not LineString(np.round(line[:, :2], 2)).is_simple
    out = rounded_simple(line, 2, 2)
    assert LineString(out[:, :2]).is_simple and np.array_equal(out, np.round(out, 2))
    assert LineString(out[:, :2]).hausdorff_distance(LineString(line[:, :2])) < 0.02
    ring = np.column_stack(
        [CURB[0, :2] + 3 * np.c_[np.cos(np.linspace(0, 6.2, 60)), np.sin(np.linspace(0, 6.2, 60))], np.full(60, 80.0)]
    )
    closed = rounded_simple(ring, 2, 2, closed=True)
    assert np.array_equal(closed[0], closed[-1]) and LinearRing(closed[:, :2]).is_ring
    lines = [CurbLine("det_0", line, {"closed": False}), CurbLine("det_1", ring, {"closed": True})]
    paths = export_curbs(lines, EPSG, tmp_path)
    wgs = [f["geometry"]["coordinates"] for f in json.loads(paths["geojson"].read_text())["features"]]
    assert LineString([p[:2] for p in wgs[0]]).is_simple and LinearRing([p[:2] for p in wgs[1]]).is_ring
    utm, _ = read_curbs_geojson(paths["geojson_utm"])
    assert LineString(utm[0].points_utm[:, :2]).is_simple and LinearRing(utm[1].points_utm[:, :2]).is_ring
    osm_lines = load_curbs(paths["osm"], EPSG)
    assert [c.properties["closed"] for c in osm_lines] == [False, True]
