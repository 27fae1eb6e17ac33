"""A city: one world, several drives through it, and an older HD map of the same place.

``generate_city(base, CityConfig(drives=N), out)`` builds the world of ``base`` (a preset's drive
config) with a route ``scale`` times the preset's length and intersections, and drives it ``N``
times: each drive a stretch of the preset's route length (``drive_length_m``), starting anywhere,
in either direction (the other direction drives the lanes on the other side), with its own draw of
GNSS, extrinsic and sensor errors and, when ``styles`` names several, its own look.  Streets near
the middle of the route are driven by many drives, those near its ends by few.  It writes::

    out/drives/<name>/            a normal drive directory each (curbkit.sim.drive); its HD map is
                                  the world as it is now
    out/hdmap_current.geojson     every curb of the world now (UTM)
    out/hdmap_old.geojson         the map of an earlier version of the world (UTM)
    out/changes_truth.geojson     one feature per change from the old map to now (UTM)
    out/city.yaml                 the config, the drives' passes and the counts (written last)

The old map ages the current one (:func:`age_map`): ``moved`` curbs sit 0.3-2 m off where they
are now (a roadside curb shifted along its normal, an island shifted whole: a rebuilt corner or
island), ``added`` curbs are not in it (a new island; a roadside curb built since) or are full curbs in it
where a driveway has been cut since (``what`` = ``driveway``: the world's lowered curb, a full one in
the old map), and
``removed`` curbs are in it but not in the world (an island of the old road layout, in the
carriageway, away from every curb of today).  A change's feature has the properties ``change``
(``added`` | ``removed`` | ``moved``), ``offset_m`` (moved curbs), ``curb_id`` and ``observable``:
whether a drive passes within ``range_m`` (the association's range limit) of at least
``observable_share`` (half) of its length (:func:`observable`; the share is ``observable_share``).  The geometry of
an added or moved curb is where it is now; of a removed curb, where the old map had it.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial import cKDTree
from tqdm.auto import tqdm

from curbkit.config import ConfigError, check_ranges, to_dict
from curbkit.geometry.polyline import normals, polyline_length, resample
from curbkit.io.files import atomic_write_text
from curbkit.io.hdmap import CurbLine, utm_epsg, write_curbs_geojson
from curbkit.sim.config import DriveConfig, PassConfig
from curbkit.sim.drive import drive_world, generate_drive, hdmap_lines, utm_origin
from curbkit.sim.style import STYLES
from curbkit.sim.world import CurbSegment, World

__all__ = ["CityConfig", "MapChange", "CHANGES", "city_drive_configs", "age_map", "generate_city", "observable"]

log = logging.getLogger(__name__)
CHANGES = ("added", "removed", "moved")


@dataclass(frozen=True)
class CityConfig:
    """How many drives, where they go, and how the old map differs from the world now."""

    drives: int = 4
    scale: float = 3.0  # the city's route: this many times the preset's route length and intersections
    drive_length_m: float = 0.0  # each drive's stretch (0: the preset's route length)
    moved: int = 3  # curbs the old map has elsewhere
    added: int = 2  # curbs the old map does not have
    removed: int = 2  # curbs the old map has that are gone
    driveways: int = 1  # driveways cut since: the old map has a full curb where the world has a lowered one
    move_m: tuple[float, float] = (0.3, 2.0)  # how far a moved curb was
    styles: tuple[str, ...] = ("default",)  # the drives' looks, in turn
    range_m: float = 12.0  # a change is observable when a drive passes this close ...
    observable_share: float = 0.5  # ... to at least this share of its curb's length

    def __post_init__(self) -> None:
        check_ranges(
            self, drives="> 0", scale=">= 1", drive_length_m=">= 0", range_m="> 0", observable_share="in [0, 1]"
        )
        check_ranges(self, moved=">= 0", added=">= 0", removed=">= 0", driveways=">= 0")
        lo, hi = self.move_m
        if not 0 < lo <= hi:
            raise ConfigError(f"field 'city.move_m': expected 0 < low <= high, got {self.move_m}")
        bad = [s for s in self.styles if s not in STYLES]
        if bad or not self.styles:
            raise ConfigError(f"field 'city.styles': expected names from {sorted(STYLES)}, got {list(self.styles)}")


@dataclass(frozen=True)
class MapChange:
    """One difference between the old map and the world now, in the world's local frame."""

    change: str  # added | removed | moved
    curb_id: str
    points: np.ndarray  # (N, 3): the curb now (added, moved) or in the old map (removed)
    offset_m: float | None = None  # how far a moved curb was
    what: str = "curb"  # "driveway": a lowered curb where the old map has a full one (an added change)

    def line(self, origin: np.ndarray, observable: bool, share: float | None = None) -> CurbLine:
        props = {"change": self.change, "what": self.what, "curb_id": self.curb_id, "observable": bool(observable)}
        if share is not None:
            props["observable_share"] = round(float(share), 3)
        if self.offset_m is not None:
            props["offset_m"] = round(float(self.offset_m), 3)
        return CurbLine(f"{self.change}_{self.curb_id}", self.points + origin, props)


def city_world_config(base: DriveConfig, city: CityConfig) -> DriveConfig:
    """The drive config whose world is the city: the preset's route, ``scale`` times longer."""
    r = base.route
    route = dataclasses.replace(
        r, length_m=r.length_m * city.scale, n_intersections=max(1, round(r.n_intersections * city.scale))
    )
    return dataclasses.replace(base, route=route)


def city_drive_configs(base: DriveConfig, city: CityConfig, world: World) -> dict[str, DriveConfig]:
    """Each drive's config by name: a stretch of the route, a direction, an error draw and a look."""
    world_cfg = city_world_config(base, city)
    rng = np.random.default_rng([base.seed, 20])
    total = world.plan.drive_length
    length = min(city.drive_length_m or base.route.length_m, total)
    drives = {}
    for i in range(city.drives):
        start = float(rng.uniform(0.0, max(total - length, 0.0)))
        reverse = bool(rng.random() < 0.5)
        p = PassConfig(start_m=round(start, 1), length_m=round(length, 1), reverse=reverse, realisation=i + 1)
        style = city.styles[i % len(city.styles)]
        render = dataclasses.replace(base.render, style=style, style_seed=i if style != "default" else 0)
        drives[f"drive{i:02d}-{'rev' if reverse else 'fwd'}"] = dataclasses.replace(
            world_cfg, drive_pass=p, render=render
        )
    return drives


def _moved(c: CurbSegment, rng: np.random.Generator, move_m: tuple[float, float]) -> tuple[np.ndarray, float]:
    """Where the old map had ``c``: an island shifted whole, a roadside curb along its normal."""
    off = float(rng.uniform(*move_m))
    pts = c.points.copy()
    if c.closed:
        a = rng.uniform(0, 2 * np.pi)
        pts[:, :2] += off * np.array([np.cos(a), np.sin(a)])
    else:
        pts[:, :2] += rng.choice([-1.0, 1.0]) * off * normals(pts[:, :2])
    return pts, off


def _old_island(world: World, rng: np.random.Generator, keep_clear_m: float, tries: int = 200) -> np.ndarray | None:
    """A small island on the route's centreline where none is today, ``keep_clear_m`` from every curb."""
    plan = world.plan
    tree = cKDTree(np.concatenate([c.points[:, :2] for c in world.curbs]))
    m = np.flatnonzero((plan.s > plan.drive_start + 5) & (plan.s < plan.drive_end - 5))
    t = np.linspace(0, 2 * np.pi, 41)[:-1]
    for _ in range(tries):
        i = int(rng.choice(m))
        h = plan.heading[i]
        local = np.stack([3.0 * np.cos(t), 0.5 * np.sin(t)], 1)
        R = np.array([[np.cos(h), -np.sin(h)], [np.sin(h), np.cos(h)]])
        ring = plan.xy[i] + local @ R.T
        if tree.query(ring)[0].min() >= keep_clear_m:
            z = world.terrain.height(ring) + 0.12
            ring = np.column_stack([ring, z])
            return np.vstack([ring, ring[:1]])
    return None


def age_map(world: World, city: CityConfig, rng: np.random.Generator) -> tuple[list[CurbSegment], list[MapChange]]:
    """The old map's curbs and the changes from it to ``world`` (see the module docstring)."""
    curbs = list(world.curbs)
    full = [c for c in curbs if not c.lowered and polyline_length(c.points[:, :2]) >= 5.0]
    islands = [c for c in full if c.closed]
    roadside = [c for c in full if not c.closed]
    rng.shuffle(islands)
    rng.shuffle(roadside)
    pool = islands + roadside  # added: new islands first
    added = pool[: city.added]
    rest = [c for c in roadside + islands if c not in added]
    moved = rest[: city.moved]
    changes = [MapChange("added", c.id, c.points) for c in added]
    old = {c.id: c for c in curbs if c not in added}
    for c in moved:
        pts, off = _moved(c, rng, city.move_m)
        old[c.id] = dataclasses.replace(c, points=pts)
        changes.append(MapChange("moved", c.id, c.points, off))
    for k in range(city.removed):
        ring = _old_island(world, rng, keep_clear_m=city.move_m[1] + 1.0)
        if ring is None:
            log.warning("no room for a removed island %d on this route; the old map has %d", k, k)
            break
        cid = f"old_island_{k}"
        old[cid] = CurbSegment(cid, ring, 0.12, False, "island", True)
        changes.append(MapChange("removed", cid, ring))
    changes += _new_driveways(curbs, old, city.driveways, rng)
    return list(old.values()), changes


def _new_driveways(curbs: list[CurbSegment], old: dict, n: int, rng: np.random.Generator) -> list[MapChange]:
    """``n`` of the world's driveways (open lowered roadside curbs that neither the other changes
    nor their neighbours' touch: each change on its own) made full curbs in the ``old`` map (in
    place): raised to the height of the nearest full roadside curb, as the kerb ran before it was cut."""
    full = [c for c in curbs if c.kind == "roadside" and not c.lowered and not c.closed]
    changed = [c for c in curbs if old.get(c.id) is not c]
    ends = np.concatenate([c.points[[0, -1], :2] for c in changed]) if changed else np.zeros((0, 2))

    def apart(c: CurbSegment) -> bool:
        return not len(ends) or bool(np.min(np.linalg.norm(ends[:, None] - c.points[None, [0, -1], :2], axis=-1)) > 0.1)

    ways = [c for c in curbs if c.kind == "roadside" and c.lowered and not c.closed and old.get(c.id) is c and apart(c)]
    if not full or not ways:
        return []
    rng.shuffle(ways)
    tree = cKDTree(np.concatenate([c.points[:, :2] for c in full]))
    owner = np.concatenate([np.full(len(c.points), i) for i, c in enumerate(full)])
    out = []
    for c in ways[:n]:
        height = full[int(owner[tree.query(c.points[len(c.points) // 2, :2])[1]])].height
        raised = c.points + [0.0, 0.0, height - c.height]
        old[c.id] = dataclasses.replace(c, points=raised, height=height, lowered=False)
        out.append(MapChange("added", c.id, c.points, what="driveway"))
    return out


def observable(points_xy: np.ndarray, trajectories_xy: list[np.ndarray], range_m: float, step_m: float = 0.25) -> float:
    """The share of a curb's length (its polyline ``points_xy`` sampled every ``step_m``) that lies
    within ``range_m`` of some drive's trajectory: the part of it a drive could see.  A change counts
    as observable when that share is at least ``CityConfig.observable_share`` (half): an added curb
    is found when a reported one covers half of it, and of a curb a drive passes at the tip of one
    corner nothing can be told (on the ci city of seed 0 an old island 11.1 m from one drive's path
    at its nearest point, 0 of its cells hit by a lidar)."""
    s = resample(np.asarray(points_xy, dtype=np.float64), step_m)[:, :2]
    near = np.zeros(len(s), bool)
    for t in trajectories_xy:
        if len(t):
            near |= cKDTree(t[:, :2]).query(s, distance_upper_bound=range_m)[0] <= range_m
    return float(near.mean()) if len(s) else 0.0


def generate_city(
    base: DriveConfig, city: CityConfig, out_dir: str | Path, overwrite: bool = False, progress: bool = True
) -> Path:
    """Write the city (see the module docstring).  Finished drives are kept, so a re-run resumes;
    ``overwrite`` replaces drives made with another config."""
    out = Path(out_dir)
    t_wall = time.time()
    world_cfg = city_world_config(base, city)
    world = drive_world(world_cfg)
    drives = city_drive_configs(base, city, world)
    (out / "drives").mkdir(parents=True, exist_ok=True)
    origin = utm_origin(world_cfg)
    trajectories = []
    for name, cfg in tqdm(drives.items(), desc="city drives", unit="drive", disable=not progress):
        d = generate_drive(cfg, out / "drives" / name, overwrite=overwrite, progress=False, world=world)
        with np.load(d / "ground_truth" / "trajectory.npz") as z:
            trajectories.append(z["T_utm_base"][:, :2, 3] - origin[:2])
    old, changes = age_map(world, city, np.random.default_rng([base.seed, 21]))
    epsg = utm_epsg(world_cfg.utm_zone)
    write_curbs_geojson(out / "hdmap_current.geojson", hdmap_lines(world.curbs, origin), epsg)
    write_curbs_geojson(out / "hdmap_old.geojson", hdmap_lines(old, origin), epsg)
    share = [observable(c.points, trajectories, city.range_m) for c in changes]
    seen = [x >= city.observable_share for x in share]
    lines = [c.line(origin, s, x) for c, s, x in zip(changes, seen, share)]
    write_curbs_geojson(out / "changes_truth.geojson", lines, epsg)
    manifest = {
        "generator": "curbkit built-in city",
        "preset": base.preset,
        "seed": base.seed,
        "epsg": epsg,
        "local_origin_utm": origin.tolist(),
        "route_length_m": round(world.plan.drive_length, 1),
        "curbs": len(world.curbs),
        "drives": {name: to_dict(cfg.drive_pass) | {"style": cfg.render.style} for name, cfg in drives.items()},
        "changes": {k: sum(c.change == k for c in changes) for k in CHANGES},
        "observable_changes": int(sum(seen)),
        "generation_seconds": round(time.time() - t_wall, 1),
        "config": {"city": to_dict(city), "drive": to_dict(world_cfg)},
    }
    atomic_write_text(out / "city.yaml", yaml.safe_dump(manifest, sort_keys=False))
    return out
