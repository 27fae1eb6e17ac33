"""The procedural world: layout properties the later stages rely on."""

import numpy as np
import pytest
import shapely

from curbkit.sim.config import PRESETS, load_drive_config
from curbkit.sim.world import CURB_BATTER, build_world, plan_route


@pytest.fixture(scope="module")
def ci_world():
    return build_world(PRESETS["ci"].route, np.random.default_rng(0))


def test_ci_route_has_island_curve_and_both_sides(ci_world):
    w = ci_world
    p = w.plan
    driven = p.drive_end - p.drive_start
    assert driven <= 150.0
    assert len(p.intersections) >= 1
    islands = [c for c in w.curbs if c.kind == "island"]
    assert islands and all(c.closed for c in islands)
    radii = 1 / np.abs(p.curvature[np.abs(p.curvature) > 1e-6])
    assert radii.size and 15.0 <= radii.min() and radii.max() <= 100.0
    assert w.parked_cars >= 3
    # curbs on both sides of the ego lane along the whole drive
    road = w.road
    m = (p.s > p.drive_start) & (p.s < p.drive_end)
    for ix in p.intersections:  # side streets open the curb line there
        m &= np.abs(p.s - ix["s"]) > ix["half_width"] + 8.0 + 4.0
    for sign, half in ((1, p.half_left), (-1, p.half_right)):
        probe = p.xy[m][::20] + sign * p.normal[m][::20] * (half[m][::20] + 0.3)[:, None]
        assert not np.any(shapely.contains_xy(road, probe[:, 0], probe[:, 1])), "just beyond the road edge is off-road"


def test_default_route_is_about_1500_m_with_two_islanded_intersections():
    w = build_world(PRESETS["default"].route, np.random.default_rng(0))
    p = w.plan
    assert 1400 <= p.drive_end - p.drive_start <= 1700
    assert len(p.intersections) >= 2
    assert sum(c.kind == "island" for c in w.curbs) >= 2
    assert (p.lanes > 1.5).any(), "a multi-lane section"
    heights = np.array([c.height for c in w.curbs if not c.lowered])
    assert heights.min() >= 0.09 and heights.max() <= 0.19
    assert any(c.lowered for c in w.curbs), "driveways and crossings lower the curb"


def test_hd_map_curbs_are_sampled_every_half_metre(ci_world):
    for c in ci_world.curbs:
        step = np.linalg.norm(np.diff(c.points[:, :2], axis=0), axis=1)
        assert np.all(step <= 0.5 + 1e-6) and np.median(step) > 0.49, c.id
        assert len({c.id for c in ci_world.curbs}) == len(ci_world.curbs)


def test_curb_top_edge_stands_above_the_road(ci_world):
    w = ci_world
    for c in w.curbs:
        z_road = w.terrain.height(c.points[:, :2])
        rise = c.points[:, 2] - z_road
        lo = 0.015 if c.lowered else 0.08
        assert np.median(rise) > lo, c.id
    assert CURB_BATTER < 0.05


def test_layout_is_deterministic_per_seed():
    cfg = load_drive_config("ci").route
    a = plan_route(cfg, np.random.default_rng(7))
    b = plan_route(cfg, np.random.default_rng(7))
    c = plan_route(cfg, np.random.default_rng(8))
    np.testing.assert_array_equal(a.xy, b.xy)
    assert a.xy.shape != c.xy.shape or not np.allclose(a.xy, c.xy)
