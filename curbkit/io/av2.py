"""Import an Argoverse 2 (AV2) sensor-dataset log, as published, into a curbkit drive directory.

``import_av2(log_dir, out_dir)`` writes the layout of ``data/README.md`` (``bag/`` + ``rig.yaml``
+ ``drive.yaml`` + ``hdmap_curbs.geojson``, no ``labels/``), so every stage runs on it unchanged.

What an AV2 log holds, and how it maps (sources: files of the ``argoverse/av2-api`` repository)
--------------------------------------------------------------------------------------------------
* ``sensors/lidar/<timestamp_ns>.feather``: columns ``x y z intensity laser_number offset_ns``
  (``src/av2/structures/sweep.py``, ``src/av2/datasets/sensor/README.md``).  The returns of the two
  stacked 32-beam lidars (``up_lidar``, ``down_lidar``) are merged into one sweep, so
  ``laser_number`` runs 0..63.  **The points are in the egovehicle frame, not a lidar frame, and are
  egomotion-compensated to the sweep timestamp** (``sweep.py``: "We have egomotion-compensated the
  lidar sensor data to the egovehicle reference timestamp"; ``guide/src/datasets/sensor.md``: "All
  LiDAR returns are provided in the egovehicle reference frame").  ``offset_ns`` is each return's
  firing time after the sweep stamp (the sweep stamp is the sweep's start); as the points are
  already compensated, the bag gets ``t = 0`` for every point, and curbkit transforms the whole
  sweep with the pose at the sweep stamp.  Dtypes: ``tests/unit/structures/test_sweep.py`` expects
  uint8 intensity and laser_number, int32 offset_ns, and coordinates that are exact float16 values
  (the published sweeps store x, y, z as float16); any numeric dtype is accepted here.
* ``sensors/cameras/<camera>/<timestamp_ns>.jpg`` (``av2_sensor_dataloader.py``:
  ``get_ordered_log_cam_fpaths``); optional (the API's unit-test logs have none).  The seven
  ``ring_*`` cameras run at 20 Hz (``sensor.md``); only they are imported (the two stereo cameras
  are not).  **The imagery is published undistorted** (``sensor.md``: "All camera imagery is
  provided in an undistorted format"; ``PinholeCamera.project_ego_to_img`` projects with ``K``
  alone), so the rig's pinhole-radtan cameras get zero distortion; the published ``k1 k2 k3``
  (which describe the raw lens) are kept in ``drive.yaml`` for reference only.
* ``calibration/egovehicle_SE3_sensor.feather`` (``sensor_name qw qx qy qz tx_m ty_m tz_m``):
  each sensor's pose in the egovehicle frame, quaternions scalar first (``utils/io.py``:
  ``read_ego_SE3_sensor``, ``geometry/geometry.py``: ``quat_to_mat``).
  ``calibration/intrinsics.feather`` (``sensor_name fx_px fy_px cx_px cy_px k1 k2 k3 height_px
  width_px``).  The camera frame is OpenCV's: ``PinholeCamera.compute_pixel_ray_directions``
  "+z points out of the camera, +y is downwards, and +x is across the imager", and
  ``project_cam_to_img`` is ``K @ p_cam``; so ``T_base_sensor`` is the published pose as is.
* ``city_SE3_egovehicle.feather`` (``timestamp_ns qw qx qy qz tx_m ty_m tz_m``): the egovehicle
  pose in the log's city frame (``utils/io.py``: ``read_city_SE3_ego``), ~100 Hz.
* City -> UTM (``src/av2/geometry/utm.py``): each city has a published origin (lat, lon) and a
  north UTM zone (ATX 14, DTW 17, MIA 17, PAO 10, PIT 17, WDC 18); ``convert_city_coords_to_utm``
  adds the origin's (easting, northing) to city (x, y): the city frame is the UTM frame
  translated, with no rotation.  Heights stay the city frame's z.
* The city of a log is in its map file's name, ``map/log_map_archive_<log_id>____<CITY>_city_<n>.json``
  (``av2_sensor_dataloader.py``: ``get_city_name`` splits on ``____`` then ``_``).
* The vector map's ``drivable_areas`` (``map/map_api.py``: ``ArgoverseStaticMap.from_json``;
  ``map/drivable_area.py``): ``{id: {"id", "area_boundary": [{"x", "y", "z"}, ...]}}``, city frame,
  the polygon stored open (the API appends the first vertex).
* The ground-height raster (``map/README.md``, ``map_api.py``: ``GroundHeightLayer``):
  ``*_ground_height_surface____<CITY>.npy`` (float16, 30 cm cells, NaN where unknown) and
  ``*___img_Sim2_city.json`` (``{"R": 4 floats row-major, "t": 2, "s": 1}``,
  ``p_img = s * (R p_city + t)``, indexed ``array[int(v), int(u)]``; ``geometry/sim2.py``).

Mapping choices
---------------
* Base frame ``egovehicle`` = AV2's egovehicle frame (x forward, y left, z up, the ISO 8855 axes).
  Its origin is **not** on the road: the published extrinsics put the lidars ~1.6 m above it and
  the AV2 docs do not say where it is (Argoverse's convention is the rear-axle centre); so heights in
  the base frame are not heights above the road.  The rig's vehicle box is curbkit's default.
* One lidar ``lidar`` whose frame is the egovehicle frame moved to the upper lidar (``up_lidar``'s
  position, axes unturned: the sweep's points minus that position), so ranges and ring azimuths
  are seen from the lasers; fields x y z float32, intensity float32, ``t`` uint32 (all zero, see
  above), ``ring`` uint16 = ``laser_number``; rate from the sweep stamps.
* Poses: every ``city_SE3_egovehicle`` row, in UTM, as ``nav_msgs/Odometry`` (``frame_id: utm``,
  child = the base frame) on ``/gnss/odometry``; the GNSS entry has ``T_base_sensor`` = identity.
  ``t0_ns`` = the first pose stamp; ``local_origin_utm`` = the first UTM position rounded to 100 m
  (z = 0), as ``Drive`` computes by default.
* Sweeps and images stamped outside the pose stream are dropped and counted (``drive.yaml``:
  ``dropped``), never extrapolated; a log without one sweep inside its poses is an error.
* ``hdmap_curbs.geojson``: the drivable areas' boundaries, resampled to <= 0.5 m, as a **proxy**
  for curbs (a drivable-area edge is not a surveyed curb: it also runs across driveways, junction
  mouths and the local map's cut), ``properties: {"type": "curb", "kind": "drivable_area_boundary",
  "proxy": true}``.  With the ground-height raster, stretches where the ground shows no step
  (< 5 cm between 0.5 m either side of the edge) are split off as ``lowered: true``.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import yaml
from pyarrow import feather
from pyproj import Transformer
from scipy.spatial.transform import Rotation
from tqdm.auto import tqdm

from curbkit.camera import PinholeRadtan
from curbkit.errors import CurbkitError
from curbkit.io.bag import TYPESTORE, BagWriter, odometry_msg, pointcloud2_msg, tf_static_msg
from curbkit.io.hdmap import CurbLine, utm_epsg, write_curbs_geojson
from curbkit.io.rig import CameraSensor, GnssSensor, LidarSensor, Rig

__all__ = [
    "AV2Error",
    "AV2_FORMAT_VERSION",
    "CITY_UTM_ZONE",
    "CITY_ORIGIN_LAT_LON",
    "is_av2_log",
    "import_av2",
    "av2_city",
    "city_origin_utm",
]

log = logging.getLogger(__name__)

AV2_FORMAT_VERSION = 1  # bump when the importer's output changes for the same log and options
GENERATOR = "curbkit AV2 importer"
#: north UTM zone per AV2 city code (av2-api ``src/av2/geometry/utm.py``: ``UTM_ZONE_MAP``)
CITY_UTM_ZONE = {"ATX": 14, "DTW": 17, "MIA": 17, "PAO": 10, "PIT": 17, "WDC": 18}
#: (lat, lon) of each city frame's origin (``utm.py``: ``CITY_ORIGIN_LATLONG_DICT``)
CITY_ORIGIN_LAT_LON = {
    "ATX": (30.27464237939507, -97.7404457407424),
    "DTW": (42.29993066912924, -83.17555750783717),
    "MIA": (25.77452579915163, -80.19656914449405),
    "PAO": (37.416065, -122.13571963362166),
    "PIT": (40.44177902989321, -80.01294377242584),
    "WDC": (38.889377, -77.0355047439081),
}
BASE_FRAME = "egovehicle"
LIDAR_NAME, LIDAR_TOPIC = "lidar", "/lidar/points"
GNSS_NAME, GNSS_TOPIC = "gnss", "/gnss/odometry"
POSE_FILE = "city_SE3_egovehicle.feather"
LIDAR_COLUMNS = ("x", "y", "z", "intensity", "laser_number", "offset_ns")
POSE_COLUMNS = ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
EXTRINSIC_COLUMNS = ("sensor_name", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
INTRINSIC_COLUMNS = ("sensor_name", "fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2", "k3", "height_px", "width_px")
DEFAULT_LIDAR_HZ, DEFAULT_CAMERA_HZ = 10.0, 20.0  # sensor.md; used when a log has one sweep / image
MAP_SPACING_M = 0.5  # HD-map sampling (data/README.md)
LOWERED_STEP_M, LOWERED_PROBE_M = 0.05, 0.5  # no ground step this high between +-probe across the edge


class AV2Error(CurbkitError, ValueError):
    """An AV2 log that cannot be imported; the message names the file, the field and what was expected."""


# --------------------------------------------------------------------------- reading the log


def is_av2_log(path: str | Path) -> bool:
    """Whether ``path`` looks like an AV2 sensor log: a ``city_SE3_egovehicle.feather`` and ``sensors/lidar/``."""
    p = Path(path)
    return (p / POSE_FILE).is_file() and (p / "sensors" / "lidar").is_dir()


def _read_table(path: Path, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The ``columns`` of one feather file as numpy arrays; AV2Error naming the file and a missing column."""
    if not path.is_file():
        raise AV2Error(f"{path}: file not found; an AV2 log has it, with columns {list(columns)}")
    try:
        table = feather.read_table(path)
    except (OSError, pa.ArrowException) as e:
        raise AV2Error(f"{path}: not a readable Apache Feather file: {e}") from None
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise AV2Error(
            f"{path}: missing column(s) {missing}; expected columns {list(columns)}, found {table.column_names}"
        )
    return {c: table.column(c).to_numpy(zero_copy_only=False) for c in columns}


def _numeric(path: Path, table: dict[str, np.ndarray], names: tuple[str, ...], dtype=np.float64) -> np.ndarray:
    """Columns ``names`` stacked as (N, len(names)) ``dtype``; AV2Error naming a non-numeric or non-finite one."""
    for n in names:
        col = table[n]
        if col.dtype.kind not in "iuf":
            raise AV2Error(f"{path}: column '{n}': expected numbers, got dtype {col.dtype}")
        if col.dtype.kind == "f" and not np.isfinite(col).all():
            raise AV2Error(f"{path}: column '{n}': expected finite values, found NaN/inf")
    return np.column_stack([table[n].astype(dtype) for n in names]) if names else np.zeros((0, 0))


def _rotations(path: Path, q_wxyz: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations of scalar-first quaternions (AV2's order); AV2Error on non-unit ones."""
    norm = np.linalg.norm(q_wxyz, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > 1e-3)
    if len(bad):
        raise AV2Error(f"{path}: row {bad[0]}: columns qw, qx, qy, qz: expected a unit quaternion, norm {norm[bad[0]]}")
    return Rotation.from_quat(q_wxyz[:, [1, 2, 3, 0]]).as_matrix()


def _transforms(path: Path, table: dict[str, np.ndarray]) -> np.ndarray:
    """(N, 4, 4) transforms from a table's ``qw qx qy qz tx_m ty_m tz_m`` columns (float64)."""
    q = _numeric(path, table, ("qw", "qx", "qy", "qz"))
    t = _numeric(path, table, ("tx_m", "ty_m", "tz_m"))
    T = np.tile(np.eye(4), (len(q), 1, 1))
    T[:, :3, :3] = _rotations(path, q)
    T[:, :3, 3] = t
    return T


def av2_city(log_dir: str | Path) -> str:
    """The city code of a log, from its map file name ``log_map_archive_<log_id>____<CITY>_city_<n>.json``."""
    map_dir = Path(log_dir) / "map"
    files = sorted(map_dir.glob("log_map_archive_*.json"))
    if not files:
        raise AV2Error(
            f"{map_dir}: no vector map 'log_map_archive_<log_id>____<CITY>_city_<n>.json' found; "
            "the log's city is read from its name"
        )
    name = files[0].name
    parts = name.split("____")
    city = parts[1].split("_")[0] if len(parts) > 1 else ""
    if city not in CITY_UTM_ZONE:
        raise AV2Error(
            f"{files[0]}: file name field 'city': expected one of {sorted(CITY_UTM_ZONE)} after '____', got {city!r}"
        )
    return city


def city_origin_utm(city: str) -> tuple[np.ndarray, int]:
    """(easting, northing) float64 of a city frame's origin and the EPSG code of its UTM zone.

    The origin's published lat/lon projected to its north UTM zone (WGS84), as av2-api's
    ``convert_gps_to_utm`` does; city (x, y) + this = UTM (``convert_city_coords_to_utm``)."""
    if city not in CITY_UTM_ZONE:
        raise AV2Error(f"city {city!r}: expected one of {sorted(CITY_UTM_ZONE)}")
    epsg = utm_epsg(CITY_UTM_ZONE[city])
    lat, lon = CITY_ORIGIN_LAT_LON[city]
    e, n = Transformer.from_crs("EPSG:4326", f"EPSG:{epsg}", always_xy=True).transform(lon, lat)
    return np.array([e, n], dtype=np.float64), epsg


def _poses(log_dir: Path, origin_en: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose stamps (int64 ns, sorted) and ``T_utm_base`` (N, 4, 4) float64 of every pose row.

    The city pose with the city origin's (easting, northing) added: the city frame is UTM translated."""
    path = log_dir / POSE_FILE
    table = _read_table(path, POSE_COLUMNS)
    stamps = table["timestamp_ns"]
    if stamps.dtype.kind not in "iu":
        raise AV2Error(f"{path}: column 'timestamp_ns': expected integer nanoseconds, got dtype {stamps.dtype}")
    stamps = stamps.astype(np.int64)
    if len(np.unique(stamps)) < 2:
        raise AV2Error(f"{path}: column 'timestamp_ns': expected at least 2 distinct pose stamps, found {len(stamps)}")
    T = _transforms(path, table)
    T[:, :2, 3] += origin_en
    order = np.argsort(stamps, kind="stable")
    return stamps[order], T[order]


def _extrinsics(log_dir: Path) -> dict[str, np.ndarray]:
    """``T_ego_sensor`` per sensor name from ``calibration/egovehicle_SE3_sensor.feather``."""
    path = log_dir / "calibration" / "egovehicle_SE3_sensor.feather"
    table = _read_table(path, EXTRINSIC_COLUMNS)
    return dict(zip((str(n) for n in table["sensor_name"]), _transforms(path, table)))


def _rate_hz(stamps_ns: np.ndarray, default: float) -> float:
    """A sensor's rate from the median interval of its stamps (``default`` with fewer than two)."""
    if len(stamps_ns) < 2:
        return default
    return round(1e9 / float(np.median(np.diff(np.sort(stamps_ns)))), 3)


def _stamped_files(folder: Path, suffix: str) -> tuple[np.ndarray, list[Path]]:
    """Files ``<timestamp_ns><suffix>`` of ``folder`` in time order; AV2Error on a name that is no stamp."""
    files = [p for p in folder.iterdir() if p.suffix == suffix] if folder.is_dir() else []
    for p in files:
        if not p.stem.isdigit():
            raise AV2Error(f"{p}: file name field 'timestamp_ns': expected '<integer nanoseconds>{suffix}'")
    files.sort(key=lambda p: int(p.stem))
    return np.array([int(p.stem) for p in files], dtype=np.int64), files


# --------------------------------------------------------------------------- rig


def _camera(log_dir: Path, name: str, intr: dict[str, np.ndarray], T_ego: dict[str, np.ndarray], rate: float):
    """The rig entry of ring camera ``name`` (OpenCV axes, zero distortion: the images are undistorted)
    and the published radial coefficients (k1, k2, k3)."""
    path = log_dir / "calibration" / "intrinsics.feather"
    rows = np.flatnonzero(intr["sensor_name"].astype(str) == name)
    if not len(rows):
        raise AV2Error(f"{path}: column 'sensor_name': no row for camera {name!r} (its images are in the log)")
    if name not in T_ego:
        raise AV2Error(
            f"{log_dir / 'calibration' / 'egovehicle_SE3_sensor.feather'}: column 'sensor_name': "
            f"no row for camera {name!r} (its images are in the log)"
        )
    v = _numeric(path, intr, INTRINSIC_COLUMNS[1:])[rows[0]]
    fx, fy, cx, cy, k1, k2, k3, h, w = v
    try:
        model = PinholeRadtan(fx, fy, cx, cy, (0.0, 0.0, 0.0, 0.0, 0.0), int(w), int(h))
    except ValueError as e:
        raise AV2Error(f"{path}: camera {name!r}: fields fx_px..width_px: {e}") from None
    cam = CameraSensor(name, f"/{name}/image/compressed", T_ego[name], model, rate_hz=rate)
    return cam, [float(k1), float(k2), float(k3)]


def _check_image(path: Path, cam: CameraSensor) -> None:
    """The first image of a camera decodes to the size the intrinsics give (the drive reader insists)."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise AV2Error(f"{path}: not a decodable JPEG image")
    m = cam.model
    if img.shape[:2] != (m.height, m.width):
        raise AV2Error(
            f"{path}: image is {img.shape[1]}x{img.shape[0]}, but calibration/intrinsics.feather fields "
            f"width_px, height_px of {cam.name!r} say {m.width}x{m.height}"
        )


def _cameras(log_dir: Path, T_ego: dict[str, np.ndarray]) -> tuple[dict, dict, dict]:
    """Per ring camera with images: its rig entry, its (stamps, files) and its published distortion."""
    cam_dir = log_dir / "sensors" / "cameras"
    names = sorted(p.name for p in cam_dir.glob("ring_*") if p.is_dir()) if cam_dir.is_dir() else []
    images = {n: _stamped_files(cam_dir / n, ".jpg") for n in names}
    images = {n: v for n, v in images.items() if len(v[1])}
    if not images:
        return {}, {}, {}
    intr = _read_table(log_dir / "calibration" / "intrinsics.feather", INTRINSIC_COLUMNS)
    cams, distortion = {}, {}
    for n, (stamps, files) in images.items():
        cams[n], distortion[n] = _camera(log_dir, n, intr, T_ego, _rate_hz(stamps, DEFAULT_CAMERA_HZ))
        _check_image(files[0], cams[n])
    return cams, images, distortion


def _lidar_frame(T_ego: dict[str, np.ndarray]) -> np.ndarray:
    """``T_base_lidar`` of the merged sweep: axes parallel to the ego frame, origin at the upper lidar
    (``up_lidar``, else the mean of the lidars calibrated, else the ego origin), so that the curb
    detector's ranges and ring azimuths are seen from where the lasers are, not from the rear axle."""
    lidars = [T[:3, 3] for n, T in T_ego.items() if n.endswith("lidar")]
    t = T_ego["up_lidar"][:3, 3] if "up_lidar" in T_ego else np.mean(lidars, axis=0) if lidars else np.zeros(3)
    T = np.eye(4)
    T[:3, 3] = t
    return T


def _rig(cams: dict[str, CameraSensor], lidar_hz: float, pose_hz: float, T_base_lidar: np.ndarray) -> Rig:
    """The drive's rig: the ring cameras, the merged lidar (:func:`_lidar_frame`) and the pose source."""
    eye = np.eye(4)
    return Rig(
        cameras=cams,
        lidars={LIDAR_NAME: LidarSensor(LIDAR_NAME, LIDAR_TOPIC, T_base_lidar, rate_hz=lidar_hz)},
        gnss=GnssSensor(GNSS_NAME, GNSS_TOPIC, eye, rate_hz=pose_hz),
        base_frame=BASE_FRAME,
    )


# --------------------------------------------------------------------------- map


def _ground_raster(map_dir: Path):
    """``(height array float32, R (2, 2), t (2,), s)`` of the ground-height raster, or None when absent."""
    npy = sorted(map_dir.glob("*_ground_height_surface____*.npy"))
    sim = sorted(map_dir.glob("*___img_Sim2_city.json"))
    if not npy or not sim:
        return None
    try:
        grid = np.load(npy[0]).astype(np.float32)
    except (OSError, ValueError) as e:
        raise AV2Error(f"{npy[0]}: not a readable .npy ground-height raster: {e}") from None
    if grid.ndim != 2:
        raise AV2Error(f"{npy[0]}: expected a 2-D ground-height array, got shape {grid.shape}")
    try:
        d = json.loads(sim[0].read_text())
        R, t, s = np.reshape(d["R"], (2, 2)).astype(float), np.reshape(d["t"], 2).astype(float), float(d["s"])
    except (KeyError, ValueError, TypeError) as e:
        raise AV2Error(f"{sim[0]}: fields R (4 numbers), t (2), s: expected a Sim(2) city->image map: {e}") from None
    return grid, R, t, s


def _ground_height(raster, xy_city: np.ndarray) -> np.ndarray:
    """Ground height at city (x, y) points, NaN outside the raster (av2 ``get_raster_values_at_coords``)."""
    grid, R, t, s = raster
    uv = ((xy_city @ R.T + t) * s).astype(np.int64)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < grid.shape[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < grid.shape[0])
    h = np.full(len(xy_city), np.nan)
    h[ok] = grid[uv[ok, 1], uv[ok, 0]]
    return h


def _resample_ring(vertices: np.ndarray, spacing: float) -> np.ndarray:
    """A closed polygon (first vertex repeated at the end) with points every <= ``spacing`` m, vertices kept."""
    ring = np.vstack([vertices, vertices[:1]])
    seg = np.linalg.norm(np.diff(ring[:, :2], axis=0), axis=1)
    n = np.maximum(1, np.ceil(seg / spacing).astype(int))
    k = np.repeat(np.arange(len(seg)), n)
    f = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    pts = ring[k] + f[:, None] * (ring[k + 1] - ring[k])
    return np.vstack([pts, ring[-1:]])


def _no_step(ring: np.ndarray, raster) -> np.ndarray:
    """Per point of a closed ring: True where the ground raster shows no step across the edge
    (both sides known and within ``LOWERED_STEP_M`` of each other, ``LOWERED_PROBE_M`` either side)."""
    if raster is None:
        return np.zeros(len(ring), bool)
    xy = ring[:-1, :2]
    tangent = np.roll(xy, -1, axis=0) - np.roll(xy, 1, axis=0)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-9)
    a = _ground_height(raster, xy + LOWERED_PROBE_M * normal)
    b = _ground_height(raster, xy - LOWERED_PROBE_M * normal)
    flat = np.abs(a - b) < LOWERED_STEP_M  # NaN compares False: unknown ground is not lowered
    return np.append(flat, flat[0])


def _split_ring(ring: np.ndarray, flat: np.ndarray) -> list[tuple[np.ndarray, bool, bool]]:
    """``(points, lowered, closed)`` pieces of a closed ring: a segment is lowered when both its ends are;
    the ring is cut where that changes (one closed piece when it never does)."""
    seg = flat[:-1] & flat[1:]
    if seg.all() or not seg.any():
        return [(ring, bool(seg[0]), True)]
    k = int(np.flatnonzero(seg != np.roll(seg, 1))[0])  # start at a change so no run wraps round
    pts = np.vstack([ring[k:-1], ring[: k + 1]])
    seg = np.roll(seg, -k)
    cuts = np.flatnonzero(np.diff(seg.astype(np.int8))) + 1
    bounds = np.concatenate([[0], cuts, [len(seg)]])
    return [(pts[a : b + 1], bool(seg[a]), False) for a, b in zip(bounds[:-1], bounds[1:])]


def _map_curbs(log_dir: Path, origin_en: np.ndarray) -> list[CurbLine]:
    """The drivable areas' boundaries as proxy curbs in UTM (``lowered`` pieces split off with the raster)."""
    map_dir = log_dir / "map"
    path = sorted(map_dir.glob("log_map_archive_*.json"))[0]
    try:
        areas = json.loads(path.read_text())["drivable_areas"]
        polygons = {
            str(a["id"]): np.array([[v["x"], v["y"], v["z"]] for v in a["area_boundary"]], float)
            for a in areas.values()
        }
    except (json.JSONDecodeError, KeyError, TypeError, AttributeError, ValueError) as e:
        raise AV2Error(
            f"{path}: field 'drivable_areas': expected {{id: {{'id', 'area_boundary': [{{x, y, z}}, ...]}}}}: {e!r}"
        ) from None
    raster = _ground_raster(map_dir)
    curbs = []
    offset = np.array([origin_en[0], origin_en[1], 0.0])
    for area_id, verts in polygons.items():
        if len(verts) < 3:
            raise AV2Error(f"{path}: drivable_areas[{area_id}].area_boundary: expected >= 3 vertices, got {len(verts)}")
        ring = _resample_ring(verts, MAP_SPACING_M)
        for j, (pts, lowered, closed) in enumerate(_split_ring(ring, _no_step(ring, raster))):
            props = {"kind": "drivable_area_boundary", "proxy": True, "lowered": lowered, "closed": closed}
            curbs.append(CurbLine(f"da_{area_id}_{j}", pts + offset, props))
    return curbs


# --------------------------------------------------------------------------- bag


def _sweep_msg(path: Path, stamp_ns: int, lidar_origin: np.ndarray):
    """The ``PointCloud2`` of one AV2 sweep (compensated to the stamp: ``t`` = 0), moved from the ego
    frame into the lidar frame (:func:`_lidar_frame`: ``p - lidar_origin``), and its size."""
    table = _read_table(path, LIDAR_COLUMNS)
    xyz = (_numeric(path, table, ("x", "y", "z"), np.float64) - lidar_origin).astype(np.float32)
    rings = table["laser_number"]
    if rings.dtype.kind not in "iu" or (len(rings) and (rings.min() < 0 or rings.max() > 65535)):
        raise AV2Error(f"{path}: column 'laser_number': expected integer laser ids 0..63 (two 32-beam lidars)")
    fields = {
        "x": xyz[:, 0],
        "y": xyz[:, 1],
        "z": xyz[:, 2],
        "intensity": _numeric(path, table, ("intensity",), np.float32)[:, 0],
        "t": np.zeros(len(xyz), np.uint32),
        "ring": rings.astype(np.uint16),
    }
    return pointcloud2_msg(stamp_ns, LIDAR_NAME, fields), len(xyz)


def _jpeg_msg(stamp_ns: int, frame_id: str, data: bytes):
    """A ``CompressedImage`` carrying the published JPEG bytes unchanged (header stamp = the image's)."""
    types = TYPESTORE.types
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id
    )
    return types["sensor_msgs/msg/CompressedImage"](
        header=header, format="rgb8; jpeg compressed bgr8", data=np.frombuffer(data, dtype=np.uint8)
    )


def _inside(stamps: np.ndarray, pose_stamps: np.ndarray) -> np.ndarray:
    """Which stamps lie within the pose stream (curbkit interpolates poses, never extrapolates)."""
    return (stamps >= pose_stamps[0]) & (stamps <= pose_stamps[-1])


def _images_inside(cams: dict, images: dict, pose_stamps: np.ndarray) -> tuple[dict, dict, dict[str, int]]:
    """The images within the poses, the cameras left with any, and per camera how many were dropped."""
    kept, dropped = {}, {}
    for name, (stamps, files) in images.items():
        ok = _inside(stamps, pose_stamps)
        dropped[f"{name}_images_outside_poses"] = int((~ok).sum())
        if ok.any():
            kept[name] = (stamps[ok], [f for f, k in zip(files, ok) if k])
    return {n: c for n, c in cams.items() if n in kept}, kept, dropped


def _events(pose_stamps: np.ndarray, sweeps, images: dict) -> list[tuple[int, int, str, object]]:
    """Every message to write as ``(stamp_ns, order, kind, payload)``, sorted by time."""
    events = [(int(s), 0, "pose", i) for i, s in enumerate(pose_stamps)]
    events += [(int(s), 1, "lidar", p) for s, p in zip(*sweeps)]
    for name, (stamps, files) in images.items():
        events += [(int(s), 2, name, p) for s, p in zip(stamps, files)]
    events.sort(key=lambda e: e[:2])
    return events


def _write_bag(work: Path, rig: Rig, poses, sweeps, images: dict, progress: bool) -> dict[str, int]:
    """Write poses, sweeps and images into ``work/bag`` in time order; the message and point counts."""
    pose_stamps, T_utm_base = poses
    events = _events(pose_stamps, sweeps, images)
    counts = {"poses": 0, LIDAR_NAME: 0, "points": 0, **{n: 0 for n in images}}
    sensors = {**rig.cameras, **rig.lidars, rig.gnss.name: rig.gnss}
    with BagWriter(work / "bag", compression="zstd") as bag:
        tf = [(rig.base_frame, n, s.T_base_sensor) for n, s in sensors.items()]
        bag.write("/tf_static", int(pose_stamps[0]), tf_static_msg(tf, stamp_ns=int(pose_stamps[0])))
        for stamp, _, kind, payload in tqdm(events, desc="AV2 import", unit="msg", disable=not progress):
            if kind == "pose":
                msg = odometry_msg(stamp, "utm", rig.base_frame, T_utm_base[payload])
                bag.write(rig.gnss.topic, stamp, msg)
                counts["poses"] += 1
            elif kind == "lidar":
                msg, n = _sweep_msg(payload, stamp, rig.lidars[LIDAR_NAME].T_base_sensor[:3, 3])
                bag.write(LIDAR_TOPIC, stamp, msg)
                counts[LIDAR_NAME] += 1
                counts["points"] += n
            else:
                bag.write(rig.cameras[kind].topic, stamp, _jpeg_msg(stamp, kind, payload.read_bytes()))
                counts[kind] += 1
    return counts


# --------------------------------------------------------------------------- import


def _source(log_dir: Path, max_sweeps: int | None, cameras: bool) -> dict:
    """What identifies an import: the log's resolved path, its id, the options and the importer version."""
    return {
        "log_dir": str(log_dir.resolve()),
        "log_id": log_dir.resolve().name,
        "options": {"max_sweeps": max_sweeps, "cameras": cameras},
        "importer_version": AV2_FORMAT_VERSION,
    }


def _is_current(out: Path, source: dict) -> bool:
    """Whether ``out`` holds a complete import of this log with these options; raise if it holds something
    else that is not an AV2 import (it is never deleted)."""
    manifest = out / "drive.yaml"
    if not out.exists():
        return False
    recorded = yaml.safe_load(manifest.read_text()) if manifest.is_file() else None
    if isinstance(recorded, dict) and recorded.get("generator") == GENERATOR:
        if recorded.get("source") == source:
            log.info("AV2 log %s already imported into %s with these options; skipping", source["log_dir"], out)
            return True
        return False  # an older or differently made import of ours: replaced
    if any(out.iterdir()):
        raise FileExistsError(f"{out}: exists and is not an AV2 import; choose another output directory")
    return False


def _select_sweeps(log_dir: Path, pose_stamps: np.ndarray, max_sweeps: int | None):
    """The sweeps to import: the first ``max_sweeps`` (all when None) that lie within the poses, and how
    many were dropped for lying outside."""
    lidar_dir = log_dir / "sensors" / "lidar"
    stamps, files = _stamped_files(lidar_dir, ".feather")
    if not files:
        raise AV2Error(f"{lidar_dir}: no sweeps '<timestamp_ns>.feather' found")
    inside = _inside(stamps, pose_stamps)
    if not inside.any():
        raise AV2Error(
            f"{lidar_dir}: file name field 'timestamp_ns': every sweep stamp ({stamps[0]}..{stamps[-1]}) lies "
            f"outside the poses of {POSE_FILE} ({pose_stamps[0]}..{pose_stamps[-1]}); expected stamps within them"
        )
    keep = np.flatnonzero(inside)[:max_sweeps]
    return (stamps[keep], [files[i] for i in keep]), int((~inside).sum())


def _manifest(source, city, origin_en, epsg, poses, counts, dropped, distortion) -> dict:
    """The ``drive.yaml`` manifest: source and options, UTM frame, t0, counts, dropped messages."""
    stamps, T = poses
    first = T[0, :3, 3]
    return {
        "format_version": AV2_FORMAT_VERSION,
        "generator": GENERATOR,
        "source": source,
        "city": city,
        "city_origin_utm": [float(x) for x in origin_en],
        "utm_zone": CITY_UTM_ZONE[city],
        "epsg": epsg,
        "local_origin_utm": [float(round(first[0], -2)), float(round(first[1], -2)), 0.0],
        "t0_ns": int(stamps[0]),
        "duration_s": round((int(stamps[-1]) - int(stamps[0])) * 1e-9, 3),
        "messages": counts,
        "dropped": dropped,
        "lidar_time": "points egomotion-compensated to the sweep stamp by AV2: t = 0 for every point",
        "published_radial_distortion_k1_k2_k3": distortion,  # not used: AV2 images are undistorted
    }


def import_av2(
    log_dir: str | Path,
    out_dir: str | Path,
    progress: bool = True,
    max_sweeps: int | None = None,
    cameras: bool = True,
) -> Path:
    """Import the AV2 sensor log ``log_dir`` into the drive directory ``out_dir`` (returned).

    Written under ``<out_dir>.partial`` and renamed when complete; a complete import of the same log
    with the same options is left as it is.  ``max_sweeps`` keeps the first sweeps (within the poses).
    ``cameras=False`` leaves the images out: a lidar-only drive, whose frames are the sweeps (with
    cameras, frames follow the 20 Hz ring cameras and each sweep serves the frame nearest in time)."""
    log_dir, out = Path(log_dir), Path(out_dir)
    if max_sweeps is not None and max_sweeps < 1:
        raise AV2Error(f"max_sweeps: expected a positive number or None, got {max_sweeps}")
    if not (log_dir / POSE_FILE).is_file():
        raise AV2Error(f"{log_dir / POSE_FILE}: file not found; an AV2 log has it, with columns {list(POSE_COLUMNS)}")
    source = _source(log_dir, max_sweeps, cameras)
    if _is_current(out, source):
        return out
    city = av2_city(log_dir)
    origin_en, epsg = city_origin_utm(city)
    poses = _poses(log_dir, origin_en)
    sweeps, sweeps_outside = _select_sweeps(log_dir, poses[0], max_sweeps)
    T_ego = _extrinsics(log_dir)
    cams, images, distortion = _cameras(log_dir, T_ego) if cameras else ({}, {}, {})
    cams, images, dropped = _images_inside(cams, images, poses[0])
    dropped = {"sweeps_outside_poses": sweeps_outside, **dropped}
    rig = _rig(cams, _rate_hz(sweeps[0], DEFAULT_LIDAR_HZ), _rate_hz(poses[0], 100.0), _lidar_frame(T_ego))
    curbs = _map_curbs(log_dir, origin_en)

    work = out.with_name(out.name + ".partial")
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    rig.save(work / "rig.yaml")
    write_curbs_geojson(work / "hdmap_curbs.geojson", curbs, epsg)
    try:
        counts = _write_bag(work, rig, poses, sweeps, images, progress)
    except AV2Error:  # a bad sweep found while writing: no half import is left behind
        shutil.rmtree(work)
        raise
    manifest = _manifest(source, city, origin_en, epsg, poses, counts, dropped, distortion)
    (work / "drive.yaml").write_text(yaml.safe_dump(manifest, sort_keys=False))
    if out.exists():
        shutil.rmtree(out)
    work.rename(out)
    log.info("imported AV2 log %s (%s) into %s: %s", log_dir, city, out, counts)
    return out
