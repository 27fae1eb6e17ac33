"""A user's own HD map as ground truth (``python -m curbkit run --map FILE``): GeoJSON or Lanelet2.

- **GeoJSON** (``.geojson`` / ``.json``): a ``FeatureCollection`` of ``LineString`` (or
  ``MultiLineString``) features, 2-D or with z, in the CRS the collection names
  (``crs.properties.name``: an EPSG urn such as ``urn:ogc:def:crs:EPSG::32633``, or
  ``urn:ogc:def:crs:OGC:1.3:CRS84``); a file without ``crs`` is WGS84 lon/lat, as RFC 7946 says
  (checked: its coordinates must look like degrees). Every feature is a curb.
- **Lanelet2 OSM** (``.osm``): the ways tagged ``type=curbstone`` or ``type=road_border``, their
  nodes' ``lat``/``lon`` (WGS84) and ``ele`` (height, when present).

Lines are transformed into the drive's UTM CRS (pyproj), cut to within ``clip_m`` of the driven
trajectory (the map's extent clipped to the drive), and lines without height get the height of
the nearest trajectory pose's ground (the base frame's origin is on the ground), marked
``z_from: trajectory``. Errors name the file and the field (an unknown CRS, a geometry that is
not a line, a file without curbs near the drive).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError
from scipy.spatial import cKDTree

from curbkit.geometry.polyline import cumulative_length
from curbkit.io.curbmap import read_lanelet2_osm
from curbkit.io.hdmap import CurbLine, HDMapError, read_curbs_geojson

__all__ = ["read_map", "check_near_drive", "LANELET2_CURB_TYPES"]

#: Lanelet2 way ``type`` tags that are curbs
LANELET2_CURB_TYPES = ("curbstone", "road_border")


def _crs(path: Path, epsg: int, field: str) -> CRS:
    try:
        return CRS.from_epsg(int(epsg))
    except (CRSError, ValueError):
        raise HDMapError(
            f"{path}: field '{field}': EPSG:{epsg} is not a coordinate reference system pyproj knows"
        ) from None


def _read_geojson(path: Path) -> tuple[list[tuple[str, np.ndarray, dict]], int]:
    curbs, epsg = read_curbs_geojson(path, missing_z=np.nan)
    lines = [(c.id, c.points_utm, dict(c.properties)) for c in curbs]
    if epsg is None:  # RFC 7946: WGS84 lon/lat
        xy = np.vstack([p[:, :2] for _, p, _ in lines]) if lines else np.zeros((0, 2))
        if len(xy) and not ((np.abs(xy[:, 0]) <= 180).all() and (np.abs(xy[:, 1]) <= 90).all()):
            raise HDMapError(
                f"{path}: field 'crs': missing, and the coordinates are not WGS84 degrees "
                f"(x up to {np.abs(xy[:, 0]).max():.0f}): name the CRS, e.g. "
                '"crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::32633"}}'
            )
        epsg = 4326
    return lines, epsg


def check_near_drive(curbs: list[CurbLine], trajectory_utm: np.ndarray, where: str, within_m: float = 500.0) -> None:
    """An error naming the map and the drive when no curb of ``curbs`` comes within ``within_m`` of
    the trajectory: a map of another place, zone or CRS would score every curb as missed."""
    if not curbs:
        return
    traj = np.asarray(trajectory_utm, dtype=np.float64)[:, :2]
    pts = np.vstack([_densified(c.points_utm[:, :2], within_m / 4) for c in curbs])  # sparse vertices too
    dist = cKDTree(traj).query(pts)[0]
    if not (dist <= within_m).any():
        raise HDMapError(
            f"{where}: none of its {len(curbs)} curbs comes within {within_m:g} m of the drive's trajectory "
            f"(map {_extent(pts)}; trajectory {_extent(traj)})"
        )


def _densified(xy: np.ndarray, step_m: float) -> np.ndarray:
    """``xy`` with points at most ``step_m`` apart along it."""
    s = cumulative_length(xy)
    t = np.linspace(0.0, s[-1], max(2, int(np.ceil(s[-1] / step_m)) + 1))
    return np.column_stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])])


def _extent(xy: np.ndarray) -> str:
    return f"x {xy[:, 0].min():.0f}..{xy[:, 0].max():.0f}, y {xy[:, 1].min():.0f}..{xy[:, 1].max():.0f}"


def read_map(path: str | Path, epsg: int, trajectory_utm: np.ndarray, clip_m: float = 60.0) -> list[CurbLine]:
    """The curbs of a user's map file in the drive's CRS ``epsg``, clipped to ``clip_m`` of the trajectory."""
    path = Path(path)
    if not path.is_file():
        raise HDMapError(f"{path}: map file not found")
    if path.suffix.lower() == ".osm":  # read straight into the drive's CRS
        osm = read_lanelet2_osm(path, epsg, LANELET2_CURB_TYPES, missing_ele=np.nan)
        if not osm:
            raise HDMapError(
                f"{path}: no way with tag type={' or type='.join(LANELET2_CURB_TYPES)} (a Lanelet2 map's curbs)"
            )
        lines, src = [(c.id, c.points_utm, dict(c.properties)) for c in osm], epsg
    elif path.suffix.lower() in (".geojson", ".json"):
        lines, src = _read_geojson(path)
    else:
        raise HDMapError(f"{path}: unknown map format {path.suffix!r}: expected .geojson, .json or .osm (Lanelet2)")
    src_crs, dst_crs = _crs(path, src, "crs"), _crs(path, epsg, "epsg (the drive's)")
    to_utm = Transformer.from_crs(src_crs, dst_crs, always_xy=True)
    traj = np.asarray(trajectory_utm, dtype=np.float64)
    tree = cKDTree(traj[:, :2])
    out = []
    for cid, pts, props in lines:
        x, y = to_utm.transform(pts[:, 0], pts[:, 1])
        xyz = np.column_stack([x, y, pts[:, 2]])
        if not np.isfinite(xyz[:, :2]).all():
            raise HDMapError(f"{path}: curb {cid}: coordinates do not transform from EPSG:{src} to EPSG:{epsg}")
        has_z = bool(np.isfinite(xyz[:, 2]).all())  # 2-D positions were read with NaN heights
        dist, nearest = tree.query(xyz[:, :2])
        if not has_z:
            xyz[:, 2] = traj[nearest, 2]
            props["z_from"] = "trajectory"
        near = dist <= clip_m
        edges = np.flatnonzero(np.diff(np.concatenate([[0], near.astype(int), [0]])))
        for k, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
            if b - a >= 2:
                out.append(CurbLine(cid + (f"_{k}" if k else ""), xyz[a:b], {**props, "source_file": path.name}))
    if not out:
        raise HDMapError(
            f"{path}: none of its {len(lines)} curbs comes within {clip_m:g} m of the drive "
            f"(is it the map of this place, in EPSG:{src}?)"
        )
    return out
