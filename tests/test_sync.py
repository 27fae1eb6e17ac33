"""The pure camera/lidar synchronizer (no bag): grouping, closing, sweeps, window, pruning, selection."""

import pytest

from curbkit.io.sync import FrameSync

T0 = 1_780_000_000_000_000_000  # a realistic epoch in ns: float64 cannot hold these stamps exactly
MS = 1_000_000
P = 100 * MS  # lidar period (10 Hz)
SKEW = 3_001  # ns between the two cameras' stamps of one trigger (integer mean: trigger + 1500)


def make_sync(**kw) -> FrameSync:
    args = dict(
        cameras=("cam_a", "cam_b"),
        lidar_periods_ns={"lidar_a": P, "lidar_b": P},
        group_tol_ns=20 * MS,
        timeout_ns=2_000 * MS,
    )
    return FrameSync(**{**args, **kw})


def trig(k: int, cam_period: int = P) -> int:
    return T0 + 30 * MS + k * cam_period


def rig_events(n: int, cam_period: int = P, drop=(), lidar_b_until: int | None = None, late=None):
    """Events of two cameras (trigger k at 30 ms + k * cam_period) and two 10 Hz lidars (lidar_a
    sweeps start at k * 100 ms, lidar_b 50 ms later), in arrival order: an image 20/25 ms after
    its stamp, a sweep 2 ms after it ends.  Payloads are (sensor, stamp)."""
    ev = []
    for k in range(n):
        for cam, skew, lat in (("cam_a", 0, 20 * MS), ("cam_b", SKEW, 25 * MS)):
            if (cam, k) not in drop:
                stamp = trig(k, cam_period) + skew
                ev.append(((late or {}).get((cam, k), stamp + lat), cam, stamp))
    t_end = trig(n, cam_period) + 3 * P
    for lidar, phase in (("lidar_a", 0), ("lidar_b", 50 * MS)):
        stamp = T0 - 3 * P + phase
        while stamp < t_end and (lidar == "lidar_a" or lidar_b_until is None or stamp < lidar_b_until):
            ev.append((stamp + P + 2 * MS, lidar, stamp))
            stamp += P
    return [(sensor, stamp, (sensor, stamp)) for _, sensor, stamp in sorted(ev)]


def feed(sync: FrameSync, events, finish: bool = True):
    """Push events (an image's payload only when its frame is wanted); returns [(closing event, frame)]."""
    out = []
    for sensor, stamp, payload in events:
        if sensor.startswith("cam"):
            index = sync.frame_of(sensor, stamp)
            assert sync.push(sensor, stamp, payload if sync.wants(index) else None) == index
        else:
            assert sync.push(sensor, stamp, payload) is None
        out += [((sensor, stamp), f) for f in sync.drain()]
        if sync.finished:
            return out
    if finish:
        sync.finish()
        out += [("end", f) for f in sync.drain()]
    return out


def test_two_cameras_two_lidars_close_in_order_with_the_covering_sweeps():
    sync = make_sync()
    out = feed(sync, rig_events(10))
    assert [f.index for _, f in out] == list(range(10))
    for k, (closed_by, f) in enumerate(out):
        assert f.stamp_ns == trig(k) + 1500  # integer mean of trig and trig + 3001
        assert f.images == {"cam_a": ("cam_a", trig(k)), "cam_b": ("cam_b", trig(k) + SKEW)}
        assert f.sweeps == {"lidar_a": ("lidar_a", T0 + k * P), "lidar_b": ("lidar_b", T0 + k * P - 50 * MS)}
        assert f.missing == () and f.nearest == () and f.window == ()
        # closes as soon as both lidars have a sweep starting after the trigger: lidar_a's next one
        assert closed_by == ("lidar_a", T0 + (k + 1) * P)
    # pruned to the sweeps that end at most 2 periods before the newest image (930 ms + 3001 ns)
    assert sync.sweep_stamps("lidar_a") == [T0 + j * P for j in range(7, 14)]
    assert sync.sweep_stamps("lidar_b") == [T0 + 50 * MS + j * P for j in range(6, 13)]


def test_a_dropped_image_closes_its_frame_when_the_next_trigger_begins():
    cam_period = 500 * MS  # 2 Hz cameras: the lidars are ready long before the next trigger
    out = feed(make_sync(), rig_events(6, cam_period, drop={("cam_b", 3)}))
    assert [f.index for _, f in out] == list(range(6))
    closed_by, f3 = out[3]
    assert f3.images == {"cam_a": ("cam_a", trig(3, cam_period))} and f3.missing == ("cam_b",)
    assert f3.stamp_ns == trig(3, cam_period)
    assert closed_by == ("cam_a", trig(4, cam_period))  # not before: cam_b's image could still have come
    assert f3.sweeps == {"lidar_a": ("lidar_a", T0 + 1500 * MS), "lidar_b": ("lidar_b", T0 + 1450 * MS)}
    assert out[2][0] == ("lidar_a", T0 + 1100 * MS) and out[4][1].missing == ()


def test_an_undecodable_image_leaves_the_frame_without_it_but_not_missing():
    sync = make_sync()
    events = rig_events(4)
    for sensor, stamp, payload in events:
        index = sync.frame_of(sensor, stamp) if sensor.startswith("cam") else None
        sync.push(sensor, stamp, None if (sensor, index) == ("cam_b", 2) else payload)  # decode failed
    sync.finish()
    frames = list(sync.drain())
    assert [f.index for f in frames] == [0, 1, 2, 3]
    assert frames[2].images == {"cam_a": ("cam_a", trig(2))} and frames[2].missing == ()
    assert frames[2].stamp_ns == trig(2) + 1500  # the placeholder's stamp still counts


def test_a_late_image_joins_its_frame_while_that_frame_is_pending():
    sync = make_sync()
    late = {("cam_b", 2): T0 + 360 * MS}  # after trigger 3's cam_a (350 ms), before frame 2 can close (402 ms)
    events = rig_events(6, late=late)
    order = [(s, t) for s, t, _ in events]
    assert order.index(("cam_a", trig(3))) < order.index(("cam_b", trig(2) + SKEW))
    out = feed(sync, events)
    assert [f.index for _, f in out] == list(range(6))
    assert out[2][1].images == {"cam_a": ("cam_a", trig(2)), "cam_b": ("cam_b", trig(2) + SKEW)}
    assert out[2][1].stamp_ns == trig(2) + 1500 and out[2][0] == ("lidar_a", T0 + 3 * P)


def test_an_image_arriving_after_its_frame_closed_opens_a_frame_of_its_own():
    sync = make_sync()
    events = rig_events(6, late={("cam_b", 2): T0 + 410 * MS})  # frame 2 closed at 402 ms
    out = feed(sync, events)
    assert [f.index for _, f in out] == list(range(7))
    f2, f3, f4, f5 = (f for _, f in out[2:6])
    assert f2.missing == ("cam_b",) and f2.stamp_ns == trig(2) and out[2][0] == ("lidar_a", T0 + 3 * P)
    assert f3.stamp_ns == trig(3) + 1500 and f3.missing == ()
    assert f4.images == {"cam_b": ("cam_b", trig(2) + SKEW)} and f4.missing == ("cam_a",)
    assert f4.stamp_ns == trig(2) + SKEW and f4.sweeps["lidar_a"] == ("lidar_a", T0 + 2 * P)
    assert f5.stamp_ns == trig(4) + 1500 and f5.missing == ()


def test_a_silent_lidar_holds_frames_back_only_for_the_timeout():
    sync = make_sync()
    out = feed(sync, rig_events(40, lidar_b_until=T0 + 500 * MS))  # lidar_b's last sweep starts at 450 ms
    assert [f.index for _, f in out] == list(range(40))
    assert out[4][0] == ("lidar_a", T0 + 5 * P)  # its last sweep starts after trigger 4 (430 ms)
    assert out[5][1].sweeps["lidar_b"] == ("lidar_b", T0 + 450 * MS) and out[5][1].nearest == ()  # still spans
    for k in range(5, 19):
        # t_end = trigger + 3001 ns; trigger k + 20's cam_b is exactly t_end + 2 s (not past it), k + 21's cam_a is
        assert out[k][0] == ("cam_a", trig(k + 21)), k
    for k in range(6, 40):
        f = out[k][1]
        assert f.sweeps == {"lidar_a": ("lidar_a", T0 + k * P), "lidar_b": ("lidar_b", T0 + 450 * MS)}, k
        assert f.nearest == ("lidar_b",)
    assert all(closed_by == "end" for closed_by, _ in out[19:])


def test_window_membership_at_the_exact_boundaries_in_integer_ns():
    sync = make_sync(window_ns=50 * MS)
    t = T0 + 1_000 * MS
    for sensor, stamp in (
        ("lidar_a", t - 100 * MS),
        ("lidar_b", t - 100 * MS - 1),
        ("lidar_a", t),
        ("lidar_b", t - 1),
        ("cam_a", t),
        ("cam_b", t),
        ("lidar_a", t + P),
        ("lidar_b", t + 50 * MS),
    ):  # lidar_b's newest starts at t_end = t + w: not after it
        sync.push(sensor, stamp, (sensor, stamp))
        assert list(sync.drain()) == []
    sync.push("lidar_b", t + 50 * MS + 1, ("lidar_b", t + 50 * MS + 1))
    (f,) = sync.drain()
    assert f.index == 0 and f.stamp_ns == t
    # mid-times: lidar_a t - w (in), t + w (out); lidar_b t - w - 1 (out), t + w - 1 (in)
    assert f.window == (("lidar_a", t - 100 * MS), ("lidar_b", t - 1))
    assert f.sweeps == {"lidar_a": ("lidar_a", t), "lidar_b": ("lidar_b", t - 1)}  # [s, s + P) holds t


def test_start_stop_step_selects_frames_and_finishes_at_stop():
    sync = make_sync(start=1, stop=8, step=3)
    assert [i for i in range(12) if sync.wants(i)] == [1, 4, 7]
    events = rig_events(12)
    out = feed(sync, events)
    assert [f.index for _, f in out] == [1, 4, 7] and sync.finished
    assert [f.stamp_ns for _, f in out] == [trig(1) + 1500, trig(4) + 1500, trig(7) + 1500]
    assert all(set(f.images) == {"cam_a", "cam_b"} for _, f in out)  # wanted frames got their payloads
    assert out[-1][0] == ("lidar_a", T0 + 8 * P)  # frame 7 closes: the stream stops there
    assert [(s, t) for s, t, _ in events].index(out[-1][0]) < len(events) - 10


def test_unwanted_frames_keep_only_placeholders():
    sync = make_sync(step=2)
    for sensor, stamp, payload in rig_events(4):
        sync.push(sensor, stamp, payload if not sensor.startswith("cam") else None)  # nothing decoded
    sync.finish()
    frames = list(sync.drain())
    assert [f.index for f in frames] == [0, 2]
    assert all(f.images == {} and f.missing == () for f in frames)


def test_pruning_keeps_what_a_pending_frame_needs():
    sync = make_sync(window_ns=250 * MS)
    t = T0 + 1_030 * MS
    sync.push("cam_a", t, "a")
    sync.push("cam_b", t, "b")
    for j in range(31):  # lidar_a runs 2 s ahead while lidar_b's data is held up
        sync.push("lidar_a", T0 + j * P, ("lidar_a", T0 + j * P))
        assert list(sync.drain()) == []
    # cut = t - w - 2P = 580 ms: a sweep is dropped once it ends before that
    assert sync.sweep_stamps("lidar_a") == [T0 + j * P for j in range(5, 31)]
    for stamp in (900 * MS, 1_000 * MS, 1_100 * MS, 1_300 * MS):
        sync.push("lidar_b", T0 + stamp, ("lidar_b", T0 + stamp))
    (f,) = sync.drain()
    assert f.sweeps == {"lidar_a": ("lidar_a", T0 + 10 * P), "lidar_b": ("lidar_b", T0 + 1_000 * MS)}
    assert f.window == tuple(("lidar_a", T0 + j * P) for j in range(8, 13)) + tuple(
        ("lidar_b", T0 + s * MS) for s in (900, 1_000, 1_100)
    )
    assert sync.sweep_stamps("lidar_b") == [T0 + s * MS for s in (900, 1_000, 1_100, 1_300)]


def test_the_end_closes_frames_without_lidar_data():
    sync = make_sync()
    sync.push("cam_a", T0, "a")
    assert list(sync.drain()) == []
    sync.finish()
    (f,) = sync.drain()
    assert f.index == 0 and f.images == {"cam_a": "a"} and f.missing == ("cam_b",) and f.sweeps == {}


def test_bad_arguments_and_unknown_sensors_are_refused():
    with pytest.raises(ValueError, match="step >= 1"):
        make_sync(step=0)
    with pytest.raises(ValueError, match="start >= 0"):
        make_sync(start=-1)
    with pytest.raises(ValueError, match="unknown sensor 'gnss'"):
        make_sync().push("gnss", T0)


def test_covering_sweep_is_the_last_spanning_one_else_the_nearest_by_mid_time():
    sync = make_sync(lidar_periods_ns={"lidar_a": P, "lidar_b": P + 1, "lidar_c": P})
    t = T0 + 1_000 * MS
    for sensor, stamp in (
        ("lidar_a", t - 60 * MS),
        ("lidar_a", t - 10 * MS),  # both span t (a restart)
        ("lidar_b", t + 150 * MS),
        ("lidar_b", t - 250 * MS),  # out of order; mids t +- 200 ms
        ("lidar_c", t - P),
        ("lidar_c", t + 70 * MS),  # ends at t; mid t + 120 ms
        ("cam_a", t),
        ("cam_b", t),
        ("lidar_a", t + 20 * MS),
    ):
        sync.push(sensor, stamp, (sensor, stamp))
    sync.finish()
    (f,) = sync.drain()
    # lidar_b's period is odd and mid = stamp + period // 2: both exactly 200 ms away; the sweeps are kept in
    # time order (the late one put first, and counted), the earlier wins;
    # lidar_c: [t - P, t) does not hold t, and its mid (t - 50 ms) is nearer than t + 120 ms
    assert f.sweeps == {
        "lidar_a": ("lidar_a", t - 10 * MS),
        "lidar_b": ("lidar_b", t - 250 * MS),
        "lidar_c": ("lidar_c", t - P),
    }
    assert [(e["sensor"], e["kind"]) for e in sync.events] == [("lidar_b", "sweep reordered")]
    assert "400.0 ms before the previous one" in sync.events[0]["reason"]
    assert f.nearest == ("lidar_b", "lidar_c")


def test_images_group_when_less_than_the_tolerance_apart():
    for gap, expected in ((20 * MS - 1, [((), 20 * MS // 2 - 1)]), (20 * MS, [(("cam_b",), 0), (("cam_a",), 20 * MS)])):
        sync = make_sync()
        assert (sync.push("cam_a", T0, "a"), sync.frame_of("cam_b", T0 + gap)) == (0, len(expected) - 1)
        sync.push("cam_b", T0 + gap, "b")
        sync.finish()
        assert [(f.missing, f.stamp_ns - T0) for f in sync.drain()] == expected


def test_without_cameras_the_first_lidar_clocks_the_frames():
    """A rig with no camera: every sweep of the first lidar triggers a frame at its mid-time,
    with the covering sweeps of both lidars, the window around it and no images."""
    sync = make_sync(cameras=(), window_ns=P)
    events = [e for e in rig_events(6) if not e[0].startswith("cam")]
    out = []
    for sensor, stamp, payload in events:
        index = sync.push(sensor, stamp, payload)
        assert (index is None) == (sensor != "lidar_a")
        out += list(sync.drain())
    sync.finish()
    out += list(sync.drain())
    a_stamps = [s for n, s, _ in events if n == "lidar_a"]
    assert [f.stamp_ns for f in out] == [s + P // 2 for s in a_stamps]
    for f, s in zip(out, a_stamps):
        assert f.images == {} and f.missing == ()
        assert f.sweeps["lidar_a"] == ("lidar_a", s)  # the clock's own sweep spans its mid-time
        assert ("lidar_a", s) in f.window
