"""Many drives' curbs into one map: the same curb across drives, one fused line, stable ids.

The inputs are the single-drive job's exported curves (UTM polylines, each with its evidence: the
support points per metre that made it), never candidate points, so the merge's memory grows with
the map, not with the fleet's data.

0. Each drive's open curve first loses the kinks at its ends (:func:`~curbkit.geometry.polyline.trim_kinks`:
   a local turn of more than ``kink_deg`` within ``kink_end_m`` of an end): a single drive's curve
   bends off the curb where its evidence runs out, and on the ci cities most of the wrong merged
   length lay within 2 m of a curve's end.  The Delaunay filter's curves come trimmed already
   (filter version 14); the second pass is for curves of other filters and older runs, and on a
   noisy end it may cut a little further (the trim is not idempotent there).
1. :func:`group_curves`: a drive's curve is the same physical curb as a curb of the map so far
   where it runs within ``match_m`` of it for at least ``min_overlap_m`` (or half the shorter one);
   a curve that touches two curbs joins them.  The drives are taken one after another, each against
   the map of those before (its curbs' representative samples), so the cost grows with the drives
   and the map, not with the square of the drives per street.  Curves of one drive are never joined
   directly: the single-drive job already split them where it saw a gap.
2. :func:`fuse`: a group's line starts from its strongest member (evidence x length, each stretch
   weighed as below), is extended by the other members past its ends (a curb seen in part by each
   drive becomes whole), and each
   vertex is then moved across the line to the weighted *median* of the members' lateral offsets
   there (one drive's wrong curve cannot drag it), then to the weighted mean of the offsets within
   ``confirm_m`` of that median (the drives that agree are averaged).  A member's weight is its evidence, falling to
   1 % over the last ``end_m`` to its ends, so where one drive's curve ends beside another's body,
   the body decides; and, where the export counted the drive's points near each vertex
   (``vertex_points``), in proportion to them against their median along the curve, down to
   ``LOCAL_FLOOR``: where two drives go round an island's nose and two cut across it, the two
   with their points along their curve decide.  The vertices are then moved once more
   (``passes``, 2), across the fused line itself: the first pass measures the offsets along the
   strongest member's normals, which where it cuts a corner point across the corner, not at it.
   ``support`` is the number of drives that saw the curb.  What a fused line
   does not run along (a member's stretch farther than twice ``match_m`` from it: a curve that
   touched two curbs side by side joined them) is grouped and fused again, so no curb seen by a
   drive vanishes in the fusion.  With the fleet's coverage, :func:`confirmed` then cuts out the
   stretches that fewer than half of the drives that looked there confirm (``keep_published``, a
   quarter, near a curb of the previous version: a published curb is retired on clearer evidence
   than a new one is admitted on).  And a curb is a step: with the lidars' step votes,
   :func:`off_the_step` cuts what at most ``flat_support`` drives confirm on ground the lidars
   saw flat, where it ends a curb or leaves the curb's line (a drive's curve bridging from an
   island across the lane to the roadside).
3. :func:`assign_ids`: a merged curb that overlaps a curb of the previous version of the map (within
   ``id_match_m`` over ``id_overlap`` of either's length) keeps its id, the largest overlap first.
   A merged curb that runs along several previous curbs (a new drive saw the gap between them) is
   cut back into those curbs' pieces, at the middle of each gap, so each keeps its id: a published
   curb does not vanish into its neighbour because one more drive passed (the pieces touch end to
   end; ``keep_pieces=False`` fuses them instead, the largest keeping its id and all recorded as
   ``parents``; previous pieces shorter than ``min_piece_m`` are always absorbed).  The pieces of a
   previous curb that split get new ids with it as parent; everything else gets a new id.  Ids
   are never reused.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from curbkit.config import check_ranges
from curbkit.geometry.arrays import true_runs
from curbkit.geometry.polyline import cumulative_length, normals, polyline_length, remove_loops, resample, trim_kinks

__all__ = [
    "MergeConfig",
    "DriveCurve",
    "MergedCurb",
    "group_curves",
    "fuse",
    "confirmed",
    "off_the_step",
    "merge_curves",
    "assign_ids",
    "overlaps",
]


@dataclass(frozen=True)
class MergeConfig:
    sample_m: float = 0.5  # the fused lines' vertex spacing
    match_m: float = 0.5  # two drives' curves this close are the same curb there
    min_overlap_m: float = 2.0  # ... over at least this length (or half the shorter curve)
    id_match_m: float = 1.0  # a merged curb this close to a previous one over
    id_overlap: float = 0.5  # ... this share of either's length is the same curb: it keeps the id
    confirm_m: float = 0.3  # a drive confirms a fused vertex with a curve this close
    min_length_m: float = 1.0  # a confirmed piece shorter than this is dropped
    keep_published: float = 0.25  # near a published curb, the share of the drives that must confirm
    flat_support: int = 1  # a vertex on flat ground confirmed by at most this many drives is cut (0: never)
    flat_turn_deg: float = 25.0  # ... unless its stretch runs on along the curb's line (a lowered kerb)
    flat_along_m: float = 2.0  # ... the curb's line taken over this length on either side
    kink_deg: float = 30.0  # a drive's curve is cut where it turns more than this near an end (0: never)
    kink_end_m: float = 2.5  # ... within this of the end
    end_m: float = 3.0  # a curve's weight in the fusion falls over this stretch to its ends
    passes: int = 2  # the fused line moved to the members' offsets this many times (count)
    keep_pieces: bool = True  # a merged curb along several previous ones is cut back into them
    min_piece_m: float = 1.0  # ... where each runs along it for at least this long

    def __post_init__(self) -> None:
        check_ranges(
            self,
            sample_m="> 0",
            match_m="> 0",
            min_overlap_m=">= 0",
            id_match_m="> 0",
            id_overlap="in (0, 1)",
            confirm_m="> 0",
            end_m=">= 0",
            kink_deg=">= 0",
            kink_end_m=">= 0",
            min_length_m=">= 0",
            keep_published="in [0, 1]",
            flat_support=">= 0",
            flat_turn_deg=">= 0",
            flat_along_m="> 0",
            min_piece_m=">= 0",
            passes="count >= 1",
        )


#: a drive's weight in the fusion where its own points are fewest, against where they are typical
LOCAL_FLOOR = 0.05


@dataclass(frozen=True)
class DriveCurve:
    """One drive's exported curve (UTM, float64) and the evidence behind it."""

    drive: str
    points: np.ndarray  # (N, 3)
    evidence: float  # support points per metre of the curve
    closed: bool = False
    lowered: bool = False  # the drive measured a lowered curb (a driveway, a crossing)
    vertex_points: np.ndarray | None = None  # (N,) the drive's points near each vertex (None: not known)

    def with_points(self, points: np.ndarray, vertex_points: np.ndarray | None) -> DriveCurve:
        """The same drive's open curve along other ``points`` (a piece, resampled), its counts with them."""
        return DriveCurve(self.drive, points, self.evidence, False, self.lowered, vertex_points)

    def resampled(self, step: float) -> tuple[np.ndarray, np.ndarray]:
        """(points every ``step``, each one's weight by the drive's own evidence there): its points
        nearby over their median along the curve, in [``LOCAL_FLOOR``, 1] (1 where not known).
        A curve's stretch with few of its drive's points near it (a chord cut across an island's
        nose, a bridge over unseen ground) is where that drive is least sure."""
        both = resample(_stacked(self), step)
        if both.shape[1] == 3:
            return both, np.ones(len(both))
        typical = max(float(np.median(self.vertex_points)), 1.0)
        return both[:, :3], np.clip(both[:, 3] / typical, LOCAL_FLOOR, 1.0)


def _stacked(c: DriveCurve) -> np.ndarray:
    """The curve's points with its ``vertex_points`` (where known) as a fourth column, which
    resampling and trimming carry along."""
    if c.vertex_points is None or len(c.vertex_points) != len(c.points):
        return c.points
    return np.column_stack([c.points, c.vertex_points])


def _unstacked(c: DriveCurve, both: np.ndarray) -> DriveCurve:
    """``c``'s drive along ``both`` (from :func:`_stacked`: a piece, resampled, trimmed)."""
    return c.with_points(both[:, :3], both[:, 3] if both.shape[1] > 3 else None)


@dataclass
class MergedCurb:
    points: np.ndarray  # (N, 3) UTM
    drives: tuple[str, ...]  # the drives that saw it
    closed: bool
    evidence: float  # the members' evidence, summed
    curb_id: str = ""
    parents: tuple[str, ...] = field(default_factory=tuple)
    vertex_support: np.ndarray | None = None  # (N,) drives with a curve within ``confirm_m`` of each vertex
    vertex_lowered: np.ndarray | None = None  # (N,) ... of them with a lowered curve there

    @property
    def support(self) -> int:
        return len(self.drives)

    def piece(self, sl: slice | np.ndarray) -> MergedCurb:
        """The open curb of the vertices ``sl`` (a slice or indices), its per-vertex counts with it."""
        vs = self.vertex_support[sl] if self.vertex_support is not None else None
        vl = self.vertex_lowered[sl] if self.vertex_lowered is not None else None
        return MergedCurb(self.points[sl], self.drives, False, self.evidence, vertex_support=vs, vertex_lowered=vl)

    def lowered_vertices(self) -> np.ndarray:
        """(N,) bool: the vertices most of the drives that confirm them saw lowered (a driveway)."""
        if self.vertex_lowered is None or self.vertex_support is None:
            return np.zeros(len(self.points), bool)
        return 2 * self.vertex_lowered > self.vertex_support


def _samples(lines: list[np.ndarray], step: float) -> tuple[np.ndarray, np.ndarray]:
    """Every line resampled every ``step`` metres, concatenated, and the line each sample is of."""
    pts = [resample(x, step) for x in lines]
    owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(pts)]) if pts else np.zeros(0, int)
    return (np.concatenate(pts) if pts else np.zeros((0, 3))), owner


def _near_pairs(tree: cKDTree | None, owner: np.ndarray, xy: np.ndarray, radius: float) -> np.ndarray:
    """(P, 2) distinct pairs (index into ``xy``, owner of a ``tree`` point within ``radius`` of it)."""
    if tree is None:
        return np.zeros((0, 2), int)
    hits = tree.query_ball_point(xy, radius)
    sample = np.repeat(np.arange(len(xy)), [len(h) for h in hits])
    if not len(sample):
        return np.zeros((0, 2), int)
    return np.unique(np.column_stack([sample, owner[np.concatenate([np.asarray(h, dtype=int) for h in hits])]]), axis=0)


def _find(parent: list[int], g: int) -> int:
    while parent[g] != g:
        parent[g] = parent[parent[g]]
        g = parent[g]
    return g


def group_curves(curves: list[DriveCurve], cfg: MergeConfig = MergeConfig()) -> list[list[int]]:
    """The curves (by index) of each physical curb (see the module docstring, step 1).

    Drive by drive, each curve is compared with the map so far, not with every other drive's curves:
    every group keeps *representative* samples, its first curve's plus what later members add beyond
    it, so the work per drive grows with the map, not with how often a street was driven (comparing
    all pairs grows with the square of the drives per street)."""
    step = cfg.sample_m / 2
    parent: list[int] = []
    reps: list[np.ndarray] = []  # per group: its representative samples (xy)
    group_of = np.zeros(len(curves), int)
    order: dict[str, list[int]] = {}
    for i, c in enumerate(curves):
        order.setdefault(c.drive, []).append(i)
    for members in order.values():
        roots = [_find(parent, g) for g in range(len(reps))]
        tree = cKDTree(np.concatenate(reps)) if reps else None
        owner = np.concatenate([np.full(len(r), roots[g]) for g, r in enumerate(reps)]) if reps else None
        for i in members:
            s = resample(curves[i].points, step)[:, :2]
            pairs = _near_pairs(tree, owner, s, cfg.match_m)
            gid, count = np.unique(pairs[:, 1], return_counts=True)
            length = len(s) * step
            need = np.minimum(cfg.min_overlap_m, 0.5 * np.minimum(length, [len(reps[g]) * step for g in gid]))
            joined = [int(g) for g in gid[count * step >= need]]
            if not joined:
                parent.append(len(reps))
                reps.append(s)
                group_of[i] = len(reps) - 1
                continue
            root = min(_find(parent, g) for g in joined)
            for g in joined:
                parent[_find(parent, g)] = root
            new = np.ones(len(s), bool)
            new[pairs[:, 0]] = False
            reps[root] = np.vstack([reps[root], s[new]])
            group_of[i] = root
    label = np.array([_find(parent, g) for g in group_of])
    return [list(np.flatnonzero(label == g)) for g in np.unique(label)]


def _extend(line: np.ndarray, other: np.ndarray, tol: float) -> np.ndarray:
    """``line`` continued by the stretches of ``other`` beyond its ends (where ``other`` overlaps it)."""
    d, j = cKDTree(line[:, :2]).query(other[:, :2])
    near = np.flatnonzero(d <= tol)
    if len(near) < 2:
        return line
    if j[near[-1]] < j[near[0]]:  # the other runs the other way
        other, d, j = other[::-1], d[::-1], j[::-1]
        near = np.flatnonzero(d <= tol)
    first, last = near[0], near[-1]
    head = other[:first] if j[first] <= 2 else other[:0]
    tail = other[last + 1 :] if j[last] >= len(line) - 3 else other[:0]
    return np.vstack([head, line, tail])


def _end_weight(from_end_m: np.ndarray, end_m: float) -> np.ndarray:
    """A curve's weight at points ``from_end_m`` along it from its nearer end: 1 in its body,
    falling to 1 % at the end itself over ``end_m`` (a single drive's curve is least sure at its
    ends, where hooks, driveway ramps and a parked car's edge bend it away from the curb)."""
    return np.clip(from_end_m / end_m, 0.01, 1.0) if end_m > 0 else np.ones_like(from_end_m)


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per column of ``values`` (M, N), the ``weights``-weighted median of its finite entries
    (NaN if none); ``weights`` per row (M,) or per entry (M, N)."""
    order = np.argsort(np.where(np.isfinite(values), values, np.inf), axis=0)
    v = np.take_along_axis(values, order, 0)
    weights = np.broadcast_to(weights[:, None] if weights.ndim == 1 else weights, values.shape)
    w = np.where(np.isfinite(v), np.take_along_axis(weights, order, 0), 0.0)
    cum = np.cumsum(w, axis=0)
    total = cum[-1]
    k = np.argmax(cum >= 0.5 * total, axis=0)
    out = v[k, np.arange(values.shape[1])]
    return np.where(total > 0, out, np.nan)


def _mean_near(values: np.ndarray, weights: np.ndarray, centre: np.ndarray, tol: float) -> np.ndarray:
    """Per column of ``values`` (M, N), the ``weights``-weighted mean of its entries within ``tol``
    of ``centre`` (N,) (``centre`` where none is): the drives that agree with the median are
    averaged, so their independent errors shrink, while one farther off still does not count (two
    drives' median is the heavier one's value, however close the other is)."""
    near = np.isfinite(values) & (np.abs(values - centre) <= tol)
    w = np.where(near, np.broadcast_to(weights, values.shape), 0.0)
    total = w.sum(0)
    mean = (np.where(near, values, 0.0) * w).sum(0) / np.maximum(total, 1e-300)
    return np.where(total > 0, mean, centre)


def fuse(members: list[DriveCurve], cfg: MergeConfig = MergeConfig()) -> MergedCurb:
    """One line for a group of curves (see the module docstring, step 2)."""
    # evidence x length, each stretch weighed by the drive's points there: a curve that cuts corners
    # over few of its points is a poor start
    strength = [m.evidence * cfg.sample_m * float(m.resampled(cfg.sample_m)[1].sum()) for m in members]
    order = [members[i] for i in np.argsort(strength)[::-1]]
    closed = order[0].closed
    line = resample(order[0].points, cfg.sample_m)
    if closed and len(line) > 2:
        line = line[:-1]
    for m in order[1:] if not closed else ():
        line = _extend(line, resample(m.points, cfg.sample_m), cfg.match_m)
    step = cfg.sample_m / 4
    samples = [(m, *m.resampled(step)) for m in members]  # each member's points, their weights
    line = _moved(line, samples, closed, step, cfg)
    for _ in range(cfg.passes - 1):  # again across the fused line: its normals, not the strongest member's
        again = _resampled_ring(line, cfg.sample_m) if closed else resample(line, cfg.sample_m)
        line = _moved(again, samples, closed, step, cfg)
    if closed:
        line = np.vstack([line, line[:1]])
    drives = tuple(sorted({m.drive for m in members}))
    evidence = float(sum(m.evidence for m in members))
    support, lowered = _vertex_support(line, members, cfg)
    return MergedCurb(line, drives, closed, evidence, vertex_support=support, vertex_lowered=lowered)


def _resampled_ring(ring: np.ndarray, step: float) -> np.ndarray:
    """A ring (its first vertex not repeated) with a vertex every ``step`` round it."""
    r = resample(np.vstack([ring, ring[:1]]), step)
    return r[:-1] if len(r) > 3 else ring


def _moved(line: np.ndarray, samples: list, closed: bool, step: float, cfg: MergeConfig) -> np.ndarray:
    """``line``'s vertices moved across it to the members' weighted median offset there, then to the
    mean of those within ``confirm_m`` of it (see the module docstring, step 2); ``samples``: per
    member, (the member, its points every ``step``, their weights: :meth:`DriveCurve.resampled`)."""
    n = normals(line[:, :2], closed)
    lateral = np.full((len(samples), len(line)), np.nan)
    height = np.full((len(samples), len(line)), np.nan)
    w = np.zeros((len(samples), len(line)))
    for i, (m, pts, local) in enumerate(samples):
        d, j = cKDTree(pts[:, :2]).query(line[:, :2], distance_upper_bound=2 * cfg.match_m)
        ok = np.isfinite(d)
        lateral[i, ok] = ((pts[j[ok], :2] - line[ok, :2]) * n[ok]).sum(1)
        height[i, ok] = pts[j[ok], 2]
        ends = 1.0 if m.closed else _end_weight(np.minimum(j, len(pts) - 1 - j) * step, cfg.end_m)
        w[i] = m.evidence * ends * local[np.minimum(j, len(pts) - 1)]
    shift, z = _weighted_median(lateral, w), _weighted_median(height, w)
    shift = _mean_near(lateral, w, shift, cfg.confirm_m)
    line = line.copy()
    line[:, :2] += n * np.nan_to_num(shift)[:, None]
    line[:, 2] = np.where(np.isfinite(z), z, line[:, 2])
    line = remove_loops(line, closed)
    return line


def _vertex_support(line: np.ndarray, members: list[DriveCurve], cfg: MergeConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per vertex of the fused line, how many drives have a curve within ``confirm_m`` of it, and
    how many of them a lowered one (a drive with both there counts by its nearer curve)."""
    near: dict[str, np.ndarray] = {}
    low: dict[str, np.ndarray] = {}
    for m in members:
        d = cKDTree(resample(m.points, cfg.sample_m / 5)[:, :2]).query(line[:, :2])[0]
        best = near.get(m.drive, np.full(len(line), np.inf))
        nearer = d < best
        low[m.drive] = np.where(nearer, m.lowered, low.get(m.drive, np.zeros(len(line), bool)))
        near[m.drive] = np.minimum(best, d)
    within = {k: v <= cfg.confirm_m for k, v in near.items()}
    support = np.sum(list(within.values()), axis=0).astype(np.int32)
    lowered = np.sum([within[k] & low[k] for k in within], axis=0).astype(np.int32)
    return support, lowered


def confirmed(
    merged: list[MergedCurb],
    looked,
    cfg: MergeConfig = MergeConfig(),
    published: list[np.ndarray] | None = None,
    flat=None,
) -> list[MergedCurb]:
    """The merged curbs without the stretches most drives that looked there did not confirm: a
    vertex goes where fewer than half of the drives whose lidars hit it (``looked(xy)``, at least
    two) have a curve within ``confirm_m``; a curb is cut there, pieces under ``min_length_m`` are
    dropped (a ring is kept whole when at least half of it is confirmed, else dropped).  One
    drive's wrong stretch (a hook, a parked car's edge) goes; a stretch only one drive could see
    stays.  Near a ``published`` curb (the previous version's, within ``id_match_m``) the bar is
    ``keep_published`` of the drives instead of half, and its pieces are kept down to
    ``min_piece_m``: a published curb is retired on clearer evidence than a new one is admitted
    on, so one more drive does not make curbs blink in and out of the map.  With ``flat(xy)``
    (the fleet's lidars hit the point's cell and none saw a step there), the stretches
    :func:`off_the_step` finds go too."""
    near_published = _near_lines(published, cfg.sample_m / 2, cfg.id_match_m)
    out = []
    for m in merged:
        old = near_published(m.points)
        share = np.where(old, cfg.keep_published, 0.5)
        keep = ~((m.vertex_support < share * (n := looked(m.points))) & (n >= 2))
        for piece, old_piece in _kept(m, keep, old, cfg):
            if flat is None:
                out.append(piece)
            else:
                out += [p for p, _ in _kept(piece, ~off_the_step(piece, flat(piece.points), cfg), old_piece, cfg)]
    return out


def _kept(m: MergedCurb, keep: np.ndarray, old: np.ndarray, cfg: MergeConfig) -> list[tuple[MergedCurb, np.ndarray]]:
    """The pieces of ``m`` along its ``keep`` vertices, each with its vertices' ``old`` flags (near a
    published curb), of at least ``min_length_m`` (``min_piece_m`` near a published curb); a ring
    kept whole when at least half of it is kept, else dropped."""
    if keep.all() or (m.closed and keep.mean() >= 0.5):  # a ring is one curb: kept whole or not at all
        return [(m, old)]
    if m.closed:
        return []
    out = []
    for run in true_runs(keep):
        shortest = cfg.min_piece_m if old[run].mean() >= 0.5 else cfg.min_length_m
        if polyline_length(m.points[run, :2]) >= shortest:
            out.append((m.piece(run), old[run]))
    return out


def _turn_deg(u: np.ndarray, v: np.ndarray) -> float:
    """The angle between two 2-D directions (0 where either is a point)."""
    nu, nv = np.linalg.norm(u), np.linalg.norm(v)
    if nu < 1e-9 or nv < 1e-9:
        return 0.0
    return float(np.degrees(np.arccos(np.clip(u @ v / (nu * nv), -1.0, 1.0))))


def off_the_step(m: MergedCurb, flat: np.ndarray, cfg: MergeConfig = MergeConfig()) -> np.ndarray:
    """(N,) bool: the vertices of ``m`` that are no curb.  A curb is a step; where the fleet's
    lidars hit a vertex's cell and none saw one (``flat``), at most ``flat_support`` drives confirm
    the vertex and none measured it lowered, the stretch is a drive's mistake when it ends the
    curb or leaves the curb's line (turns by more than ``flat_turn_deg`` against the
    ``flat_along_m`` before or after it): a single drive's curve bridging from an island to the
    roadside across the lane, or a stub bent off the curb.  A stretch that runs on along the line
    is kept: a driveway's lowered kerb inside a curve the drives did not split by height is no
    step either.  On a ring every such vertex counts (no ends, islands have no driveways).
    A curb without per-vertex counts (``vertex_support`` None) is left alone.  On the ci cities
    (seeds 0-3) this cut 0-7.7 m of wrong curve per city against 0-5.1 m of right.  Not cut: a
    flat detour that leaves the line and comes back to it (only the chord across the run is
    compared with the line); cut: a flat crossing ramp round a tight corner that no drive
    measured lowered."""
    if cfg.flat_support == 0 or m.vertex_support is None:
        return np.zeros(len(m.points), bool)
    lowered = m.vertex_lowered if m.vertex_lowered is not None else np.zeros(len(m.points), np.int32)
    cut = flat & (m.vertex_support <= cfg.flat_support) & (lowered == 0)
    if m.closed or not cut.any():
        return cut
    p, k = m.points[:, :2], max(1, round(cfg.flat_along_m / cfg.sample_m))
    for run in true_runs(cut):
        a, b = run[0], run[-1]
        if a == 0 or b == len(p) - 1:
            continue  # the curb ends on flat ground
        chord, before, after = p[b + 1] - p[a - 1], p[a] - p[max(a - k, 0)], p[min(b + k, len(p) - 1)] - p[b]
        if max(_turn_deg(before, chord), _turn_deg(chord, after)) < cfg.flat_turn_deg:
            cut[run] = False
    return cut


def _near_lines(lines: list[np.ndarray] | None, step: float, near_m: float):
    """xy (N, 2+) -> (N,) bool: within ``near_m`` of one of ``lines`` (sampled every ``step``)."""
    if not lines:
        return lambda xy: np.zeros(len(xy), bool)
    tree = cKDTree(_samples(lines, step)[0][:, :2])
    return lambda xy: tree.query(xy[:, :2], distance_upper_bound=near_m)[0] <= near_m


def _without_kinks(c: DriveCurve, cfg: MergeConfig) -> DriveCurve:
    """A drive's open curve without the kinks at its ends (:func:`~curbkit.geometry.polyline.trim_kinks`)."""
    if c.closed or cfg.kink_deg <= 0:
        return c
    return _unstacked(c, trim_kinks(_stacked(c), end_m=cfg.kink_end_m, max_turn_deg=cfg.kink_deg))


def _left_out(fused: MergedCurb, members: list[DriveCurve], cfg: MergeConfig) -> list[DriveCurve]:
    """The stretches of ``members`` that ``fused`` does not run along (farther than twice
    ``match_m``, at least ``min_overlap_m`` long): a curve that touched two curbs joined them in
    one group, but where it, or one of them, runs beside the fused line rather than on it, that
    curb is still there and must not vanish from the map."""
    tree = cKDTree(fused.points[:, :2])
    out = []
    for m in members:
        both = resample(_stacked(m), cfg.sample_m / 2)
        far = tree.query(both[:, :2], distance_upper_bound=2 * cfg.match_m)[0] > 2 * cfg.match_m
        for run in true_runs(far):
            if len(run) > 1 and polyline_length(both[run, :2]) >= max(cfg.min_overlap_m, cfg.sample_m):
                out.append(_unstacked(m, both[run]))
    return out


def merge_curves(
    curves: list[DriveCurve],
    cfg: MergeConfig = MergeConfig(),
    looked=None,
    published: list[np.ndarray] | None = None,
    flat=None,
) -> list[MergedCurb]:
    """Every physical curb of the fleet, fused (the longest first); with ``looked`` (xy -> drives
    whose lidars hit there), only its :func:`confirmed` stretches (``published``: the previous
    version's curbs, UTM lines; ``flat``: xy -> the lidars hit there and saw no step)."""
    merged, todo = [], [_without_kinks(c, cfg) for c in curves]
    for _ in range(3):  # what a fused line left out is grouped and fused again (rarely twice)
        left = []
        for g in group_curves(todo, cfg):
            members = [todo[i] for i in g]
            merged.append(fuse(members, cfg))
            left += _left_out(merged[-1], members, cfg)
        if not (todo := left):
            break
    merged += [fuse([c], cfg) for c in todo]  # still left out after three rounds: each on its own
    if looked is not None:
        merged = confirmed(merged, looked, cfg, published, flat)
    return sorted(merged, key=lambda c: -polyline_length(c.points[:, :2]))


def overlaps(a: list[np.ndarray], b: list[np.ndarray], step: float, near_m: float) -> np.ndarray:
    """(len(a), len(b)) metres of each ``a`` line that run within ``near_m`` of each ``b`` line."""
    if not a or not b:
        return np.zeros((len(a), len(b)))
    pa, line_a = _samples(a, step)
    pb, line_b = _samples(b, step)
    pairs = _near_pairs(cKDTree(pb[:, :2]), line_b, pa[:, :2], near_m)
    out = np.zeros((len(a), len(b)))
    np.add.at(out, (line_a[pairs[:, 0]], pairs[:, 1]), step)
    return out


def _piece_labels(line: np.ndarray, previous: list[np.ndarray], cfg: MergeConfig) -> np.ndarray:
    """Per vertex of ``line``, which of the ``previous`` curbs it belongs to: the nearest within
    ``id_match_m``; vertices near none go to the piece beside them (a gap between two pieces is
    cut at its middle); runs under ``min_piece_m`` go to the run before them (or after)."""
    pts, owner = _samples(previous, cfg.sample_m / 2)
    d, j = cKDTree(pts[:, :2]).query(line[:, :2], distance_upper_bound=cfg.id_match_m)
    label = np.where(np.isfinite(d), owner[np.minimum(j, len(owner) - 1)], -1)
    known = np.flatnonzero(label >= 0)
    if not len(known):
        return label
    # each unlabelled vertex takes the label of the nearer labelled vertex along the line
    pos = np.searchsorted(known, np.arange(len(line)))
    left, right = known[np.clip(pos - 1, 0, len(known) - 1)], known[np.clip(pos, 0, len(known) - 1)]
    idx = np.arange(len(line))
    nearer = np.where(np.abs(idx - left) <= np.abs(right - idx), left, right)
    label = label[nearer]
    s = cumulative_length(line[:, :2])
    while True:
        starts = np.r_[0, np.flatnonzero(np.diff(label)) + 1]
        ends = np.r_[starts[1:], len(label)]
        span = s[np.minimum(ends, len(s) - 1)] - s[starts]
        short = np.flatnonzero(span < cfg.min_piece_m)
        if len(starts) == 1 or not len(short):
            return label
        k = short[np.argmin(span[short])]
        label[starts[k] : ends[k]] = label[starts[k] - 1] if k > 0 else label[ends[k]]


def _keep_pieces(merged: list[MergedCurb], previous: list[np.ndarray], cfg: MergeConfig) -> list[MergedCurb]:
    """Every open merged curb that runs along two or more ``previous`` curbs, cut back into their
    pieces (see the module docstring, step 3); the others as they are."""
    if not previous or not merged:
        return list(merged)
    ab = overlaps([m.points for m in merged], previous, cfg.sample_m, cfg.id_match_m)
    length = np.array([polyline_length(p[:, :2]) for p in previous])
    out = []
    for m, over in zip(merged, ab):
        along = np.flatnonzero((over >= max(cfg.min_piece_m, cfg.sample_m)) & (length >= cfg.min_piece_m))
        if m.closed or len(along) < 2:
            out.append(m)
            continue
        label = _piece_labels(m.points, [previous[j] for j in along], cfg)
        cuts = np.flatnonzero(np.diff(label)) + 1
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(label)]):
            b = min(b + 1, len(label))  # the pieces share their cut vertex: they touch end to end
            out.append(m.piece(slice(a, b)))
    return out


def assign_ids(
    merged: list[MergedCurb], previous: dict[str, np.ndarray], next_number: int, cfg: MergeConfig = MergeConfig()
) -> tuple[list[MergedCurb], int]:
    """Give every merged curb a ``curb_id`` (and ``parents``) from the ``previous`` map's curbs
    (id -> UTM line; see the module docstring, step 3); new ids count from ``next_number``.
    Returns the curbs (cut back into the previous pieces with ``cfg.keep_pieces``) and the next
    free number."""
    if cfg.keep_pieces:
        merged = _keep_pieces(merged, list(previous.values()), cfg)
    prev_ids = list(previous)
    ab = overlaps([m.points for m in merged], list(previous.values()), cfg.sample_m, cfg.id_match_m)
    ba = overlaps(list(previous.values()), [m.points for m in merged], cfg.sample_m, cfg.id_match_m).T
    len_m = np.array([max(polyline_length(m.points[:, :2]), cfg.sample_m) for m in merged])[:, None]
    len_p = np.array([max(polyline_length(p[:, :2]), cfg.sample_m) for p in previous.values()])[None, :]
    related = (ab / len_m >= cfg.id_overlap) | (ba / len_p >= cfg.id_overlap)
    taken: set[int] = set()
    for i, j in sorted(zip(*np.nonzero(related)), key=lambda ij: -ab[ij]):
        if not merged[i].curb_id and j not in taken:
            merged[i].curb_id = prev_ids[j]
            taken.add(j)
    for i, m in enumerate(merged):
        parents = [prev_ids[j] for j in np.flatnonzero(related[i])]
        split = any(related[:, j].sum() > 1 for j in np.flatnonzero(related[i]))
        if not m.curb_id:
            m.curb_id, next_number = f"fc_{next_number:06d}", next_number + 1
        if len(parents) > 1 or split:
            m.parents = tuple(parents)
    return merged, next_number
