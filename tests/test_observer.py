"""Observation is injected: stages call their observer at every step, a recording never turns a
cache off, and the rerun observer satisfies the protocol."""

from __future__ import annotations

import shutil
from collections import Counter

import rerun as rr

from curbkit.algorithms.clustering import ClusterConfig
from curbkit.observer import NULL_OBSERVER, NullObserver, StageObserver
from curbkit.stages.clustering import run_cluster
from curbkit.stages.filtering import FilterConfig, run_filter
from curbkit.viz.observer import RerunObserver


class Tally(NullObserver):
    """Counts the calls it gets."""

    def __init__(self):
        self.calls = Counter()

    def tracker_frame(self, frame, tracker, roots, points_utm, origin_utm, events):
        self.calls["tracker_frame"] += 1

    def curbs(self, clusters):
        self.calls["curbs"] += 1

    def filtered_curb(self, curb, points_utm, result, method, origin_utm):
        self.calls["filtered_curb"] += 1


def test_observers_satisfy_the_protocol():
    rec = rr.RecordingStream("test")
    assert isinstance(RerunObserver(rec), StageObserver) and isinstance(NULL_OBSERVER, StageObserver)
    assert isinstance(Tally(), StageObserver)


def test_an_observer_sees_every_step_and_the_cache_still_holds(ci_candidates, tmp_path):
    cands = tmp_path / "associate-oracle" / "candidates.npz"
    cands.parent.mkdir()
    shutil.copy(ci_candidates, cands)
    first = Tally()
    curbs = run_cluster(ClusterConfig(), cands, tmp_path / "cl", observer=first, progress=False)
    assert first.calls["tracker_frame"] > 5 and first.calls["curbs"] == 1
    stamp = curbs.stat().st_mtime_ns
    again = Tally()
    assert run_cluster(ClusterConfig(), cands, tmp_path / "cl", observer=again, progress=False) == curbs
    assert curbs.stat().st_mtime_ns == stamp, "observing must not recompute a finished stage"
    assert again.calls == Counter({"curbs": 1}), "a finished stage reports its artifact, not its steps"
    seen = Tally()
    out = run_filter(FilterConfig(method="ransac"), curbs, tmp_path / "f", observer=seen, progress=False)
    assert seen.calls["filtered_curb"] > 0
    stamp = out.stat().st_mtime_ns
    run_filter(FilterConfig(method="ransac"), curbs, tmp_path / "f", observer=Tally(), progress=False)
    assert out.stat().st_mtime_ns == stamp
