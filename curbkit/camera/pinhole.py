"""Pinhole camera with radial-tangential distortion: Kalibr's ``pinhole-radtan``, OpenCV's standard model.

A point ``(x, y, z)``, ``z > 0``, projects to ``u = fu x_d + cu, v = fv y_d + cv`` with ``(x_d, y_d)``
the :mod:`curbkit.camera.radtan` distortion of ``(x / z, y / z)``. It agrees with
``cv2.projectPoints`` (distortion ``(k1, k2, p1, p2[, k3])``). Valid: ``z > 0`` and the undistorted
radius inside the fold of the distortion (:func:`curbkit.camera.radtan.radial_limit`), so
``theta_max = atan(r_max)`` comes from the coefficients, not from an assumed angle (90 degrees
when the distortion never folds).
Unproject: Newton's method on the distortion (see :mod:`curbkit.camera.radtan`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from curbkit.camera.base import CameraModel
from curbkit.camera.radtan import distort, radial_limit, undistort

__all__ = ["PinholeRadtan"]


@dataclass(frozen=True)
class PinholeRadtan(CameraModel):
    """Pinhole + radtan; ``d = (k1, k2, p1, p2)`` (Kalibr) or ``(k1, k2, p1, p2, k3)`` (OpenCV)."""

    fu: float
    fv: float
    cu: float
    cv: float
    d: tuple[float, ...]
    width: int
    height: int

    camera_model = "pinhole"
    distortion_model = "radtan"

    def __post_init__(self) -> None:
        self._check_pinhole()
        object.__setattr__(self, "d", self._coefficients("PinholeRadtan", "distortion_coeffs", self.d, (4, 5)))
        r_max = radial_limit(self.d)  # inf: the distortion never folds, every z > 0 is valid
        object.__setattr__(self, "r_max", r_max)
        object.__setattr__(self, "theta_max", float(np.arctan(r_max)))

    @property
    def D(self) -> np.ndarray:
        """The distortion coefficients as OpenCV takes them, ``(k1, k2, p1, p2[, k3])``."""
        return np.array(self.d, dtype=np.float64)

    def _project_normalised(self, p: np.ndarray):
        z = p[:, 2]
        x, y = p[:, 0] / z, p[:, 1] / z
        valid = (z > 0) & (x * x + y * y <= self.r_max**2 * (1 + 1e-12))
        xd, yd = distort(x, y, self.d)
        return xd, yd, valid

    def _unproject_normalised(self, a: np.ndarray, b: np.ndarray):
        x, y, ok = undistort(a, b, self.d, self.r_max)
        rays = np.stack([x, y, np.ones_like(x)], axis=1)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        return rays, ok

    def kalibr(self) -> dict:
        return {
            "camera_model": "pinhole",
            "distortion_model": "radtan",
            "intrinsics": [self.fu, self.fv, self.cu, self.cv],
            "distortion_coeffs": list(self.d),
            "resolution": [self.width, self.height],
        }
