"""The whole run on bad data: a corrupt image, a sweep with NaNs, a gap in the poses, a camera
without curb pixels, a curb with three points; each is handled, counted with its reason, and the
run goes on.  A missing input or a bad config stops the run at once, named."""

import json
import shutil

import cv2
import numpy as np
import pytest

from curbkit.classes import CLASS_ID, CURB
from curbkit.cli import main
from curbkit.geometry.transforms import PoseStream, make_T
from curbkit.io.drive import Drive


@pytest.fixture(scope="module")
def bad_drive(tiny_drive_dir, tmp_path_factory):
    """The tiny drive with one broken JPEG, one lidar sweep with NaN points, 1.2 s of poses
    missing, one camera's label images without curb pixels, two sweeps whose header stamps are
    swapped (the later stamp first), one sweep written twice, one pose 300 m off (a jump) and one
    pose written twice."""
    from curbkit.io.bag import BagReader, BagWriter, pointcloud2_arrays, pointcloud2_msg

    dst = tmp_path_factory.mktemp("bad") / "drive"
    shutil.copytree(tiny_drive_dir, dst, ignore=shutil.ignore_patterns("bag"))
    with Drive.open(tiny_drive_dir) as d:
        t0 = d.t0_ns
        gnss_topic = d.rig.gnss.topic
        lidar_topic = next(iter(d.rig.lidars.values())).topic
        stamps = sorted(f.stamp for f in d.frames(with_labels=False))
    mid = stamps[len(stamps) // 2]  # a camera frame inside the gap
    gap = (t0 + int((mid - 0.6) * 1e9), t0 + int((mid + 0.6) * 1e9))
    counts = {"images": 0, "sweeps": 0, "poses_dropped": 0, "poses": 0}
    stamp_ns = lambda m: m.header.stamp.sec * 10**9 + m.header.stamp.nanosec  # noqa: E731
    with BagReader(tiny_drive_dir / "bag") as r:
        lidar_stamps = [stamp_ns(m) for topic, _, m in r.messages([lidar_topic])]
    swap = {lidar_stamps[6]: lidar_stamps[7], lidar_stamps[7]: lidar_stamps[6]}
    with BagReader(tiny_drive_dir / "bag") as r, BagWriter(dst / "bag") as w:
        for topic, (msgtype, _) in r.topics.items():
            w.add_connection(topic, msgtype)
        for topic, t, msg in r.messages(None):
            if topic == gnss_topic and gap[0] <= t <= gap[1]:
                counts["poses_dropped"] += 1
                continue
            if topic == gnss_topic:
                counts["poses"] += 1
                if counts["poses"] == 40:
                    msg.pose.pose.position.x += 300.0  # a jump of the GNSS/INS solution
                if counts["poses"] == 60:
                    w.write(topic, t, msg)  # the same pose twice
            if hasattr(msg, "format") and hasattr(msg, "data") and topic.endswith("compressed"):
                counts["images"] += 1
                if counts["images"] == 2:
                    msg.data = np.frombuffer(b"\xff\xd8 not a jpeg" * 8, np.uint8)
            if topic == lidar_topic:
                counts["sweeps"] += 1
                if counts["sweeps"] == 3:
                    f = dict(pointcloud2_arrays(msg))
                    f["x"] = f["x"].copy()
                    f["x"][:500] = np.nan
                    msg = pointcloud2_msg(stamp_ns(msg), msg.header.frame_id, f)
                if stamp_ns(msg) in swap:
                    msg = pointcloud2_msg(swap[stamp_ns(msg)], msg.header.frame_id, dict(pointcloud2_arrays(msg)))
                if counts["sweeps"] == 10:
                    w.write(topic, t, msg)  # the same sweep twice
            w.write(topic, t, msg)
    assert counts["poses_dropped"] > 50
    cam = sorted(p.name for p in (dst / "labels").iterdir())[0]
    for png in (dst / "labels" / cam).glob("*.png"):  # this camera's semantics see no curb
        lab = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
        lab[lab == CURB] = CLASS_ID["road"]
        cv2.imwrite(str(png), lab)
    return dst, cam


def test_pose_stream_gaps():
    t = np.concatenate([np.arange(0, 1, 0.01), np.arange(2, 3, 0.01)])
    T = np.repeat(make_T(np.eye(3), np.zeros(3))[None], len(t), axis=0)
    p = PoseStream(t, T, max_gap_s=0.5)
    assert p.covers(0.5) and p.covers(2.5) and not p.covers(1.5) and not p.covers(3.5)
    assert "gap" in p.why_not(1.5) and "outside" in p.why_not(-1.0) and p.why_not(0.5) == ""
    assert p.gaps().shape == (1, 2) and PoseStream(t, T).covers(1.5)  # no limit by default
    with pytest.raises(ValueError, match="gap"):
        p.at(1.5)
    edge = PoseStream(np.array([0.0, 0.1, 0.2, 1.5]), T[:4], max_gap_s=0.5)  # a gap before the last pose
    assert edge.covers(1.5) and edge.covers(0.2) and not edge.covers(1.0)


def test_the_run_goes_on_and_counts_every_case(bad_drive, tmp_path):
    from curbkit.pipeline import PipelineConfig, run_pipeline

    drive, cam = bad_drive
    m = run_pipeline(
        drive,
        tmp_path / "out",
        PipelineConfig(
            semantics=("degraded", "oracle"),
            methods=("dbscan",),
            jobs=1,
            main=("oracle", "dbscan", "delaunay"),
            recording=False,
        ),
        progress=False,
    ).metrics
    assert m["summary"]["frames"]["degraded"]["images_skipped"] == 1  # each pass over the drive counts its own
    fr = m["summary"]["frames"]["oracle"]
    assert fr["images_skipped"] == 1
    assert fr["frames_skipped"] >= 1 and any("gap" in r for r in fr["skip_reasons"])
    assert any("cannot decode" in r for r in fr["skip_reasons"])
    assert fr["points_dropped_nonfinite"] == 500 and fr["frames_with_nonfinite_points"] == 1  # each sweep once
    assert fr["images_without_curb_pixels"] >= fr["frames_read"] - 1  # every image of that camera (one was corrupt)
    assert fr["frames_read"] + fr["frames_skipped"] == fr["frames_in_drive"]
    assert m["summary"]["poses"]["jumps_dropped"] == 1 and m["summary"]["poses"]["duplicates_dropped"] == 1
    assert fr["sweeps_reordered"] == 1 and fr["sweeps_dropped"] == 1 and fr["images_dropped_stamp"] == 0
    reasons = fr["skip_reasons"]
    assert any("repeated" in r for r in reasons) and any("before the previous" in r for r in reasons)
    assert fr["candidates"] > 0 and m["main"]["curbs_found"] > 0  # and the run went on to the end
    report = (tmp_path / "out" / "report.md").read_text()
    assert "gap" in report and "cannot decode" in report and "sweeps reordered" in report
    saved = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert saved["summary"]["frames"]["oracle"] == fr


def test_a_curb_with_three_points_is_kept_whole_and_counted():
    from curbkit.sim.shapes import curb_line, sample_curb
    from curbkit.stages.clustering import CurbClusters
    from curbkit.stages.filtering import FilterConfig, filter_curbs

    pts, _, _ = sample_curb(curb_line("straight", 20.0), density=50, rng=0)
    pts = np.vstack([pts, pts[:3] + [0.0, 30.0, 0.0]]) + [650_000.0, 6_565_000.0, 30.0]
    curb = np.r_[np.zeros(len(pts) - 3, np.int32), np.ones(3, np.int32)]
    n = len(pts)
    points = {
        "points_utm": pts,
        "curb": curb,
        "candidate": np.arange(n),
        "frame": np.zeros(n, np.int32),
        "stamp": np.zeros(n),
        "camera": np.zeros(n, np.uint8),
        "lidar": np.zeros(n, np.uint8),
        "label": np.full(n, CURB, np.uint8),
    }
    table = {
        "points": np.bincount(curb),
        "first_frame": np.zeros(2, np.int32),
        "last_frame": np.zeros(2, np.int32),
        "closed": np.zeros(2, bool),
        "lowered": np.zeros(2, bool),
        "height_m": np.zeros(2, np.float32),
        "length_m": np.zeros(2, np.float32),
    }
    clusters = CurbClusters(points, table, {"local_origin_utm": [650_000.0, 6_565_000.0, 0.0]})
    for method in ("delaunay", "ransac"):
        f, _ = filter_curbs(clusters, FilterConfig(method=method))
        assert list(f.curbs["status"]) == ["ok", "too_few_points"]
        assert f.curbs["points_kept"][1] == 3  # kept whole


def test_a_bad_config_or_missing_input_stops_the_run(ci_drive_dir, tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("radius_pix: 3\n")
    assert (
        main(
            [
                "run",
                "--data",
                str(ci_drive_dir),
                "--association-config",
                str(bad),
                "--out",
                str(tmp_path / "o"),
                "--no-progress",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "radius_pix" in err and not (tmp_path / "o").exists()
    assert main(["run", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert "nowhere" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_a_drive_without_an_hd_map_is_mapped_not_scored(tiny_drive_dir, tmp_path, capsys):
    """A real recording often has no HD map: the run finds, filters and exports the curbs."""
    drive = tmp_path / "drive"
    shutil.copytree(tiny_drive_dir, drive)
    (drive / "hdmap_curbs.geojson").unlink()
    manifest = drive / "drive.yaml"
    import yaml

    doc = yaml.safe_load(manifest.read_text())
    if "hdmap" in doc:
        doc.pop("hdmap")
    manifest.write_text(yaml.safe_dump(doc))
    with Drive.open(drive) as d:
        assert not d.curbs
    assert (
        main(
            [
                "run",
                "--data",
                str(drive),
                "--out",
                str(tmp_path / "out"),
                "--semantics",
                "oracle",
                "--method",
                "dbscan",
                "--no-progress",
                "--jobs",
                "1",
            ]
        )
        == 0
    )
    assert "not evaluated" in capsys.readouterr().out
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["evaluated"] is False and m["main"]["curbs_found"] > 0
    assert (tmp_path / "out" / "curbs.geojson").is_file() and not (tmp_path / "out" / "table2.md").exists()


def test_delaunay_holds_on_real_like_candidates():
    """Single sweeps, every return in a 2 m band round the curb (20-50 % curb): with its defaults
    the Delaunay filter beats no filter, Open3D's statistical outlier removal and RANSAC on F1 by
    more than 0.05 and RANSAC on axis error, and never empties a curb."""
    from curbkit.stages.robustness import real_like_robustness, summarise_real_like

    rows = real_like_robustness(channels=(16, 64), bends=(None, 30.0), progress=False)
    assert all(0.2 <= r["curb_share"] <= 0.5 for r in rows)
    s = {r["method"]: r for r in summarise_real_like(rows)}
    best_other = max(s[m]["f1"] for m in ("none", "open3d_statistical", "ransac"))
    assert s["delaunay"]["f1"] >= best_other + 0.05, s
    assert s["delaunay"]["emptied"] == 0
    assert s["delaunay"]["axis_error_m"] < s["ransac"]["axis_error_m"]
