import rerun.chunk as rrc

from curbkit.viz import rerun_log as viz
from curbkit.viz.recordings import write_drive_recording


def test_recording_holds_the_drive(ci_drive, tmp_path):
    path = write_drive_recording(ci_drive, tmp_path / "d.rrd", max_frames=3, progress=False)
    reader = rrc.RrdReader(path)
    assert reader.recordings() and reader.blueprints(), "a recording store and the default blueprint"
    paths = {c.entity_path for c in reader.stream()}
    expected = {
        "/world",
        "/world/ego",
        "/world/hdmap/curbs",
        "/world/trajectory",
        "/world/origin",
        "/world/ego/lidar_fl/points",
        "/world/ego/lidar_fr/points",
        "/world/ego/camera_fl/image/rgb",
        "/world/ego/camera_fl/image/labels",
        "/world/ego/camera_fr/image/rgb",
    }
    assert expected <= paths, expected - paths
    assert not (tmp_path / "d.rrd.partial").exists()


def test_entity_paths_follow_the_transform_tree():
    assert viz.sensor_path("lidar_fl").startswith(viz.EGO + "/")
    assert viz.image_path("camera_fl").startswith(viz.sensor_path("camera_fl"))
    assert viz.HDMAP_CURBS.startswith(viz.WORLD) and viz.CANDIDATES.startswith(viz.WORLD)
