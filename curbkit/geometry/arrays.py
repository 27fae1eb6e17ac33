"""Small array helpers shared by the algorithms and the artifacts."""

from __future__ import annotations

import numpy as np

__all__ = ["group_rows"]


def group_rows(ids: np.ndarray, n: int) -> list[np.ndarray]:
    """Row indices of each id 0..n-1, each in row order (one sort, not one mask per id)."""
    ids = np.asarray(ids)
    order = np.argsort(ids, kind="stable")
    bounds = np.searchsorted(ids[order], np.arange(n + 1))
    return [order[bounds[i] : bounds[i + 1]] for i in range(n)]
