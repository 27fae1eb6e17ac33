"""Curb map exports: GeoJSON (WGS84, UTM) and Lanelet2 OSM round trips, read by their ecosystems."""

import json

import numpy as np
import pytest

from curbkit.io.curbmap import export_curbs, load_curbs
from curbkit.io.hdmap import CurbLine, HDMapError

EPSG = 32633


def _lines():
    t = np.linspace(0, np.pi, 40)
    open_ = CurbLine(
        "c0",
        np.column_stack([650_000 + 30 * np.cos(t), 6_565_000 + 30 * np.sin(t), 30 + 0.01 * t]),
        {"lowered": False, "closed": False},
    )
    a = np.linspace(0, 2 * np.pi, 30)[:-1]
    ring = np.column_stack([650_050 + 6 * np.cos(a), 6_565_010 + 2 * np.sin(a), np.full(29, 30.2)])
    ring = CurbLine("c1", np.vstack([ring, ring[:1]]), {"lowered": False, "closed": True})
    low = CurbLine(
        "c2",
        np.array([[650_010.0, 6_565_040.0, 30.0], [650_014.0, 6_565_041.0, 30.0]]),
        {"lowered": True, "closed": False},
    )
    return [open_, ring, low]


def test_round_trips_to_the_survey_precision(tmp_path):
    lines = _lines()
    paths = export_curbs(lines, EPSG, tmp_path)
    for key in ("geojson", "geojson_utm", "osm"):
        back = load_curbs(paths[key], EPSG)
        assert [c.id for c in back] == [c.id for c in lines], key
        for a, b in zip(lines, back):
            # 1 cm in UTM and height (half of it at most), 1e-7 degrees (under 6 mm at 59 N)
            assert np.abs(a.points_utm - b.points_utm).max() <= 0.006, key
    utm = json.loads(paths["geojson_utm"].read_text())
    xyz = np.array(utm["features"][0]["geometry"]["coordinates"])
    assert np.array_equal(xyz, np.round(xyz, 2)) and "vertical_datum" in utm
    osm = load_curbs(paths["osm"], EPSG)
    assert [c.properties["lowered"] for c in osm] == [False, False, True]


def test_per_vertex_counts_go_only_with_the_utm_vertices(tmp_path):
    """``vertex_points`` has one count per UTM vertex; the WGS84 rounding may drop vertices, so the
    WGS84 GeoJSON carries the other properties but not it."""
    lines = [CurbLine(c.id, c.points_utm, {**c.properties, "vertex_points": [1] * len(c.points_utm)}) for c in _lines()]
    paths = export_curbs(lines, EPSG, tmp_path)
    utm = json.loads(paths["geojson_utm"].read_text())["features"]
    wgs = json.loads(paths["geojson"].read_text())["features"]
    assert all(len(f["properties"]["vertex_points"]) == len(f["geometry"]["coordinates"]) for f in utm)
    assert all("vertex_points" not in f["properties"] and "lowered" in f["properties"] for f in wgs)


def test_geojson_is_rfc7946_and_reads_in_shapely(tmp_path):
    from shapely.geometry import shape

    paths = export_curbs(_lines(), EPSG, tmp_path)
    doc = json.loads(paths["geojson"].read_text())
    assert "crs" not in doc
    geom = shape(doc["features"][0]["geometry"])
    assert geom.geom_type == "LineString" and 17.5 < geom.centroid.x < 17.8 and 59.1 < geom.centroid.y < 59.3


def test_osm_loads_in_lanelet2(tmp_path):
    lanelet2 = pytest.importorskip("lanelet2")
    from lanelet2.projection import UtmProjector

    paths = export_curbs(_lines(), EPSG, tmp_path)
    lat0 = 59.2
    lon0 = 17.6
    m, errors = lanelet2.io.loadRobust(str(paths["osm"]), UtmProjector(lanelet2.io.Origin(lat0, lon0)))
    assert not errors
    strings = list(m.lineStringLayer)
    assert len(strings) == 3
    assert sorted(ls.attributes["subtype"] for ls in strings) == ["high", "high", "low"]
    assert all(ls.attributes["type"] == "curbstone" for ls in strings)


def test_bad_osm_is_named(tmp_path):
    bad = tmp_path / "bad.osm"
    bad.write_text("<osm><way id='1'><nd ref='9'/><tag k='type' v='curbstone'/></way></osm>")
    with pytest.raises(HDMapError, match="not in the file"):
        load_curbs(bad, EPSG)
    (tmp_path / "x.osm").write_text("<osm")
    with pytest.raises(HDMapError, match="not valid OSM"):
        load_curbs(tmp_path / "x.osm", EPSG)
