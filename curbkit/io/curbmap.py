"""Curb maps in the formats map teams use: GeoJSON (WGS84 lon/lat per RFC 7946, or UTM with a
named CRS) and Lanelet2-style OSM (``type=curbstone`` line strings, ``subtype`` high / low).

``export_curbs(lines, epsg, dest_dir)`` writes ``curbs.geojson`` (WGS84), ``curbs_utm.geojson`` and
``curbs.osm``; ``load_curbs(path, epsg)`` reads any of them (or a supplier's GeoJSON HD map) back
as :class:`~curbkit.io.hdmap.CurbLine` in UTM, so a user's own map can serve as ground truth.

Exported maps are rounded to the survey's precision: 1 cm in UTM (2 decimals), 1e-7 degrees
(about 1 cm) in WGS84, heights to 1 cm.  Rounding moves a vertex by up to half a unit, which can
make a line sampled every few centimetres cross or touch itself over a centimetre: such a line is
cut at its crossings (:func:`~curbkit.geometry.polyline.remove_loops`), thinned to the unit where
that is not enough, and rounded again (:func:`rounded_simple`), so every exported open curb is a
simple line and every closed one a simple ring in each file's own coordinates.

Heights (the third coordinate, the OSM ``ele``) are those of the drive's poses, named in each file's
``vertical_datum`` member: ellipsoidal (WGS84) for a recording whose poses come from ``NavSatFix``
altitudes, the generator's vertical frame for the built-in drive (:data:`BUILT_IN_DATUM`); RFC 7946
expects ellipsoidal heights, so a file whose datum is not says so.

OSM: nodes carry ``lat``/``lon`` (WGS84, 7 decimals) and an ``ele`` tag (metres); ways
carry ``type=curbstone``, ``subtype=high|low`` and curbkit's ``curbkit:id``; a closed curb repeats
its first node.  Lanelet2 loads the file with ``lanelet2.io.load(path, UtmProjector(Origin(lat, lon)))``.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from pyproj import Transformer
from shapely.geometry import LinearRing, LineString

from curbkit.geometry.polyline import distinct_vertices, remove_loops
from curbkit.io.files import atomic_write_text
from curbkit.io.hdmap import CurbLine, HDMapError, read_curbs_geojson, write_curbs_geojson

__all__ = [
    "to_wgs84",
    "from_wgs84",
    "write_geojson_wgs84",
    "write_lanelet2_osm",
    "read_lanelet2_osm",
    "load_curbs",
    "export_curbs",
    "rounded_simple",
    "utm_line",
    "BUILT_IN_DATUM",
    "POSE_DATUM",
]

#: the vertical datum of the built-in drive's heights (its local frame's origin is at height 0)
BUILT_IN_DATUM = "built-in drive: metres above the generator's vertical origin (not ellipsoidal)"
#: the vertical datum when nothing more is known: the drive's pose heights
POSE_DATUM = "the drive's pose heights, metres (ellipsoidal where the poses are NavSatFix altitudes)"
UTM_DECIMALS, DEGREE_DECIMALS, HEIGHT_DECIMALS = 2, 7, 2


def _transformer(src: int, dst: int):

    return Transformer.from_crs(f"EPSG:{src}", f"EPSG:{dst}", always_xy=True)


def to_wgs84(points_utm: np.ndarray, epsg: int) -> np.ndarray:
    """(N, 3) UTM -> (N, 3) lon, lat (degrees), height."""
    lon, lat = _transformer(epsg, 4326).transform(points_utm[:, 0], points_utm[:, 1])
    return np.column_stack([lon, lat, points_utm[:, 2]])


def from_wgs84(lonlat: np.ndarray, epsg: int) -> np.ndarray:
    e, n = _transformer(4326, epsg).transform(lonlat[:, 0], lonlat[:, 1])
    return np.column_stack([e, n, lonlat[:, 2] if lonlat.shape[1] > 2 else np.zeros(len(lonlat))])


def _is_simple(line: np.ndarray, closed: bool) -> bool:
    if closed:
        return len(line) > 2 and LinearRing(line[:, :2]).is_ring
    return LineString(line[:, :2]).is_simple


def rounded_simple(line: np.ndarray, decimals: int, height_decimals: int, closed: bool = False) -> np.ndarray:
    """``line`` (N, 3) rounded to ``decimals`` in the plane and ``height_decimals`` in height, without
    consecutive repeated vertices, and still simple: a crossing the rounding made is cut out
    (:func:`remove_loops`), a touch that leaves (a vertex rounded onto another segment) is thinned
    away (Douglas-Peucker at one unit) and the result rounded again.  A closed line is returned with
    its first vertex repeated at the end.  A line that is still not simple after a few passes (one
    that crossed itself before rounding, or a ring thinner than the unit) is returned as the last
    pass left it, and one shorter than the unit as its rounded vertices."""
    unit = 10.0**-decimals
    line = np.asarray(line, dtype=np.float64)
    ring = closed and len(line) > 3
    if ring and np.array_equal(line[0, :2], line[-1, :2]):
        line = line[:-1]

    def rounded(a: np.ndarray) -> np.ndarray:
        a = np.column_stack([np.round(a[:, :2], decimals), np.round(a[:, 2], height_decimals)])
        return distinct_vertices(a, ring)

    least = 3 if ring else 2  # distinct vertices of a ring / a line
    out = rounded(line)
    if len(out) < least:  # shorter than the unit: the rounded vertices as they are
        out = np.column_stack([np.round(line[:, :2], decimals), np.round(line[:, 2], height_decimals)])
        return np.vstack([out, out[:1]]) if ring else out
    for _ in range(4):
        if _is_simple(out, ring):
            break
        cut = rounded(remove_loops(out, closed=ring))
        if len(cut) < least:
            break
        if not _is_simple(cut, ring):
            shape = LinearRing(cut[:, :2]) if ring else LineString(cut[:, :2])
            kept = np.asarray(shape.simplify(unit, preserve_topology=ring).coords)
            if ring:
                kept = kept[:-1]
            idx = np.unique([int(np.argmin(np.abs(cut[:, :2] - q).sum(axis=1))) for q in kept])
            cut = cut[idx] if len(idx) >= least else cut
        out = cut
    return np.vstack([out, out[:1]]) if ring else out


def _wgs84(c: CurbLine, epsg: int) -> np.ndarray:
    """Curb ``c``'s exported lon, lat, height: rounded to 1e-7 degrees and 1 cm, simple."""
    return rounded_simple(to_wgs84(c.points_utm, epsg), DEGREE_DECIMALS, HEIGHT_DECIMALS, _closed(c))


def _closed(c: CurbLine) -> bool:
    return bool(c.properties.get("closed")) and len(c.points_utm) > 3


def utm_line(points: np.ndarray, closed: bool) -> np.ndarray:
    """A curve's UTM vertices as ``curbs_utm.geojson`` holds them (:func:`rounded_simple` to the
    survey's precision; ``closed``: a ring, when it has more than three vertices)."""
    points = np.asarray(points, dtype=np.float64)
    return rounded_simple(points, UTM_DECIMALS, HEIGHT_DECIMALS, closed and len(points) > 3)


#: properties with one value per vertex of the UTM line: written only with it (``curbs_utm.geojson``);
#: the rounding to 1e-7 degrees may drop vertices
PER_VERTEX = ("vertex_points",)


def write_geojson_wgs84(path: str | Path, lines: list[CurbLine], epsg: int, vertical_datum: str = POSE_DATUM) -> None:
    """RFC 7946 GeoJSON: lon/lat in WGS84 (no ``crs`` member; 1e-7 degrees), heights in metres (1 cm)."""
    feats = []
    for c in lines:
        coords = _wgs84(c, epsg)
        props = {k: v for k, v in c.properties.items() if k not in PER_VERTEX}  # its vertices may differ
        feats.append(
            {
                "type": "Feature",
                "properties": {"id": c.id, "type": "curb", **props},
                "geometry": {"type": "LineString", "coordinates": coords.tolist()},
            }
        )
    doc = {"type": "FeatureCollection", "name": "curbs", "vertical_datum": vertical_datum, "features": feats}
    atomic_write_text(path, json.dumps(doc))


def write_lanelet2_osm(path: str | Path, lines: list[CurbLine], epsg: int) -> None:
    root = ET.Element("osm", version="0.6", generator="curbkit")
    node_id = 1
    way_id = 1_000_000
    ways = []
    for c in lines:
        closed = _closed(c)
        ll = _wgs84(c, epsg)
        if closed:
            ll = ll[:-1]  # the way repeats its first node instead
        refs = []
        for lon, lat, z in ll:
            n = ET.SubElement(
                root,
                "node",
                id=str(node_id),
                visible="true",
                version="1",
                lat=f"{lat:.{DEGREE_DECIMALS}f}",
                lon=f"{lon:.{DEGREE_DECIMALS}f}",
            )
            ET.SubElement(n, "tag", k="ele", v=f"{z:.{HEIGHT_DECIMALS}f}")
            refs.append(node_id)
            node_id += 1
        if closed:
            refs.append(refs[0])
        ways.append((way_id, refs, c))
        way_id += 1
    for wid, refs, c in ways:
        w = ET.SubElement(root, "way", id=str(wid), visible="true", version="1")
        for r in refs:
            ET.SubElement(w, "nd", ref=str(r))
        ET.SubElement(w, "tag", k="type", v="curbstone")
        ET.SubElement(w, "tag", k="subtype", v="low" if c.properties.get("lowered") else "high")
        ET.SubElement(w, "tag", k="curbkit:id", v=str(c.id))
    ET.indent(root)
    atomic_write_text(path, ET.tostring(root, encoding="unicode", xml_declaration=True))


def read_lanelet2_osm(
    path: str | Path, epsg: int, types: tuple[str, ...] = ("curbstone",), missing_ele: float = 0.0
) -> list[CurbLine]:
    """The ways of an OSM file whose ``type`` tag is one of ``types`` as curbs in UTM zone ``epsg``
    (nodes' ``lat``/``lon``, heights from their ``ele`` tag, ``missing_ele`` where it has none)."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise HDMapError(f"{path}: OSM file not found") from None
    except ET.ParseError as e:
        raise HDMapError(f"{path}: not valid OSM XML: {e}") from None
    nodes = {}
    for n in root.iter("node"):
        try:
            ele = next((float(t.get("v")) for t in n.iter("tag") if t.get("k") == "ele"), missing_ele)
            nodes[n.get("id")] = (float(n.get("lon")), float(n.get("lat")), ele)
        except (TypeError, ValueError):
            raise HDMapError(f"{path}: node {n.get('id')!r}: expected numeric 'lat', 'lon' and tag 'ele'") from None
    lines = []
    for w in root.iter("way"):
        tags = {t.get("k"): t.get("v") for t in w.iter("tag")}
        if tags.get("type") not in types:
            continue
        refs = [nd.get("ref") for nd in w.iter("nd")]
        missing = [r for r in refs if r not in nodes]
        if missing:
            raise HDMapError(f"{path}: way {w.get('id')}: node(s) {missing[:3]} not in the file")
        if len(refs) < 2:
            continue
        ll = np.array([nodes[r] for r in refs], dtype=np.float64)
        closed = len(refs) > 2 and refs[0] == refs[-1]
        props = {"lowered": tags.get("subtype") == "low", "closed": closed}
        if types != ("curbstone",):
            props["lanelet2_type"] = tags["type"]
        lines.append(CurbLine(tags.get("curbkit:id", f"way_{w.get('id')}"), from_wgs84(ll, epsg), props))
    return lines


def load_curbs(path: str | Path, epsg: int) -> list[CurbLine]:
    """Curbs of a GeoJSON (UTM with a named CRS, or WGS84 lon/lat) or Lanelet2 OSM file, in UTM ``epsg``."""
    path = Path(path)
    if path.suffix.lower() == ".osm":
        return read_lanelet2_osm(path, epsg)
    lines, file_epsg = read_curbs_geojson(path)
    if file_epsg is None:  # RFC 7946: lon/lat unless said otherwise
        first = lines[0].points_utm if lines else np.zeros((1, 3))
        file_epsg = 4326 if np.all(np.abs(first[:, :2]) <= 180) else epsg
    if file_epsg == 4326:
        return [CurbLine(c.id, from_wgs84(c.points_utm, epsg), c.properties) for c in lines]
    if file_epsg != epsg:
        t = _transformer(file_epsg, epsg)
        out = []
        for c in lines:
            e, n = t.transform(c.points_utm[:, 0], c.points_utm[:, 1])
            out.append(CurbLine(c.id, np.column_stack([e, n, c.points_utm[:, 2]]), c.properties))
        return out
    return lines


def export_curbs(
    lines: list[CurbLine], epsg: int, dest_dir: str | Path, vertical_datum: str = POSE_DATUM
) -> dict[str, Path]:
    """The three deliverable maps of a run, rounded to the survey's precision (module docstring)."""
    dest = Path(dest_dir)
    paths = {"geojson": dest / "curbs.geojson", "geojson_utm": dest / "curbs_utm.geojson", "osm": dest / "curbs.osm"}
    write_geojson_wgs84(paths["geojson"], lines, epsg, vertical_datum)
    utm = [CurbLine(c.id, utm_line(c.points_utm, bool(c.properties.get("closed"))), c.properties) for c in lines]
    write_curbs_geojson(paths["geojson_utm"], utm, epsg, UTM_DECIMALS, {"vertical_datum": vertical_datum})
    write_lanelet2_osm(paths["osm"], lines, epsg)
    return paths
