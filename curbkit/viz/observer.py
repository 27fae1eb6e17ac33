"""The stages' observer that logs to rerun (:class:`curbkit.observer.StageObserver`)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from curbkit.io.artifacts import Candidates, CurbClusters, FilteredCurbs
from curbkit.viz.rerun_log import (
    log_accumulated_candidates,
    log_association,
    log_curbs,
    log_filtered,
    log_filtered_curb,
    log_tracker_frame,
    log_training_step,
    recording,
)

__all__ = ["RerunObserver", "recording_sink", "add_recording_args"]


class RerunObserver:
    """Logs every stage step to ``rec``; camera images every ``image_every``-th frame."""

    def __init__(self, rec: rr.RecordingStream, image_every: int = 1):
        self.rec = rec
        self.image_every = max(1, int(image_every))

    def association_frame(self, frame, drive, cloud, result, semantics, candidates_utm) -> None:
        log_association(
            self.rec, frame, drive, cloud, result, semantics, candidates_utm, images=frame.index % self.image_every == 0
        )

    def candidates(self, path) -> None:
        log_accumulated_candidates(self.rec, Candidates.load(path))

    def tracker_frame(self, frame, tracker, roots, points_utm, origin_utm, events) -> None:
        log_tracker_frame(self.rec, frame, tracker, roots, points_utm, np.asarray(origin_utm), events)

    def curbs(self, path) -> None:
        log_curbs(self.rec, CurbClusters.load(path))

    def filtered_curb(self, curb, points_utm, result, method, origin_utm) -> None:
        log_filtered_curb(self.rec, curb, points_utm, result, method, np.asarray(origin_utm))

    def filtered(self, path) -> None:
        fc = FilteredCurbs.load(path)
        log_filtered(self.rec, fc, fc.meta.get("method", "filter"), np.asarray(fc.meta["local_origin_utm"]))

    def training_step(self, entry) -> None:
        log_training_step(self.rec, entry)


def add_recording_args(parser, to_file: bool = True, what: str = "the recording") -> None:
    """``--rrd FILE`` (with ``to_file``) / ``--connect [URL]`` / ``--spawn``: where a verb's recording
    goes (none: no recording); ``what`` names it in the help (``run``: pipeline.rrd, always written)."""
    g = parser.add_mutually_exclusive_group()
    if to_file:
        g.add_argument("--rrd", default=None, metavar="FILE", help="write a rerun recording of the stage to FILE")
    g.add_argument(
        "--connect",
        nargs="?",
        const="",
        default=None,
        metavar="URL",
        help=f"stream {what} to a running rerun viewer (default URL: rerun's local viewer)",
    )
    g.add_argument("--spawn", action="store_true", help=f"start a rerun viewer and stream {what} to it")


@contextmanager
def recording_sink(
    args, blueprint: rrb.Blueprint | None = None, application_id: str = "curbkit"
) -> Iterator[rr.RecordingStream | None]:
    """The recording that the verb's ``--rrd``/``--connect``/``--spawn`` asked for, or None.
    A file is written atomically (a partial file, renamed on success)."""
    if getattr(args, "rrd", None):
        with recording(args.rrd, application_id, blueprint) as rec:
            yield rec
        return
    if getattr(args, "connect", None) is None and not getattr(args, "spawn", False):
        yield None
        return
    rec = rr.RecordingStream(application_id)
    if args.spawn:
        rec.spawn(default_blueprint=blueprint)
    else:
        rec.connect_grpc(args.connect or None, default_blueprint=blueprint)
    try:
        yield rec
        rec.flush()
    finally:
        rec.disconnect()
