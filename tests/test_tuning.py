"""The clustering defaults' search (curbkit.stages.tuning)."""

import json

import numpy as np

from curbkit.algorithms.clustering import ClusterConfig
from curbkit.sim.shapes import curb_line, sample_curb
from curbkit.stages.clustering import track
from curbkit.stages.tuning import (
    SEARCH_GRID,
    best_parameters,
    frame_fragmentation,
    method_config,
    search_clustering,
    search_score,
    where_methods_differ,
)


def _two_curbs():
    a, _, _ = sample_curb(curb_line("straight", 10.0), density=60, rng=0)
    b, _, _ = sample_curb(curb_line("straight", 10.0, origin=(0, 8, 0)), density=60, rng=1)
    pts = np.concatenate([a, b, a + [0.0, 0.0, 0.001]])  # frame 0 sees both, frame 1 the first again
    frame = np.r_[np.zeros(len(a) + len(b), int), np.ones(len(a), int)]
    seg = np.r_[np.zeros(len(a), int), np.ones(len(b), int), np.zeros(len(a), int)]
    return pts, frame, seg


def test_fragmentation_counts_the_pieces_of_one_frames_curb():
    pts, frame, seg = _two_curbs()
    _, _, whole, _ = track(pts, frame, method_config("dbscan", {"eps": 1.0, "min_samples": 5}))
    assert frame_fragmentation(whole.labels_by_frame, frame, seg) == 1.0
    # Ward linkage with a small merge cost cuts each 10 m line into pieces within the frame
    _, _, cut, _ = track(pts, frame, method_config("agglomerative", {"linkage": "ward", "distance_threshold": 8.0}))
    assert frame_fragmentation(cut.labels_by_frame, frame, seg) > 3


def test_score_is_a_harmonic_mean_that_any_failure_sinks():
    good = {"purity": 0.9, "completeness": 0.9, "count_ratio": 1.0, "precision@0.2": 0.9, "frame_fragmentation": 1.0}
    assert abs(search_score(good) - 5 / (3 / 0.9 + 2)) < 1e-12  # count agreement and 1 / fragmentation are 1
    assert search_score({**good, "count_ratio": 2.0}) < search_score(good)  # twice the curbs
    assert search_score({**good, "count_ratio": 0.5}) == search_score({**good, "count_ratio": 2.0})
    assert search_score({**good, "frame_fragmentation": 3.0}) < search_score(good)
    assert search_score({**good, "completeness": 0.0}) == 0.0


def test_search_resumes_and_picks_per_method(ci_candidates, ci_drive, tmp_path):
    grid = {"dbscan": [{"eps": 1.0, "min_samples": 5}, {"eps": 0.05, "min_samples": 50}]}
    out = tmp_path / "rows.json"
    rows = search_clustering(ci_candidates, ci_drive.curbs, out, grid=grid, progress=False)
    assert [r["overrides"] for r in rows] == grid["dbscan"]
    assert rows[1]["score"] < rows[0]["score"]  # 5 cm neighbourhoods find no curb
    assert best_parameters(rows)["dbscan"]["overrides"] == grid["dbscan"][0]
    # a re-run takes the rows from the file, a changed file row proves it
    saved = json.loads(out.read_text())
    saved["rows"][0]["score"] = -1.0
    out.write_text(json.dumps(saved))
    again = search_clustering(ci_candidates, ci_drive.curbs, out, grid=grid, progress=False)
    assert again[0]["score"] == -1.0 and again[1]["score"] == rows[1]["score"]


def test_the_grid_starts_from_the_shared_setting_and_defaults_are_in_it():
    for method, sets in SEARCH_GRID.items():
        own = ClusterConfig(method=method).method_params()
        assert any(all(getattr(own, k) == v for k, v in s.items()) for s in sets), method


def test_where_methods_differ_scores_far_runs_islands_and_clutter(ci_candidates, ci_drive):
    from curbkit.io.artifacts import Candidates

    c = Candidates.load(ci_candidates)
    labels = {"dbscan": track(c.points_utm, c.frame, ClusterConfig())[0], "nothing": np.full(len(c), -1)}
    rows = {
        r["method"]: r
        for r in where_methods_differ(c.points_utm, labels, ci_drive.curbs, ci_drive.poses.T_world_base[:, :3, 3])
    }
    d, none = rows["dbscan"], rows["nothing"]
    assert d["island_runs"] >= 1 and d["island_completeness"] > 0.5
    assert d["far_runs"] >= 1
    assert none["completeness"] == 0 and none["clutter_labelled_noise"] == 1.0
    assert 0.5 < d["clustered_near_a_curb"] <= 1.0
