"""A real ROS 2 bag -> a curbkit drive directory, in one command (``python -m curbkit import BAG --rig RIG``).

The bag is not copied: the drive's ``drive.yaml`` names it (``bag:``), beside the completed rig, the
converted poses when they needed converting and, with ``--map``, the HD map in the drive's CRS.
What the import derives, in this order (every check before any long work):

1. **Topics.** A rig sensor whose ``rostopic`` is missing, or not in the bag, is matched by message
   type (cameras: ``sensor_msgs/Image`` or ``CompressedImage``; lidars: ``PointCloud2``; the GNSS:
   ``nav_msgs/Odometry`` or ``sensor_msgs/NavSatFix``) and, when the entry has a ``frame_id``, by the
   messages' frame id. No candidate, or more than one, is an error listing the bag's topics of that
   type with their frame ids.
2. **Extrinsics.** A sensor without ``T_base_sensor`` gets it from ``/tf_static``: the chain from the
   rig's ``base_frame`` to the frame id of the sensor's messages.
3. **Poses and CRS.** ``nav_msgs/Odometry`` in UTM (checked: eastings and northings in UTM's range)
   is used as it is, with the CRS from ``epsg`` (a UTM zone cannot be read off UTM coordinates; a
   ``NavSatFix`` topic in the bag gives it when ``epsg`` is not given). ``sensor_msgs/NavSatFix``
   positions are converted to UTM (zone from the first fix's longitude and hemisphere, pyproj), with
   the orientation from a ``sensor_msgs/Imu`` topic (REP-103: the IMU's orientation in ENU; its
   extrinsic from ``/tf_static``) turned by the meridian convergence onto UTM grid north, and the
   antenna's lever arm (the GNSS sensor's ``T_base_sensor``) removed. The converted poses go to
   ``poses_utm.npz`` (``stamps_ns``, ``T_utm_base``).
4. **t0 and the local origin**: the first pose's stamp; its position rounded to 100 m, at height 0.
5. **The map** (optional): read as ``--map`` reads it (:func:`curbkit.io.maps.read_map`: GeoJSON or
   Lanelet2, any CRS pyproj knows), clipped to the drive, written as ``hdmap_curbs.geojson``.

Lidar beam models are optional (real sweeps carry their rings). Errors name the file and field.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import yaml
from pyproj import CRS, Proj, Transformer
from pyproj.exceptions import CRSError
from scipy.spatial.transform import Rotation, Slerp

from curbkit.geometry.transforms import invert
from curbkit.io.bag import BagError, BagReader, header_stamp_ns, pose_from_odometry, transforms_from_tf
from curbkit.io.drive import CLOUD_TYPE, IMAGE_TYPES, DriveError
from curbkit.io.files import read_yaml
from curbkit.io.hdmap import utm_epsg, write_curbs_geojson
from curbkit.io.maps import read_map
from curbkit.io.rig import CalibrationError, Rig

__all__ = ["import_bag", "utm_zone", "IMPORT_VERSION"]

IMPORT_VERSION = 1
ODOMETRY = "nav_msgs/msg/Odometry"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
IMU = "sensor_msgs/msg/Imu"
_KIND_TYPES = {"camera": IMAGE_TYPES, "lidar": (CLOUD_TYPE,), "gnss": (ODOMETRY, NAVSATFIX)}


def utm_zone(lon_deg: float, lat_deg: float) -> int:
    """The EPSG code of the UTM zone of a WGS84 position (with the Norway and Svalbard exceptions)."""
    zone = int((lon_deg + 180.0) // 6.0) % 60 + 1
    if 56.0 <= lat_deg < 64.0 and 3.0 <= lon_deg < 12.0:  # south-west Norway
        zone = 32
    if 72.0 <= lat_deg < 84.0 and 0.0 <= lon_deg < 42.0:  # Svalbard: 31X, 33X, 35X, 37X
        zone = 31 if lon_deg < 9 else 33 if lon_deg < 21 else 35 if lon_deg < 33 else 37
    return utm_epsg(zone, north=lat_deg >= 0.0)


def _frame_ids(reader: BagReader, topic: str) -> str:
    for _, _, msg in reader.messages([topic]):
        return str(getattr(getattr(msg, "header", None), "frame_id", ""))
    return ""


def _match_topics(reader: BagReader, sensors: dict, source: str) -> None:
    """Fill or check each sensor's ``rostopic`` (module docstring, 1); pops the helper key ``frame_id``."""
    taken = {d.get("rostopic") for d in sensors.values() if d.get("rostopic") in reader.topics}
    for name, d in sensors.items():
        want_frame = d.pop("frame_id", None)
        if d.get("rostopic") in reader.topics:
            continue
        types = _KIND_TYPES.get(d.get("type"), ())
        cands = [t for t, (m, _) in reader.topics.items() if m in types and t not in taken]
        frames = {t: _frame_ids(reader, t) for t in cands}
        if want_frame is not None:
            cands = [t for t in cands if frames[t] == want_frame]
        if len(cands) != 1:
            listing = ", ".join(f"{t} ({reader.topics[t][0]}, frame {frames[t]!r})" for t in frames) or "none"
            why = "no topic" if not cands else f"{len(cands)} topics"
            raise CalibrationError(
                f"{source}: sensor '{name}': field 'rostopic': {d.get('rostopic')!r} is not in the bag and {why} "
                f"of type {' or '.join(types)}{f' with frame {want_frame!r}' if want_frame else ''} could be "
                f"it; candidates: {listing}: name the topic (rostopic) or its frame (frame_id)"
            )
        d["rostopic"] = cands[0]
        taken.add(cands[0])


def _tf_static(reader: BagReader) -> dict[str, tuple[str, np.ndarray]]:
    """``{child: (parent, T_parent_child)}`` of every ``/tf_static`` transform."""
    out: dict[str, tuple[str, np.ndarray]] = {}
    topics = [t for t, (m, _) in reader.topics.items() if m == "tf2_msgs/msg/TFMessage" and "static" in t]
    for _, _, msg in reader.messages(topics) if topics else ():
        for parent, child, T in transforms_from_tf(msg):
            out[child] = (parent, T)
    return out


def _chain(static: dict, base: str, frame: str) -> np.ndarray | None:
    """``T_base_frame`` through the static tree (both frames' paths up to a common ancestor)."""

    def up(f: str) -> list[tuple[str, np.ndarray]]:
        path, T, seen = [(f, np.eye(4))], np.eye(4), {f}
        while f in static and static[f][0] not in seen:
            parent, T_pc = static[f]
            T = T_pc @ T
            f = parent
            seen.add(f)
            path.append((f, T))
        return path

    from_frame = dict(up(frame))  # ancestor -> T_ancestor_frame
    for ancestor, T_ab in up(base):  # T_ancestor_base
        if ancestor in from_frame:
            return invert(T_ab) @ from_frame[ancestor]
    return None


def _fill_extrinsics(reader: BagReader, sensors: dict, base: str, source: str) -> dict:
    """Sensors without ``T_base_sensor`` get it from ``/tf_static`` (module docstring, 2)."""
    static = _tf_static(reader)
    for name, d in sensors.items():
        if "T_base_sensor" in d:
            continue
        if d.get("type") == "gnss" and reader.topics[d["rostopic"]][0] == ODOMETRY:
            d["T_base_sensor"] = np.eye(4).tolist()  # the odometry reports the base frame itself
            continue
        frame = _frame_ids(reader, d["rostopic"])
        T = _chain(static, base, frame) if frame else None
        if T is None:
            raise CalibrationError(
                f"{source}: sensor '{name}': missing field 'T_base_sensor', and /tf_static has no chain from "
                f"{base!r} to the frame {frame!r} of {d['rostopic']} (static frames: {sorted(static)})"
            )
        d["T_base_sensor"] = T.tolist()
    return static


def _navsat_poses(
    reader: BagReader, rig: Rig, imu_topic: str | None, static: dict
) -> tuple[np.ndarray, np.ndarray, int]:
    """``(stamps_ns, T_utm_base, epsg)`` from NavSatFix + Imu (module docstring, 3)."""
    fixes = [
        (header_stamp_ns(m), m.longitude, m.latitude, m.altitude)
        for _, _, m in reader.messages([rig.gnss.topic])
        if getattr(m.status, "status", 0) >= 0 and math.isfinite(m.latitude) and math.isfinite(m.longitude)
    ]
    if len(fixes) < 2:
        raise DriveError(f"{reader.path}: topic {rig.gnss.topic}: needs at least 2 valid fixes, found {len(fixes)}")
    fix = np.array(fixes, dtype=np.float64)
    stamps = fix[:, 0].astype(np.int64)
    epsg = utm_zone(fix[0, 1], fix[0, 2])
    e, n = Transformer.from_crs(4326, epsg, always_xy=True).transform(fix[:, 1], fix[:, 2])
    imus = [t for t, (m, _) in reader.topics.items() if m == IMU]
    topic = imu_topic or (imus[0] if len(imus) == 1 else None)
    if topic is None:
        raise DriveError(
            f"{reader.path}: NavSatFix poses need an orientation: {len(imus)} sensor_msgs/Imu topics "
            f"({', '.join(imus) or 'none'}); name one with --imu-topic"
        )
    q, t_imu, frame = [], [], ""
    for _, _, m in reader.messages([topic]):
        o = m.orientation
        q.append((o.x, o.y, o.z, o.w))
        t_imu.append(header_stamp_ns(m))
        frame = frame or m.header.frame_id
    if len(q) < 2:
        raise DriveError(f"{reader.path}: topic {topic}: needs at least 2 orientations, found {len(q)}")
    order = np.argsort(t_imu, kind="stable")
    t_imu, q = np.asarray(t_imu, np.int64)[order], np.asarray(q)[order]
    keep = (stamps >= t_imu[0]) & (stamps <= t_imu[-1])
    R_enu_imu = Slerp((t_imu - t_imu[0]) * 1e-9, Rotation.from_quat(q))((stamps[keep] - t_imu[0]) * 1e-9)
    T_base_imu = np.eye(4) if frame in ("", rig.base_frame) else _chain(static, rig.base_frame, frame)
    if T_base_imu is None:
        raise DriveError(f"{reader.path}: topic {topic}: no /tf_static chain from {rig.base_frame!r} to {frame!r}")
    # ENU -> UTM grid: turn by the meridian convergence (grid north lies east of true north by gamma)
    gamma = np.radians(Proj(CRS.from_epsg(epsg)).get_factors(fix[keep, 1], fix[keep, 2]).meridian_convergence)
    R_grid_enu = Rotation.from_euler("z", gamma[:, None])
    R = (R_grid_enu * R_enu_imu).as_matrix() @ T_base_imu[:3, :3].T
    antenna = np.column_stack([np.asarray(e)[keep], np.asarray(n)[keep], fix[keep, 3]])
    t = antenna - np.einsum("nij,j->ni", R, rig.gnss.T_base_sensor[:3, 3])
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, t
    return stamps[keep], T, epsg


def _check_utm_odometry(reader: BagReader, rig: Rig, epsg: int | None) -> tuple[np.ndarray, int]:
    """The first and last positions of UTM Odometry, checked, and the CRS (module docstring, 3)."""
    pos = [pose_from_odometry(m)[1][:3, 3] for _, _, m in reader.messages([rig.gnss.topic])]
    if len(pos) < 2:
        raise DriveError(f"{reader.path}: topic {rig.gnss.topic}: needs at least 2 poses, found {len(pos)}")
    xy = np.asarray(pos)[:, :2]
    if not ((xy[:, 0] > 1e5) & (xy[:, 0] < 9e5) & (xy[:, 1] > -1e7) & (xy[:, 1] < 1e7)).all():
        raise DriveError(
            f"{reader.path}: topic {rig.gnss.topic}: positions are not UTM eastings/northings (e.g. {xy[0].round(1)}); "
            "curbkit needs UTM Odometry, or a sensor_msgs/NavSatFix topic as the rig's GNSS topic"
        )
    if epsg is None:
        fixes = [t for t, (m, _) in reader.topics.items() if m == NAVSATFIX]
        for _, _, m in reader.messages(fixes[:1]):
            epsg = utm_zone(m.longitude, m.latitude)
            break
    if epsg is None:
        raise DriveError(
            f"{reader.path}: the poses are UTM Odometry but nothing says which zone: pass --epsg "
            "(e.g. 32633 for zone 33N)"
        )
    return np.asarray(pos), epsg


def _rig_dict(rig_path: Path) -> dict:
    """The rig file as a plain mapping (to be completed from the bag before it is parsed)."""
    data = read_yaml(rig_path, CalibrationError, "rig file")
    if not isinstance(data, dict) or not isinstance(data.get("sensors"), dict):
        raise CalibrationError(f"{rig_path}: field 'sensors': expected a mapping of sensors")
    return data


def _write_drive(out: Path, rig: Rig, manifest: dict, poses, curbs) -> Path:
    """The drive directory, written to ``<out>.partial`` and renamed when complete."""
    work = out.with_name(out.name + ".partial")
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    rig.save(work / "rig.yaml")
    if poses is not None:
        np.savez(work / "poses_utm.npz", stamps_ns=poses[0], T_utm_base=poses[1])
        manifest["poses"] = "poses_utm.npz"
    if curbs:
        write_curbs_geojson(work / "hdmap_curbs.geojson", curbs, int(manifest["epsg"]))
    (work / "drive.yaml").write_text(yaml.safe_dump(manifest, sort_keys=False))
    if out.exists():
        shutil.rmtree(out)
    work.rename(out)
    return out


def import_bag(
    bag: str | Path,
    rig_path: str | Path,
    out_dir: str | Path,
    hdmap: str | Path | None = None,
    epsg: int | None = None,
    imu_topic: str | None = None,
) -> Path:
    """The drive directory ``out_dir`` for a real recording (module docstring); returns it."""
    bag, rig_path, out = Path(bag).resolve(), Path(rig_path), Path(out_dir)
    data = _rig_dict(rig_path)
    if epsg is not None:
        try:
            CRS.from_epsg(int(epsg))
        except (CRSError, ValueError):
            raise DriveError(f"--epsg {epsg}: not a coordinate reference system pyproj knows") from None
    try:
        reader = BagReader(bag)
    except BagError as e:
        raise DriveError(str(e)) from None
    with reader:
        _match_topics(reader, data["sensors"], str(rig_path))
        static = _fill_extrinsics(reader, data["sensors"], data.get("base_frame", "base_link"), str(rig_path))
        rig = Rig.from_dict(data, source=str(rig_path))
        gnss_type = reader.topics[rig.gnss.topic][0]
        if gnss_type == NAVSATFIX:
            stamps, T, epsg = _navsat_poses(reader, rig, imu_topic, static)
            positions = T[:, :3, 3]
        else:
            positions, epsg = _check_utm_odometry(reader, rig, epsg)
            stamps = T = None
        first_ns = int(stamps[0]) if stamps is not None else reader.start_ns
    curbs = read_map(hdmap, epsg, positions) if hdmap else None  # a bad map stops here, before any writing
    origin = np.round(positions[0], -2) * [1, 1, 0]
    manifest = {
        "format_version": IMPORT_VERSION,
        "source": "ros2 bag (python -m curbkit import)",
        "bag": str(bag),  # absolute: the recording stays where it is
        "epsg": int(epsg),
        "t0_ns": first_ns,
        "local_origin_utm": [float(x) for x in origin],
    }
    return _write_drive(out, rig, manifest, (stamps, T) if T is not None else None, curbs)
