"""SE(3) conventions and helpers.

Conventions (see ``data/README.md``):

* ``T_a_b`` is a 4x4 homogeneous matrix that maps points expressed in frame ``b``
  into frame ``a``: ``p_a = T_a_b @ p_b``.  Chains read right to left:
  ``T_world_lidar = T_world_base @ T_base_lidar``.
* Poses are float64.  World coordinates are UTM metres (northing ~6.5e6), where
  float32 would lose centimetres; code that needs float32 (ray casting, rerun)
  subtracts a documented local origin first.
* Rotations between two poses are interpolated by spherical linear interpolation
  (SLERP) and translations linearly: the decoupled SE(3) interpolation every
  lidar driver and motion-compensation pipeline uses at 100 Hz pose rates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "make_T",
    "invert",
    "transform_points",
    "is_rotation",
    "rpy_to_matrix",
    "PoseStream",
]


def _rodrigues(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of rotation vectors (N, 3): ``I + a [v]x + b [v]x^2`` with
    ``a = sin(t) / t``, ``b = (1 - cos(t)) / t^2`` (their series below 1e-4 rad)."""
    theta2 = np.einsum("ni,ni->n", rotvec, rotvec)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    x, y, z = rotvec.T
    K = np.zeros((len(rotvec), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -z, y, -x
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = z, -y, x
    return np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)


def make_T(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """Build homogeneous transforms from rotations ``(..., 3, 3)`` and translations ``(..., 3)``."""
    R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
    t = np.zeros(3) if t is None else np.asarray(t, dtype=np.float64)
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(batch + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``(..., 4, 4)`` (uses R^T, no general inverse)."""
    T = np.asarray(T, dtype=np.float64)
    R_inv = np.swapaxes(T[..., :3, :3], -1, -2)
    t_inv = -np.einsum("...ij,...j->...i", R_inv, T[..., :3, 3])
    return make_T(R_inv, t_inv)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply ``T`` (4x4, or one 4x4 per point ``(N, 4, 4)``) to points ``(N, 3)``.

    The result is float64 when ``T`` is float64, so UTM coordinates keep their precision.
    """
    T = np.asarray(T)
    points = np.asarray(points)
    if T.ndim == 2:
        return points @ T[:3, :3].T + T[:3, 3]
    return np.einsum("nij,nj->ni", T[:, :3, :3], points) + T[:, :3, 3]


def is_rotation(R: np.ndarray, tol: float = 1e-6) -> bool:
    """True when ``R`` is a proper rotation (orthonormal, det +1) within ``tol``."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        return False
    return bool(np.allclose(R.T @ R, np.eye(3), atol=tol) and abs(np.linalg.det(R) - 1.0) < tol)


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation from roll (x), pitch (y), yaw (z) in radians, applied as R = Rz @ Ry @ Rx."""
    return Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()


@dataclass(frozen=True)
class PoseStream:
    """A time-stamped sequence of poses ``T_world_base`` with SE(3) interpolation.

    ``times`` are seconds (float64, strictly increasing); ``T_world_base`` is ``(N, 4, 4)``
    float64.  Query times outside ``[times[0], times[-1]]`` are never extrapolated:
    :meth:`at` raises, :meth:`covers` tells which queries are inside.
    """

    times: np.ndarray
    T_world_base: np.ndarray
    max_gap_s: float = float("inf")  # poses further apart than this are a gap (a GNSS outage): not covered

    def __post_init__(self) -> None:
        times = np.asarray(self.times, dtype=np.float64)
        T = np.asarray(self.T_world_base, dtype=np.float64)
        if times.ndim != 1 or len(times) < 2:
            raise ValueError(f"PoseStream needs at least two poses, got times of shape {times.shape}")
        if T.shape != (len(times), 4, 4):
            raise ValueError(f"PoseStream: T_world_base has shape {T.shape}, expected ({len(times)}, 4, 4)")
        if not np.all(np.diff(times) > 0):
            raise ValueError("PoseStream: times must be strictly increasing")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "T_world_base", T)
        # slerp as scipy's Slerp computes it: R_i exp(w * log(R_i^T R_{i+1})), here with the
        # interval rotation vectors computed once and Rodrigues' formula per query (scipy's
        # Rotation objects cost ~1 ms a call, the per-firing-column motion correction's main cost)
        rot = Rotation.from_matrix(T[:, :3, :3])
        object.__setattr__(self, "_R", rot.as_matrix())
        object.__setattr__(self, "_rotvec", (rot[:-1].inv() * rot[1:]).as_rotvec() if len(T) > 1 else np.zeros((0, 3)))
        object.__setattr__(self, "_gap", np.diff(times) > self.max_gap_s)  # per interval: an outage

    def __len__(self) -> int:
        return len(self.times)

    @property
    def start(self) -> float:
        return float(self.times[0])

    @property
    def end(self) -> float:
        return float(self.times[-1])

    def covers(self, t: np.ndarray) -> np.ndarray:
        """Boolean mask of the query times that lie inside the stream and outside its gaps
        (consecutive poses more than ``max_gap_s`` apart: no interpolation across an outage)."""
        t = np.asarray(t, dtype=np.float64)
        inside = (t >= self.times[0]) & (t <= self.times[-1])
        if self._gap.any():
            j = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2)
            inside &= ~self._gap[j] | (t == self.times[j]) | (t == self.times[j + 1])
        return inside

    def gaps(self) -> np.ndarray:
        """(G, 2) start and end times of the gaps longer than ``max_gap_s``."""
        i = np.flatnonzero(self._gap)
        return np.column_stack([self.times[i], self.times[i + 1]])

    def why_not(self, t: float) -> str:
        """Why time ``t`` is not covered ('' if it is)."""
        if t < self.times[0] or t > self.times[-1]:
            return f"outside the pose stream [{self.start:.3f}, {self.end:.3f}] s"
        for a, b in self.gaps():
            if a < t < b:
                return f"in a {b - a:.2f} s gap of the poses ({a:.3f}-{b:.3f} s)"
        return ""

    def at(self, t: float | np.ndarray) -> np.ndarray:
        """Interpolated ``T_world_base`` at time(s) ``t``: ``(4, 4)`` for a scalar, else ``(N, 4, 4)``."""
        t_arr = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if not np.all(self.covers(t_arr)):
            bad = t_arr[~self.covers(t_arr)]
            raise ValueError(
                f"PoseStream.at: {len(bad)} query time(s) not covered (first: {bad[0]:.6f} s, "
                f"{self.why_not(float(bad[0]))}); poses are not extrapolated or bridged across gaps"
            )
        idx = np.clip(np.searchsorted(self.times, t_arr, side="right") - 1, 0, len(self.times) - 2)
        t0, t1 = self.times[idx], self.times[idx + 1]
        w = ((t_arr - t0) / (t1 - t0))[:, None]
        p = (1.0 - w) * self.T_world_base[idx, :3, 3] + w * self.T_world_base[idx + 1, :3, 3]
        R = self._R[idx] @ _rodrigues(self._rotvec[idx] * w)
        out = make_T(R, p)
        return out[0] if np.ndim(t) == 0 else out

    def relative(self, t_from: np.ndarray, t_to: float) -> np.ndarray:
        """``T_base(t_to)_base(t_from)``: moves points measured at ``t_from`` into the base frame at ``t_to``."""
        return invert(self.at(t_to))[None] @ self.at(np.atleast_1d(t_from))
