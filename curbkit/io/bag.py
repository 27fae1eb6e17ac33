"""ROS 2 bag I/O without a ROS install, and message <-> numpy conversion.

Both the simulated drive and real recordings use this format: a rosbag2
directory (``metadata.yaml`` + storage file).  :class:`BagWriter` writes MCAP
storage; :class:`BagReader` opens whatever ``rosbags.highlevel.AnyReader``
opens (rosbag2 directories with mcap or sqlite3 storage, a bare ``.mcap`` or
``.db3`` file, ROS 1 ``.bag`` files).

Conventions:

* Timestamps are int64 nanoseconds.  ``log_time`` is the bag's receive time;
  ``header.stamp`` is the sensor time (:func:`header_stamp_ns`).
* Messages are rosbags dataclasses of the ROS 2 Humble typestore
  (:data:`TYPESTORE`); bags written by real tools are decoded with the message
  definitions they embed, falling back to Humble where they embed none.
* Array fields of messages yielded by :meth:`BagReader.messages` are
  read-only numpy views into the serialized message (no copy);
  :func:`pointcloud2_arrays` / :func:`image_from_msg` copy them out once.
* Poses stay float64 end to end (UTM northings ~6.5e6 m).
* Quaternions are ``(x, y, z, w)`` as in ROS, converted with scipy.

Compression: rosbags 0.11 supports compression with MCAP storage as MCAP
*chunk* compression (``CompressionMode.STORAGE``, zstd level 3, chunks of
about 1 MiB).  This is the MCAP-native scheme (the one rosbag2's mcap
plugin uses for its zstd presets), decoded transparently by MCAP readers;
``metadata.yaml`` then says ``compression_mode: ''``.  On noisy float32
clouds it saves only ~7 % (mantissa noise does not compress).
rosbags 0.11 writes every chunk CRC as 0 ("not set"), and zstd stores
incompressible data as raw blocks, so a corrupted chunk would decode
silently.  :class:`BagWriter` therefore patches the real CRC32 of each
uncompressed chunk into its header; rosbags (and the official ``mcap``
Python reader with ``validate_crcs=True``) verify it on read.

Metadata is written as rosbag2 version 8: QoS profiles as a YAML string, the
form Humble/Iron tools parse (version 9 stores a YAML list, which Humble's
parser reportedly rejects).
"""

from __future__ import annotations

import operator
import shutil
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from curbkit.errors import CurbkitError

__all__ = [
    "TYPESTORE",
    "BagError",
    "BagReader",
    "BagWriter",
    "compressed_image_msg",
    "header_stamp_ns",
    "image_from_msg",
    "odometry_msg",
    "pointcloud2_arrays",
    "pointcloud2_msg",
    "pose_from_odometry",
    "tf_static_msg",
    "transforms_from_tf",
]

#: ROS 2 Humble typestore used to build and serialize messages.
TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
_T = TYPESTORE.types

# sensor_msgs/PointField datatype -> numpy type code (byte order added later).
_PF_TO_CODE = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_KIND_TO_PF = {
    ("i", 1): 1,
    ("u", 1): 2,
    ("i", 2): 3,
    ("u", 2): 4,
    ("i", 4): 5,
    ("u", 4): 6,
    ("f", 4): 7,
    ("f", 8): 8,
}
_IMAGE_CHANNELS = {"mono8": 1, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}

# Latched QoS, as ROS 2 tf2 publishes /tf_static (so `ros2 bag play` re-latches it).
_TF_STATIC_QOS = Qos(
    QosHistory.KEEP_LAST,
    1,
    QosReliability.RELIABLE,
    QosDurability.TRANSIENT_LOCAL,
    QosTime(0, 0),
    QosTime(0, 0),
    QosLiveliness.AUTOMATIC,
    QosTime(0, 0),
    False,
)


class BagError(CurbkitError, RuntimeError):
    """A bag cannot be read or written; the message names the bag path and the problem."""


# --------------------------------------------------------------------------- helpers


def _time(stamp_ns: int) -> Any:
    sec, nsec = divmod(operator.index(stamp_ns), 1_000_000_000)
    return _T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


def _header(stamp_ns: int, frame_id: str) -> Any:
    return _T["std_msgs/msg/Header"](stamp=_time(stamp_ns), frame_id=str(frame_id))


def header_stamp_ns(msg: Any) -> int:
    """``msg.header.stamp`` (or a ``builtin_interfaces/Time`` itself) as int nanoseconds."""
    stamp = msg.header.stamp if hasattr(msg, "header") else msg
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _as_T(T: np.ndarray, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{what}: expected a finite (4, 4) transform, got shape {T.shape}")
    return T


def _quat(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_quat()  # x, y, z, w


def _T_from(position: Any, orientation: Any) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([orientation.x, orientation.y, orientation.z, orientation.w]).as_matrix()
    T[:3, 3] = (position.x, position.y, position.z)
    return T


def _vec3(v: Sequence[float]) -> Any:
    x, y, z = (float(c) for c in v)
    return _T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _cov36(cov: np.ndarray | None, what: str) -> np.ndarray:
    if cov is None:
        return np.zeros(36, dtype=np.float64)
    cov = np.asarray(cov, dtype=np.float64)
    if cov.size != 36:
        raise ValueError(f"{what}: covariance must have 36 entries (6x6), got shape {cov.shape}")
    return np.ascontiguousarray(cov.reshape(36))


def _normalize_msgtype(msgtype: str) -> str:
    """``pkg/Type`` -> ``pkg/msg/Type``; other names unchanged."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


# --------------------------------------------------------------------------- PointCloud2


def pointcloud2_msg(stamp_ns: int, frame_id: str, fields: Mapping[str, np.ndarray]) -> Any:
    """Build a ``sensor_msgs/msg/PointCloud2`` from named 1-D columns.

    Fields keep the mapping's order and are packed without padding
    (``point_step`` = sum of field sizes), little-endian, ``height=1``,
    ``width=N``, ``is_dense=True``.  Supported dtypes: (u)int8/16/32,
    float32, float64.  Raises ValueError on an empty mapping, a non-1-D
    column, unequal lengths or an unsupported dtype (naming the field).
    """
    if not fields:
        raise ValueError("pointcloud2_msg: no fields given")
    names, formats, offsets, pfields, cols = [], [], [], [], []
    n = None
    offset = 0
    for name, col in fields.items():
        a = np.asarray(col)
        if a.ndim != 1:
            raise ValueError(f"PointCloud2 field {name!r}: expected a 1-D array, got shape {a.shape}")
        if n is None:
            n = a.shape[0]
        elif a.shape[0] != n:
            raise ValueError(f"PointCloud2 field {name!r}: length {a.shape[0]} != {n} of the first field")
        datatype = _KIND_TO_PF.get((a.dtype.kind, a.dtype.itemsize))
        if datatype is None:
            raise ValueError(f"PointCloud2 field {name!r}: unsupported dtype {a.dtype}")
        names.append(name)
        formats.append("<" + _PF_TO_CODE[datatype])
        offsets.append(offset)
        pfields.append(_T["sensor_msgs/msg/PointField"](name=str(name), offset=offset, datatype=datatype, count=1))
        cols.append(a)
        offset += a.dtype.itemsize
    step = offset
    packed = np.empty(n, dtype=np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step}))
    for name, a in zip(names, cols):
        packed[name] = a
    return _T["sensor_msgs/msg/PointCloud2"](
        header=_header(stamp_ns, frame_id),
        height=1,
        width=n,
        fields=pfields,
        is_bigendian=False,
        point_step=step,
        row_step=step * n,
        data=packed.view(np.uint8).reshape(-1),
        is_dense=True,
    )


def pointcloud2_arrays(msg: Any) -> dict[str, np.ndarray]:
    """Decode any ``PointCloud2`` into ``{field name: 1-D native-endian array}``.

    Honours arbitrary field order/offsets, padding (``point_step`` larger than
    the fields), ``row_step`` padding for ``height > 1`` (rows are
    concatenated, length ``height * width``) and ``is_bigendian``.  Works as a
    strided structured view of ``msg.data``; each field is copied out once.
    Raises ValueError (naming the field) on an unknown datatype, ``count != 1``,
    duplicate names or a field past ``point_step``; ValueError if ``data`` is
    too short for the declared layout.
    """
    order = ">" if msg.is_bigendian else "<"
    step = int(msg.point_step)
    height, width = int(msg.height), int(msg.width)
    names, formats, offsets = [], [], []
    for f in msg.fields:
        code = _PF_TO_CODE.get(int(f.datatype))
        if code is None:
            raise ValueError(f"PointCloud2 field {f.name!r}: unknown datatype {f.datatype}")
        if int(f.count) != 1:
            raise ValueError(f"PointCloud2 field {f.name!r}: count {f.count} not supported (only 1)")
        if f.name in names:
            raise ValueError(f"PointCloud2 field {f.name!r}: duplicate field name")
        if int(f.offset) + np.dtype(code).itemsize > step:
            raise ValueError(f"PointCloud2 field {f.name!r}: offset {f.offset} + size exceeds point_step {step}")
        names.append(f.name)
        formats.append(order + code)
        offsets.append(int(f.offset))
    native = [np.dtype(c).newbyteorder("=") for c in formats]
    if height * width == 0:
        return {name: np.empty(0, dtype=dt) for name, dt in zip(names, native)}

    row_step = int(msg.row_step) if height > 1 else width * step
    if row_step < width * step:
        raise ValueError(f"PointCloud2: row_step {row_step} < width {width} * point_step {step}")
    data = msg.data
    if not isinstance(data, np.ndarray):
        data = np.frombuffer(bytes(data), dtype=np.uint8)
    data = np.ascontiguousarray(data).view(np.uint8).reshape(-1)
    need = (height - 1) * row_step + width * step
    if data.size < need:
        raise ValueError(f"PointCloud2: data has {data.size} bytes, layout needs {need}")
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})
    view = np.ndarray((height, width), dtype=dtype, buffer=data, offset=0, strides=(row_step, step))
    return {name: view[name].astype(dt, order="C").reshape(-1) for name, dt in zip(names, native)}


# --------------------------------------------------------------------------- images


def compressed_image_msg(
    stamp_ns: int,
    frame_id: str,
    image_rgb: np.ndarray,
    fmt: str = "jpeg",
    quality: int = 92,
) -> Any:
    """Encode an RGB ``(H, W, 3)`` or mono ``(H, W)`` uint8 image as ``CompressedImage``.

    ``fmt`` is ``"jpeg"`` (``quality`` 0-100) or ``"png"`` (lossless,
    ``quality`` ignored).  ``format`` follows image_transport, e.g.
    ``"rgb8; jpeg compressed bgr8"``.
    """

    img = np.asarray(image_rgb)
    fmt = fmt.lower()
    fmt = "jpeg" if fmt == "jpg" else fmt
    if fmt not in ("jpeg", "png"):
        raise ValueError(f"compressed_image_msg: unknown format {fmt!r} (jpeg or png)")
    if img.dtype != np.uint8:
        raise ValueError(f"compressed_image_msg: expected uint8 image, got {img.dtype}")
    if img.ndim == 2:
        encoding, target, src = "mono8", "mono8", img
    elif img.ndim == 3 and img.shape[2] == 3:
        encoding, target, src = "rgb8", "bgr8", cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    else:
        raise ValueError(f"compressed_image_msg: expected (H, W, 3) or (H, W), got shape {img.shape}")
    if fmt == "jpeg":
        if not 0 <= int(quality) <= 100:
            raise ValueError(f"compressed_image_msg: JPEG quality {quality} outside 0..100")
        ok, buf = cv2.imencode(".jpg", src, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    else:
        ok, buf = cv2.imencode(".png", src)
    if not ok:
        raise ValueError(f"compressed_image_msg: OpenCV failed to encode {fmt}")
    return _T["sensor_msgs/msg/CompressedImage"](
        header=_header(stamp_ns, frame_id),
        format=f"{encoding}; {fmt} compressed {target}",
        data=np.asarray(buf, dtype=np.uint8).reshape(-1),
    )


def image_from_msg(msg: Any) -> np.ndarray:
    """Decode ``CompressedImage`` (jpeg/png) or ``Image`` to RGB uint8 ``(H, W, 3)``.

    Mono images stay ``(H, W)``; alpha is dropped.  ``Image`` encodings:
    rgb8, bgr8, mono8, rgba8, bgra8 (row ``step`` padding honoured).  Raises
    ValueError on an unknown encoding, an undecodable or non-8-bit image.
    """

    if hasattr(msg, "format") and not hasattr(msg, "encoding"):
        if "compresseddepth" in msg.format.lower():
            raise ValueError(f"CompressedImage format {msg.format!r} (compressedDepth) not supported")
        img = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8).reshape(-1), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError(f"CompressedImage: cannot decode data (format {msg.format!r})")
        if img.dtype != np.uint8:
            raise ValueError(f"CompressedImage: decoded {img.dtype} image, only 8-bit supported")
        if img.ndim == 2:
            return img
        if img.shape[2] == 1:
            return np.ascontiguousarray(img[..., 0])
        code = cv2.COLOR_BGR2RGB if img.shape[2] == 3 else cv2.COLOR_BGRA2RGB
        return cv2.cvtColor(img, code)

    enc = str(msg.encoding).lower()
    c = _IMAGE_CHANNELS.get(enc)
    if c is None:
        raise ValueError(f"Image: unknown encoding {msg.encoding!r} (supported: {sorted(_IMAGE_CHANNELS)})")
    h, w = int(msg.height), int(msg.width)
    step = int(msg.step) or w * c
    if step < w * c:
        raise ValueError(f"Image: step {step} < width {w} * {c} channels")
    data = np.ascontiguousarray(np.asarray(msg.data, dtype=np.uint8)).reshape(-1)
    need = (h - 1) * step + w * c if h * w else 0
    if data.size < need:
        raise ValueError(f"Image: data has {data.size} bytes, {h}x{w} {enc} needs {need}")
    if h * w == 0:
        return np.zeros((h, w) if c == 1 else (h, w, 3), dtype=np.uint8)
    view = np.ndarray((h, w, c), dtype=np.uint8, buffer=data, strides=(step, c, 1))
    sel = {
        "mono8": view[..., 0],
        "rgb8": view,
        "bgr8": view[..., ::-1],
        "rgba8": view[..., :3],
        "bgra8": view[..., 2::-1],
    }[enc]
    return np.ascontiguousarray(sel)


# --------------------------------------------------------------------------- poses and tf


def odometry_msg(
    stamp_ns: int,
    frame_id: str,
    child_frame_id: str,
    T_world_base: np.ndarray,
    twist_linear: Sequence[float] = (0.0, 0.0, 0.0),
    twist_angular: Sequence[float] = (0.0, 0.0, 0.0),
    pose_cov: np.ndarray | None = None,
    quat: np.ndarray | None = None,
) -> Any:
    """Build ``nav_msgs/msg/Odometry``: pose ``T_world_base`` (float64), twist in ``child_frame_id``.

    ``pose_cov`` is a 6x6 (or 36) covariance over (x, y, z, rot x, rot y,
    rot z); zeros if None.  Twist covariance is zero.  ``quat``: the rotation's quaternion (x, y,
    z, w) when the caller has it (``Rotation.from_matrix`` of many poses at once is what a
    writer of thousands of poses should do; one at a time it was most of their cost).
    """
    T = _as_T(T_world_base, "odometry_msg")
    q = _quat(T[:3, :3]) if quat is None else quat
    x, y, z = (float(v) for v in T[:3, 3])
    pose = _T["geometry_msgs/msg/Pose"](
        position=_T["geometry_msgs/msg/Point"](x=x, y=y, z=z),
        orientation=_T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )
    twist = _T["geometry_msgs/msg/Twist"](linear=_vec3(twist_linear), angular=_vec3(twist_angular))
    return _T["nav_msgs/msg/Odometry"](
        header=_header(stamp_ns, frame_id),
        child_frame_id=str(child_frame_id),
        pose=_T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=_cov36(pose_cov, "pose_cov")),
        twist=_T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )


def pose_from_odometry(msg: Any) -> tuple[int, np.ndarray]:
    """``(header stamp ns, T_frame_child 4x4 float64)`` from ``Odometry``.

    Also accepts ``PoseWithCovarianceStamped`` and ``PoseStamped``.
    """
    pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
    return header_stamp_ns(msg), _T_from(pose.position, pose.orientation)


def tf_static_msg(transforms: Iterable[tuple[str, str, np.ndarray]], stamp_ns: int = 0) -> Any:
    """Build ``tf2_msgs/msg/TFMessage`` from ``(parent, child, T_parent_child)`` triples."""
    out = []
    for parent, child, T in transforms:
        T = _as_T(T, f"tf_static_msg {parent!r} -> {child!r}")
        q = _quat(T[:3, :3])
        out.append(
            _T["geometry_msgs/msg/TransformStamped"](
                header=_header(stamp_ns, parent),
                child_frame_id=str(child),
                transform=_T["geometry_msgs/msg/Transform"](
                    translation=_vec3(T[:3, 3]),
                    rotation=_T["geometry_msgs/msg/Quaternion"](
                        x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
                    ),
                ),
            )
        )
    return _T["tf2_msgs/msg/TFMessage"](transforms=out)


def transforms_from_tf(msg: Any) -> list[tuple[str, str, np.ndarray]]:
    """``[(parent, child, T_parent_child 4x4 float64), ...]`` from a ``TFMessage``."""
    return [
        (t.header.frame_id, t.child_frame_id, _T_from(t.transform.translation, t.transform.rotation))
        for t in msg.transforms
    ]


# --------------------------------------------------------------------------- writer


class _CrcMcapWriter(McapWriter):
    """rosbags' MCAP storage writer, plus the chunk CRC32 that rosbags leaves at 0."""

    # MCAP Chunk record: opcode(1) record length(8) start(8) end(8) uncompressed size(8) crc(4)
    _CRC_AT = 1 + 8 + 8 + 8 + 8

    def close_chunk(self) -> None:
        crc = zlib.crc32(self.chunk.bio.getbuffer())
        start = self.bio.tell()
        super().close_chunk()
        end = self.bio.tell()
        _ = self.bio.seek(start + self._CRC_AT)
        _ = self.bio.write(crc.to_bytes(4, "little"))
        _ = self.bio.seek(end)


class _Writer(Writer):
    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _CrcMcapWriter}


def _is_bag_dir(path: Path) -> bool:
    """True for a directory that holds only rosbag2 files (no subdirectories)."""
    entries = list(path.iterdir())
    if any(e.is_dir() or e.is_symlink() for e in entries):
        return False
    return (path / "metadata.yaml").exists() or all(
        e.suffix in (".mcap", ".db3", ".zstd", ".tmp") or e.name.endswith(".db3-shm") or e.name.endswith(".db3-wal")
        for e in entries
    )


class BagWriter:
    """Write a rosbag2 directory with MCAP storage (context manager).

    Topics may be declared with :meth:`add_connection` or are declared on
    first :meth:`write` from the message's ``__msgtype__``.  Leaving the
    ``with`` block normally writes the index and ``metadata.yaml``; on an
    exception the storage file is left unfinished (no metadata.yaml), so
    :class:`BagReader` refuses it.
    """

    def __init__(self, path: str | Path, *, overwrite: bool = False, compression: str | None = "zstd") -> None:
        """Create the bag directory ``path``.

        ``compression``: ``"zstd"`` (MCAP chunk compression) or None/"none".
        An existing ``path`` is a BagError unless ``overwrite``; even then only
        a directory that looks like a bag (or is empty) is deleted.
        """
        self.path = Path(path)
        comp = "none" if compression is None else str(compression).lower()
        if comp not in ("none", "zstd"):
            raise BagError(f"{self.path}: unknown compression {compression!r} (use 'zstd' or None)")
        self.compression = None if comp == "none" else comp
        if self.path.exists() or self.path.is_symlink():
            if not overwrite:
                raise BagError(f"{self.path}: already exists; pass overwrite=True to replace it")
            if self.path.is_symlink() or not self.path.is_dir() or not _is_bag_dir(self.path):
                raise BagError(f"{self.path}: exists and is not a bag directory; refusing to delete it")
            shutil.rmtree(self.path)
        self._writer = _Writer(self.path, version=8, storage_plugin=StoragePlugin.MCAP)
        if self.compression:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        try:
            self._writer.open()
        except Exception as err:
            raise BagError(f"{self.path}: cannot create bag: {err}") from err
        self._conns: dict[str, Any] = {}
        self._open = True

    def _check_open(self) -> None:
        if not self._open:
            raise BagError(f"{self.path}: writer is closed")

    def add_connection(self, topic: str, msgtype: str) -> None:
        """Declare ``topic`` with ``msgtype`` (e.g. ``sensor_msgs/msg/PointCloud2``); idempotent.

        Re-declaring a topic with another type is a BagError.
        """
        self._check_open()
        msgtype = _normalize_msgtype(msgtype)
        if (conn := self._conns.get(topic)) is not None:
            if conn.msgtype != msgtype:
                raise BagError(f"{self.path}: topic {topic!r} already has type {conn.msgtype!r}, not {msgtype!r}")
            return
        if msgtype not in TYPESTORE.types:
            raise BagError(f"{self.path}: topic {topic!r}: unknown message type {msgtype!r}")
        qos = [_TF_STATIC_QOS] if topic.rstrip("/").endswith("tf_static") else []
        try:
            self._conns[topic] = self._writer.add_connection(
                topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=qos
            )
        except Exception as err:
            raise BagError(f"{self.path}: cannot add topic {topic!r} ({msgtype}): {err}") from err

    def write(self, topic: str, log_time_ns: int, msg: Any) -> None:
        """Serialize ``msg`` (CDR, Humble typestore) and write it at ``log_time_ns``.

        ``msg`` may also be already-serialized CDR bytes for a declared topic.
        """
        self._check_open()
        try:
            t = operator.index(log_time_ns)
        except TypeError:
            raise BagError(
                f"{self.path}: topic {topic!r}: log time must be integer nanoseconds, got {type(log_time_ns).__name__}"
            ) from None
        if not 0 <= t < 2**63:
            raise BagError(f"{self.path}: topic {topic!r}: log time {t} ns outside [0, 2**63)")
        conn = self._conns.get(topic)
        if isinstance(msg, (bytes, bytearray, memoryview)):
            if conn is None:
                raise BagError(f"{self.path}: topic {topic!r}: raw bytes need add_connection() first")
            data = msg
        else:
            msgtype = getattr(msg, "__msgtype__", None)
            if conn is None:
                if msgtype is None:
                    raise BagError(f"{self.path}: topic {topic!r}: {type(msg).__name__} is not a message")
                self.add_connection(topic, msgtype)
                conn = self._conns[topic]
            elif msgtype is not None and msgtype != conn.msgtype:
                raise BagError(f"{self.path}: topic {topic!r} has type {conn.msgtype!r}, got a {msgtype!r} message")
            try:
                data = TYPESTORE.serialize_cdr(msg, conn.msgtype)
            except Exception as err:
                raise BagError(f"{self.path}: topic {topic!r}: cannot serialize {conn.msgtype}: {err!r}") from err
        try:
            self._writer.write(conn, t, data)
        except Exception as err:
            raise BagError(f"{self.path}: topic {topic!r}: write failed: {err}") from err

    def close(self) -> None:
        """Finish the bag (index, statistics, metadata.yaml).  Idempotent."""
        if not self._open:
            return
        self._open = False
        try:
            self._writer.close()
        except Exception as err:
            raise BagError(f"{self.path}: cannot finish bag: {err}") from err

    def abort(self) -> None:
        """Close the storage file without index or metadata.yaml."""
        if self._open:
            self._open = False
            self._writer.abort()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


# --------------------------------------------------------------------------- reader


class _Rosbag2DirPath(type(Path())):
    """Path of a rosbag2 directory named ``*.bag``.

    AnyReader picks ROS 1 vs ROS 2 by ``suffix == ".bag"`` alone, so it would
    open such a directory as a ROS 1 file; this path reports no suffix.
    """

    suffix = ""


class BagReader:
    """Read a ROS 2 bag (rosbag2 directory, mcap or sqlite3; also bare .mcap/.db3) (context manager).

    Attributes:
        topics: ``{topic: (msgtype, message count)}``.
        start_ns, end_ns: log time of the first and last message (0, 0 if empty).
    """

    def __init__(self, path: str | Path) -> None:
        """Open the bag; a missing path, a non-bag or a corrupt/truncated bag is a BagError."""
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: bag does not exist")
        try:
            src = self.path
            if src.is_dir() and src.suffix == ".bag":
                src = _Rosbag2DirPath(src)
            self._reader = AnyReader([src], default_typestore=TYPESTORE)
            self._reader.open()
        except Exception as err:
            raise BagError(f"{self.path}: cannot open bag (not a bag, truncated or corrupt): {err}") from err
        try:
            self.topics: dict[str, tuple[str, int]] = {}
            for name, info in sorted(self._reader.topics.items()):
                msgtype = info.msgtype or " | ".join(sorted({c.msgtype for c in info.connections}))
                self.topics[name] = (msgtype, int(info.msgcount))
            n = self._reader.message_count
            self.start_ns = int(self._reader.start_time) if n else 0
            self.end_ns = int(self._reader.end_time) - 1 if n else 0
            bag_types = self._reader.typestore.types
            self._deser = {}
            for conn in self._reader.connections:
                if conn.msgtype in bag_types:
                    store = self._reader.typestore
                elif conn.msgtype in TYPESTORE.types:
                    store = TYPESTORE  # bag embeds definitions for other types only
                else:
                    continue  # unknown type: reported when the topic is read
                self._deser[conn.msgtype] = store.deserialize_cdr if self._reader.is2 else store.deserialize_ros1
        except Exception as err:
            self._reader.close()
            raise BagError(f"{self.path}: cannot read bag index: {err}") from err
        self._open = True

    def _check_open(self) -> None:
        if not self._open:
            raise BagError(f"{self.path}: reader is closed")

    def _available(self) -> str:
        return ", ".join(f"{t} ({m})" for t, (m, _) in self.topics.items()) or "none"

    def _missing(self, topics: Iterable[str]) -> None:
        if missing := [t for t in topics if t not in self.topics]:
            raise BagError(
                f"{self.path}: missing topic(s) {', '.join(map(repr, missing))}; available topics: {self._available()}"
            )

    def require(self, topics: Mapping[str, str | tuple[str, ...]]) -> None:
        """Check that each topic exists with the expected msgtype (or one of a tuple).

        Raises one BagError listing all missing topics (with the available ones)
        and all type mismatches (topic, found type, expected type).
        """
        problems = []
        if missing := [t for t in topics if t not in self.topics]:
            problems.append(f"missing topic(s) {', '.join(map(repr, missing))}")
        for topic, expected in topics.items():
            if topic not in self.topics:
                continue
            exp = (expected,) if isinstance(expected, str) else tuple(expected)
            exp = tuple(_normalize_msgtype(e) for e in exp)
            found = self.topics[topic][0]
            if found not in exp:
                problems.append(f"topic {topic!r} has type {found!r}, expected {' or '.join(map(repr, exp))}")
        if problems:
            raise BagError(f"{self.path}: {'; '.join(problems)}; available topics: {self._available()}")

    def count(self, topic: str) -> int:
        """Number of messages on ``topic`` (BagError if the bag has no such topic)."""
        self._missing([topic])
        return self.topics[topic][1]

    def messages(
        self,
        topics: Sequence[str] | None,
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> Iterator[tuple[str, int, Any]]:
        """Yield ``(topic, log_time_ns, message)`` in log-time order.

        ``topics=None`` reads all topics; unknown topics raise BagError
        immediately.  Keeps ``start_ns <= log_time < stop_ns``.  Decoding
        problems (truncated/corrupt data) surface as BagError while iterating.
        """
        self._check_open()
        if topics is None:
            wanted = set(self.topics)
        else:
            topics = [topics] if isinstance(topics, str) else list(topics)
            self._missing(topics)
            wanted = set(topics)
        conns = [c for c in self._reader.connections if c.topic in wanted]
        for c in conns:
            if c.msgtype not in self._deser:
                raise BagError(f"{self.path}: topic {c.topic!r}: no definition for type {c.msgtype!r}")
        return self._iterate(conns, start_ns, stop_ns)

    def _iterate(self, conns: list, start_ns: int | None, stop_ns: int | None):
        if not conns:
            return  # AnyReader treats an empty connection list as "all"
        it = self._reader.messages(connections=conns, start=start_ns, stop=stop_ns)
        deser = self._deser
        while True:
            try:
                conn, t, raw = next(it)
            except StopIteration:
                return
            except Exception as err:
                raise BagError(f"{self.path}: corrupt or truncated bag while reading: {err!r}") from err
            try:
                msg = deser[conn.msgtype](raw, conn.msgtype)
            except Exception as err:
                raise BagError(
                    f"{self.path}: cannot deserialize {conn.msgtype} on {conn.topic!r} at {t} ns: {err}"
                ) from err
            yield conn.topic, t, msg

    def close(self) -> None:
        """Close the bag.  Idempotent."""
        if self._open:
            self._open = False
            self._reader.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()
