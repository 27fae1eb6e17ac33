import json

import numpy as np
import pytest

from curbkit.io.hdmap import CurbLine, HDMapError, read_curbs_geojson, write_curbs_geojson


def test_roundtrip_keeps_utm_precision_and_properties(tmp_path):
    pts = np.array([[650123.4567, 6563123.4567, 12.3456], [650124.0, 6563124.0, 12.4]])
    write_curbs_geojson(tmp_path / "c.geojson", [CurbLine("a", pts, {"kind": "island", "lowered": False})], 32633)
    curbs, epsg = read_curbs_geojson(tmp_path / "c.geojson")
    assert epsg == 32633 and curbs[0].id == "a" and curbs[0].properties == {"kind": "island", "lowered": False}
    np.testing.assert_allclose(curbs[0].points_utm, pts, atol=1e-4)


def test_crs_variants_and_bad_files(tmp_path):
    p = tmp_path / "m.geojson"
    line = {
        "type": "Feature",
        "properties": {"id": "x"},
        "geometry": {"type": "LineString", "coordinates": [[0, 0], [1, 1]]},
    }
    for crs, expected in (
        (None, None),
        ({"type": "name", "properties": {"name": "urn:ogc:def:crs:OGC:1.3:CRS84"}}, 4326),
    ):
        p.write_text(json.dumps({"type": "FeatureCollection", "crs": crs, "features": [line]}))
        curbs, epsg = read_curbs_geojson(p)
        assert epsg == expected and curbs[0].points_utm.shape == (2, 3)
    p.write_text(
        json.dumps(
            {"type": "FeatureCollection", "features": [{**line, "geometry": {"type": "Point", "coordinates": [0, 0]}}]}
        )
    )
    with pytest.raises(HDMapError, match=r"features\[0\].geometry.type: expected 'LineString'"):
        read_curbs_geojson(p)
    p.write_text(json.dumps({"type": "FeatureCollection", "features": [line, line]}))
    with pytest.raises(HDMapError, match="unique ids"):
        read_curbs_geojson(p)
    with pytest.raises(HDMapError, match="not found"):
        read_curbs_geojson(tmp_path / "none.geojson")
