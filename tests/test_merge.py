"""The fleet's algorithms on synthetic lines: merging drives, stable ids, coverage, change detection."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from scipy.spatial import cKDTree

from curbkit.algorithms.changes import ChangeConfig, detect_changes, score_changes
from curbkit.algorithms.coverage import CoverageGrid, ground_cells, neighbourhood_steps, reduce_cells
from curbkit.algorithms.merge import DriveCurve, MergeConfig, assign_ids, group_curves, merge_curves
from curbkit.config import ConfigError
from curbkit.geometry.polyline import polyline_length, resample, trim_kinks
from curbkit.io.hdmap import CurbLine, HDMapError, write_curbs_geojson
from curbkit.stages.merge import DriveOutputs, _drive_curves

E0, N0 = 650000.0, 6564000.0


def line(x0, x1, y=0.0, step=0.5, wiggle=0.0, seed=0):
    x = np.arange(x0, x1 + 1e-9, step)
    rng = np.random.default_rng(seed)
    return np.column_stack([E0 + x, N0 + y + wiggle * rng.standard_normal(len(x)), np.zeros(len(x))])


def ring(cx, cy, a=3.0, b=1.0, n=40):
    t = np.linspace(0, 2 * np.pi, n + 1)
    return np.column_stack([E0 + cx + a * np.cos(t), N0 + cy + b * np.sin(t), np.zeros(n + 1)])


def lateral(merged_pts, y):
    return np.abs(merged_pts[:, 1] - (N0 + y))


def test_two_drives_seeing_one_curb_in_parts_give_one_whole_line():
    a = DriveCurve("d0", line(0, 30, 0.05), 20.0)
    b = DriveCurve("d1", line(20, 50, -0.05), 20.0)
    (m,) = merge_curves([a, b])
    assert m.support == 2 and m.drives == ("d0", "d1")
    assert polyline_length(m.points[:, :2]) == pytest.approx(50.0, abs=1.0)
    # where both saw it, the fused line lies between them (the two have equal evidence)
    mid = m.points[(m.points[:, 0] > E0 + 22) & (m.points[:, 0] < E0 + 28)]
    assert np.all(lateral(mid, 0.0) <= 0.051)


def test_one_wrong_drive_does_not_drag_the_fused_line():
    good = [DriveCurve(f"d{i}", line(0, 40, 0.02 * (i - 1), seed=i), 20.0) for i in range(3)]
    wrong = DriveCurve("d9", line(0, 40, 0.4), 20.0)
    (m,) = merge_curves(good + [wrong])
    assert m.support == 4
    assert np.median(lateral(m.points, 0.0)) <= 0.03


def test_drives_that_agree_are_averaged():
    # two drives 0.1 m either side of the curb, one with twice the evidence: the median alone would
    # be the heavier one's line; the mean of the two that agree is a third of the way across
    a = DriveCurve("d0", line(0, 30, 0.1), 20.0)
    b = DriveCurve("d1", line(0, 30, -0.1), 10.0)
    (m,) = merge_curves([a, b])
    mid = m.points[(m.points[:, 0] > E0 + 5) & (m.points[:, 0] < E0 + 25)]
    assert np.allclose(mid[:, 1] - N0, 0.1 / 3, atol=1e-6)


def test_where_a_drives_own_points_are_few_the_other_drive_decides():
    """Two drives along one curb; the stronger one's curve leaves the curb by 0.5 m for 6 m (a
    chord cut across a nose) where few of its own points lie (``vertex_points``).  Without the
    counts its larger evidence carries the fused line off with it; with them the other decides."""
    a_line = line(0, 30, 0.0)
    off = (a_line[:, 0] > E0 + 12) & (a_line[:, 0] < E0 + 18)
    a_line[off, 1] += 0.5
    counts = np.where(off, 1.0, 40.0)
    b = DriveCurve("d1", line(0, 30, 0.0, seed=1), 20.0, vertex_points=np.full(61, 30.0))
    mid = lambda m: m.points[(m.points[:, 0] > E0 + 13.5) & (m.points[:, 0] < E0 + 16.5)]  # noqa: E731
    (plain,) = merge_curves([DriveCurve("d0", a_line, 30.0), b])
    assert np.all(lateral(mid(plain), 0.0) > 0.45)
    (weighed,) = merge_curves([DriveCurve("d0", a_line, 30.0, vertex_points=counts), b])
    assert np.all(lateral(mid(weighed), 0.0) < 0.05)
    assert weighed.support == 2


@pytest.mark.parametrize("bad", [[1, 2, 3], ["3", "x"] + [1] * 9, [[1, 2], [3]] + [1] * 9, [True] + [1] * 10, 5])
def test_a_drive_curves_counts_that_do_not_fit_its_vertices_are_named(tmp_path, bad):
    path = tmp_path / "curbs_utm.geojson"
    write_curbs_geojson(path, [CurbLine("det_0000", line(0, 5), {"vertex_points": bad})], 32632)
    with pytest.raises(HDMapError, match=r"curbs_utm.geojson: feature 'det_0000': field 'vertex_points'.*11 vertices"):
        _drive_curves(DriveOutputs("d0", path, tmp_path / "coverage.npz"))


def test_a_second_pass_follows_a_corner_the_strongest_drive_cut():
    """The fused line starts from the strongest drive's curve; where it cuts a corner (0.6 m inside a
    3 m radius) the others' offsets measured along its normals pull it back only in part: moved a
    second time, along the fused line's own normals, it follows the corner."""
    t = np.linspace(np.pi, np.pi / 2, 40)
    corner = np.vstack(
        [
            np.column_stack([np.zeros(20), np.linspace(-10, 0, 20, endpoint=False)]),
            np.column_stack([3 + 3 * np.cos(t), 3 * np.sin(t)]),
            np.column_stack([np.linspace(3, 13, 20)[1:], np.full(19, 3.0)]),
        ]
    )
    cut = corner + ((corner[:, 0] < 3) & (corner[:, 1] > 0))[:, None] * 0.6 * np.array([1.0, -1.0]) / np.sqrt(2)
    utm = lambda xy: np.column_stack([xy[:, 0] + E0, xy[:, 1] + N0, np.zeros(len(xy))])  # noqa: E731
    curves = [DriveCurve("d0", utm(cut), 40.0)] + [DriveCurve(f"d{i}", utm(corner + 0.02 * i), 25.0) for i in (1, 2, 3)]

    def worst(passes):
        (m,) = merge_curves(curves, MergeConfig(passes=passes))
        return cKDTree(resample(utm(corner), 0.05)[:, :2]).query(m.points[:, :2])[0].max()

    assert worst(1) > 0.3
    assert worst(2) < 0.06


def test_parallel_curbs_and_one_drives_pieces_stay_apart():
    across = [DriveCurve("d0", line(0, 40, 0.0), 10.0), DriveCurve("d1", line(0, 40, 3.0), 10.0)]
    assert sorted(map(len, group_curves(across))) == [1, 1]
    pieces = [DriveCurve("d0", line(0, 20, 0.0), 10.0), DriveCurve("d0", line(19.8, 40, 0.0), 10.0)]
    assert len(group_curves(pieces)) == 2  # a drive's own split is kept


def test_a_curb_beside_the_fused_line_is_not_lost():
    # one drive's curve runs along the long curb, then crosses to a parallel one 3 m away: the
    # three are one group, and the fused line follows the long curb; the other stays in the map
    long = DriveCurve("d0", line(0, 40, 0.0), 10.0)
    beside = DriveCurve("d0", line(0, 20, 3.0), 10.0)
    xs = np.r_[np.arange(30, 22, -0.5), np.linspace(22, 20, 8), np.arange(20, 10, -0.5)]
    ys = np.r_[np.zeros(16), np.linspace(0, 3, 8), np.full(20, 3.0)]
    across = DriveCurve("d1", np.column_stack([E0 + xs, N0 + ys, np.zeros(len(xs))]), 10.0)
    assert len(group_curves([long, beside, across])) == 1
    merged = merge_curves([long, beside, across])
    near3 = [m for m in merged if np.median(lateral(m.points, 3.0)) < 0.1]
    assert near3 and max(np.ptp(m.points[:, 0]) for m in near3) >= 15.0
    assert any(np.median(lateral(m.points, 0.0)) < 0.1 and np.ptp(m.points[:, 0]) >= 38 for m in merged)


def test_kinks_at_a_curves_ends_go_and_a_corner_stays():
    straight = line(0, 20)
    kink = np.vstack([straight, straight[-1] + np.array([[0.5, 0.5, 0], [1.0, 1.0, 0], [1.5, 1.5, 0]])])
    assert np.allclose(trim_kinks(kink), straight)
    # a 3 m corner arc at the end, and a 45-degree turn 4 m from the end (beyond end_m): kept
    t = np.linspace(0, np.pi / 2, 20)
    corner = np.vstack([straight, straight[-1] + np.column_stack([3 * np.sin(t), 3 - 3 * np.cos(t), 0 * t])[1:]])
    assert len(trim_kinks(corner)) == len(corner)
    steps = np.arange(1, 9) * 0.5
    far = np.vstack([straight, straight[-1] + np.column_stack([steps, steps, 0 * steps])])
    assert len(trim_kinks(far)) == len(far)
    # in the merge: the kinked end of the stronger drive does not pull the fused line off
    a = DriveCurve("d0", kink, 50.0)
    b = DriveCurve("d1", line(0, 25), 10.0)
    (m,) = merge_curves([a, b])
    assert np.all(lateral(m.points, 0.0) < 0.05)


def test_a_published_curb_needs_clearer_evidence_to_go():
    # 4 drives looked, 1 saw it: a new curb is not admitted, a published one is kept
    curb = [DriveCurve("d0", line(0, 20), 10.0)]

    def looked(xy):
        return np.full(len(xy), 4)

    assert merge_curves(curb, looked=looked) == []
    (kept,) = merge_curves(curb, looked=looked, published=[line(0, 20, 0.1)])
    assert polyline_length(kept.points[:, :2]) == pytest.approx(20, abs=0.6)
    # ... and with a higher bar for published curbs, one drive of four is not enough for it either
    assert merge_curves(curb, MergeConfig(keep_published=0.3), looked=looked, published=[line(0, 20)]) == []


def test_islands_fuse_as_closed_rings():
    a = DriveCurve("d0", ring(10, 10), 30.0, closed=True)
    b = DriveCurve("d1", ring(10.1, 10), 10.0, closed=True)
    (m,) = merge_curves([a, b])
    assert m.closed and np.allclose(m.points[0], m.points[-1])
    to_a, to_b = (cKDTree(resample(c.points, 0.01)[:, :2]).query(m.points[:, :2])[0] for c in (a, b))
    ends = np.abs(m.points[:, 0] - E0 - 10.05) > 2.5  # where the two rings lie 0.1 m apart
    assert to_a.max() < 0.04 and np.all(to_a[ends] < to_b[ends])  # the stronger drive decides


def test_ids_survive_a_rerun_and_record_splits_and_merges():
    first = merge_curves([DriveCurve("d0", line(0, 30), 10.0), DriveCurve("d0", line(0, 30, 6.0), 10.0)])
    first, nxt = assign_ids(first, {}, 1)
    assert nxt == 3 and sorted(m.curb_id for m in first) == ["fc_000001", "fc_000002"]
    previous = {m.curb_id: m.points for m in first}
    # again, with one more drive that also sees a new curb: the old ids stay, the new one is new
    again = merge_curves(
        [
            DriveCurve("d0", line(0, 30), 10.0),
            DriveCurve("d0", line(0, 30, 6.0), 10.0),
            DriveCurve("d1", line(0, 30, 0.05), 10.0),
            DriveCurve("d1", line(0, 20, 20.0), 10.0),
        ]
    )
    again, nxt = assign_ids(again, previous, nxt)
    assert nxt == 4
    was = {round(float(np.median(m.points[:, 1] - N0))): m.curb_id for m in first}
    by_y = {round(float(np.median(m.points[:, 1] - N0))): m for m in again}
    assert by_y[0].curb_id == was[0] and by_y[6].curb_id == was[6]
    assert by_y[20].curb_id == "fc_000003" and by_y[20].parents == ()
    # two previous pieces of one curb seen whole: cut back at the gap's middle, both keep their ids
    pieces = {"fc_000010": line(0, 18), "fc_000011": line(22, 30)}
    whole = merge_curves([DriveCurve("d2", line(0, 30), 10.0)])
    kept, nxt = assign_ids(whole, pieces, 12)
    assert nxt == 12 and sorted(m.curb_id for m in kept) == sorted(pieces)
    by_id = {m.curb_id: m.points[:, 0] - E0 for m in kept}
    assert by_id["fc_000010"].min() == 0 and by_id["fc_000010"].max() == pytest.approx(20, abs=0.5)
    assert by_id["fc_000011"].min() == by_id["fc_000010"].max() and by_id["fc_000011"].max() == 30
    assert all(m.parents == () for m in kept)
    # ... or, without keep_pieces, fused: the larger keeps its id, both are parents
    (fused,), _ = assign_ids(whole, pieces, 12, MergeConfig(keep_pieces=False))
    assert fused.curb_id == "fc_000010" and set(fused.parents) == set(pieces)
    # a previous piece shorter than min_piece_m is absorbed
    for short in (line(29.6, 30), line(27.6, 28)):  # right beside the other, or a few metres on
        whole = merge_curves([DriveCurve("d2", line(0, 30), 10.0)])
        (one,), _ = assign_ids(whole, {"fc_000010": line(0, 25), "fc_000011": short}, 12)
        assert one.curb_id == "fc_000010" and set(one.parents) == {"fc_000010", "fc_000011"}
    # one previous curb seen as two pieces: the larger keeps the id, both record it as parent
    split = merge_curves([DriveCurve("d3", line(0, 18), 10.0), DriveCurve("d3", line(22, 30), 10.0)])
    split, _ = assign_ids(split, {"fc_000020": line(0, 30)}, 21)
    ids = {round(polyline_length(m.points[:, :2])): m for m in split}
    assert ids[18].curb_id == "fc_000020" and ids[8].curb_id == "fc_000021"
    assert ids[8].parents == ("fc_000020",) and ids[18].parents == ("fc_000020",)


def test_coverage_counts_drives_per_cell_and_keeps_the_ground():
    pts = np.array([[E0 + 1.2, N0 + 1.2, 0.1], [E0 + 1.3, N0 + 1.3, 0.0], [E0 + 5, N0, 2.0], [E0 + 30, N0, 0.0]])
    cells, z = ground_cells(pts, np.array([E0, N0, 1.5]), 0.0, 0.5, 12.0)
    assert z == pytest.approx([0.05])  # the mean of the cell's two returns
    assert len(cells) == 1  # the two near returns share a cell; a wall and a far return are out
    grid = CoverageGrid.empty(0.5)
    grid.add(cells, np.array([0.02]))
    grid.add(cells, np.array([0.15]))
    q = np.array([[E0 + 1.2, N0 + 1.2], [E0 + 1.2 + 0.5, N0 + 1.2], [E0 + 9, N0 + 9]])
    assert grid.count_at(q).tolist() == [2, 2, 0]
    assert grid.count_at(q, reach=0).tolist() == [2, 0, 0]
    assert grid.step_share_at(q).tolist() == pytest.approx([0.5, 0.0, 0.0])  # one of the two saw a step


def test_coverage_of_many_drives_counted_in_batches_equals_one_by_one():
    rng = np.random.default_rng(3)
    drives = [(rng.integers(-40, 40, (300, 2)), rng.uniform(0, 0.2, 300)) for _ in range(9)]
    # the reference: per cell, the drives that hit it and those whose first return there stepped
    hits, steps_seen = Counter(), Counter()
    for cells, steps in drives:
        seen = {}
        for c, st in zip(map(tuple, cells.tolist()), steps):
            seen.setdefault(c, st)
        hits.update(seen.keys())
        steps_seen.update(c for c, st in seen.items() if st >= 0.09)
    one = CoverageGrid.empty(0.5)
    for cells, steps in drives:
        one.add(cells, steps)
    parts = [CoverageGrid.of_drives(drives[i : i + 4], 0.5) for i in range(0, 9, 4)]
    for g in (one, CoverageGrid.total(parts), CoverageGrid.of_drives(drives, 0.5)):
        got = dict(zip(map(tuple, g.cells().tolist()), zip(g.counts.tolist(), g.stepped.tolist())))
        assert got == {c: (hits[c], steps_seen[c]) for c in hits}
    with pytest.raises(ValueError, match="no coverage"):
        CoverageGrid.total([])
    utm = np.array([[1_300_000, 13_129_808], [-5, 3], [1_300_001, -13_129_808]])  # 0.5 m cells of UTM metres
    assert sorted(map(tuple, CoverageGrid.of_drives([(utm, None)], 0.5).cells().tolist())) == sorted(
        map(tuple, utm.tolist())
    )
    assert sorted(map(tuple, reduce_cells(utm, np.ones(3))[0].tolist())) == sorted(map(tuple, utm.tolist()))
    with pytest.raises(ValueError, match="cannot be combined"):
        one.combine(CoverageGrid.empty(1.0))


def test_a_step_is_seen_across_neighbouring_cells_of_one_sweep():
    z = np.array([0.00, 0.01, 0.14, 0.16, 0.0])  # road, road, the curb's top in the next cell, far road
    cells, mean = reduce_cells(np.array([[0, 0], [0, 0], [1, 0], [1, 0], [10, 0]]), z)
    assert mean.tolist() == pytest.approx([0.005, 0.15, 0.0])
    assert neighbourhood_steps(cells, mean).tolist() == pytest.approx([0.145, 0.145, 0.0])


def _coverage(lines_seen: list[np.ndarray], steps: list[np.ndarray] = ()) -> CoverageGrid:
    """A grid where one drive looked along ``lines_seen`` (flat) and saw a 0.12 m step along ``steps``."""
    grid = CoverageGrid.empty(0.5)
    cells = [np.floor(resample(x, 0.2)[:, :2] / 0.5).astype(np.int64) for x in (*lines_seen, *steps)]
    step = [np.full(len(c), 0.0 if i < len(lines_seen) else 0.12) for i, c in enumerate(cells)]
    cells, step = np.concatenate(cells), np.concatenate(step)
    keep = np.unique(cells, axis=0, return_index=True)[1]
    grid.add(cells[keep], step[keep])
    return grid


def _ground(area: list[np.ndarray], steps: list[np.ndarray]) -> CoverageGrid:
    """One drive's grid: it looked along every line of ``area`` and saw a 0.12 m step along ``steps``."""
    cells = [np.floor(resample(x, 0.2)[:, :2] / 0.5).astype(np.int64) for x in (*area, *steps)]
    step = np.concatenate([np.full(len(c), 0.0 if i < len(area) else 0.12) for i, c in enumerate(cells)])
    grid = CoverageGrid.empty(0.5)
    grid.add(*reduce_cells(np.concatenate(cells), step, how="max"))
    return grid


def test_a_stretch_on_flat_ground_off_the_curbs_line_is_cut():
    # a drive's curve runs along the roadside (y = 0), bridges across the lane to an island's edge
    # (y = 3) and runs on along it; the lidar saw the two steps and flat road between them
    xs = np.r_[np.arange(0, 12, 0.5), np.linspace(12, 14, 9), np.arange(14.5, 30.01, 0.5)]
    ys = np.r_[np.zeros(24), np.linspace(0, 3, 9), np.full(32, 3.0)]
    bridge = DriveCurve("d0", np.column_stack([E0 + xs, N0 + ys, 0 * xs]), 10.0)
    grid = _ground([line(0, 30, y) for y in np.arange(-1, 4.01, 0.25)], [line(0, 30, 0.0), line(14, 30, 3.0)])
    (whole,) = merge_curves([bridge], looked=grid.count_at)
    assert np.any(np.abs(whole.points[:, 1] - N0 - 1.5) < 0.5)
    merged = merge_curves([bridge], looked=grid.count_at, flat=grid.flat_at)
    pts = np.concatenate([m.points for m in merged])
    assert len(merged) == 2 and not np.any(np.abs(pts[:, 1] - N0 - 1.5) < 0.7)
    assert sum(polyline_length(m.points[:, :2]) for m in merged) >= 26.5
    # two drives that confirm it: a curb the lidar missed, kept; and flat_support = 0 never cuts
    both = [bridge, DriveCurve("d1", bridge.points + [0, 0.05, 0], 10.0)]
    assert len(merge_curves(both, looked=grid.count_at, flat=grid.flat_at)) == 1
    assert len(merge_curves([bridge], MergeConfig(flat_support=0), looked=grid.count_at, flat=grid.flat_at)) == 1


def test_a_lowered_kerb_on_the_curbs_line_stays_and_a_flat_end_goes():
    # a straight curb the lidar saw as a step except over a driveway (x 12-16) and past its end (x > 20)
    grid = _ground([line(0, 24, y) for y in np.arange(-1, 1.01, 0.25)], [line(0, 11.5), line(16.5, 20)])
    curve = DriveCurve("d0", line(0, 24), 10.0)
    (m,) = merge_curves([curve], looked=grid.count_at, flat=grid.flat_at)
    assert m.points[0, 0] == pytest.approx(E0, abs=0.01)
    assert E0 + 20 <= m.points[-1, 0] <= E0 + 21.5  # the flat end cut, the driveway kept
    # a drive that measured the end lowered (its own curve there: a crossing's ramp) keeps it
    ramp = DriveCurve("d0", line(20.5, 24), 10.0, lowered=True)
    ends = [m.points[-1, 0] for m in merge_curves([curve, ramp], looked=grid.count_at, flat=grid.flat_at)]
    assert max(ends) >= E0 + 23.5


def test_an_island_ring_on_flat_ground_goes_only_when_most_of_it_is_flat():
    island = DriveCurve("d0", ring(10, 10), 30.0, closed=True)
    outline = [line(6, 14, y) for y in np.arange(8.5, 11.51, 0.25)]
    stepped = _ground(outline, [ring(10, 10)])
    assert len(merge_curves([island], looked=stepped.count_at, flat=stepped.flat_at)) == 1
    flat = _ground(outline, [ring(10, 10)[ring(10, 10)[:, 0] < E0 + 8]])  # a step seen on its west tip only
    assert merge_curves([island], looked=flat.count_at, flat=flat.flat_at) == []
    part = _ground(outline, [ring(10, 10)[ring(10, 10)[:, 0] < E0 + 11]])  # ... on more than half of it
    assert len(merge_curves([island], looked=part.count_at, flat=part.flat_at)) == 1


def _old(lines: dict) -> list[CurbLine]:
    return [CurbLine(k, v, {"lowered": k == "driveway"}) for k, v in lines.items()]


def test_changes_moved_removed_added_and_unobserved():
    old = {
        "same": line(0, 40, 0.0),
        "moved": line(0, 40, 10.0),
        "gone": ring(20, 20),
        "behind_a_car": line(0, 40, 30.0),
        "island": ring(20, -10),
        "missed": line(0, 40, -20.0),
        "driveway": line(0, 10, -30.0),
    }
    new = merge_curves(
        [
            DriveCurve("d0", line(0, 40, 0.03, wiggle=0.03), 20.0),
            DriveCurve("d0", line(0, 40, 10.8, wiggle=0.03), 20.0),
            DriveCurve("d0", line(0, 30, 50.0), 20.0),  # added
            DriveCurve("d0", ring(20.6, -9.7), 20.0, closed=True),  # the island moved whole
        ]
    )
    new, _ = assign_ids(new, {}, 1)
    flat = [old["same"], old["moved"], old["gone"], old["island"], line(0, 30, 50.0), old["driveway"]]
    looked = _coverage(flat, steps=[old["missed"]])
    found = {c.old_id or c.curb_id: c for c in detect_changes(_old(old), new, looked)}
    assert found["moved"].change == "moved" and found["moved"].offset_m == pytest.approx(0.8, abs=0.05)
    assert found["island"].change == "moved" and found["island"].offset_m == pytest.approx(np.hypot(0.6, 0.3), abs=0.1)
    assert found["gone"].change == "removed"
    assert "same" not in found and "behind_a_car" not in found  # unchanged; not looked at
    assert "missed" not in found  # no curve there, but the lidar saw a step: not removed
    assert "driveway" not in found  # a lowered curb is no step: its absence says nothing
    added = [c for c in found.values() if c.change == "added"]
    assert len(added) == 1 and np.median(added[0].points[:, 1] - N0) == pytest.approx(50.0, abs=0.1)
    truth = [
        CurbLine("t0", old["moved"], {"change": "moved", "curb_id": "moved", "offset_m": 0.8, "observable": True}),
        CurbLine("t1", old["gone"], {"change": "removed", "curb_id": "gone", "observable": True}),
        CurbLine("t2", line(0, 30, 50.0), {"change": "added", "curb_id": "new", "observable": True}),
        CurbLine("t3", old["behind_a_car"], {"change": "removed", "curb_id": "x", "observable": False}),
    ]
    score = score_changes([CurbLine(k, c.points, c.properties()) for k, c in found.items()], truth)
    assert score["recall"] == 1.0 and score["precision"] == pytest.approx(3 / 4)  # the island is not in the truth
    assert score["true_unobservable"] == 1 and score["offset_error_m"] < 0.05
    # a report of a third of an added curb is correct but does not find it; a move 0.3 m off the
    # true offset is neither
    reports = [
        CurbLine("a", line(0, 10, 50.0), {"change": "added", "curb_id": "fc_1"}),
        CurbLine("m", old["moved"], {"change": "moved", "old_id": "moved", "offset_m": 1.1}),
    ]
    score = score_changes(reports, truth[:3])
    assert score["precision"] == 0.5 and score["recall"] == 0.0 and score["true_positives"] == 1
    assert score["offset_error_m"] == pytest.approx(0.3)  # the move named, off by 0.3 m


def test_a_driveway_cut_since_the_old_map_is_an_added_change():
    """A stretch most of its drives measured lowered, on an old full roadside curb, is a new
    driveway; so is a removed stretch of kerb whose kerb line goes on at both ends; a lowered piece
    on an island, one on an old driveway and one shorter than ``driveway_min_m`` are not; nor is
    a merged curb beyond the end of an old one it does not run beside (not a move)."""
    old = {
        "kerb": line(0, 40, 0.0),
        "island": ring(20, -10),
        "driveway": line(0, 10, -30.0),
        "left": line(0, 20, 20.0),
        "cut": line(20, 24, 20.0),
        "right": line(24, 60, 20.0),
        "short": line(0, 20, 40.0),
    }
    old_lines = [CurbLine(k, v, {"lowered": k == "driveway"}) for k, v in old.items()]
    curves = [
        DriveCurve("d0", line(0, 15, 0.02), 20.0),
        DriveCurve("d0", line(15.5, 19.5, 0.02), 20.0, lowered=True),  # a new driveway, seen by two drives
        DriveCurve("d1", line(15.5, 19.5, -0.02), 20.0, lowered=True),
        DriveCurve("d0", line(20, 40, 0.02), 20.0),
        DriveCurve("d1", ring(20, -10)[4:14], 20.0, lowered=True),  # an island's side seen lowered: no driveway
        DriveCurve("d0", line(2, 8, -30.02), 20.0, lowered=True),  # the old driveway
        # "left", "cut" and "right" mapped by no camera; the lidar saw their steps, and flat ground at "cut"
        DriveCurve("d0", line(0, 9, 40.02), 20.0),
        DriveCurve("d0", line(9.5, 11, 40.02), 20.0, lowered=True),  # 1.5 m: too short
        DriveCurve("d0", line(20.5, 26, 40.02), 20.0),  # beyond the end of "short", in line with it
    ]
    merged, _ = assign_ids(merge_curves(curves), {}, 1)
    looked = _coverage([line(20, 24, 20.0)], steps=[v for k, v in old.items() if k != "cut"])
    found = detect_changes(old_lines, merged, looked)
    ways = [c for c in found if c.what == "driveway"]
    assert sorted(c.old_id for c in ways) == ["cut", "kerb"] and all(c.change == "added" for c in ways)
    new = next(c for c in ways if c.old_id == "kerb")
    assert new.support == 2 and 15.0 <= new.points[:, 0].min() - E0 and new.points[:, 0].max() - E0 <= 20.0
    assert not [c for c in found if c.what != "driveway"]  # nothing moved, removed or added besides


def test_noise_on_both_sides_is_not_a_move():
    old = {"a": line(0, 40, 0.0)}
    zigzag = line(0, 40, 0.0)
    zigzag[:, 1] += np.where(np.arange(len(zigzag)) % 10 < 5, 0.35, -0.35)
    new = merge_curves([DriveCurve("d0", zigzag, 10.0)])
    new, _ = assign_ids(new, {}, 1)
    assert detect_changes(_old(old), new, _coverage([old["a"]])) == []


def test_bad_merge_and_change_settings_are_named():
    with pytest.raises(ConfigError, match="id_overlap"):
        MergeConfig(id_overlap=1.5)
    with pytest.raises(ConfigError, match="removed_share"):
        ChangeConfig(removed_share=0.0)


def test_a_new_island_found_in_two_pieces_is_one_change():
    old = [CurbLine("far", line(0, 40, 0.0), {})]
    arc = ring(20, 30)
    new = merge_curves([DriveCurve("d0", arc[:18], 20.0), DriveCurve("d1", arc[22:], 20.0)])
    new, _ = assign_ids(new, {}, 1)
    assert len(new) == 2  # the two arcs do not overlap: two merged curbs
    (added,) = detect_changes(old, new, _coverage([arc]))  # the old curb not looked at: no claim
    assert added.change == "added" and set(added.curb_id.split(",")) == {"fc_000001", "fc_000002"}
    # its line runs along both pieces (not the longer one alone): the whole island is where it says
    near = cKDTree(added.points[:, :2]).query(np.vstack([m.points for m in new])[:, :2])[0]
    assert near.max() < 0.05


def test_pieces_of_a_structure_chain_at_both_ends():
    from curbkit.algorithms.changes import _chained

    def seg(a, b):
        x = np.linspace(a, b, 11)
        return np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])

    chain = _chained([seg(0, 10), seg(12, 40), seg(50, 42)])  # the longest in the middle, one reversed
    assert (np.diff(chain[:, 0]) > 0).all() and chain[0, 0] == 0 and chain[-1, 0] == 50  # one pass, no jump back
