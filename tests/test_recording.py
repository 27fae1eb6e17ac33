"""A real-style ROS 2 bag into a drive (curbkit.io.recording, ``python -m curbkit import``): topics matched by
type and frame, extrinsics from /tf_static, NavSatFix + Imu poses converted to UTM, the CRS checked first."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from pyproj import CRS, Proj, Transformer
from scipy.spatial.transform import Rotation

from curbkit.cli import main
from curbkit.geometry.transforms import make_T, rpy_to_matrix
from curbkit.io.bag import TYPESTORE, BagWriter, odometry_msg, pointcloud2_msg, tf_static_msg
from curbkit.io.drive import Drive, DriveError
from curbkit.io.recording import import_bag, utm_zone
from curbkit.io.rig import CalibrationError

T = TYPESTORE.types
EPSG = 32633
T_BASE_LIDAR = make_T(rpy_to_matrix(0.0, 0.05, 0.0), [1.2, 0.0, 1.9])
T_BASE_IMU = make_T(rpy_to_matrix(0.0, 0.0, np.pi / 2), [0.2, 0.1, 0.5])
T_BASE_GPS = make_T(t=[0.5, -0.3, 2.1])
T0 = 1_700_000_000_000_000_000


def truth(times):
    """The vehicle's true motion in UTM 33N: a gentle left curve near Södertälje, heading north-east."""
    yaw = 0.6 + 0.05 * times
    x = 330_000.0 + 8.0 * np.cumsum(np.cos(yaw)) * 0.01
    y = 6_560_000.0 + 8.0 * np.cumsum(np.sin(yaw)) * 0.01
    Ts = np.array([make_T(rpy_to_matrix(0.01, -0.02, a), [xi, yi, 12.0]) for a, xi, yi in zip(yaw, x, y)])
    return Ts


def header(ns, frame):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame
    )


def write_bag(path, gnss="navsat", extra_lidar=False):
    times = np.arange(0.0, 2.0, 0.01)
    Ts = truth(times)
    to_ll = Transformer.from_crs(EPSG, 4326, always_xy=True)
    with BagWriter(path) as bag:
        bag.add_connection("/tf_static", "tf2_msgs/msg/TFMessage")
        bag.write(
            "/tf_static",
            T0,
            tf_static_msg(
                [
                    ("base_link", "velodyne", T_BASE_LIDAR),
                    ("base_link", "imu_link", T_BASE_IMU),
                    ("base_link", "gps", T_BASE_GPS),
                ],
                T0,
            ),
        )
        bag.add_connection("/points_raw", "sensor_msgs/msg/PointCloud2")
        if extra_lidar:
            bag.add_connection("/points_rear", "sensor_msgs/msg/PointCloud2")
        rng = np.random.default_rng(0)
        for k in range(0, len(times), 10):  # 10 Hz sweeps
            ns = T0 + int(times[k] * 1e9)
            pts = rng.uniform(-10, 10, (500, 3)).astype(np.float32)
            fields = {
                "x": pts[:, 0],
                "y": pts[:, 1],
                "z": pts[:, 2],
                "intensity": np.ones(500, np.float32),
                "t": np.zeros(500, np.uint32),
                "ring": np.zeros(500, np.uint16),
            }
            bag.write("/points_raw", ns, pointcloud2_msg(ns, "velodyne", fields))
            if extra_lidar:
                bag.write("/points_rear", ns, pointcloud2_msg(ns, "velodyne_rear", fields))
        if gnss == "odometry":
            bag.add_connection("/ins/odom", "nav_msgs/msg/Odometry")
            for t, Tk in zip(times, Ts):
                ns = T0 + int(t * 1e9)
                bag.write("/ins/odom", ns, odometry_msg(ns, "utm", "base_link", Tk))
            return times, Ts
        bag.add_connection("/fix", "sensor_msgs/msg/NavSatFix")
        bag.add_connection("/imu/data", "sensor_msgs/msg/Imu")
        proj = Proj(CRS.from_epsg(EPSG))
        for t, Tk in zip(times, Ts):
            ns = T0 + int(t * 1e9)
            ant = Tk @ T_BASE_GPS[:, 3]
            lon, lat = to_ll.transform(ant[0], ant[1])
            gamma = np.radians(proj.get_factors(lon, lat).meridian_convergence)
            R_enu_imu = Rotation.from_euler("z", -gamma).as_matrix() @ Tk[:3, :3] @ T_BASE_IMU[:3, :3]
            q = Rotation.from_matrix(R_enu_imu).as_quat()
            zero3, zero9 = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0), np.zeros(9)
            bag.write(
                "/imu/data",
                ns,
                T["sensor_msgs/msg/Imu"](
                    header=header(ns, "imu_link"),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                    orientation_covariance=zero9,
                    angular_velocity=zero3,
                    angular_velocity_covariance=zero9,
                    linear_acceleration=zero3,
                    linear_acceleration_covariance=zero9,
                ),
            )
            if round(t * 100) % 5 == 0:  # 20 Hz fixes
                bag.write(
                    "/fix",
                    ns,
                    T["sensor_msgs/msg/NavSatFix"](
                        header=header(ns, "gps"),
                        status=T["sensor_msgs/msg/NavSatStatus"](status=2, service=1),
                        latitude=lat,
                        longitude=lon,
                        altitude=float(ant[2]),
                        position_covariance=zero9,
                        position_covariance_type=0,
                    ),
                )
    return times, Ts


def rig_file(tmp_path, lidar=None, gnss=None):
    d = {
        "base_frame": "base_link",
        "sensors": {
            "lidar": {"type": "lidar", **(lidar or {})},
            "gnss": {"type": "gnss", **(gnss or {})},
        },
    }
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


def test_navsatfix_and_imu_become_utm_poses(tmp_path):
    times, Ts = write_bag(tmp_path / "bag")
    out = import_bag(tmp_path / "bag", rig_file(tmp_path), tmp_path / "drive")
    with Drive.open(out) as d:
        assert d.epsg == EPSG and d.rig.lidars["lidar"].topic == "/points_raw"
        np.testing.assert_allclose(d.rig.lidars["lidar"].T_base_sensor, T_BASE_LIDAR, atol=1e-9)
        np.testing.assert_allclose(d.rig.gnss.T_base_sensor, T_BASE_GPS, atol=1e-9)
        k = np.arange(0, len(times), 5)
        got = d.poses.T_world_base
        np.testing.assert_allclose(got[:, :3, 3], Ts[k][:, :3, 3], atol=1e-4)  # metres
        np.testing.assert_allclose(got[:, :3, :3], Ts[k][:, :3, :3], atol=1e-7)  # the convergence removed
        assert len(list(d.sweeps())) == 20
        np.testing.assert_allclose(d.local_origin_utm, [330_000.0, 6_560_000.0, 0.0])


def test_utm_odometry_needs_its_zone_and_matching_is_explicit(tmp_path, capsys):
    write_bag(tmp_path / "bag", gnss="odometry", extra_lidar=True)
    with pytest.raises(
        CalibrationError, match=r"sensor 'lidar': field 'rostopic'.*2 topics.*/points_raw .*frame 'velodyne'"
    ):
        import_bag(tmp_path / "bag", rig_file(tmp_path), tmp_path / "drive")
    rig = rig_file(tmp_path, lidar={"frame_id": "velodyne"})
    with pytest.raises(DriveError, match="nothing says which zone: pass --epsg"):
        import_bag(tmp_path / "bag", rig, tmp_path / "drive")
    assert not (tmp_path / "drive").exists()  # nothing written before the CRS is known
    args = ["import", str(tmp_path / "bag"), "--rig", str(rig), "--out", str(tmp_path / "drive"), "--epsg", "32633"]
    assert main(args) == 0
    assert "EPSG:32633" in capsys.readouterr().out
    with Drive.open(tmp_path / "drive") as d:
        assert d.rig.lidars["lidar"].topic == "/points_raw" and len(d.poses.times) == 200


def test_bad_recordings_are_named(tmp_path):
    write_bag(tmp_path / "bag")
    d = yaml.safe_load(rig_file(tmp_path).read_text())
    d["base_frame"] = "chassis"  # not in the bag's tf tree
    (tmp_path / "rig2.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(
        CalibrationError, match=r"missing field 'T_base_sensor', and /tf_static has no chain from 'chassis'"
    ):
        import_bag(tmp_path / "bag", tmp_path / "rig2.yaml", tmp_path / "x")
    with pytest.raises(DriveError, match="not a coordinate reference system"):
        import_bag(tmp_path / "bag", rig_file(tmp_path), tmp_path / "x", epsg=99999)
    with pytest.raises(DriveError, match="bag does not exist"):
        import_bag(tmp_path / "nobag", rig_file(tmp_path), tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_the_convergence_turns_true_north_the_right_way():
    """East of the central meridian true north lies anticlockwise of grid north by the convergence."""
    lon, lat = 20.6, 59.2
    to_utm = Transformer.from_crs(4326, EPSG, always_xy=True)
    (e0, e1), (n0, n1) = to_utm.transform([lon, lon], [lat, lat + 1e-4])
    angle = np.degrees(np.arctan2(-(e1 - e0), n1 - n0))
    assert angle == pytest.approx(Proj(CRS.from_epsg(EPSG)).get_factors(lon, lat).meridian_convergence, abs=1e-4)
    assert angle > 4


def test_utm_zone():
    assert utm_zone(17.6, 59.2) == 32633  # Södertälje
    assert utm_zone(-79.99, 40.44) == 32617  # Pittsburgh
    assert utm_zone(5.3, 60.4) == 32632  # Bergen: the Norway exception
    assert utm_zone(151.2, -33.9) == 32756  # Sydney: south
