"""Where a drive looked, and whether it saw a step there: ground cells of a UTM grid.

A change detector may call a curb *removed* only where the drives looked and saw none.  Being
within sensor range of a trajectory is not looking: a parked car or a bus shelter hides the curb
behind it from every drive that passes.  So a drive's coverage is the set of ``cell_m`` cells of a
UTM grid in which its lidar returns landed near the ground (``ground_band_m`` of the base's height,
within ``range_m`` of the sensor): a curb that lies in such a cell was hit.  And a curb is a step:
per cell the drive also keeps the height range of one sweep's cell means over the cell and its 8
neighbours (:func:`neighbourhood_steps`; the largest over its sweeps: within one sweep neither the
drives' vertical pose errors nor one drive's drift add up; means, so the range noise averages out).
Where the old map has a curb but the drives saw flat ground there, it is gone; where they saw a
step, something is there even when the cameras found no curb.

:class:`CoverageGrid` holds, per cell, how many drives hit it and how many of them saw a step of
``step_m`` there (a vote: one drive's pose noise cannot make a step, nor hide one): a bounded
summary per drive (its cells), never its points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ground_cells", "reduce_cells", "neighbourhood_steps", "CoverageGrid"]

_SHIFT = np.int64(1 << 30)  # cells within +-2^30 of 0 in each axis (0.5 m cells: +-5e5 km): keys below 2^62


def _key(cells: np.ndarray) -> np.ndarray:
    """One int64 per cell, ordered by (x, y); exact (no wrap-around) for cells within +-2^30."""
    c = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    if len(c) and (np.abs(c).max() >= _SHIFT):
        raise ValueError(f"coverage cells beyond +-2^30 of the grid's origin: {np.abs(c).max()}")
    return (c[:, 0] + _SHIFT) * (2 * _SHIFT) + (c[:, 1] + _SHIFT)


def _cells(keys: np.ndarray) -> np.ndarray:
    return np.column_stack([keys // (2 * _SHIFT) - _SHIFT, keys % (2 * _SHIFT) - _SHIFT])


def reduce_cells(cells: np.ndarray, values: np.ndarray, how: str = "mean") -> tuple[np.ndarray, np.ndarray]:
    """Distinct cells (K, 2) with the ``mean`` (or ``max``) of the values in each."""
    keys, inv = np.unique(_key(cells), return_inverse=True)
    if how == "max":
        out = np.full(len(keys), -np.inf)
        np.maximum.at(out, inv, values)
    else:
        out = np.bincount(inv, weights=values, minlength=len(keys)) / np.bincount(inv, minlength=len(keys))
    return _cells(keys), out


def ground_cells(
    points_world: np.ndarray,
    sensor_world: np.ndarray,
    base_z: float,
    cell_m: float,
    range_m: float,
    ground_band_m: tuple[float, float] = (-0.4, 0.45),
) -> tuple[np.ndarray, np.ndarray]:
    """The distinct (K, 2) int64 grid cells of the returns near the ground and within range, with
    the mean return height in each (a mean: the lidar's range noise averages out)."""
    p = np.asarray(points_world, dtype=np.float64)
    dz = p[:, 2] - base_z
    near = np.linalg.norm(p[:, :2] - sensor_world[:2], axis=1) <= range_m
    keep = near & (dz >= ground_band_m[0]) & (dz <= ground_band_m[1])
    return reduce_cells(np.floor(p[keep, :2] / cell_m).astype(np.int64), p[keep, 2])


def neighbourhood_steps(cells: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Per cell, the range of the cell heights ``z`` over it and its 8 neighbours (one sweep's cells)."""
    keys = _key(cells)
    order = np.argsort(keys)
    keys, z_s = keys[order], z[order]
    lo, hi = z_s.copy(), z_s.copy()
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            k = _key(cells[order] + [dx, dy])
            i = np.clip(np.searchsorted(keys, k), 0, len(keys) - 1)
            hit = keys[i] == k
            lo = np.where(hit, np.minimum(lo, z_s[i]), lo)
            hi = np.where(hit, np.maximum(hi, z_s[i]), hi)
    out = np.empty(len(cells))
    out[order] = hi - lo
    return out


@dataclass
class CoverageGrid:
    """How many drives hit each cell and the largest step one of them saw there (sparse, sorted by key)."""

    cell_m: float
    keys: np.ndarray  # (K,) int64 cell keys, sorted
    counts: np.ndarray  # (K,) int32 drives that hit the cell
    stepped: np.ndarray  # (K,) int32 drives that saw a step of at least ``step_m`` there
    step_m: float = 0.09  # flat road within one drive: up to 0.07 (pose noise, crossfall); curbs 0.12-0.3

    @classmethod
    def empty(cls, cell_m: float, step_m: float = 0.09) -> CoverageGrid:
        return cls(cell_m, np.zeros(0, np.int64), np.zeros(0, np.int32), np.zeros(0, np.int32), step_m)

    def add(self, cells: np.ndarray, steps: np.ndarray | None = None) -> None:
        """Count one more drive in each of its (distinct) ``cells``, and where it saw a step."""
        total = self.combine(self.of_drives([(cells, steps)], self.cell_m, self.step_m))
        self.keys, self.counts, self.stepped = total.keys, total.counts, total.stepped

    @classmethod
    def of_drives(cls, drives, cell_m: float, step_m: float = 0.09) -> CoverageGrid:
        """The grid of several drives at once: ``drives`` an iterable of (cells (K, 2), steps (K,) or
        None), each drive's distinct cells counted once, all in one sort."""
        keys, flags = [], []
        for cells, steps in drives:
            k, first = np.unique(_key(cells), return_index=True)
            s = np.zeros(len(first), np.float32) if steps is None else np.asarray(steps, np.float32)[first]
            keys.append(k)
            flags.append(s >= step_m)
        if not keys:
            return cls.empty(cell_m, step_m)
        uniq, inv = np.unique(np.concatenate(keys), return_inverse=True)
        counts = np.bincount(inv, minlength=len(uniq)).astype(np.int32)
        stepped = np.bincount(inv, weights=np.concatenate(flags), minlength=len(uniq)).astype(np.int32)
        return cls(cell_m, uniq, counts, stepped, step_m)

    def combine(self, other: CoverageGrid) -> CoverageGrid:
        """The grid of both grids' drives: counts summed over the union of their cells.  The merge
        builds the fleet's grid batch by batch and combines the parts, so the cost is one sort per
        batch and per combination, not one of the whole grid per drive."""
        if other.cell_m != self.cell_m or other.step_m != self.step_m:
            raise ValueError(f"coverage grids of {self.cell_m} / {other.cell_m} m cells cannot be combined")
        keys, inv = np.unique(np.concatenate([self.keys, other.keys]), return_inverse=True)
        counts = np.bincount(inv, weights=np.concatenate([self.counts, other.counts]), minlength=len(keys))
        stepped = np.bincount(inv, weights=np.concatenate([self.stepped, other.stepped]), minlength=len(keys))
        return CoverageGrid(self.cell_m, keys, counts.astype(np.int32), stepped.astype(np.int32), self.step_m)

    def cells(self) -> np.ndarray:
        """(K, 2) int64 grid cells, in the order of ``keys``."""
        return _cells(self.keys)

    @classmethod
    def total(cls, parts: list[CoverageGrid]) -> CoverageGrid:
        """The partial grids summed pairwise (a balanced tree: each cell is re-sorted log2(parts) times)."""
        if not parts:
            raise ValueError("no coverage grids to sum")
        while len(parts) > 1:
            parts = [a.combine(b) for a, b in zip(parts[::2], parts[1::2])] + (parts[-1:] if len(parts) % 2 else [])
        return parts[0]

    def _lookup(self, xy: np.ndarray, reach: int, values: np.ndarray) -> np.ndarray:
        c = np.floor(np.asarray(xy, dtype=np.float64)[:, :2] / self.cell_m).astype(np.int64)
        out = np.zeros(len(c), values.dtype)
        if not len(self.keys):
            return out
        for dx in range(-reach, reach + 1):
            for dy in range(-reach, reach + 1):
                k = _key(c + [dx, dy])
                i = np.clip(np.searchsorted(self.keys, k), 0, len(self.keys) - 1)
                out = np.maximum(out, np.where(self.keys[i] == k, values[i], 0))
        return out

    def count_at(self, xy: np.ndarray, reach: int = 1) -> np.ndarray:
        """Per point, the most drives that hit a cell within ``reach`` cells of it (a curb line is
        hit on its face and top, which may fall in the next cell)."""
        return self._lookup(xy, reach, self.counts)

    def flat_at(self, xy: np.ndarray) -> np.ndarray:
        """Per point, whether the drives hit its cell and none of them saw a step there."""
        return (self._lookup(xy, 0, self.counts) > 0) & (self._lookup(xy, 0, self.stepped) == 0)

    def step_share_at(self, xy: np.ndarray) -> np.ndarray:
        """Per point, the share of the drives that hit its cell that saw a step there (0 where none looked)."""
        return self._lookup(xy, 0, self.stepped / np.maximum(self.counts, 1))
