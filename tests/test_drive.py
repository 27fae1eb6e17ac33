"""The generated drive on disk and its reader (uses the session's ci drive)."""

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from scipy.spatial import cKDTree

from curbkit.classes import CLASS_ID, CURB
from curbkit.geometry.transforms import transform_points
from curbkit.io.drive import Drive, DriveError, ImageDecodeError
from curbkit.io.hdmap import HDMapError, read_curbs_geojson
from curbkit.io.rig import Rig
from curbkit.sim.config import load_drive_config
from curbkit.sim.drive import generate_drive


def test_bag_opens_with_rosbags_and_has_the_topics(ci_drive_dir):
    with AnyReader([ci_drive_dir / "bag"]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
    clouds = [t for t, m in types.items() if m == "sensor_msgs/msg/PointCloud2"]
    images = [t for t, m in types.items() if m in ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")]
    assert len(clouds) == 2 and len(images) == 2
    assert types["/gnss/odometry"] == "nav_msgs/msg/Odometry"
    assert types["/tf_static"] == "tf2_msgs/msg/TFMessage"
    Rig.load(ci_drive_dir / "rig.yaml")
    curbs, epsg = read_curbs_geojson(ci_drive_dir / "hdmap_curbs.geojson")
    assert epsg == 32633 and len(curbs) > 5
    e, n = curbs[0].points_utm[0, :2]
    assert 5e5 < e < 8e5 and 6.5e6 < n < 6.6e6, "UTM 33N near Södertälje"


def test_budget_of_the_ci_drive(ci_drive_dir):
    size = sum(p.stat().st_size for p in ci_drive_dir.rglob("*") if p.is_file())
    assert size < 150e6
    manifest = yaml.safe_load((ci_drive_dir / "drive.yaml").read_text())
    assert manifest["route_length_m"] <= 150


def test_drive_has_both_sensors_poses_covering_every_sweep(ci_drive):
    d = ci_drive
    assert set(d.rig.lidars) == {"lidar_fl", "lidar_fr"} and set(d.rig.cameras) == {"camera_fl", "camera_fr"}
    n_sweeps = {name: 0 for name in d.rig.lidars}
    for sweep in d.sweeps():
        n_sweeps[sweep.sensor] += 1
        assert np.all(d.poses.covers(sweep.times)), "every point time lies inside the pose stream"
        assert sweep.points.dtype == np.float32 and len(sweep) > 5000
        assert 0.0 <= sweep.times.min() - sweep.stamp and sweep.times.max() - sweep.stamp < 0.1
    assert min(n_sweeps.values()) > 50
    assert len(d) >= 10 and d.count("camera_fr") == len(d)


def test_frames_are_time_ordered_and_complete(ci_drive):
    frames = list(ci_drive.frames(stop=6))
    assert [f.index for f in frames] == list(range(6))
    assert np.all(np.diff([f.stamp for f in frames]) > 0)
    for f in frames:
        assert set(f.images) == {"camera_fl", "camera_fr"} and set(f.sweeps) == {"lidar_fl", "lidar_fr"}
        for im in f.images.values():
            assert im.image.shape == (640, 1024, 3) and im.labels.shape == (640, 1024)
        for s in f.sweeps.values():
            assert s.stamp - 0.1 <= f.stamp <= s.stamp + 0.2
    sub = list(ci_drive.frames(start=2, stop=6, step=2))
    assert [f.index for f in sub] == [2, 4]
    np.testing.assert_array_equal(sub[0].images["camera_fl"].image, frames[2].images["camera_fl"].image)


def test_labels_carry_the_scene(ci_drive):
    f = next(ci_drive.frames(start=3, stop=4))
    present = set()
    for im in f.images.values():
        present |= set(np.unique(im.labels).tolist())
        # appearance carries the class: curb pixels differ from road pixels on average
        rgb = im.image.reshape(-1, 3).astype(float)
        lab = im.labels.ravel()
        if (lab == CURB).sum() > 200:
            assert np.abs(rgb[lab == CURB].mean(0) - rgb[lab == CLASS_ID["road"]].mean(0)).max() > 10
    assert {CLASS_ID[c] for c in ("road", "curb", "sidewalk", "sky", "ego_vehicle", "unlabeled")} <= present


def _dense(curbs, step=0.05):
    out = []
    for c in curbs:
        p = c.points_utm
        for a, b in zip(p[:-1], p[1:]):
            k = max(1, int(np.linalg.norm(b - a) / step))
            out.append(a + np.linspace(0, 1, k, endpoint=False)[:, None] * (b - a))
    return np.concatenate(out)


def test_hd_map_curbs_lie_on_the_lidar_returns_from_curbstones(ci_drive):
    """GT top edges within 0.3 m of the lidar returns that hit curbstones (via the recorded
    GNSS poses and the nominal rig, i.e. with all simulated errors)."""
    d = ci_drive
    pts = []
    for sweep in d.sweeps():
        m = sweep.label == CURB
        T = d.poses.at(sweep.times[m]) @ d.rig.lidars[sweep.sensor].T_base_sensor
        pts.append(transform_points(T, sweep.points[m].astype(np.float64)))
    pts = np.concatenate(pts)
    assert len(pts) > 10000
    dist, _ = cKDTree(_dense(d.curbs)).query(pts)
    assert np.percentile(dist, 99) < 0.3
    gt = np.concatenate([c.points_utm for c in d.curbs])
    near, _ = cKDTree(pts).query(gt)
    assert (near < 0.3).mean() > 0.8, "most of the map is seen by the lidars"
    # and the other classes are not on the curb line
    road = []
    for sweep in d.sweeps("lidar_fl"):
        m = sweep.label == CLASS_ID["building"]
        road.append(
            transform_points(
                d.poses.at(sweep.times[m]) @ d.rig.lidars["lidar_fl"].T_base_sensor, sweep.points[m].astype(np.float64)
            )
        )
    far, _ = cKDTree(_dense(d.curbs)).query(np.concatenate(road)[::50])
    assert np.median(far) > 3.0


def test_curbs_on_both_sides_and_an_island(ci_drive):
    d = ci_drive
    kinds = [c.properties["kind"] for c in d.curbs]
    assert "island" in kinds
    left = right = 0
    tree_pts = _dense(d.curbs, 0.5)
    for t in np.linspace(d.poses.start + 1, d.poses.end - 1, 10):
        T = d.poses.at(t)
        local = transform_points(np.linalg.inv(T), tree_pts)
        near = local[(np.abs(local[:, 0]) < 5) & (np.abs(local[:, 1]) < 12)]
        left += np.any(near[:, 1] > 0)
        right += np.any(near[:, 1] < 0)
    assert left >= 8 and right >= 8


def _digest(drive_dir: Path) -> str:
    h = hashlib.sha256()
    with Drive.open(drive_dir) as d:
        for s in d.sweeps():
            h.update(s.points.tobytes())
            h.update(s.times.tobytes())
        for im in d.images():
            h.update(im.labels.tobytes())
        h.update(d.poses.T_world_base.tobytes())
    return h.hexdigest()


def test_generation_is_deterministic_per_seed(tiny_drive_dir, tiny_overrides, tmp_path):
    again = generate_drive(load_drive_config("ci", tiny_overrides), tmp_path / "again", progress=False)
    assert _digest(again) == _digest(tiny_drive_dir)
    other = generate_drive(load_drive_config("ci", tiny_overrides, seed=1), tmp_path / "other", progress=False)
    assert _digest(other) != _digest(tiny_drive_dir)


def test_rerun_skips_and_refuses_a_different_config(tiny_drive_dir, tiny_overrides):
    before = (tiny_drive_dir / "drive.yaml").stat().st_mtime_ns
    generate_drive(load_drive_config("ci", tiny_overrides), tiny_drive_dir, progress=False)
    assert (tiny_drive_dir / "drive.yaml").stat().st_mtime_ns == before
    with pytest.raises(FileExistsError, match="different config"):
        generate_drive(load_drive_config("ci", tiny_overrides, seed=5), tiny_drive_dir, progress=False)


def test_truncated_bag_gives_a_clear_error(tiny_drive_dir, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(tiny_drive_dir, broken)
    mcap = next((broken / "bag").glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(DriveError, match="bag"):
        with Drive.open(broken) as d:
            for _ in d.sweeps():
                pass


def test_missing_topic_and_wrong_image_size_are_named(tiny_drive_dir, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(tiny_drive_dir, broken)
    rig = yaml.safe_load((broken / "rig.yaml").read_text())
    rig["sensors"]["camera_fl"]["rostopic"] = "/camera_fl/image_raw"
    (broken / "rig.yaml").write_text(yaml.safe_dump(rig))
    with pytest.raises(DriveError, match="/camera_fl/image_raw"):
        Drive.open(broken)
    rig["sensors"]["camera_fl"]["rostopic"] = "/camera_fl/image/compressed"
    rig["sensors"]["camera_fl"]["resolution"] = [1280, 800]
    (broken / "rig.yaml").write_text(yaml.safe_dump(rig))
    with (
        Drive.open(broken) as d,
        pytest.raises(
            DriveError,
            match=r"/camera_fl/image/compressed: image is 1024x640 but the rig's camera 'camera_fl' "
            r"field 'resolution' says 1280x800",
        ),
    ):
        next(d.images("camera_fl"))


def test_the_drive_crs_is_never_overridden_by_its_map(tiny_drive_dir, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(tiny_drive_dir, broken)
    doc = json.loads((broken / "hdmap_curbs.geojson").read_text())
    doc["crs"]["properties"]["name"] = "urn:ogc:def:crs:OGC:1.3:CRS84"  # a WGS84 label on UTM numbers
    (broken / "hdmap_curbs.geojson").write_text(json.dumps(doc))
    with pytest.raises(HDMapError, match=r"field 'crs': the coordinates .* do not lie in EPSG:4326"):
        Drive.open(broken)
    from pyproj import Transformer

    to_wgs84 = Transformer.from_crs(32633, 4326, always_xy=True)
    for f in doc["features"]:  # true WGS84 degrees: a map in another CRS than the drive's
        f["geometry"]["coordinates"] = [
            [*to_wgs84.transform(x, y), *rest] for x, y, *rest in f["geometry"]["coordinates"]
        ]
    (broken / "hdmap_curbs.geojson").write_text(json.dumps(doc))
    with pytest.raises(DriveError, match=r"the map is in EPSG:4326 but the drive .* is in EPSG:32633"):
        Drive.open(broken)


def test_not_a_drive(tmp_path):
    with pytest.raises(DriveError, match="drive.yaml is missing"):
        Drive.open(tmp_path)


def test_a_corrupt_image_is_skipped_and_counted(tiny_drive_dir, tmp_path):
    """One undecodable camera message: the frame goes on without that image, the skip is recorded
    with its reason, and every other frame is untouched."""
    from curbkit.io.bag import BagReader, BagWriter

    dst = tmp_path / "drive"
    shutil.copytree(tiny_drive_dir, dst, ignore=shutil.ignore_patterns("bag"))
    broken = None
    with BagReader(tiny_drive_dir / "bag") as r, BagWriter(dst / "bag") as w:
        for topic, (msgtype, _) in r.topics.items():
            w.add_connection(topic, msgtype)
        n_images = 0
        for topic, t, msg in r.messages(None):
            if hasattr(msg, "format") and hasattr(msg, "data") and topic.endswith("compressed"):
                n_images += 1
                if n_images == 3:
                    msg.data = np.frombuffer(b"\xff\xd8 not a jpeg" * 8, np.uint8)
                    broken = topic
            w.write(topic, t, msg)
    assert broken is not None
    with Drive.open(tiny_drive_dir) as d:
        ref = [sorted(f.images) for f in d.frames(with_labels=False)]
    with Drive.open(dst) as d:
        got = [sorted(f.images) for f in d.frames(with_labels=False)]
        assert len(d.skipped) == 1 and "cannot decode" in d.skipped[0]["reason"]
        assert d.skipped[0]["sensor"] in d.rig.cameras
    assert len(got) == len(ref)
    assert sum(len(a) - len(b) for a, b in zip(ref, got)) == 1
    # images(): raises on it by default, skips it when asked; every k-th message decoded
    name = next(n for n, c in d.rig.cameras.items() if c.topic == broken)
    with Drive.open(dst) as d:
        with pytest.raises(ImageDecodeError):
            list(d.images(name, with_labels=False))
        kept = list(d.images(name, with_labels=False, skip_undecodable=True))
        assert len(kept) == d.count(name) - 1
    with Drive.open(tiny_drive_dir) as d:
        stamps = [im.stamp_ns for im in d.images(name, with_labels=False)]
        assert [im.stamp_ns for im in d.images(name, with_labels=False, every=2)] == stamps[::2]
    # the association stage runs through it and counts the skip
    from curbkit.stages.association import AssociationConfig, run_associate

    with Drive.open(dst) as d:
        run_associate(AssociationConfig(), d, tmp_path / "assoc", progress=False)
    stats = yaml.safe_load((tmp_path / "assoc" / "association.yaml").read_text())
    assert stats["images_skipped"] == 1 and "cannot decode" in stats["events"][0]


def test_the_poses_are_read_from_the_bag_once(tiny_drive_dir, tmp_path, monkeypatch, caplog):
    """A drive's odometry is cached (reading it decompressed the whole bag: 8.5 s of the default
    drive in every process that opened it): the same poses and checks from the cache, the bag read
    again once it is written again, and a cache place that cannot be written only warned about."""
    import os

    monkeypatch.setenv("CURBKIT_CACHE", str(tmp_path / "cache"))
    copy = tmp_path / "drive"
    shutil.copytree(tiny_drive_dir, copy)
    reads = []
    read = Drive._read_odometry
    monkeypatch.setattr(Drive, "_read_odometry", lambda self, topic: reads.append(topic) or read(self, topic))
    with Drive.open(copy) as first:
        T, checks = first.poses.T_world_base.copy(), dict(first.pose_checks)
    with Drive.open(copy) as again:
        np.testing.assert_array_equal(again.poses.T_world_base, T)
        assert again.pose_checks == checks
    cached = list((tmp_path / "cache" / "poses").glob("*.npz"))
    assert len(reads) == 1 and len(cached) == 1
    for damage in (b"", b"PK\x03\x04 cut short"):  # an empty and a truncated copy: read from the bag again
        cached[0].write_bytes(damage)
        with Drive.open(copy) as d:
            np.testing.assert_array_equal(d.poses.T_world_base, T)
    assert len(reads) == 3
    mcap = next((copy / "bag").glob("*.mcap"))
    st = mcap.stat()
    os.utime(mcap, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # the bag written again
    Drive.open(copy).close()
    assert len(reads) == 4
    (tmp_path / "blocked").write_text("a file where the cache's folder would be")
    monkeypatch.setenv("CURBKIT_CACHE", str(tmp_path / "blocked"))
    with Drive.open(copy) as d:
        np.testing.assert_array_equal(d.poses.T_world_base, T)
    assert len(reads) == 5 and "not cached" in caplog.text
