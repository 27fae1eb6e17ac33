"""The procedural urban world: route plan, road layout in 2D, curbs, and the triangle mesh.

Everything here is in a local metric frame ``L`` (x east, y north, z up) whose origin is
the drive's UTM origin; ``T_utm_local`` is a pure translation (see ``data/README.md``).
The layout is built with shapely: the carriageway is the union of the route (variable
width, widening around splitter islands) and the side streets, closed morphologically so
that intersection corners become curb arcs of ``corner_radius_m``, minus the islands.
Every ring of that polygon is a curb; its road-side top edge is the HD-map ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy.ndimage import maximum_filter1d, uniform_filter1d
from scipy.spatial import cKDTree
from shapely.geometry import LineString, Polygon
from shapely.geometry.polygon import orient

from curbkit.classes import CLASS_ID
from curbkit.geometry.arrays import true_runs
from curbkit.geometry.polyline import resample
from curbkit.sim.config import RouteConfig
from curbkit.sim.style import sun_vector

__all__ = ["Terrain", "RoutePlan", "CurbSegment", "World", "plan_route", "build_world"]

DS = 0.25  # centreline sampling (m)
CURB_WIDTH = 0.15  # curbstone top width (m)
CURB_BATTER = 0.02  # the top edge sits this far behind the base (m)
GROUND_LEVEL = 0.12  # terrain beyond the sidewalk, above the road (m)


# ----------------------------------------------------------------------------- terrain
@dataclass(frozen=True)
class Terrain:
    """Smooth hills: z = sum of two tilted sinusoids (grades of a few percent)."""

    amplitude: float
    k: np.ndarray  # (2, 2) wave vectors (rad/m)
    phase: np.ndarray  # (2,)

    @classmethod
    def random(cls, amplitude: float, rng: np.random.Generator) -> Terrain:
        ang = rng.uniform(0, np.pi, 2)
        lam = rng.uniform(350.0, 600.0, 2)
        k = (2 * np.pi / lam)[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
        return cls(amplitude, k, rng.uniform(0, 2 * np.pi, 2))

    def height(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)
        arg = xy @ self.k.T + self.phase
        return self.amplitude * 0.5 * np.sin(arg).sum(-1)

    def gradient(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)
        arg = xy @ self.k.T + self.phase
        return self.amplitude * 0.5 * (np.cos(arg) @ self.k)


# ----------------------------------------------------------------------------- route plan
@dataclass
class RoutePlan:
    """The route centreline sampled every ``DS`` metres with its cross-section profiles."""

    xy: np.ndarray  # (N, 2)
    s: np.ndarray  # (N,)
    heading: np.ndarray  # (N,)
    curvature: np.ndarray  # (N,)
    lanes: np.ndarray  # (N,) lanes per direction (smoothed, float)
    park_left: np.ndarray  # (N,) parking-lane width on the left (m, smoothed)
    park_right: np.ndarray  # (N,)
    island: np.ndarray  # (N,) half width of a splitter island on the centreline (m): its shape
    island_offset: np.ndarray  # (N,) how far the lanes are pushed out around islands (tapered, >= island)
    lane_width: float
    drive_start: float  # arc length where the bus starts / stops
    drive_end: float
    intersections: list[dict] = field(default_factory=list)  # s, angle, arms, half_width
    islands: list[tuple[float, float]] = field(default_factory=list)  # (s_start, s_end)
    crosswalks: list[float] = field(default_factory=list)  # s of each zebra crossing
    parking_zones: list[tuple[float, float, int]] = field(default_factory=list)  # (s0, s1, side +1 left/-1 right)

    @property
    def normal(self) -> np.ndarray:
        return np.stack([-np.sin(self.heading), np.cos(self.heading)], 1)

    @property
    def half_left(self) -> np.ndarray:
        return self.island_offset + self.lanes * self.lane_width + self.park_left

    @property
    def half_right(self) -> np.ndarray:
        return self.island_offset + self.lanes * self.lane_width + self.park_right

    @property
    def ego_offset(self) -> np.ndarray:
        """Lateral offset (left positive) of the bus's path: the rightmost driving lane."""
        return -(self.island_offset + (self.lanes - 0.5) * self.lane_width)

    def offset_line(self, offset: np.ndarray | float) -> np.ndarray:
        return self.xy + self.normal * np.broadcast_to(offset, self.s.shape)[:, None]

    @property
    def drive_length(self) -> float:
        return float(self.drive_end - self.drive_start)

    def ego_path(self, start_m: float = 0.0, length_m: float = 0.0, reverse: bool = False) -> np.ndarray:
        """The bus's lane centre from ``start_m`` (after the lead-in) for ``length_m`` (0: to the
        end), in driving order: the rightmost lane of the route's direction, or of the other one
        when ``reverse``.  Raises ``ValueError`` for a stretch that is not on the route."""
        s0 = self.drive_start + start_m
        s1 = self.drive_end if length_m <= 0 else min(self.drive_end, s0 + length_m)
        if s1 - s0 < 10.0:
            raise ValueError(
                f"a pass from {start_m:.1f} m for {length_m:.1f} m is not on the route "
                f"({self.drive_length:.1f} m long): expected at least 10 m of it"
            )
        m = (self.s >= s0) & (self.s <= s1)
        offset = -self.ego_offset if reverse else self.ego_offset
        path = self.offset_line(offset)[m]
        return path[::-1] if reverse else path

    def index(self, s: float) -> int:
        return int(np.clip(np.searchsorted(self.s, s), 0, len(self.s) - 1))


def _turtle(pieces: list[tuple[float, float]], heading0: float) -> tuple[np.ndarray, ...]:
    """Integrate (length, curvature) pieces into a dense centreline."""
    kappa = np.concatenate([np.full(max(1, int(round(L / DS))), k) for L, k in pieces])
    heading = heading0 + np.concatenate([[0.0], np.cumsum(kappa[:-1] * DS)])
    step = DS * np.stack([np.cos(heading + kappa * DS / 2), np.sin(heading + kappa * DS / 2)], 1)
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(step, 0)])[:-1]
    s = np.arange(len(kappa)) * DS
    return xy, s, heading, kappa


def _smooth(profile: np.ndarray, taper_m: float) -> np.ndarray:
    n = max(1, int(taper_m / DS))
    return uniform_filter1d(uniform_filter1d(profile, n, mode="nearest"), n, mode="nearest")


def _bump(s: np.ndarray, s0: float, s1: float, height: float, ramp: float) -> np.ndarray:
    """Smooth plateau of ``height`` on [s0, s1] with cosine ramps of length ``ramp``."""
    up = np.clip((s - s0) / ramp, 0, 1)
    down = np.clip((s1 - s) / ramp, 0, 1)
    return height * (0.5 - 0.5 * np.cos(np.pi * np.minimum(up, down)))


def plan_route(cfg: RouteConfig, rng: np.random.Generator, max_tries: int = 300) -> RoutePlan:
    """Draw a random route (straights, curves, intersections with islands) that does not cross itself."""
    for _ in range(max_tries):
        plan = _draw_route(cfg, rng)
        if plan is not None:
            return plan
    raise RuntimeError(f"could not draw a route of {cfg.length_m} m without self-intersection in {max_tries} tries")


def _draw_route(cfg: RouteConfig, rng: np.random.Generator) -> RoutePlan | None:
    lw = cfg.lane_width_m
    pieces: list[tuple[float, float]] = [(cfg.lead_in_m, 0.0)]
    straights: list[tuple[float, float, int, int]] = []  # (s0, s1, lanes, parking flags)
    s = cfg.lead_in_m
    total = 0.0
    net_heading = 0.0
    while total < cfg.length_m:
        L = rng.uniform(*cfg.straight_length_m)
        L = min(L, max(30.0, cfg.length_m - total))
        lanes = 2 if rng.random() < cfg.multilane_fraction else 1
        park = int(rng.random() < cfg.parking_fraction)
        if park and lanes == 2 and rng.random() < 0.5:
            park = 3  # both sides
        straights.append((s, s + L, lanes, park))
        pieces.append((L, 0.0))
        s += L
        total += L
        if total >= cfg.length_m:
            break
        R = rng.uniform(*cfg.curve_radius_m)
        ang = np.radians(rng.uniform(40.0, 95.0))
        sign = -np.sign(net_heading) if abs(net_heading) > np.radians(100) else rng.choice([-1.0, 1.0])
        ang = min(ang, (cfg.length_m - total) / R + np.radians(20)) if total + R * ang > cfg.length_m else ang
        pieces.append((R * ang, sign / R))
        net_heading += sign * ang
        s += R * ang
        total += R * ang
    pieces.append((cfg.lead_in_m, 0.0))
    xy, s_arr, heading, kappa = _turtle(pieces, heading0=rng.uniform(-np.pi, np.pi))
    n = len(s_arr)

    lanes = np.ones(n)
    park_l = np.zeros(n)
    park_r = np.zeros(n)
    island = np.zeros(n)
    # intersections on the longest straights, away from their ends
    order = sorted(range(len(straights)), key=lambda i: -(straights[i][1] - straights[i][0]))
    chosen = sorted(order[: cfg.n_intersections])
    intersections, islands, crosswalks, parking = [], [], [], []
    ends_straight = pieces[-2][1] == 0.0
    for i, (s0, s1, nl, park) in enumerate(straights):
        m = (s_arr >= s0) & (s_arr < s1)
        lanes[m] = nl
        # parking (and lanes) run on into the lead-in and, after a final straight, the lead-out
        m_park = (s_arr >= (0.0 if i == 0 else s0)) & (
            s_arr < (np.inf if ends_straight and i == len(straights) - 1 else s1)
        )
        if i in chosen:
            sx = s0 + 0.62 * (s1 - s0)
            half_side = lw  # side streets: one lane each way
            angle = np.radians(rng.uniform(75, 105))
            arms = [(1, -1), (1,), (-1,)][rng.choice(3, p=[0.6, 0.2, 0.2])]
            intersections.append(
                {"s": sx, "angle": angle, "arms": tuple(int(a) for a in arms), "half_width": half_side}
            )
            clear = half_side / max(np.sin(angle), 0.5) + cfg.corner_radius_m
            # zebra crossings just outside the corner arcs, splitter islands behind them
            for direction in (-1.0, 1.0):
                cw = sx + direction * (clear + 2.5)
                crosswalks.append(cw)
                a, b = sorted((cw + direction * 3.0, cw + direction * 23.0))
                others = [ix["s"] for ix in intersections[:-1]]
                if a > 10.0 and b < s_arr[-1] - 10.0 and all(abs(o - (a + b) / 2) > 45.0 for o in others):
                    islands.append((a, b))
                    island += _bump(s_arr, a, b, 1.0 + 0.4 * rng.random(), 6.0)
        if park:
            # no parking near intersections and islands
            keep = m_park.copy()
            for ix in intersections:
                keep &= np.abs(s_arr - ix["s"]) > 20.0
            if keep.any():
                if park & 1:
                    park_r[keep] = 2.3
                if park & 2 or park == 3:
                    park_l[keep] = 2.3
                for run in true_runs(keep):
                    a, b = float(s_arr[run[0]]) + 8.0, float(s_arr[run[-1]]) - 8.0
                    for side, flag in ((-1, park & 1), (1, park & 2 or park == 3)):
                        if flag and b - a > 6.0:
                            parking.append((a, b, side))
    plan = RoutePlan(
        xy=xy,
        s=s_arr,
        heading=heading,
        curvature=kappa,
        lanes=_smooth(lanes, 20.0),
        park_left=_smooth(park_l, 8.0),
        park_right=_smooth(park_r, 8.0),
        island=island,
        island_offset=_smooth(maximum_filter1d(island, int(16.0 / DS)), 14.0),
        lane_width=lw,
        drive_start=cfg.lead_in_m - 5.0,
        drive_end=float(s_arr[-1]) - cfg.lead_in_m + 5.0,
        intersections=intersections,
        islands=islands,
        crosswalks=sorted(crosswalks),
        parking_zones=parking,
    )
    if len(intersections) < cfg.n_intersections or not _route_is_clear(plan, cfg):
        return None
    return plan


def _route_is_clear(plan: RoutePlan, cfg: RouteConfig) -> bool:
    """No two parts of the route (or a side street and the route) come within 70 m unless adjacent."""
    pts = plan.xy[::8]
    s = plan.s[::8]
    tree = cKDTree(pts)
    for i, j in tree.query_pairs(70.0):
        if abs(s[i] - s[j]) > 150.0:
            return False
    for ix in plan.intersections:
        for tip in _side_street_tips(plan, ix, cfg.side_street_length_m):
            near = tree.query_ball_point(tip, 40.0)
            if near and np.any(np.abs(s[near] - ix["s"]) > 60.0):
                return False
    return True


def _side_street_tips(plan: RoutePlan, ix: dict, length: float) -> list[np.ndarray]:
    i = plan.index(ix["s"])
    h = plan.heading[i] + ix["angle"]
    d = np.array([np.cos(h), np.sin(h)])
    return [plan.xy[i] + a * length * d for a in ix["arms"]]


# ----------------------------------------------------------------------------- curbs
@dataclass(frozen=True)
class CurbSegment:
    """One HD-map curb: the road-side top edge, sampled every 0.5 m, in the local frame."""

    id: str
    points: np.ndarray  # (N, 3) float64
    height: float  # mean curb height (m) above the road
    lowered: bool  # a lowered curb (driveway, pedestrian crossing)
    kind: str  # "roadside" or "island"
    closed: bool  # a closed ring (islands)


@dataclass
class Mesh:
    """Triangle soup with a semantic class and an albedo per triangle."""

    vertices: list[np.ndarray] = field(default_factory=list)
    classes: list[np.ndarray] = field(default_factory=list)
    albedo: list[np.ndarray] = field(default_factory=list)

    def add(self, triangles: np.ndarray, cls: int, albedo) -> None:
        """``triangles``: (F, 3, 3) vertex coordinates."""
        triangles = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
        if len(triangles) == 0:
            return
        self.vertices.append(triangles)
        self.classes.append(np.full(len(triangles), cls, dtype=np.uint8))
        a = np.asarray(albedo, dtype=np.float32)
        self.albedo.append(np.broadcast_to(a, (len(triangles), 3)).astype(np.float32))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        tris = np.concatenate(self.vertices)
        verts = tris.reshape(-1, 3)
        faces = np.arange(len(verts), dtype=np.uint32).reshape(-1, 3)
        return verts, faces, np.concatenate(self.classes), np.concatenate(self.albedo)


@dataclass
class World:
    plan: RoutePlan
    terrain: Terrain
    road: Polygon  # carriageway (islands are holes)
    curbs: list[CurbSegment]
    vertices: np.ndarray  # (V, 3) float64, local frame
    faces: np.ndarray  # (F, 3) uint32
    face_class: np.ndarray  # (F,) uint8
    face_albedo: np.ndarray  # (F, 3) float32 linear RGB
    sun_dir: np.ndarray  # (3,) unit vector towards the sun
    parked_cars: int = 0


def _ring_curb(ring: np.ndarray, heights: np.ndarray, terrain: Terrain) -> tuple[np.ndarray, ...]:
    """Base line, top edge and back edge of a curb along a closed ring (road on the left)."""
    nxt = np.roll(ring, -1, 0)
    prv = np.roll(ring, 1, 0)
    t = nxt - prv
    t /= np.linalg.norm(t, axis=1, keepdims=True) + 1e-12
    right = np.stack([t[:, 1], -t[:, 0]], 1)  # away from the road
    z = terrain.height(ring)
    base = np.column_stack([ring, z])
    top = np.column_stack([ring + CURB_BATTER * right, z + heights])
    back = np.column_stack([ring + (CURB_WIDTH + 0.03) * right, z + heights])
    return base, top, back


def _strip(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Triangles of a closed quad strip between two rings of equal length."""
    a1, b1 = np.roll(a, -1, 0), np.roll(b, -1, 0)
    return np.concatenate([np.stack([a, a1, b1], 1), np.stack([a, b1, b], 1)])


def _open_strip(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.concatenate([np.stack([a[:-1], a[1:], b[1:]], 1), np.stack([a[:-1], b[1:], b[:-1]], 1)])


def triangulate(poly, cell: float = 10.0) -> np.ndarray:
    """Constrained Delaunay triangles (F, 3, 2) of a polygon, split on a grid of ``cell`` metres
    so that draping the vertices over the terrain stays within millimetres of it."""
    if poly.is_empty:
        return np.zeros((0, 3, 2))
    x0, y0, x1, y1 = poly.bounds
    xs = np.arange(np.floor(x0 / cell) * cell, x1 + cell, cell)
    ys = np.arange(np.floor(y0 / cell) * cell, y1 + cell, cell)
    gx, gy = np.meshgrid(xs[:-1], ys[:-1])
    cells = shapely.box(gx.ravel(), gy.ravel(), gx.ravel() + cell, gy.ravel() + cell)
    cells = cells[shapely.intersects(cells, poly)]
    pieces = shapely.intersection(cells, poly)
    pieces = pieces[~shapely.is_empty(pieces)]
    tris = shapely.constrained_delaunay_triangles(pieces)
    parts = shapely.get_parts(tris)
    parts = parts[shapely.get_type_id(parts) == 3]
    if len(parts) == 0:
        return np.zeros((0, 3, 2))
    coords = shapely.get_coordinates(shapely.get_exterior_ring(parts))
    return coords.reshape(len(parts), 4, 2)[:, :3]


def _drape(tris2: np.ndarray, z_of) -> np.ndarray:
    flat = tris2.reshape(-1, 2)
    return np.column_stack([flat, z_of(flat)]).reshape(-1, 3, 3)


def _box(center, half, yaw: float, z0: float, z1: float) -> np.ndarray:
    """Triangles (12, 3, 3) of an oriented box from z0 to z1."""
    xy = _box_corners(center, half, yaw)
    lo = np.column_stack([xy, np.full(4, z0)])
    hi = np.column_stack([xy, np.full(4, z1)])
    sides = _strip(lo, hi)
    top = np.array([[hi[0], hi[1], hi[2]], [hi[0], hi[2], hi[3]]])
    bottom = np.array([[lo[0], lo[2], lo[1]], [lo[0], lo[3], lo[2]]])
    return np.concatenate([sides, top, bottom])


def _prism(center, radius: float, z0: float, z1: float, sides: int = 8) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    xy = np.asarray(center) + radius * np.stack([np.cos(a), np.sin(a)], 1)
    return _strip(np.column_stack([xy, np.full(sides, z0)]), np.column_stack([xy, np.full(sides, z1)]))


def _icosphere(center, radius: float, rng: np.random.Generator) -> np.ndarray:
    t = (1 + 5**0.5) / 2
    v = np.array(
        [
            [-1, t, 0],
            [1, t, 0],
            [-1, -t, 0],
            [1, -t, 0],
            [0, -1, t],
            [0, 1, t],
            [0, -1, -t],
            [0, 1, -t],
            [t, 0, -1],
            [t, 0, 1],
            [-t, 0, -1],
            [-t, 0, 1],
        ],
        float,
    )
    f = np.array(
        [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ]
    )
    tri = v[f]
    m = (tri + np.roll(tri, -1, 1)) / 2  # edge midpoints: subdivide once -> 80 faces
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, bc, ca = m[:, 0], m[:, 1], m[:, 2]
    tri = np.concatenate([np.stack(x, 1) for x in ((a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca))])
    tri /= np.linalg.norm(tri, axis=2, keepdims=True)
    tri *= radius * (1 + 0.12 * rng.standard_normal((len(tri), 3, 1)))
    return tri + np.asarray(center)


def build_world(cfg: RouteConfig, rng: np.random.Generator) -> World:
    """Lay out roads, curbs, sidewalks and street furniture along a freshly drawn route."""
    plan = plan_route(cfg, rng)
    terrain = Terrain.random(cfg.terrain_amplitude_m, rng)
    road_filled = _filled_road(plan, cfg)
    islands = _island_polygons(plan)
    road = _carve_islands(road_filled, islands)

    mesh = Mesh()
    curbs, curb_xy, curb_h = _curbs_and_mesh(road, plan, terrain, cfg, rng, mesh)

    sidewalk_w = rng.uniform(*cfg.sidewalk_width_m)
    verge_w = rng.uniform(1.5, 4.0)

    # road surface, sidewalks, islands, verge and ground
    walk_outer = _road_and_sidewalk_surfaces(road, road_filled, terrain, curb_xy, curb_h, sidewalk_w, mesh)
    _island_tops(islands, curbs, terrain, mesh)
    area = road_filled.buffer(150.0, quad_segs=4)
    ground = area.difference(walk_outer)
    mesh.add(
        _drape(triangulate(ground, cell=20.0), lambda xy: terrain.height(xy) + GROUND_LEVEL),
        CLASS_ID["terrain"],
        [0.22, 0.33, 0.13],
    )

    _lane_markings(plan, terrain, mesh)
    keep_clear = walk_outer.buffer(0.5 + verge_w)
    n_cars = _parked_cars(plan, terrain, mesh, rng)
    _street_furniture(plan, terrain, road_filled, sidewalk_w, verge_w, mesh, rng)
    _buildings(plan, terrain, keep_clear, mesh, rng)

    verts, faces, cls, alb = mesh.arrays()
    sun_az, sun_el = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(25, 55))
    sun = sun_vector(sun_az, sun_el)
    return World(
        plan=plan,
        terrain=terrain,
        road=road,
        curbs=curbs,
        vertices=verts,
        faces=faces,
        face_class=cls,
        face_albedo=alb,
        sun_dir=sun,
        parked_cars=n_cars,
    )


def _filled_road(plan: RoutePlan, cfg: RouteConfig):
    """The carriageway without islands: route and side streets, closed to corner arcs of ``corner_radius_m``."""
    left = plan.offset_line(plan.half_left)
    right = plan.offset_line(-plan.half_right)
    route_poly = shapely.make_valid(Polygon(np.concatenate([left, right[::-1]])))
    parts = [route_poly]
    for ix in plan.intersections:
        i = plan.index(ix["s"])
        for tip in _side_street_tips(plan, ix, cfg.side_street_length_m):
            parts.append(LineString([plan.xy[i], tip]).buffer(ix["half_width"], cap_style="flat"))
    r = cfg.corner_radius_m
    road_filled = shapely.union_all(parts).buffer(r, quad_segs=16).buffer(-r, quad_segs=16)
    return shapely.segmentize(road_filled, 0.5)


def _island_polygons(plan: RoutePlan) -> list[Polygon]:
    """The splitter islands of the plan as polygons (rounded by 0.3 m, sampled every 0.5 m)."""
    islands = []
    for a, b in plan.islands:
        m = (plan.s >= a) & (plan.s <= b) & (plan.island > 0.3)
        if m.sum() < 4:
            continue
        off = plan.island[m] - 0.3
        poly = Polygon(
            np.concatenate(
                [plan.xy[m] + plan.normal[m] * off[:, None], (plan.xy[m] - plan.normal[m] * off[:, None])[::-1]]
            )
        )
        islands.append(shapely.segmentize(poly.buffer(0.3, quad_segs=8), 0.5))
    return islands


def _carve_islands(road_filled, islands: list[Polygon]) -> Polygon:
    """The carriageway minus the islands, oriented counter-clockwise (its largest part), sampled every 0.5 m."""
    road = orient(road_filled.difference(shapely.union_all(islands)) if islands else road_filled, 1.0)
    if road.geom_type != "Polygon":
        road = max(shapely.get_parts(road), key=lambda g: g.area)
    return shapely.segmentize(road, 0.5)


def _road_and_sidewalk_surfaces(
    road: Polygon, road_filled, terrain: Terrain, curb_xy: np.ndarray, curb_h: np.ndarray, sidewalk_w: float, mesh: Mesh
):
    """Mesh the road surface and the sidewalks (sloping from curb top to ground level); the sidewalks' outline."""
    curb_tree = cKDTree(curb_xy)

    def z_sidewalk(xy):
        d, k = curb_tree.query(xy)
        w = np.clip((d - CURB_WIDTH) / sidewalk_w, 0.0, 1.0)
        return terrain.height(xy) + (1 - w) * curb_h[k] + w * GROUND_LEVEL

    asphalt = np.array([0.20, 0.20, 0.21])
    mesh.add(_drape(triangulate(road), terrain.height), CLASS_ID["road"], asphalt)
    inner = road_filled.buffer(CURB_WIDTH, quad_segs=8)
    walk_outer = road_filled.buffer(CURB_WIDTH + sidewalk_w, quad_segs=8)
    mesh.add(_drape(triangulate(walk_outer.difference(inner)), z_sidewalk), CLASS_ID["sidewalk"], [0.58, 0.55, 0.50])
    return walk_outer


def _island_tops(islands: list[Polygon], curbs: list[CurbSegment], terrain: Terrain, mesh: Mesh) -> None:
    """Mesh each island's top, draped at the height of its own curb ring."""
    island_curbs = [c for c in curbs if c.kind == "island"]
    for isl in islands:
        inside = [c for c in island_curbs if isl.buffer(0.5).contains(shapely.Point(c.points[0, :2]))]
        if not inside:
            continue
        top = isl.buffer(-CURB_WIDTH)
        h_top = inside[0].height
        mesh.add(
            _drape(triangulate(top), lambda xy, h=h_top: terrain.height(xy) + h),
            CLASS_ID["traffic_island"],
            [0.52, 0.47, 0.42],
        )


def _curbs_and_mesh(
    road: Polygon, plan: RoutePlan, terrain: Terrain, cfg: RouteConfig, rng: np.random.Generator, mesh: Mesh
):
    """Curb heights along every ring (lowered at driveways and zebra crossings), the curb
    mesh, and the HD-map segments (split where the curb is lowered, at most 120 m long)."""
    center_tree = cKDTree(plan.xy)
    rings = [(np.asarray(road.exterior.coords)[:-1], "roadside")]
    rings += [(np.asarray(r.coords)[:-1], "island") for r in road.interiors]
    curbs: list[CurbSegment] = []
    all_xy, all_h = [], []
    corner_pts = np.array([plan.xy[plan.index(ix["s"])] for ix in plan.intersections]).reshape(-1, 2)
    for ring, kind in rings:
        seg_len = np.linalg.norm(np.roll(ring, -1, 0) - ring, axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])
        total = float(seg_len.sum())
        # base height: piecewise constant over blocks of 30-80 m with 2 m transitions
        if kind == "island":
            base = np.full(len(ring), rng.uniform(*cfg.curb_height_m))
        else:
            edges = np.cumsum(rng.uniform(30, 80, int(total / 30) + 2))
            levels = rng.uniform(*cfg.curb_height_m, len(edges) + 1)
            base = levels[np.searchsorted(edges, s)]
        lowered = np.zeros(len(ring), bool)
        if kind == "roadside":
            d_c, k_c = center_tree.query(ring)
            s_c = plan.s[k_c]
            for cw in plan.crosswalks:  # zebra crossings lower both curbs of the route
                lowered |= (np.abs(s_c - cw) < 2.0) & (d_c < plan.half_left.max() + 1.0)
            # driveways: random positions, away from intersections and crossings
            t = rng.uniform(0, cfg.driveway_spacing_m)
            while t < total:
                i = int(np.searchsorted(s, t))
                p = ring[min(i, len(ring) - 1)]
                far = len(corner_pts) == 0 or np.min(np.linalg.norm(corner_pts - p, axis=1)) > 30.0
                along = np.abs(plan.curvature[k_c[min(i, len(ring) - 1)]]) < 1e-3
                if far and along:
                    width = rng.uniform(3.0, 5.0)
                    lowered |= np.abs(s - t) < width / 2
                t += rng.exponential(cfg.driveway_spacing_m) + 10.0
        heights = np.where(lowered, cfg.lowered_curb_height_m, base)
        heights = _smooth_closed(heights, 4)  # ~1 m transitions at 0.25-0.5 m spacing
        base_l, top_l, back_l = _ring_curb(ring, heights, terrain)
        mesh.add(_strip(base_l, top_l), CLASS_ID["curb"], [0.47, 0.47, 0.49])
        mesh.add(_strip(top_l, back_l), CLASS_ID["curb"], [0.50, 0.50, 0.52])
        all_xy.append(ring)
        all_h.append(heights)
        curbs.extend(_split_segments(top_l, heights, lowered, kind, len(curbs)))
    return curbs, np.concatenate(all_xy), np.concatenate(all_h)


def _smooth_closed(x: np.ndarray, n: int) -> np.ndarray:
    return uniform_filter1d(x, n, mode="wrap")


def _split_segments(
    top: np.ndarray, heights: np.ndarray, lowered: np.ndarray, kind: str, start_id: int
) -> list[CurbSegment]:
    n = len(top)
    change = np.flatnonzero(lowered != np.roll(lowered, 1))
    out = []
    if len(change) == 0:
        pts = resample(np.concatenate([top, top[:1]]), 0.5)
        runs = [(pts, float(heights.mean()), bool(lowered[0]), True)]
    else:
        runs = []
        for a, b in zip(change, np.roll(change, -1)):
            idx = np.arange(a, b + (n if b <= a else 0) + 1) % n
            runs.append((resample(top[idx], 0.5), float(heights[idx].mean()), bool(lowered[a]), False))
    for pts, height, low, closed in runs:
        pieces = [pts] if closed or len(pts) <= 241 else np.array_split(pts, int(np.ceil(len(pts) / 240)))
        for k, p in enumerate(pieces):
            if k > 0:  # share the end point with the previous piece: the curb stays continuous
                p = np.concatenate([pieces[k - 1][-1:], p])
            if len(p) < 2:
                continue
            out.append(
                CurbSegment(
                    id=f"curb_{start_id + len(out):04d}",
                    points=p,
                    height=round(height, 3),
                    lowered=low,
                    kind=kind,
                    closed=closed,
                )
            )
    return out


def _marking_strip(line: np.ndarray, width: float, terrain: Terrain, lift: float = 0.01) -> np.ndarray:
    t = np.gradient(line, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True) + 1e-12
    n = np.stack([-t[:, 1], t[:, 0]], 1) * (width / 2)
    a, b = line + n, line - n
    z = lambda p: terrain.height(p) + lift  # noqa: E731
    return _open_strip(np.column_stack([a, z(a)]), np.column_stack([b, z(b)]))


def _lane_markings(plan: RoutePlan, terrain: Terrain, mesh: Mesh) -> None:
    white = [0.80, 0.80, 0.77]
    s = plan.s
    no_mark = np.zeros(len(s), bool)
    for ix in plan.intersections:
        no_mark |= np.abs(s - ix["s"]) < ix["half_width"] + 10.0
    for cw in plan.crosswalks:
        no_mark |= np.abs(s - cw) < 2.6
    dash = (s % 9.0) < 3.0
    offsets = []
    # centre line (split around islands: follows the island edges)
    offsets.append((plan.island + np.where(plan.island > 0.05, 0.25, 0.0), dash | (plan.island > 0.05)))
    offsets.append((-(plan.island + np.where(plan.island > 0.05, 0.25, 0.0)), plan.island > 0.05))
    two = plan.lanes > 1.5
    offsets.append((plan.island_offset + plan.lane_width * np.minimum(plan.lanes, 1.0), dash & two))
    offsets.append((-(plan.island_offset + plan.lane_width * np.minimum(plan.lanes, 1.0)), dash & two))
    for off, on in offsets:
        on = on & ~no_mark & (s > 2) & (s < s[-1] - 2)
        line = plan.offset_line(off)
        for run in true_runs(on):
            if len(run) >= 3:
                mesh.add(_marking_strip(line[run], 0.12, terrain), CLASS_ID["lane_marking"], white)
    # zebra crossings: stripes 0.5 m wide every 1 m, parallel to the road, 4 m long
    for cw in plan.crosswalks:
        i = plan.index(cw)
        m = np.abs(s - cw) <= 2.0
        for off in np.arange(-plan.half_right[i] + 0.6, plan.half_left[i] - 0.4, 1.0):
            mesh.add(_marking_strip(plan.offset_line(off)[m], 0.5, terrain), CLASS_ID["crosswalk"], white)
    # a stop line before each zebra crossing on the side the bus approaches from
    for ix in plan.intersections:
        cw = max([c for c in plan.crosswalks if c < ix["s"]], default=None)
        if cw is None:
            continue
        j = plan.index(cw - 3.0)
        pts = np.linspace(-plan.island_offset[j] - 0.2, -plan.half_right[j] + plan.park_right[j] + 0.2, 12)[:, None]
        mesh.add(_marking_strip(plan.xy[j] + plan.normal[j] * pts, 0.4, terrain), CLASS_ID["lane_marking"], white)


def _car(center, yaw: float, terrain: Terrain, paint, mesh: Mesh) -> None:
    z = float(terrain.height(np.asarray(center)[None])[0])
    c, s = np.cos(yaw), np.sin(yaw)
    fwd, lat = np.array([c, s]), np.array([-s, c])
    mesh.add(_box(center, (2.25, 0.9), yaw, z + 0.18, z + 0.95), CLASS_ID["car"], paint)
    mesh.add(
        _box(np.asarray(center) - 0.3 * fwd, (1.3, 0.78), yaw, z + 0.95, z + 1.45),
        CLASS_ID["car"],
        np.asarray(paint) * 0.35,
    )  # glass-dark cabin
    for a in (-1.45, 1.45):
        for b in (-0.8, 0.8):
            mesh.add(
                _box(np.asarray(center) + a * fwd + b * lat, (0.33, 0.1), yaw, z, z + 0.62),
                CLASS_ID["car"],
                [0.05, 0.05, 0.05],
            )


def _parked_cars(plan: RoutePlan, terrain: Terrain, mesh: Mesh, rng: np.random.Generator) -> int:
    paints = np.array(
        [
            [0.7, 0.7, 0.7],
            [0.05, 0.05, 0.06],
            [0.6, 0.05, 0.05],
            [0.1, 0.2, 0.5],
            [0.85, 0.85, 0.85],
            [0.3, 0.3, 0.32],
            [0.5, 0.45, 0.3],
        ]
    )
    n = 0
    for s0, s1, side in plan.parking_zones:
        t = s0
        while t < s1:
            if rng.random() < 0.75:
                i = plan.index(t)
                edge = plan.half_left[i] if side > 0 else -plan.half_right[i]
                off = edge - side * 1.15
                p = plan.xy[i] + plan.normal[i] * off
                yaw = plan.heading[i] + (0.0 if side < 0 else np.pi) + rng.normal(0, 0.02)
                _car(p, yaw, terrain, paints[rng.integers(len(paints))] * rng.uniform(0.8, 1.1), mesh)
                n += 1
            t += rng.uniform(5.6, 7.0)
    return n


def _street_furniture(
    plan: RoutePlan,
    terrain: Terrain,
    road_filled,
    sidewalk_w: float,
    verge_w: float,
    mesh: Mesh,
    rng: np.random.Generator,
) -> None:
    """Street lights on the sidewalk, trees on the verge, signs at intersections, some fences."""
    walk = road_filled.buffer(CURB_WIDTH + 0.5, quad_segs=4).exterior
    verge = road_filled.buffer(CURB_WIDTH + sidewalk_w + verge_w / 2, quad_segs=4).exterior
    L = walk.length
    pole_gray = [0.33, 0.34, 0.36]
    for t in np.arange(rng.uniform(0, 30), L, 32.0):
        p = np.asarray(walk.interpolate(t).coords[0])
        z = float(terrain.height(p[None])[0]) + GROUND_LEVEL
        mesh.add(_prism(p, 0.09, z - 0.1, z + 7.0), CLASS_ID["pole"], pole_gray)
    Lv = verge.length
    t = rng.uniform(0, 15)
    while t < Lv:
        p = np.asarray(verge.interpolate(t).coords[0])
        z = float(terrain.height(p[None])[0]) + GROUND_LEVEL
        if rng.random() < 0.7:
            h = rng.uniform(2.0, 3.5)
            mesh.add(_prism(p, 0.15, z - 0.1, z + h + 0.5), CLASS_ID["vegetation"], [0.25, 0.18, 0.12])
            r = rng.uniform(1.4, 2.6)
            mesh.add(
                _icosphere(np.r_[p, z + h + r * 0.8], r, rng),
                CLASS_ID["vegetation"],
                np.array([0.12, 0.27, 0.08]) * rng.uniform(0.8, 1.2),
            )
        else:  # a stretch of fence along the verge
            a = np.array([np.asarray(verge.interpolate(t + k).coords[0]) for k in np.arange(0, 8.01, 1.0)])
            za = terrain.height(a) + GROUND_LEVEL
            mesh.add(
                _open_strip(np.column_stack([a, za]), np.column_stack([a, za + 1.2])),
                CLASS_ID["fence"],
                [0.35, 0.27, 0.18],
            )
        t += rng.uniform(9, 18)
    for ix in plan.intersections:  # a sign at each corner approach
        i = plan.index(ix["s"] - ix["half_width"] - 4.0)
        p = plan.xy[i] + plan.normal[i] * -(plan.half_right[i] + CURB_WIDTH + 0.6)
        z = float(terrain.height(p[None])[0]) + GROUND_LEVEL
        mesh.add(_prism(p, 0.04, z, z + 2.6), CLASS_ID["pole"], pole_gray)
        mesh.add(_box(p, (0.03, 0.35), plan.heading[i], z + 2.0, z + 2.7), CLASS_ID["traffic_sign"], [0.85, 0.75, 0.1])


def _buildings(plan: RoutePlan, terrain: Terrain, keep_clear, mesh: Mesh, rng: np.random.Generator) -> None:
    facades = np.array([[0.65, 0.6, 0.52], [0.55, 0.3, 0.22], [0.75, 0.74, 0.7], [0.45, 0.45, 0.47], [0.7, 0.55, 0.4]])
    placed = []
    for side in (1.0, -1.0):
        t = rng.uniform(0, 10)
        while t < plan.s[-1]:
            i = plan.index(t)
            front = rng.uniform(10, 28)
            depth = rng.uniform(10, 18)
            half = plan.half_left[i] if side > 0 else plan.half_right[i]
            off = side * (half + rng.uniform(7.0, 12.0) + depth / 2)
            c = plan.xy[i] + plan.normal[i] * off
            corners = _box_corners(c, (front / 2, depth / 2), plan.heading[i])
            fp = Polygon(corners)
            if not fp.intersects(keep_clear) and not any(fp.intersects(q) for q in placed[-6:]):
                z = terrain.height(corners)
                height = rng.uniform(6, 24)
                mesh.add(
                    _box(c, (front / 2, depth / 2), plan.heading[i], z.min() - 0.3, z.max() + height),
                    CLASS_ID["building"],
                    facades[rng.integers(len(facades))] * rng.uniform(0.85, 1.1),
                )
                placed.append(fp)
            t += front + rng.uniform(0.5, 8.0)


def _box_corners(center, half, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s], [s, c]])
    return np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * np.asarray(half) @ R.T + np.asarray(center)
