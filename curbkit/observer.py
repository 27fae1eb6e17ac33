"""What a stage tells whoever watches it, injected rather than threaded (after kiss-icp's
``pipeline.py`` + ``tools/visualizer.py``: the loop calls its visualizer, a stub by default,
and never asks whether a viewer exists).

A stage takes ``observer: StageObserver = NULL_OBSERVER`` and calls it at each step with plain
data; :class:`NullObserver` does nothing, :class:`curbkit.viz.observer.RerunObserver` logs to a
rerun recording.  Observing never changes what a stage computes or caches: the artifacts are
reported by path (``candidates``, ``curbs``, ``filtered``: nothing is loaded for an observer that
does not look), and a stage whose artifact is already on disk reports that artifact without its
per-frame steps; run it with ``overwrite=True`` to watch every step again.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

__all__ = ["StageObserver", "NullObserver", "NULL_OBSERVER"]


@runtime_checkable
class StageObserver(Protocol):
    def association_frame(self, frame, drive, cloud, result, semantics: dict, candidates_utm) -> None:
        """One frame of the association: its fused cloud, the association result, the semantic
        images per camera and the frame's candidates in UTM."""

    def candidates(self, path: Path) -> None:
        """The association stage's artifact, written or found finished (:class:`curbkit.io.artifacts.Candidates`)."""

    def tracker_frame(self, frame: int, tracker, roots: list[int], points_utm, origin_utm, events: list[dict]) -> None:
        """One frame of the curb tracker: the frame's clusters, the curbs they joined, merge events."""

    def curbs(self, path: Path) -> None:
        """The clustering stage's artifact, written or found finished (:class:`curbkit.io.artifacts.CurbClusters`)."""

    def filtered_curb(self, curb: int, points_utm, result, method: str, origin_utm) -> None:
        """One curb through a filter: its points and the filter's result."""

    def filtered(self, path: Path) -> None:
        """The filtering stage's artifact, written or found finished (:class:`curbkit.io.artifacts.FilteredCurbs`)."""

    def training_step(self, entry: dict) -> None:
        """One logged step of the segmenter's training (loss, learning rate, validation scores)."""


class NullObserver:
    """Watches nothing (the default)."""

    def association_frame(self, frame, drive, cloud, result, semantics, candidates_utm) -> None:
        pass

    def candidates(self, path) -> None:
        pass

    def tracker_frame(self, frame, tracker, roots, points_utm, origin_utm, events) -> None:
        pass

    def curbs(self, path) -> None:
        pass

    def filtered_curb(self, curb, points_utm, result, method, origin_utm) -> None:
        pass

    def filtered(self, path) -> None:
        pass

    def training_step(self, entry) -> None:
        pass


NULL_OBSERVER = NullObserver()
