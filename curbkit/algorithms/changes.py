"""What changed since the HD map was made: curbs added, removed and moved, with their evidence.

The map a fleet produced (the merged curbs) is compared with the old map, curb by curb, where the
drives looked (:class:`curbkit.algorithms.coverage.CoverageGrid`: cells their lidars hit near the
ground; a curb behind a parked car was not looked at, however close the drives passed):

* an old curb of which less than ``min_length_m`` was looked at is *not observed*: no claim is made;
* of the looked-at stretch, the distance of every sample to the nearest merged curb: where at least
  ``removed_share`` of it has no merged curb within ``move_max_m``, the curb is ``removed`` when the
  drives looked at ``looked_share`` of it (not a side street whose first metres a drive saw), the
  lidar saw no step of ``step_m`` over ``flat_share`` of it (flat road where the map has a curb: a
  curb the cameras missed is still a step), and the map does not call it lowered (a driveway is no
  step); a negative claim needs all three, while a move is positive evidence;
* else how the merged curb lies beside it (:func:`_displacement`: an island's median displacement
  vector, a roadside curb's median signed offset across itself, so detection noise, which scatters
  to both sides, cancels): above ``same_m``, with ``agree_share`` of the samples displaced the same
  way over at least ``min_length_m``, the curb is ``moved`` (``offset_m``; its geometry the merged
  curb's stretch beside it), else unchanged;
* a merged curb of which at least ``added_share`` lies farther than ``move_max_m`` from every old
  curb is ``added``; added curbs within ``move_max_m`` of each other are one change (an island the
  merge got in pieces: the pieces chained into one line), named by all their ids.

Each change carries its evidence: ``support`` (the most drives that looked at it, or for an added
curb the drives that saw it) and ``distance_m`` (the median distance to the other map).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from curbkit.algorithms.coverage import CoverageGrid
from curbkit.algorithms.merge import MergedCurb
from curbkit.config import check_ranges
from curbkit.geometry.arrays import true_runs
from curbkit.geometry.polyline import is_ring, normals, polyline_length, resample
from curbkit.io.hdmap import CurbLine

__all__ = ["ChangeConfig", "Change", "detect_changes", "score_changes", "CHANGE_KINDS"]

CHANGE_KINDS = ("added", "removed", "moved")


@dataclass(frozen=True)
class ChangeConfig:
    sample_m: float = 0.5
    same_m: float = 0.25  # an old curb whose looked-at stretch lies this close (median) is unchanged
    move_max_m: float = 2.5  # farther than this, a merged curb is not the old one moved
    looked_share: float = 0.5  # an old curb is observed when this share of it was looked at
    min_length_m: float = 3.0  # ... or at least this length
    removed_share: float = 0.7  # removed: this share of its looked-at stretch has no merged curb near
    flat_share: float = 0.7  # ... and most drives' lidars saw no step over this share of it
    agree_share: float = 0.7  # moved: this share of its samples moved the same way
    added_share: float = 0.7  # added: this share of a merged curb is far from every old one
    move_ratio: float = 1.5  # moved: the median distance to the merged curbs at most this times the offset
    driveway_min_m: float = 2.0  # a new driveway: a lowered stretch of a merged curb at least this long ...
    driveway_near_m: float = 0.5  # ... this close (ground plane) to an old curb that is not lowered

    def __post_init__(self) -> None:
        check_ranges(
            self,
            sample_m="> 0",
            same_m="> 0",
            move_max_m="> 0",
            looked_share="in (0, 1)",
            min_length_m=">= 0",
            removed_share="in (0, 1)",
            flat_share="in (0, 1)",
            agree_share="in (0, 1)",
            added_share="in (0, 1)",
            move_ratio=">= 1",
            driveway_min_m=">= 0",
            driveway_near_m="> 0",
        )


@dataclass(frozen=True)
class Change:
    change: str  # added | removed | moved
    points: np.ndarray  # (N, 3) UTM: the curb now (added, moved) or in the old map (removed)
    old_id: str | None  # the old map's curb (removed, moved)
    curb_id: str | None  # the merged curb (added, moved)
    support: int
    distance_m: float
    offset_m: float | None = None
    what: str = "curb"  # "driveway": an added lowered stretch where the old map has a full curb

    def properties(self) -> dict:
        props = {
            "change": self.change,
            "what": self.what,
            "old_id": self.old_id,
            "curb_id": self.curb_id,
            "support": int(self.support),
            "distance_m": round(float(self.distance_m), 3),
        }
        if self.offset_m is not None:
            props["offset_m"] = round(float(self.offset_m), 3)
        return props


def _displacement(s: np.ndarray, tree: cKDTree, closed: bool) -> tuple[float, float]:
    """How far the merged curbs (``tree`` of their points every 5 cm) lie from the old curb (samples
    ``s``), and the share of the samples that agree: for a closed curb the translation that lays it
    onto them (point-to-point ICP, trimmed means: an island moves whole) and the share that then lies
    within 0.2 m; for an open curb the median signed offset along its normal (a roadside curb moves
    across itself) and the share on that side.  Detection noise scatters to both sides and cancels;
    a real move does not."""
    xy = s[:, :2]
    if closed:
        t = np.zeros(2)
        for _ in range(30):
            d, j = tree.query(xy + t)
            ok = d <= 3 * np.median(d) + 0.1
            step = np.mean(tree.data[j[ok]] - (xy[ok] + t), axis=0)
            t += step
            if np.linalg.norm(step) < 1e-3:
                break
        return float(np.linalg.norm(t)), float(np.mean(tree.query(xy + t)[0] <= 0.2))
    v = tree.data[tree.query(xy)[1]] - xy
    signed = (v * normals(xy)).sum(1)
    off = float(np.median(signed))
    return abs(off), float(np.mean(np.sign(signed) == np.sign(off)))


def _old_curb(
    curb: CurbLine, merged: list[MergedCurb], tree, owner, fine, coverage: CoverageGrid, cfg: ChangeConfig
) -> Change | None:
    line = curb.points_utm
    s = resample(line, cfg.sample_m)
    closed = is_ring(line)
    looked = coverage.count_at(s)
    seen = looked > 0
    if seen.sum() * cfg.sample_m < cfg.min_length_m:
        return None
    d, j = tree.query(s[seen, :2]) if tree is not None else (np.full(seen.sum(), np.inf), None)
    far = d > cfg.move_max_m
    support = int(looked.max())
    if far.mean() >= cfg.removed_share:
        flat = np.mean(coverage.step_share_at(s[seen]) < 0.5)
        if seen.mean() >= cfg.looked_share and flat >= cfg.flat_share and not curb.properties.get("lowered"):
            return Change("removed", line, curb.id, None, support, float(np.median(np.minimum(d, 1e3))))
        return None
    offset, agree = _displacement(s[seen][~far], fine, closed)
    if offset <= cfg.same_m or agree < cfg.agree_share or (~far).sum() * cfg.sample_m < cfg.min_length_m:
        return None
    if np.median(d[~far]) > cfg.move_ratio * offset:  # the merged curb lies beyond its end, not beside it
        return None
    near = merged[int(np.bincount(owner[j[~far]]).argmax())]
    m = resample(near.points, cfg.sample_m)
    beside = cKDTree(s[seen, :2]).query(m[:, :2])[0] <= cfg.move_max_m
    geometry = m[beside] if beside.sum() >= 2 else m
    return Change("moved", geometry, curb.id, near.curb_id, support, float(np.median(d[~far])), offset)


def detect_changes(
    old: list[CurbLine], merged: list[MergedCurb], coverage: CoverageGrid, cfg: ChangeConfig = ChangeConfig()
) -> list[Change]:
    """The changes from the ``old`` map's curbs (UTM) to the ``merged`` curbs (see the module docstring)."""
    samples = [resample(m.points, cfg.sample_m) for m in merged]
    tree = cKDTree(np.concatenate(samples)[:, :2]) if samples else None
    owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(samples)]) if samples else None
    fine = cKDTree(np.concatenate([resample(m.points, 0.05) for m in merged])[:, :2]) if merged else None
    changes = [c for curb in old if (c := _old_curb(curb, merged, tree, owner, fine, coverage, cfg))]
    changes = _cut_kerbs(changes, old)
    old_tree = cKDTree(np.concatenate([resample(c.points_utm, cfg.sample_m) for c in old])[:, :2]) if old else None
    added = []
    for m, s in zip(merged, samples):
        d = old_tree.query(s[:, :2])[0] if old_tree is not None else np.full(len(s), np.inf)
        if (d > cfg.move_max_m).mean() >= cfg.added_share and polyline_length(s[:, :2]) >= cfg.min_length_m:
            added.append(Change("added", m.points, None, m.curb_id, m.support, float(np.median(np.minimum(d, 1e3)))))
    cut = {c.old_id for c in changes if c.what == "driveway"}  # a removed stretch of kerb: reported once
    ways = [c for c in _new_driveways(old, merged, cfg) if c.old_id not in cut]
    return changes + _one_per_structure(added, cfg.move_max_m) + ways


def _cut_kerbs(changes: list[Change], old: list[CurbLine], touch_m: float = 0.1) -> list[Change]:
    """A removed open curb whose kerb line goes on at both ends (each end within ``touch_m`` of an
    end of another old open curb that is not removed) is a stretch of kerb lowered to the road, not
    a kerb taken away: reported as an added driveway (``what`` = ``driveway``) on its line."""
    gone = {c.old_id for c in changes if c.change == "removed"}
    ends = [c.points_utm[[0, -1], :2] for c in old if not is_ring(c.points_utm) and c.id not in gone]
    if not ends:
        return changes
    tree = cKDTree(np.concatenate(ends))
    out = []
    for c in changes:
        if c.change == "removed" and not is_ring(c.points):
            d = tree.query(c.points[[0, -1], :2])[0]
            if (d <= touch_m).all():
                c = replace(c, change="added", curb_id=None, what="driveway")
        out.append(c)
    return out


def _new_driveways(old: list[CurbLine], merged: list[MergedCurb], cfg: ChangeConfig) -> list[Change]:
    """Stretches of merged curbs that most of their drives measured lowered
    (:meth:`~curbkit.algorithms.merge.MergedCurb.lowered_vertices`), at least ``driveway_min_m``
    long, lying within ``driveway_near_m`` of an open old curb (a roadside one: driveways are not
    cut into islands) the old map does not call lowered (and of no lowered one) over
    ``added_share`` of them: a driveway cut since the old map.  An old map without ``lowered``
    properties gives none.  (On the ci city of seed 0 one drive measured 2.7 m of an island
    lowered.)"""
    full = [c for c in old if c.properties.get("lowered") is False and not is_ring(c.points_utm)]
    if not full:
        return []
    pts = [resample(c.points_utm, 0.25) for c in full]
    full_tree = cKDTree(np.concatenate(pts)[:, :2])
    owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(pts)])
    low = [resample(c.points_utm, 0.25) for c in old if c.properties.get("lowered")]
    low_tree = cKDTree(np.concatenate(low)[:, :2]) if low else None
    out = []
    for m in merged:
        for run in true_runs(m.lowered_vertices()):
            line = m.points[run]
            if len(run) < 2 or polyline_length(line[:, :2]) < cfg.driveway_min_m:
                continue
            d, j = full_tree.query(line[:, :2])
            on = d <= cfg.driveway_near_m
            if low_tree is not None:
                on &= low_tree.query(line[:, :2])[0] > cfg.driveway_near_m
            if on.mean() >= cfg.added_share:
                cut = full[int(np.bincount(owner[j[on]]).argmax())].id
                support = int(m.vertex_lowered[run].max())
                out.append(Change("added", line, cut, m.curb_id, support, float(np.median(d)), what="driveway"))
    return out


def _chained(lines: list[np.ndarray]) -> np.ndarray:
    """One polyline through every line: from the longest on, each time the line with an end nearest
    either end of the chain joins it there (turned round as that needs)."""
    lines = sorted(lines, key=lambda ln: -polyline_length(ln[:, :2]))
    chain, rest = lines[0], lines[1:]
    while rest:
        # gap[k, a, b]: line k's end a (0 first, 1 last) to the chain's end b (0 head, 1 tail)
        ends = np.array([[ln[0, :2], ln[-1, :2]] for ln in rest])
        gap = np.linalg.norm(ends[:, :, None, :] - np.array([chain[0, :2], chain[-1, :2]])[None, None], axis=-1)
        k, a, b = np.unravel_index(int(np.argmin(gap)), gap.shape)
        ln = rest.pop(int(k))
        if b == 1:  # at the tail: the line starts at its end a
            chain = np.vstack([chain, ln if a == 0 else ln[::-1]])
        else:  # at the head: the line ends at its end a
            chain = np.vstack([ln if a == 1 else ln[::-1], chain])
    return chain


def _one_per_structure(added: list[Change], near_m: float) -> list[Change]:
    """Added curbs that come within ``near_m`` of each other are one new structure (an island the
    merge got in pieces): one change, its pieces chained into one line (:func:`_chained`), every
    piece's id."""
    if len(added) < 2:
        return added
    pts = [resample(c.points, 0.25)[:, :2] for c in added]
    trees = [cKDTree(p) for p in pts]
    near = np.array([[trees[i].query(pts[j])[0].min() <= near_m for j in range(len(added))] for i in range(len(added))])
    _, label = connected_components(near, directed=False)
    out = []
    for g in np.unique(label):
        group = sorted((added[k] for k in np.flatnonzero(label == g)), key=lambda c: -polyline_length(c.points))
        ids = ",".join(str(c.curb_id) for c in group)
        points = _chained([c.points for c in group])
        out.append(replace(group[0], points=points, curb_id=ids, support=max(c.support for c in group)))
    return out


def _same_place(a: np.ndarray, b: np.ndarray, near_m: float, step: float) -> bool:
    sa, sb = resample(a, step), resample(b, step)
    return bool(np.mean(cKDTree(sb[:, :2]).query(sa[:, :2])[0] <= near_m) >= 0.5)


def _correct(f: CurbLine, t: CurbLine, near_m: float, step: float, offset_tol_m: float) -> bool:
    """Report ``f`` is true change ``t`` (:func:`score_changes`)."""
    kind = t.properties["change"]
    if f.properties["change"] != kind:
        return False
    if kind == "added":
        return _same_place(f.points_utm, t.points_utm, near_m, step)
    if f.properties.get("old_id") != t.properties["curb_id"]:
        return False
    return kind != "moved" or abs(f.properties["offset_m"] - t.properties["offset_m"]) <= offset_tol_m


def _finds(f: CurbLine, t: CurbLine, near_m: float, step: float, offset_tol_m: float) -> bool:
    """Report ``f`` finds true change ``t``: is it, and for an added curb covers half of it."""
    if t.properties["change"] == "added":
        return f.properties["change"] == "added" and _same_place(t.points_utm, f.points_utm, near_m, step)
    return _correct(f, t, near_m, step, offset_tol_m)


def score_changes(
    found: list[CurbLine], truth: list[CurbLine], near_m: float = 1.0, step: float = 0.5, offset_tol_m: float = 0.2
) -> dict:
    """Found changes (``changes.geojson``'s features) against the true ones (``changes_truth.geojson``).

    A reported change is correct (precision) when it is a true change of its kind: a removed or
    moved one names the true change's old id (a move also within ``offset_tol_m`` of the true
    offset), an added one lies within ``near_m`` of a truly added curb over half of its own length
    (a new island seen from one side is a correct report).  A true change is found (recall, over
    the observable ones) when a correct report of it exists, an added curb when a report covers
    half of it.  ``offset_error_m``: the mean offset error of the moves reported with the true
    old id (within the tolerance or not)."""
    right = [i for i, f in enumerate(found) if any(_correct(f, t, near_m, step, offset_tol_m) for t in truth)]
    hits = [t for t in truth if any(_finds(f, t, near_m, step, offset_tol_m) for f in found)]
    offset_err = []  # per true move, the best of the moved reports naming its old id, whatever their offset
    for t in (t for t in truth if t.properties["change"] == "moved"):
        named = [
            f
            for f in found
            if f.properties["change"] == "moved" and f.properties.get("old_id") == t.properties["curb_id"]
        ]
        if named:
            offset_err.append(min(abs(f.properties["offset_m"] - t.properties["offset_m"]) for f in named))
    observable = [t for t in truth if t.properties.get("observable", True)]
    found_observable = [t for t in hits if t.properties.get("observable", True)]
    per_kind = {
        k: {
            "true": sum(t.properties["change"] == k for t in observable),
            "found": sum(t.properties["change"] == k for t in found_observable),
            "reported": sum(f.properties["change"] == k for f in found),
        }
        for k in CHANGE_KINDS
    }
    return {
        "true_observable": len(observable),
        "true_unobservable": len(truth) - len(observable),
        "reported": len(found),
        "true_positives": len(right),
        "precision": len(right) / len(found) if found else float("nan"),
        "recall": len(found_observable) / len(observable) if observable else float("nan"),
        "offset_error_m": float(np.mean(offset_err)) if offset_err else float("nan"),
        "per_kind": per_kind,
    }
