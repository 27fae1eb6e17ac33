"""Observation is injected: stages call their observer at every step, a recording never turns a
cache off, and the rerun observer satisfies the protocol."""

from __future__ import annotations

import inspect
import shutil
from collections import Counter

import rerun as rr

from curbkit.algorithms.clustering import ClusterConfig
from curbkit.observer import NULL_OBSERVER, NullObserver, StageObserver
from curbkit.stages.association import AssociationConfig, run_associate
from curbkit.stages.clustering import run_cluster
from curbkit.stages.filtering import FilterConfig, run_filter
from curbkit.viz.observer import RerunObserver


class Tally(NullObserver):
    """Counts the calls it gets."""

    def __init__(self):
        self.calls = Counter()

    def tracker_frame(self, frame, tracker, roots, points_utm, origin_utm, events):
        self.calls["tracker_frame"] += 1

    def candidates(self, path):
        self.calls["candidates"] += 1

    def curbs(self, path):
        assert path.is_file()
        self.calls["curbs"] += 1

    def filtered(self, path):
        assert path.is_file()
        self.calls["filtered"] += 1

    def filtered_curb(self, curb, points_utm, result, method, origin_utm):
        self.calls["filtered_curb"] += 1


def test_observers_satisfy_the_protocol():
    rec = rr.RecordingStream("test")
    assert isinstance(RerunObserver(rec), StageObserver) and isinstance(NULL_OBSERVER, StageObserver)
    steps = [n for n in vars(StageObserver) if not n.startswith("_")]
    assert {"association_frame", "candidates", "curbs", "filtered", "filtered_curb", "tracker_frame"} <= set(steps)
    for impl in (RerunObserver, NullObserver):
        for name in steps:  # the same parameters as the protocol, so a stage's call fits every observer
            want = list(inspect.signature(getattr(StageObserver, name)).parameters)
            assert list(inspect.signature(getattr(impl, name)).parameters) == want, (impl.__name__, name)


def test_an_observer_sees_every_step_and_the_cache_still_holds(ci_candidates, tmp_path):
    cands = tmp_path / "stages" / "associate-oracle" / "candidates.npz"
    cands.parent.mkdir(parents=True)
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
    assert seen.calls["filtered_curb"] > 0 and seen.calls["filtered"] == 1
    stamp = out.stat().st_mtime_ns
    cached = Tally()
    run_filter(FilterConfig(method="ransac"), curbs, tmp_path / "f", observer=cached, progress=False)
    assert out.stat().st_mtime_ns == stamp and cached.calls == Counter({"filtered": 1})


def test_the_association_reports_its_finished_artifact(ci_drive, ci_candidates):
    seen = Tally()
    assert (
        run_associate(AssociationConfig(), ci_drive, ci_candidates.parent, observer=seen, progress=False)
        == ci_candidates
    )
    assert seen.calls == Counter({"candidates": 1})  # finished: the artifact, no frames
