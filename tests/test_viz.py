import numpy as np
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


def test_view_thin_keeps_the_first_point_of_every_occupied_cell():
    """One row per occupied cell, the first one in the input, in input order; the packed-key path
    and the row-wise unique agree (UTM-sized coordinates, a cell of 0.08 m)."""
    from curbkit.viz.recordings import view_thin

    rng = np.random.default_rng(5)
    pts = np.array([500_000.0, 5_400_000.0, 30.0]) + rng.uniform(0, 3.0, (5000, 3))
    keep = view_thin(pts, 0.08)
    keys = np.floor((pts - pts.min(0)) / 0.08).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    assert np.array_equal(keep, np.sort(first)) and np.all(np.diff(keep) > 0)
    assert len({tuple(k) for k in keys[keep]}) == len(keep) == len({tuple(k) for k in keys})
    assert np.array_equal(view_thin(pts[:1], 0.08), [0]) and len(view_thin(pts[:0], 0.08)) == 0
    flat = np.floor((pts[:, :2] - pts[:, :2].min(0)) / 0.08).astype(np.int64)  # any number of columns
    assert np.array_equal(view_thin(pts[:, :2], 0.08), np.sort(np.unique(flat, axis=0, return_index=True)[1]))
