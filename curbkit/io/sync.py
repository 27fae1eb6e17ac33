"""A pure camera/lidar synchronizer: sensor events in, closed frames out.

In the manner of ROS ``message_filters``' ApproximateTime policy, but for a camera-triggered
rig with rolling lidars.  The synchronizer sees events ``(sensor, stamp_ns, payload)`` in bag
order; it never reads a bag, decodes, or logs.  Payloads are opaque (``Drive`` passes decoded
images and sweeps); an image payload of ``None`` is a placeholder that only carries its stamp
(an image not decoded, or one that could not be).  All times are integer nanoseconds.

The rules:

* **No cameras.**  A rig without cameras is clocked by its first lidar: each of its sweeps is a
  trigger at the sweep's mid-time (``stamp + period // 2``), grouped like an image; the frames
  then carry no images.
* **Grouping.**  An image joins the first pending group that has no image of its camera yet
  and whose stamp (the integer mean of its image stamps) is less than ``group_tol_ns`` away;
  else it opens a new group.  Groups get frame indices 0, 1, 2, ... in the order they open,
  so :meth:`FrameSync.frame_of` tells an image's frame before it is decoded, and
  :meth:`FrameSync.wants` whether frames ``start:stop:step`` include it.
* **Closing.**  Only the oldest pending group can close, and it closes when the stream has
  ended, or when (a) every camera delivered or a later group exists, and (b) every lidar's
  newest sweep starts after ``t_end`` = the group's latest image stamp + ``window_ns``.  A
  lidar that fell silent gives up (b) once some pending image is more than ``timeout_ns``
  past ``t_end``.
* **Covering sweep.**  Per lidar, the last sweep with ``stamp <= t < stamp + period`` (it spans
  the trigger ``t``); else the sweep whose mid-time ``stamp + period // 2`` is nearest to ``t``
  (the first of equals), and the lidar is listed in :attr:`SyncedFrame.nearest`.
* **Window.**  With ``window_ns > 0``, every kept sweep (lidars in order, sweeps in arrival
  order) whose mid-time lies in ``[t - window_ns, t + window_ns)``.
* **Pruning.**  After the ready frames are drained, each lidar drops its oldest sweeps while it
  has more than one and the oldest ends before ``horizon - window_ns - 2 * period``; the horizon
  is the oldest image stamp still pending (none pending: the newest image seen).
* **Stamps out of order.**  A camera image whose stamp that camera already sent is dropped (a
  late one is grouped as above).  A sweep whose stamp equals one
  already seen of its lidar is dropped, one that is earlier than its lidar's newest is put in
  time order among the kept sweeps.  Each is
  recorded in :attr:`FrameSync.events` (``sensor``, ``stamp_ns``, ``kind`` ``"image dropped"``,
  ``"sweep dropped"`` or ``"sweep reordered"``, ``reason``, ``frame``: the oldest frame still
  open), for the caller to count.
* **Selection.**  Only frames ``start:stop:step`` come out; the stream is :attr:`FrameSync.finished`
  once frame ``stop - 1`` has closed.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["SyncedFrame", "FrameSync"]


@dataclass(frozen=True)
class SyncedFrame:
    """One closed frame: what ``Drive`` turns into a ``Frame`` (and logs)."""

    index: int
    stamp_ns: int  # trigger: integer mean of the group's image stamps
    images: dict[str, Any]  # camera -> payload, arrival order, placeholders left out
    sweeps: dict[str, Any]  # lidar -> payload of the covering (else nearest) sweep
    window: tuple[Any, ...] = ()  # sweeps whose mid-time lies in [t - w, t + w)
    missing: tuple[str, ...] = ()  # cameras that sent no image for this frame (sorted)
    nearest: tuple[str, ...] = ()  # lidars whose sweep does not span the trigger (the nearest was taken)


@dataclass
class _Group:
    index: int
    stamps: dict[str, int] = field(default_factory=dict)  # camera -> image stamp, arrival order
    payloads: dict[str, Any] = field(default_factory=dict)

    def stamp_ns(self) -> int:
        return sum(self.stamps.values()) // len(self.stamps)  # integer mean: float64 loses 256 ns here


class FrameSync:
    """Groups camera images into frames and attaches lidar sweeps (see the module docstring)."""

    def __init__(
        self,
        cameras: Sequence[str],
        lidar_periods_ns: Mapping[str, int],
        *,
        group_tol_ns: int,
        window_ns: int = 0,
        timeout_ns: int,
        start: int = 0,
        stop: int | None = None,
        step: int = 1,
    ):
        if step < 1 or start < 0:
            raise ValueError(f"frames: need start >= 0 and step >= 1, got start={start}, step={step}")
        self.cameras = tuple(cameras)
        self.periods_ns = dict(lidar_periods_ns)
        self.clock = None if self.cameras else next(iter(self.periods_ns), None)  # no cameras: the first lidar
        self.group_tol_ns, self.window_ns, self.timeout_ns = int(group_tol_ns), int(window_ns), int(timeout_ns)
        self.start, self.stop, self.step = start, stop, step
        self.finished = False  # frame stop - 1 has closed: nothing more will come out
        self._recent: dict[str, list[tuple[int, Any]]] = {n: [] for n in self.periods_ns}  # (stamp_ns, payload)
        self._pending: list[_Group] = []
        self._index = 0  # frames closed so far = index of the oldest pending group
        self._ended = False
        self._last_image_ns = 0
        self._newest: dict[str, int] = {}  # lidar -> its newest sweep stamp so far
        self._image_stamps: dict[str, list[int]] = {}  # camera -> its latest image stamps
        self.events: list[dict] = []  # stamps out of order or repeated (module docstring)

    # ------------------------------------------------------------------ input
    def wants(self, index: int) -> bool:
        """Whether frame ``index`` is one of ``start:stop:step``."""
        in_range = index >= self.start and (self.stop is None or index < self.stop)
        return in_range and (index - self.start) % self.step == 0

    def frame_of(self, sensor: str, stamp_ns: int) -> int:
        """The frame index an image of ``sensor`` at ``stamp_ns`` would join (changes nothing)."""
        group = self._match(sensor, stamp_ns)
        return group.index if group is not None else self._index + len(self._pending)

    def push(self, sensor: str, stamp_ns: int, payload: Any = None) -> int | None:
        """Feed one event; for an image, returns the index of the frame it joined."""
        stamp_ns = int(stamp_ns)
        if sensor in self.periods_ns:
            if not self._keep_sweep(sensor, stamp_ns, payload):
                return None
            if sensor != self.clock:
                return None
            stamp_ns, payload = stamp_ns + self.periods_ns[sensor] // 2, None  # the sweep's mid-time triggers
        elif sensor not in self.cameras:
            raise ValueError(f"unknown sensor {sensor!r}; cameras {list(self.cameras)}, lidars {list(self.periods_ns)}")
        elif not self._image_usable(sensor, stamp_ns):
            return None
        self._last_image_ns = max(self._last_image_ns, stamp_ns)
        group = self._match(sensor, stamp_ns)
        if group is None:
            group = _Group(self._index + len(self._pending))
            self._pending.append(group)
        group.stamps[sensor] = stamp_ns
        if sensor != self.clock:
            group.payloads[sensor] = payload
        return group.index

    def _event(self, sensor: str, stamp_ns: int, kind: str, reason: str) -> None:
        self.events.append(
            {"frame": self._index, "sensor": sensor, "stamp_ns": stamp_ns, "kind": kind, "reason": reason}
        )

    def _image_usable(self, sensor: str, stamp_ns: int) -> bool:
        """False (recorded) for an image whose stamp its camera already sent (a late image with a new
        stamp is kept: it joins its pending frame, or opens one of its own)."""
        seen = self._image_stamps.setdefault(sensor, [])
        if stamp_ns in seen:
            self._event(sensor, stamp_ns, "image dropped", "header stamp repeated (duplicate message)")
            return False
        seen.append(stamp_ns)
        del seen[:-64]
        return True

    def _keep_sweep(self, sensor: str, stamp_ns: int, payload: Any) -> bool:
        """Add a sweep to its lidar's kept sweeps in time order (recording one earlier than the
        lidar's newest as reordered); False for a repeated stamp (recorded, dropped) or a late one
        (a clock lidar's late sweep triggers no frame)."""
        sw, newest = self._recent[sensor], self._newest.get(sensor)
        if newest is None or stamp_ns > newest:
            self._newest[sensor] = stamp_ns
            sw.append((stamp_ns, payload))
            return True
        if stamp_ns == newest or any(s == stamp_ns for s, _ in sw):
            self._event(sensor, stamp_ns, "sweep dropped", "header stamp repeated (duplicate message)")
            return False
        k = next((i for i, (s, _) in enumerate(sw) if s > stamp_ns), len(sw))
        sw.insert(k, (stamp_ns, payload))
        late_ms = (newest - stamp_ns) * 1e-6
        self._event(sensor, stamp_ns, "sweep reordered", f"header stamp {late_ms:.1f} ms before the previous one")
        return False

    def finish(self) -> None:
        """The stream has ended: every pending frame closes with what it has."""
        self._ended = True

    def sweep_stamps(self, lidar: str) -> list[int]:
        """Stamps of the sweeps of ``lidar`` kept for frames still to close (oldest first)."""
        return [s for s, _ in self._recent[lidar]]

    def _match(self, sensor: str, stamp_ns: int) -> _Group | None:
        return next(
            (g for g in self._pending if abs(g.stamp_ns() - stamp_ns) < self.group_tol_ns and sensor not in g.stamps),
            None,
        )

    # ------------------------------------------------------------------ output
    def drain(self) -> Iterator[SyncedFrame]:
        """The wanted frames that can close now, oldest first, built lazily; then prunes the sweeps."""
        while self._pending and self._ready(self._pending[0]):
            group = self._pending.pop(0)
            if self.wants(group.index):
                yield self._close(group)
            self._index += 1
            if self.stop is not None and self._index >= self.stop:
                self.finished = True
                return
        self._prune()

    def _ready(self, group: _Group) -> bool:
        if self._ended:
            return True
        if len(group.stamps) < max(len(self.cameras), 1) and group is self._pending[-1]:
            return False  # its other images may still come
        t_end = max(group.stamps.values()) + self.window_ns
        if all(sw and sw[-1][0] > t_end for sw in self._recent.values()):
            return True
        # a lidar that fell silent must not hold every later frame back: give up on it once
        # the images have run timeout_ns past the frame's window
        newest = max(s for g in self._pending for s in g.stamps.values())
        return newest > t_end + self.timeout_ns

    def _close(self, group: _Group) -> SyncedFrame:
        t = group.stamp_ns()
        sweeps, nearest = {}, []
        for n in self._recent:
            found = self._cover(n, t)
            if found is not None:
                sweeps[n], spans = found
                if not spans:
                    nearest.append(n)
        window = self._window(t) if self.window_ns > 0 else ()
        images = {n: p for n, p in group.payloads.items() if p is not None}
        missing = tuple(sorted(set(self.cameras) - set(group.stamps)))  # a lidar clock is never missing
        return SyncedFrame(group.index, t, images, sweeps, window, missing, tuple(nearest))

    def _cover(self, lidar: str, t: int) -> tuple[Any, bool] | None:
        """(payload, spans): the last sweep spanning ``t``, else the nearest by mid-time; None without sweeps."""
        sw, period = self._recent[lidar], self.periods_ns[lidar]
        inside = [p for s, p in sw if s <= t < s + period]
        if inside:
            return inside[-1], True
        if sw:
            return min(sw, key=lambda e: abs(e[0] + period // 2 - t))[1], False
        return None

    def _window(self, t: int) -> tuple[Any, ...]:
        """Every kept sweep whose mid-time lies in ``[t - w, t + w)``, lidars in order."""
        w = self.window_ns
        return tuple(p for n, sw in self._recent.items() for s, p in sw if t - w <= s + self.periods_ns[n] // 2 < t + w)

    def _prune(self) -> None:
        """Keep the sweeps that a pending or future frame can still use (at least one per lidar)."""
        pending = [s for g in self._pending for s in g.stamps.values()]
        horizon = min(pending) if pending else self._last_image_ns
        for n, sw in self._recent.items():
            cut = horizon - self.window_ns - 2 * self.periods_ns[n]
            while len(sw) > 1 and sw[0][0] + self.periods_ns[n] < cut:
                sw.pop(0)
