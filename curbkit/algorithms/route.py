"""Positions along the driven route."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from curbkit.geometry.polyline import cumulative_length

__all__ = ["route_position"]


def route_position(curbs, trajectory: np.ndarray) -> np.ndarray:
    """Per ground-truth curb, the distance along the driven route (m) of the trajectory point
    nearest its middle: where along the drive the curb was passed."""
    traj = np.asarray(trajectory)[:, :2]
    s = cumulative_length(traj)
    mid = np.array([c.points_utm[len(c.points_utm) // 2, :2] for c in curbs])
    return s[cKDTree(traj).query(mid)[1]]
