"""HD-map curbs as GeoJSON, the way a map supplier delivers them.

A ``FeatureCollection`` of ``LineString`` features with z, in UTM (the collection carries
a named CRS, ``urn:ogc:def:crs:EPSG::326<zone>``, as GeoJSON files in projected
coordinates from map suppliers do; RFC 7946 readers that assume WGS84 must reproject).
Each feature's ``properties`` hold at least ``id`` (unique string) and ``type`` ("curb");
the built-in drive adds ``kind`` (roadside / island), ``height_m``, ``lowered`` and
``closed``.  Coordinates are the curbstone's road-side top edge, metres, float64.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError

from curbkit.errors import CurbkitError
from curbkit.geometry.polyline import polyline_length

__all__ = ["HDMapError", "CurbLine", "write_curbs_geojson", "read_curbs_geojson", "read_fleet_curbs", "utm_epsg"]


class HDMapError(CurbkitError, ValueError):
    pass


def utm_epsg(zone: int, north: bool = True) -> int:
    return (32600 if north else 32700) + int(zone)


@dataclass(frozen=True)
class CurbLine:
    """One ground-truth curb polyline in UTM (float64)."""

    id: str
    points_utm: np.ndarray  # (N, 3) float64
    properties: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        pts = np.asarray(self.points_utm, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
            raise HDMapError(f"curb {self.id!r}: expected (N>=2, 3) points, got shape {pts.shape}")
        object.__setattr__(self, "points_utm", pts)

    @property
    def length(self) -> float:
        return polyline_length(self.points_utm[:, :2])


def write_curbs_geojson(
    path: str | Path, curbs: list[CurbLine], epsg: int, decimals: int = 6, extra: dict | None = None
) -> None:
    """Curbs as GeoJSON in a named UTM CRS, coordinates rounded to ``decimals`` (metres); ``extra``
    adds members to the FeatureCollection (e.g. the vertical datum)."""
    features = []
    for c in curbs:
        props = {"id": c.id, "type": "curb", **c.properties}
        coords = np.round(np.asarray(c.points_utm, dtype=np.float64), decimals).tolist()
        features.append(
            {"type": "Feature", "properties": props, "geometry": {"type": "LineString", "coordinates": coords}}
        )
    doc = {
        "type": "FeatureCollection",
        "name": "curbs",
        "crs": {"type": "name", "properties": {"name": f"urn:ogc:def:crs:EPSG::{epsg}"}},
        **(extra or {}),
        "features": features,
    }
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc))
    os.replace(tmp, path)


def read_curbs_geojson(path: str | Path, missing_z: float = 0.0) -> tuple[list[CurbLine], int | None]:
    """Curbs and the EPSG code of their CRS (None when the file names none).

    ``LineString`` and ``MultiLineString`` features (each part a curb), 2-D positions given the
    height ``missing_z``."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise HDMapError(f"{path}: HD-map file not found") from None
    except json.JSONDecodeError as e:
        raise HDMapError(f"{path}: not valid JSON: {e}") from None
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        got = doc.get("type") if isinstance(doc, dict) else doc
        raise HDMapError(f"{path}: field 'type': expected 'FeatureCollection', got {got!r}")
    epsg = None
    crs = ((doc.get("crs") or {}).get("properties") or {}).get("name", "")
    if "CRS84" in str(crs):  # OGC's name for WGS84 lon/lat
        epsg = 4326
    elif crs:
        try:
            epsg = int(str(crs).rsplit(":", 1)[-1])
        except ValueError:
            raise HDMapError(f"{path}: field 'crs.properties.name': expected an EPSG urn, got {crs!r}") from None
    curbs = []
    for i, f in enumerate(doc.get("features", [])):
        geom = (f or {}).get("geometry") or {}
        props = dict((f or {}).get("properties") or {})
        kind = geom.get("type")
        if kind not in ("LineString", "MultiLineString"):
            raise HDMapError(
                f"{path}: features[{i}].geometry.type: expected 'LineString' or 'MultiLineString', got {kind!r}"
            )
        parts = geom.get("coordinates", []) if kind == "MultiLineString" else [geom.get("coordinates", [])]
        cid = str(props.pop("id", f"curb_{i:04d}"))
        props.pop("type", None)
        for j, part in enumerate(parts):
            try:
                coords = np.asarray(part, dtype=np.float64)
            except (TypeError, ValueError):
                coords = np.zeros((0, 0))
            if coords.ndim != 2 or coords.shape[1] not in (2, 3) or len(coords) < 2:
                raise HDMapError(
                    f"{path}: features[{i}].geometry.coordinates: expected >= 2 positions [x, y(, z)], "
                    f"got shape {coords.shape}"
                )
            if coords.shape[1] == 2:
                coords = np.column_stack([coords, np.full(len(coords), missing_z)])
            curbs.append(CurbLine(cid + (f"_{j}" if len(parts) > 1 else ""), coords, dict(props)))
    ids = [c.id for c in curbs]
    if len(set(ids)) != len(ids):
        raise HDMapError(f"{path}: properties.id: expected unique ids, found duplicates")
    if epsg is not None and curbs:
        _check_in_crs(path, np.vstack([c.points_utm[:, :2] for c in curbs]), epsg)
    return curbs, epsg


def read_fleet_curbs(path: str | Path) -> dict[str, np.ndarray]:
    """A fleet map's curbs by ``curb_id`` (UTM), e.g. the previous version of ``curbs.geojson``."""
    lines, _ = read_curbs_geojson(path)
    return {str(c.properties.get("curb_id", c.id)): c.points_utm for c in lines}


def _check_in_crs(path: Path, xy: np.ndarray, epsg: int) -> None:
    """The coordinates fit the CRS the file names: most of them (half at least: a country-wide map
    may reach past a zone) inside its area of use (pyproj's, 2 degrees of margin, longitudes
    wrapped at the antimeridian); degrees under a projected CRS, or a map of another zone, are an
    error."""
    try:
        crs = CRS.from_epsg(epsg)
    except CRSError:
        raise HDMapError(
            f"{path}: field 'crs': EPSG:{epsg} is not a coordinate reference system pyproj knows"
        ) from None
    area = crs.area_of_use
    if area is None:
        return
    if crs.is_geographic:
        lon, lat = xy[:, 0], xy[:, 1]
    else:
        lon, lat = Transformer.from_crs(crs, CRS.from_epsg(4326), always_xy=True).transform(xy[:, 0], xy[:, 1])
    m = 2.0
    span = area.east - area.west if area.east >= area.west else area.east - area.west + 360  # across 180 deg
    west, width = area.west - m, min(span + 2 * m, 360.0)
    inside = ((lon - west) % 360 <= width) & (lat >= area.south - m) & (lat <= area.north + m)
    degrees = bool((np.abs(xy[:, 0]) <= 180).all() and (np.abs(xy[:, 1]) <= 90).all())
    if not np.isfinite(lon).all() or inside.mean() < 0.5 or (degrees and crs.is_projected):
        looks = " (they look like degrees)" if degrees else ""
        raise HDMapError(
            f"{path}: field 'crs': the coordinates (x {xy[:, 0].min():.6g}..{xy[:, 0].max():.6g}, "
            f"y {xy[:, 1].min():.6g}..{xy[:, 1].max():.6g}){looks} do not lie in EPSG:{epsg} "
            f"({area.name}); name the CRS the coordinates are in"
        )
