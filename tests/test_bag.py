"""Round trips and failure modes of curbkit.io.bag (ROS 2 bags, MCAP storage)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from curbkit.io.bag import (
    TYPESTORE,
    BagError,
    BagReader,
    BagWriter,
    compressed_image_msg,
    header_stamp_ns,
    image_from_msg,
    odometry_msg,
    pointcloud2_arrays,
    pointcloud2_msg,
    pose_from_odometry,
    tf_static_msg,
    transforms_from_tf,
)

PC2 = "sensor_msgs/msg/PointCloud2"
CIMG = "sensor_msgs/msg/CompressedImage"
ODOM = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
LIDARS = ["/lidar/front/points", "/lidar/rear/points"]
CAMERAS = ["/camera/front/image/compressed", "/camera/left/image/compressed"]
T0 = 1_700_000_000_123_456_789  # ns, odd digits so sec/nanosec splitting is exercised
E0, N0 = 650123.456789, 6563123.456789


def make_T(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def cloud(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {
        "x": rng.normal(0, 20, n).astype(np.float32),
        "y": rng.normal(0, 20, n).astype(np.float32),
        "z": rng.normal(0, 1, n).astype(np.float32),
        "intensity": rng.random(n).astype(np.float32),
        "t": rng.integers(0, 100_000_000, n, dtype=np.uint32),
        "ring": rng.integers(0, 128, n).astype(np.uint16),
        "label": rng.integers(0, 20, n).astype(np.uint8),
    }


def smooth_image(h: int, w: int, phase: float) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack(
        [
            127 + 100 * np.sin(xx / 9.0 + phase),
            127 + 100 * np.cos(yy / 7.0 - phase),
            (xx + yy) * 255.0 / (h + w),
        ],
        axis=-1,
    )
    return img.astype(np.uint8)


TF_STATIC = [
    ("base_link", "lidar_front", make_T([0.01, -0.02, 0.03], [1.2, 0.0, 1.9])),
    ("base_link", "lidar_rear", make_T([0.0, 0.0, np.pi], [-1.1, 0.05, 1.85])),
    ("base_link", "camera_front", make_T([-np.pi / 2, 0.0, -np.pi / 2], [1.5, 0.0, 1.4])),
]


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """A tiny drive bag plus the ground truth that went into it."""
    rng = np.random.default_rng(7)
    path = tmp_path_factory.mktemp("bags") / "drive"
    truth = {"clouds": {}, "images": {}, "poses": [], "log_times": []}
    with BagWriter(path) as bag:
        # Written topic by topic (not in time order): the reader must merge by log time.
        for k, topic in enumerate(LIDARS):
            bag.add_connection(topic, PC2)
            bag.add_connection(topic, PC2)  # idempotent
            for i in range(5):
                stamp = T0 + i * 100_000_000 + k * 1_000_000
                fields = cloud(rng, 1000 + 37 * i)
                truth["clouds"][(topic, i)] = (stamp, fields)
                bag.write(topic, stamp + 5_000_000, pointcloud2_msg(stamp, topic.split("/")[2], fields))
                truth["log_times"].append(stamp + 5_000_000)
        for k, topic in enumerate(CAMERAS):
            for i in range(3):
                stamp = T0 + i * 150_000_000 + 3_000_000 + k
                img = smooth_image(48, 64, i + k)
                truth["images"][(topic, i)] = (stamp, img)
                bag.write(topic, stamp + 2_000_000, compressed_image_msg(stamp, f"cam{k}", img))
                truth["log_times"].append(stamp + 2_000_000)
        for i in range(50):  # 100 Hz
            stamp = T0 + i * 10_000_000
            T = make_T([0.0, 0.01 * i, 0.3 + 0.02 * i], [E0 + 0.1 * i, N0 + 0.05 * i, 31.25])
            truth["poses"].append((stamp, T))
            bag.write("/gnss/odom", stamp, odometry_msg(stamp, "utm", "base_link", T, (1.0, 0, 0)))
            truth["log_times"].append(stamp)
        bag.write("/tf_static", T0, tf_static_msg(TF_STATIC, stamp_ns=T0))
        truth["log_times"].append(T0)
    return path, truth


def test_topics_counts_and_times(drive):
    path, truth = drive
    with BagReader(path) as bag:
        assert bag.topics == {
            **{t: (PC2, 5) for t in LIDARS},
            **{t: (CIMG, 3) for t in CAMERAS},
            "/gnss/odom": (ODOM, 50),
            "/tf_static": (TF, 1),
        }
        assert bag.count("/gnss/odom") == 50
        assert bag.start_ns == min(truth["log_times"])
        assert bag.end_ns == max(truth["log_times"])
        bag.require(
            {LIDARS[0]: PC2, "/gnss/odom": ("geometry_msgs/msg/PoseStamped", ODOM), "/tf_static": "tf2_msgs/TFMessage"}
        )


def test_messages_in_log_time_order(drive):
    path, truth = drive
    with BagReader(path) as bag:
        got = [(topic, t) for topic, t, _ in bag.messages(None)]
    times = [t for _, t in got]
    assert times == sorted(truth["log_times"])
    assert len({topic for topic, _ in got}) == 6


def test_time_window(drive):
    path, truth = drive
    lo, hi = T0 + 100_000_000, T0 + 300_000_000
    with BagReader(path) as bag:
        times = [t for _, t, _ in bag.messages(["/gnss/odom"], start_ns=lo, stop_ns=hi)]
    assert times == [s for s, _ in truth["poses"] if lo <= s < hi]
    assert len(times) == 20


def test_pointclouds_round_trip(drive):
    path, truth = drive
    seen = 0
    with BagReader(path) as bag:
        index = {topic: 0 for topic in LIDARS}
        for topic, _, msg in bag.messages(LIDARS):
            stamp, fields = truth["clouds"][(topic, index[topic])]
            index[topic] += 1
            assert header_stamp_ns(msg) == stamp
            assert msg.header.frame_id == topic.split("/")[2]
            assert (msg.height, msg.is_dense, msg.is_bigendian) == (1, True, False)
            assert msg.point_step == 23 and msg.row_step == 23 * msg.width
            got = pointcloud2_arrays(msg)
            assert list(got) == list(fields)
            for name, arr in fields.items():
                assert got[name].dtype == arr.dtype, name
                np.testing.assert_array_equal(got[name], arr, err_msg=name)
            assert got["x"].flags.c_contiguous and got["x"].flags.writeable
            seen += 1
    assert seen == 10


def test_images_round_trip(drive):
    path, truth = drive
    with BagReader(path) as bag:
        n = 0
        index = {topic: 0 for topic in CAMERAS}
        for topic, _, msg in bag.messages(CAMERAS):
            stamp, img = truth["images"][(topic, index[topic])]
            index[topic] += 1
            assert header_stamp_ns(msg) == stamp
            assert "jpeg" in msg.format
            out = image_from_msg(msg)
            assert out.shape == img.shape and out.dtype == np.uint8
            err = np.abs(out.astype(int) - img.astype(int))
            assert err.mean() < 3.0, err.mean()
            # channels not swapped: the swapped image is far off
            assert np.abs(out[..., ::-1].astype(int) - img.astype(int)).mean() > 20
            n += 1
    assert n == 6


def test_poses_keep_float64(drive):
    path, truth = drive
    with BagReader(path) as bag:
        got = [pose_from_odometry(msg) for _, _, msg in bag.messages(["/gnss/odom"])]
        msg = next(m for _, _, m in bag.messages(["/gnss/odom"]))
    assert msg.header.frame_id == "utm" and msg.child_frame_id == "base_link"
    assert msg.twist.twist.linear.x == 1.0
    assert len(got) == len(truth["poses"])
    for (stamp, T), (stamp_in, T_in) in zip(got, truth["poses"]):
        assert stamp == stamp_in
        assert T.dtype == np.float64
        np.testing.assert_array_equal(T[:3, 3], T_in[:3, 3])  # bit-exact
        assert np.max(np.abs(T[:3, 3] - T_in[:3, 3])) < 1e-6
        np.testing.assert_allclose(T[:3, :3], T_in[:3, :3], atol=1e-12)
        np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    # the float32 trap this guards against: 6563123.456789 is off by ~4 cm in float32
    assert abs(float(np.float32(N0)) - N0) > 1e-2


def test_tf_static_round_trip(drive):
    path, _ = drive
    with BagReader(path) as bag:
        ((topic, t, msg),) = list(bag.messages(["/tf_static"]))
        qos = next(c for c in bag._reader.connections if c.topic == "/tf_static").ext.offered_qos_profiles
    assert topic == "/tf_static" and t == T0
    assert qos and qos[0].durability.name == "TRANSIENT_LOCAL"
    got = transforms_from_tf(msg)
    assert [(p, c) for p, c, _ in got] == [(p, c) for p, c, _ in TF_STATIC]
    for (_, _, T), (_, _, T_in) in zip(got, TF_STATIC):
        np.testing.assert_array_equal(T[:3, 3], T_in[:3, 3])
        np.testing.assert_allclose(T, T_in, atol=1e-12)
    assert header_stamp_ns(msg.transforms[0]) == T0


def test_bare_mcap_file_is_readable(drive):
    path, _ = drive
    (mcap,) = path.glob("*.mcap")
    with BagReader(mcap) as bag:
        assert bag.count("/gnss/odom") == 50
        assert len(list(bag.messages(["/tf_static"]))) == 1


# --------------------------------------------------------------------------- pure conversions


def test_png_exact_and_mono():
    img = np.random.default_rng(1).integers(0, 256, (30, 41, 3), dtype=np.uint8)
    msg = compressed_image_msg(5, "cam", img, fmt="png")
    assert "png" in msg.format
    np.testing.assert_array_equal(image_from_msg(msg), img)
    mono = img[..., 0].copy()
    out = image_from_msg(compressed_image_msg(5, "cam", mono, fmt="png"))
    assert out.shape == mono.shape
    np.testing.assert_array_equal(out, mono)
    # survives CDR serialization (read-only frombuffer views)
    raw = TYPESTORE.serialize_cdr(msg, CIMG)
    np.testing.assert_array_equal(image_from_msg(TYPESTORE.deserialize_cdr(raw, CIMG)), img)
    with pytest.raises(ValueError, match="format"):
        compressed_image_msg(5, "cam", img, fmt="bmp")
    bad = TYPESTORE.types[CIMG](header=msg.header, format="jpeg", data=np.zeros(10, np.uint8))
    with pytest.raises(ValueError, match="decode"):
        image_from_msg(bad)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"])
def test_raw_image_encodings_with_step_padding(encoding):
    rng = np.random.default_rng(2)
    h, w = 5, 7
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    alpha = rng.integers(0, 256, (h, w, 1), dtype=np.uint8)
    pix = {
        "rgb8": rgb,
        "bgr8": rgb[..., ::-1],
        "rgba8": np.concatenate([rgb, alpha], -1),
        "bgra8": np.concatenate([rgb[..., ::-1], alpha], -1),
        "mono8": rgb[..., :1],
    }[encoding]
    c = pix.shape[2]
    step = w * c + 3  # row padding
    buf = np.full((h, step), 0xAB, np.uint8)
    buf[:, : w * c] = pix.reshape(h, w * c)
    msg = TYPESTORE.types["sensor_msgs/msg/Image"](
        header=TYPESTORE.types["std_msgs/msg/Header"](
            stamp=TYPESTORE.types["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="cam"
        ),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=step,
        data=buf.reshape(-1),
    )
    out = image_from_msg(msg)
    expected = rgb[..., 0] if encoding == "mono8" else rgb
    np.testing.assert_array_equal(out, expected)


def test_raw_image_unknown_encoding():
    msg = TYPESTORE.types["sensor_msgs/msg/Image"](
        header=TYPESTORE.types["std_msgs/msg/Header"](
            stamp=TYPESTORE.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""
        ),
        height=2,
        width=2,
        encoding="yuv422",
        is_bigendian=0,
        step=4,
        data=np.zeros(8, np.uint8),
    )
    with pytest.raises(ValueError, match="yuv422"):
        image_from_msg(msg)


def _handmade_cloud(big_endian: bool):
    """height=2 cloud: shuffled offsets, per-point padding, row padding."""
    o = ">" if big_endian else "<"
    layout = {  # name: (offset, numpy type, PointField datatype)
        "ring": (0, o + "u2", 4),
        "label": (2, "u1", 2),
        "intensity": (4, o + "f4", 7),
        "z": (8, o + "f4", 7),
        "x": (16, o + "f4", 7),
        "y": (20, o + "f4", 7),
        "t": (24, o + "u4", 6),
        "range": (32, o + "f8", 8),
        "flags": (40, "i1", 1),
        "dz": (42, o + "i2", 3),
        "id": (44, o + "i4", 5),
    }
    point_step, height, width = 52, 2, 6  # 4 bytes of padding per point
    row_step = point_step * width + 16  # 16 bytes of padding per row
    dt = np.dtype(
        {
            "names": list(layout),
            "formats": [v[1] for v in layout.values()],
            "offsets": [v[0] for v in layout.values()],
            "itemsize": point_step,
        }
    )
    rng = np.random.default_rng(3)
    n = height * width
    values = {
        "ring": np.arange(n, dtype=np.uint16) * 301,
        "label": np.arange(n, dtype=np.uint8) + 200,
        "intensity": rng.random(n).astype(np.float32),
        "z": rng.normal(size=n).astype(np.float32),
        "x": rng.normal(size=n).astype(np.float32),
        "y": rng.normal(size=n).astype(np.float32),
        "t": np.arange(n, dtype=np.uint32) * 123_456_789,
        "range": rng.normal(size=n) * 1e5,
        "flags": -np.arange(n, dtype=np.int8),
        "dz": -np.arange(n, dtype=np.int16) * 1000,
        "id": -np.arange(n, dtype=np.int32) * 100_000,
    }
    raw = np.full(row_step * height, 0xEE, np.uint8)  # garbage in every pad byte
    for r in range(height):
        rec = np.zeros(width, dt)
        for name, v in values.items():
            rec[name] = v[r * width : (r + 1) * width]
        raw[r * row_step : r * row_step + width * point_step] = rec.view(np.uint8)
    # PointField order is neither offset order nor the dict order above
    order = ["x", "y", "z", "intensity", "t", "ring", "label", "range", "flags", "dz", "id"]
    pf = TYPESTORE.types["sensor_msgs/msg/PointField"]
    fields = [pf(name=k, offset=layout[k][0], datatype=layout[k][2], count=1) for k in order]
    msg = TYPESTORE.types[PC2](
        header=TYPESTORE.types["std_msgs/msg/Header"](
            stamp=TYPESTORE.types["builtin_interfaces/msg/Time"](sec=3, nanosec=4), frame_id="l"
        ),
        height=height,
        width=width,
        fields=fields,
        is_bigendian=big_endian,
        point_step=point_step,
        row_step=row_step,
        data=raw,
        is_dense=False,
    )
    return msg, values, order


@pytest.mark.parametrize("big_endian", [False, True])
def test_generic_decoder_padding_offsets_rows(big_endian):
    msg, values, order = _handmade_cloud(big_endian)
    got = pointcloud2_arrays(msg)
    assert list(got) == order
    for name in order:
        assert got[name].dtype == values[name].dtype.newbyteorder("="), name
        assert got[name].dtype.isnative
        np.testing.assert_array_equal(got[name], values[name], err_msg=name)
    # and after a CDR round trip (data becomes a read-only view)
    raw = TYPESTORE.serialize_cdr(msg, PC2)
    got2 = pointcloud2_arrays(TYPESTORE.deserialize_cdr(raw, PC2))
    for name in order:
        np.testing.assert_array_equal(got2[name], values[name], err_msg=name)


def test_generic_decoder_rejects_unknown_datatype_and_count():
    msg, _, _ = _handmade_cloud(False)
    msg.fields[3].datatype = 9
    with pytest.raises(ValueError, match="intensity"):
        pointcloud2_arrays(msg)
    msg, _, _ = _handmade_cloud(False)
    msg.fields[4].count = 3
    with pytest.raises(ValueError, match="'t'"):
        pointcloud2_arrays(msg)
    msg, _, _ = _handmade_cloud(False)
    msg.data = msg.data[:-100]
    with pytest.raises(ValueError, match="bytes"):
        pointcloud2_arrays(msg)


def test_pointcloud2_msg_validation_and_empty():
    with pytest.raises(ValueError, match="'b'"):
        pointcloud2_msg(0, "l", {"a": np.zeros(3, np.float32), "b": np.zeros(4, np.float32)})
    with pytest.raises(ValueError, match="'c'"):
        pointcloud2_msg(0, "l", {"c": np.zeros(3, np.int64)})
    empty = pointcloud2_msg(0, "l", {"x": np.zeros(0, np.float32), "ring": np.zeros(0, np.uint16)})
    got = pointcloud2_arrays(empty)
    assert got["x"].shape == (0,) and got["ring"].dtype == np.uint16


def test_odometry_covariance_and_stamp():
    cov = np.diag([0.01, 0.02, 0.03, 1e-4, 2e-4, 3e-4])
    T = make_T([0.1, 0.2, 0.3], [E0, N0, 12.5])
    msg = odometry_msg(T0, "utm", "base_link", T, (1, 2, 3), (0.1, 0.2, 0.3), pose_cov=cov)
    raw = TYPESTORE.serialize_cdr(msg, ODOM)
    back = TYPESTORE.deserialize_cdr(raw, ODOM)
    np.testing.assert_array_equal(back.pose.covariance.reshape(6, 6), cov)
    assert (back.twist.twist.angular.x, back.twist.twist.linear.z) == (0.1, 3.0)
    stamp, T2 = pose_from_odometry(back)
    assert stamp == T0 and back.header.stamp.sec == T0 // 10**9
    np.testing.assert_array_equal(T2[:3, 3], T[:3, 3])
    with pytest.raises(ValueError):
        odometry_msg(0, "utm", "base_link", np.eye(3))


# --------------------------------------------------------------------------- failures


def _copy_bag(src: Path, dst: Path, mangle) -> Path:
    dst.mkdir()
    for f in src.iterdir():
        data = f.read_bytes()
        (dst / f.name).write_bytes(mangle(data) if f.suffix == ".mcap" else data)
    return dst


def _read_all(path: Path) -> None:
    with BagReader(path) as reader:
        for _ in reader.messages(None):
            pass


def test_truncated_bag_raises_bag_error(drive, tmp_path):
    bag = _copy_bag(drive[0], tmp_path / "truncated", lambda d: d[: len(d) // 2])
    with pytest.raises(BagError, match="truncated") as exc:
        _read_all(bag)
    assert str(bag) in str(exc.value)
    assert not isinstance(exc.value.__cause__, BagError)


@pytest.mark.parametrize("compression", ["zstd", None])
def test_corrupt_chunk_raises_bag_error(tmp_path, compression):
    # noisy float clouds are stored as raw zstd blocks, so only the chunk CRC
    # (which rosbags itself leaves at 0) catches this
    rng = np.random.default_rng(4)
    src = tmp_path / "src"
    with BagWriter(src, compression=compression) as bag:
        for i in range(4):
            bag.write("/points", 100 + i, pointcloud2_msg(i, "l", cloud(rng, 4000)))
    _read_all(src)

    def mangle(data: bytes) -> bytes:
        data = bytearray(data)
        mid = len(data) // 3
        data[mid : mid + 64] = rng.integers(0, 256, 64, np.uint8).tobytes()
        return bytes(data)

    bag = _copy_bag(src, tmp_path / "corrupt", mangle)
    with pytest.raises(BagError, match="corrupt") as exc:
        _read_all(bag)
    assert str(bag) in str(exc.value)


def test_rosbag2_dir_named_dot_bag(drive, tmp_path):
    bag = _copy_bag(drive[0], tmp_path / "run1.bag", lambda d: d)
    with BagReader(bag) as reader:
        assert reader.count("/gnss/odom") == 50


def test_sqlite3_bag_without_definitions(tmp_path):
    """Like a Humble `ros2 bag record` db3: no embedded definitions -> Humble typestore."""
    import sqlite3

    from rosbags.rosbag2 import Writer

    path = tmp_path / "humble_db3"
    T = make_T([0.0, 0.0, 0.5], [E0, N0, 30.0])
    with Writer(path, version=8) as writer:  # sqlite3 storage
        conn = writer.add_connection("/odom", ODOM, typestore=TYPESTORE)
        for i in range(3):
            writer.write(conn, 10 + i, TYPESTORE.serialize_cdr(odometry_msg(i, "utm", "b", T), ODOM))
    (db,) = path.glob("*.db3")
    with sqlite3.connect(db) as con:
        con.execute("DELETE FROM message_definitions")
    with BagReader(path) as reader:
        assert reader.topics == {"/odom": (ODOM, 3)}
        out = [(t, *pose_from_odometry(m)) for _, t, m in reader.messages(["/odom"])]
    assert [(t, s) for t, s, _ in out] == [(10, 0), (11, 1), (12, 2)]
    np.testing.assert_array_equal(out[0][2][:3, 3], T[:3, 3])


def test_not_a_bag(tmp_path):
    with pytest.raises(BagError, match="does not exist"):
        BagReader(tmp_path / "nope")
    d = tmp_path / "plain_dir"
    d.mkdir()
    (d / "notes.txt").write_text("hello")
    with pytest.raises(BagError, match="plain_dir"):
        BagReader(d)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x00" * 200)
    with pytest.raises(BagError, match="junk.mcap"):
        BagReader(junk)


def test_missing_topic_and_wrong_type(drive):
    path, _ = drive
    with BagReader(path) as bag:
        with pytest.raises(BagError) as exc:
            bag.require({"/lidar/top/points": PC2, "/gnss/odom": ODOM})
        text = str(exc.value)
        assert str(path) in text and "/lidar/top/points" in text
        assert "/lidar/front/points" in text  # available topics are listed
        with pytest.raises(BagError) as exc:
            bag.require({"/gnss/odom": "geometry_msgs/msg/PoseStamped"})
        text = str(exc.value)
        assert "/gnss/odom" in text and ODOM in text and "geometry_msgs/msg/PoseStamped" in text
        with pytest.raises(BagError, match="/imu"):
            bag.messages(["/gnss/odom", "/imu"])  # raised eagerly, not on first next()
        with pytest.raises(BagError, match="/imu"):
            bag.count("/imu")
        assert list(bag.messages([])) == []


def test_writer_refuses_overwrite(drive, tmp_path):
    path = tmp_path / "bag"
    with BagWriter(path, compression=None) as bag:
        bag.write("/tf_static", 1, tf_static_msg(TF_STATIC[:1]))
    with pytest.raises(BagError, match="exists"):
        BagWriter(path)
    with BagWriter(path, overwrite=True) as bag:
        bag.write("/tf_static", 2, tf_static_msg(TF_STATIC))
    with BagReader(path) as reader:
        ((_, t, msg),) = list(reader.messages(["/tf_static"]))
    assert t == 2 and len(msg.transforms) == 3
    other = tmp_path / "not_a_bag"
    other.mkdir()
    (other / "important.txt").write_text("keep me")
    with pytest.raises(BagError, match="not a bag"):
        BagWriter(other, overwrite=True)
    assert (other / "important.txt").exists()


def test_writer_type_checks(tmp_path):
    with BagWriter(tmp_path / "b") as bag:
        bag.add_connection("/odom", ODOM)
        with pytest.raises(BagError, match="/odom"):
            bag.add_connection("/odom", PC2)
        with pytest.raises(BagError, match="/odom"):
            bag.write("/odom", 1, tf_static_msg([]))
        with pytest.raises(BagError, match="integer"):
            bag.write("/odom", 1.5, odometry_msg(0, "a", "b", np.eye(4)))
        with pytest.raises(BagError, match="unknown message type"):
            bag.add_connection("/x", "foo_msgs/msg/Bar")


def test_compression_shrinks_and_uncompressed_reads(tmp_path):
    rng = np.random.default_rng(5)
    clouds = [cloud(rng, 5000) for _ in range(6)]
    sizes = {}
    for comp in ("zstd", None):
        path = tmp_path / f"c_{comp}"
        with BagWriter(path, compression=comp) as bag:
            for i, f in enumerate(clouds):
                bag.write("/points", 1000 + i, pointcloud2_msg(i, "l", f))
        sizes[comp] = sum(f.stat().st_size for f in path.glob("*.mcap"))
        with BagReader(path) as reader:
            for (_, _, msg), f in zip(reader.messages(["/points"]), clouds):
                np.testing.assert_array_equal(pointcloud2_arrays(msg)["t"], f["t"])
    assert sizes["zstd"] < 0.95 * sizes[None], sizes
