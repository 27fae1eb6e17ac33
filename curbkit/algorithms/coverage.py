"""Where a drive looked: the ground cells its lidar returns hit, and their count over a fleet.

A change detector may call a curb *removed* only where the drives looked and saw none.  Being
within sensor range of a trajectory is not looking: a parked car or a bus shelter hides the curb
behind it from every drive that passes.  So a drive's coverage is the set of ``cell_m`` cells of a
UTM grid in which its lidar returns landed near the ground (``ground_band_m`` of the base's height,
within ``range_m`` of the sensor): a curb that lies in such a cell was hit, so it was seen.  A
:class:`CoverageGrid` counts, per cell, how many drives hit it; the fleet's merge and change
detection read that count (a bounded summary per drive, not its points).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ground_cells", "CoverageGrid"]


def ground_cells(
    points_world: np.ndarray,
    sensor_world: np.ndarray,
    base_z: float,
    cell_m: float,
    range_m: float,
    ground_band_m: tuple[float, float] = (-0.5, 0.6),
) -> np.ndarray:
    """The distinct (K, 2) int64 grid cells of the returns near the ground and within range."""
    p = np.asarray(points_world, dtype=np.float64)
    dz = p[:, 2] - base_z
    near = np.linalg.norm(p[:, :2] - sensor_world[:2], axis=1) <= range_m
    keep = near & (dz >= ground_band_m[0]) & (dz <= ground_band_m[1])
    return np.unique(np.floor(p[keep, :2] / cell_m).astype(np.int64), axis=0)


@dataclass
class CoverageGrid:
    """How many drives hit each cell (sparse: the cells and their counts, sorted by key)."""

    cell_m: float
    keys: np.ndarray  # (K,) int64 cell keys, sorted
    counts: np.ndarray  # (K,) int32 drives that hit the cell

    _SHIFT = np.int64(1 << 31)

    @classmethod
    def empty(cls, cell_m: float) -> CoverageGrid:
        return cls(cell_m, np.zeros(0, np.int64), np.zeros(0, np.int32))

    @classmethod
    def _key(cls, cells: np.ndarray) -> np.ndarray:
        c = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        return (c[:, 0] + cls._SHIFT) * (2 * cls._SHIFT) + (c[:, 1] + cls._SHIFT)

    def add(self, cells: np.ndarray) -> None:
        """Count one more drive in each of its (distinct) ``cells``."""
        k = np.unique(self._key(cells))
        keys, inv = np.unique(np.concatenate([self.keys, k]), return_inverse=True)
        counts = np.zeros(len(keys), np.int32)
        np.add.at(counts, inv[: len(self.keys)], self.counts)
        np.add.at(counts, inv[len(self.keys) :], 1)
        self.keys, self.counts = keys, counts

    def count_at(self, xy: np.ndarray, reach: int = 1) -> np.ndarray:
        """Per point, the most drives that hit a cell within ``reach`` cells of it (a curb line is
        hit on its face and top, which may fall in the next cell)."""
        c = np.floor(np.asarray(xy, dtype=np.float64)[:, :2] / self.cell_m).astype(np.int64)
        out = np.zeros(len(c), np.int32)
        if not len(self.keys):
            return out
        for dx in range(-reach, reach + 1):
            for dy in range(-reach, reach + 1):
                k = self._key(c + [dx, dy])
                i = np.clip(np.searchsorted(self.keys, k), 0, len(self.keys) - 1)
                out = np.maximum(out, np.where(self.keys[i] == k, self.counts[i], 0))
        return out
