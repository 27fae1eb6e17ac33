"""The artifact base (validated save / load / select / concatenate) and the stage key chain."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from curbkit.algorithms.clustering import ClusterConfig
from curbkit.algorithms.filtering import DelaunayParams
from curbkit.io.artifacts import (
    Candidates,
    CurbClusters,
    CurbClustersError,
    FilteredCurbs,
    FilteredCurbsError,
    read_key,
    stage_key,
    upstream_key,
)
from curbkit.io.files import save_npz
from curbkit.stages.clustering import run_cluster
from curbkit.stages.filtering import FilterConfig, run_filter


def _filtered(n_points=5, n_axis=3, n_curbs=2) -> FilteredCurbs:
    points = {
        "points_utm": np.zeros((n_points, 3)),
        "curb": np.zeros(n_points, np.int32),
        "candidate": np.arange(n_points, dtype=np.int64),
    }
    axes = {"utm": np.zeros((n_axis, 3)), "curb": np.zeros(n_axis, np.int32), "piece": np.zeros(n_axis, np.int32)}
    curbs = {
        "points_in": np.full(n_curbs, 5, np.int64),
        "points_kept": np.full(n_curbs, 5, np.int64),
        "closed": np.zeros(n_curbs, bool),
        "lowered": np.zeros(n_curbs, bool),
        "status": np.array(["ok"] * n_curbs),
    }
    return FilteredCurbs(points, axes, curbs, {"key": "k"})


def test_round_trip_select_and_concatenate(tmp_path):
    f = _filtered()
    f.save(tmp_path / "f.npz")
    g = FilteredCurbs.load(tmp_path / "f.npz")
    assert len(g) == 2 and g.meta["key"] == "k" and g.meta["format_version"] == FilteredCurbs.FORMAT_VERSION
    assert np.array_equal(g.points["candidate"], np.arange(5)) and read_key(tmp_path / "f.npz") == "k"
    assert len(g.select(np.arange(5) < 2).points_utm) == 2
    both = FilteredCurbs.concatenate([g, g], {})
    assert len(both.points_utm) == 10 and len(both.axes["utm"]) == 6 and len(both) == 4
    assert len(Candidates.concatenate([], {})) == 0  # an empty drive still gives a valid artifact


def test_every_table_checks_its_lengths_dtypes_and_ids(tmp_path):
    bad = _filtered()
    bad.axes["piece"] = np.zeros(4, np.int32)  # one more than the other axis fields
    with pytest.raises(FilteredCurbsError, match="axis_ fields have different lengths"):
        bad.save(tmp_path / "bad.npz")
    f = _filtered()
    arrays = {
        **f.points,
        **{f"axis_{k}": v for k, v in f.axes.items()},
        **{f"curbs_{k}": v for k, v in f.curbs.items()},
    }
    save_npz(tmp_path / "dtype.npz", {**arrays, "curb": np.zeros(5, np.float32)}, {})
    with pytest.raises(FilteredCurbsError, match=r"dtype.npz: field 'curb': expected int32"):
        FilteredCurbs.load(tmp_path / "dtype.npz")
    save_npz(tmp_path / "ids.npz", {**arrays, "axis_curb": np.full(3, 7, np.int32)}, {})
    with pytest.raises(FilteredCurbsError, match=r"field 'axis_curb': ids must lie in \[0, 2\)"):
        FilteredCurbs.load(tmp_path / "ids.npz")
    with pytest.raises(CurbClustersError, match="curbs file not found"):
        CurbClusters.load(tmp_path / "missing.npz")


def test_stage_keys_rerun_exactly_what_depends_on_a_change(ci_candidates, tmp_path):
    assert stage_key("s", ClusterConfig(), 1, ["a"]) != stage_key("s", ClusterConfig(), 1, ["b"])
    assert stage_key("s", ClusterConfig(), 1) != stage_key("s", ClusterConfig(), 2)
    cands = tmp_path / "candidates.npz"
    shutil.copy(ci_candidates, cands)
    curbs = run_cluster(ClusterConfig(), cands, tmp_path / "cl", progress=False)
    filtered = run_filter(FilterConfig(method="ransac"), curbs, tmp_path / "f", progress=False)
    k_curbs, k_filtered = read_key(curbs), read_key(filtered)
    stamp = filtered.stat().st_mtime_ns
    # another filter's parameters do not touch this filter's result: the file is not rewritten
    run_filter(
        FilterConfig(method="ransac", delaunay=DelaunayParams(keep_m=0.3)), curbs, tmp_path / "f", progress=False
    )
    assert read_key(filtered) == k_filtered and filtered.stat().st_mtime_ns == stamp
    # the candidates change upstream (another key): clustering and filtering both run again
    c = Candidates.load(cands)
    c.meta["key"] = "changed upstream"
    c.save(cands)
    run_cluster(ClusterConfig(), cands, tmp_path / "cl", progress=False)
    assert read_key(curbs) != k_curbs
    run_filter(FilterConfig(method="ransac"), curbs, tmp_path / "f", progress=False)
    assert read_key(filtered) != k_filtered


def test_a_damaged_or_keyless_upstream_file_is_never_mistaken_for_another(tmp_path):
    (tmp_path / "empty.npz").write_bytes(b"")
    (tmp_path / "cut.npz").write_bytes(b"PK\x03\x04 truncated")
    assert read_key(tmp_path / "empty.npz") is None and read_key(tmp_path / "cut.npz") is None
    assert read_key(tmp_path / "missing.npz") is None
    f = _filtered()
    f.meta = {}  # written without a key (by hand, or by an older curbkit): keyed by its content
    f.save(tmp_path / "keyless.npz")
    first = upstream_key(tmp_path / "keyless.npz")
    f.points["candidate"] = f.points["candidate"][::-1].copy()
    f.save(tmp_path / "keyless.npz")
    assert upstream_key(tmp_path / "keyless.npz") != first and first.startswith("sha256:")
