"""The sphere-based wide-angle models: Mei's unified model (``omni-radtan``), the extended unified
model (``eucm``) and the double sphere model (``ds``), each with a closed-form unproject.

**Unified / Mei** (C. Mei, P. Rives, "Single View Point Omnidirectional Camera Calibration from
Planar Grids", ICRA 2007; Kalibr's ``omni``, intrinsics ``[xi, fu, fv, cu, cv]``): the point goes
onto the unit sphere, ``d = |p|``, and is projected from a centre ``xi`` behind it,
``m = (x, y) / (z + xi d)``; ``m`` is then radtan-distorted (:mod:`curbkit.camera.radtan`) and
``u = fu m_x + cu``. Valid: ``z > -w d`` with ``w = xi`` for ``xi <= 1`` and ``1 / xi`` beyond,
and ``|m|`` inside the distortion's fold. Unproject: undistort (Newton), then lift,
``ray = (eta m_x, eta m_y, eta - xi)`` with ``eta = (xi + sqrt(1 + (1 - xi^2) |m|^2)) / (1 + |m|^2)``.

**Extended unified** (B. Khomutenko, G. Garcia, P. Martinet, "An Enhanced Unified Camera Model",
RA-L 2016; Kalibr's ``eucm``, intrinsics ``[alpha, beta, fu, fv, cu, cv]``):
``rho = sqrt(beta (x^2 + y^2) + z^2)``, ``m = (x, y) / (alpha rho + (1 - alpha) z)``. Valid:
``z > -w rho`` with ``w = alpha / (1 - alpha)`` for ``alpha <= 1/2`` and ``(1 - alpha) / alpha``
beyond. Unproject (closed form): ``r^2 = |m|^2``, valid for ``alpha <= 1/2`` or
``r^2 < 1 / (beta (2 alpha - 1))``; ``m_z = (1 - beta alpha^2 r^2) / (alpha sqrt(1 - (2 alpha - 1)
beta r^2) + 1 - alpha)``, ``ray = (m_x, m_y, m_z) / |.|``.

**Double sphere** (V. Usenko, N. Demmel, D. Cremers, "The Double Sphere Camera Model", 3DV 2018;
Kalibr's ``ds``, intrinsics ``[xi, alpha, fu, fv, cu, cv]``): ``d1 = |p|``,
``d2 = |(x, y, xi d1 + z)|``, ``m = (x, y) / (alpha d2 + (1 - alpha) (xi d1 + z))``. Valid:
``z > -w2 d1`` with ``w1 = alpha / (1 - alpha)`` (``alpha <= 1/2``) or ``(1 - alpha) / alpha``,
``w2 = (w1 + xi) / sqrt(2 w1 xi + xi^2 + 1)``. Unproject (closed form, the paper's eq. 47-50):
valid for ``alpha <= 1/2`` or ``r^2 <= 1 / (2 alpha - 1)``; ``m_z = (1 - alpha^2 r^2) /
(alpha sqrt(1 - (2 alpha - 1) r^2) + 1 - alpha)``, ``ray = (m_z xi + sqrt(m_z^2 + (1 - xi^2) r^2))
/ (m_z^2 + r^2) (m_x, m_y, m_z) - (0, 0, xi)``.

Each model's ``theta_max`` is the rim of its valid region (``acos(-w)``; for Mei also where
``|m|`` reaches the distortion's fold), from the parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from curbkit.camera.base import CameraModel, CameraModelError
from curbkit.camera.radtan import distort, radial_limit, undistort

__all__ = ["Mei", "ExtendedUnified", "DoubleSphere"]


def _rim(radius, limit: float) -> float:
    """The valid region's rim: ``limit`` (the published condition) unless the image radius
    ``radius(theta)`` stops increasing (or its denominator vanishes) before it, as it does for the
    double sphere with ``xi < 0`` and a small ``alpha``; then that angle, bisected to 1e-12 rad."""
    theta = np.append(np.linspace(0.0, limit, 20001)[:-1], limit * (1.0 - 1e-12))  # and right at the rim
    with np.errstate(invalid="ignore", divide="ignore"):
        m = radius(theta)
        bad = np.flatnonzero(~(np.isfinite(m[1:]) & (np.diff(m) > 0)))
    if not len(bad):
        return limit
    lo, hi = float(theta[bad[0]]), float(theta[bad[0] + 1])

    def fine(t: float) -> bool:
        with np.errstate(invalid="ignore", divide="ignore"):
            a, b = radius(np.array([t, t + 1e-13]))
        return bool(np.isfinite(b) and b > a)

    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if fine(mid) else (lo, mid)
    return lo


def _w(alpha: float) -> float:
    return alpha / (1.0 - alpha) if alpha <= 0.5 else (1.0 - alpha) / alpha


@dataclass(frozen=True)
class Mei(CameraModel):
    """Mei's unified model with radtan distortion ``d = (k1, k2, p1, p2)`` (zeros: Kalibr's ``omni-none``)."""

    xi: float
    fu: float
    fv: float
    cu: float
    cv: float
    d: tuple[float, ...]
    width: int
    height: int

    camera_model = "omni"
    distortion_model = "radtan"

    def __post_init__(self) -> None:
        self._check_pinhole()
        object.__setattr__(self, "xi", float(self.xi))
        if not (np.isfinite(self.xi) and self.xi >= 0):
            raise CameraModelError(f"Mei: xi must be finite and >= 0, got {self.xi}")
        object.__setattr__(self, "d", self._coefficients("Mei", "distortion_coeffs", self.d, (4, 5)))
        m_max = radial_limit(self.d)  # inf: the distortion never folds
        w = self.xi if self.xi <= 1 else 1.0 / self.xi

        # |m| = sin(theta) / (cos(theta) + xi) grows with theta up to the rim acos(-w) (to infinity for
        # xi <= 1): the valid region ends at the rim or where |m| reaches the distortion's fold
        def m_of(t: float) -> float:
            return float(np.sin(t) / (np.cos(t) + self.xi))

        lo, hi = 0.0, float(np.arccos(-w))
        if np.isfinite(m_max) and (self.xi <= 1 or m_of(hi) > m_max):
            for _ in range(100):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if m_of(mid) <= m_max else (lo, mid)
            hi = lo
        object.__setattr__(self, "m_max", m_max)
        object.__setattr__(self, "w", w)
        object.__setattr__(self, "theta_max", hi)

    def _project_normalised(self, p: np.ndarray):
        d = np.linalg.norm(p, axis=1)
        den = p[:, 2] + self.xi * d
        mx, my = p[:, 0] / den, p[:, 1] / den
        valid = (p[:, 2] > -self.w * d) & (den > 0) & (mx * mx + my * my <= self.m_max**2)
        xd, yd = distort(mx, my, self.d)
        return xd, yd, valid

    def _unproject_normalised(self, a: np.ndarray, b: np.ndarray):
        mx, my, ok = undistort(a, b, self.d, self.m_max)
        r2 = mx * mx + my * my
        disc = 1.0 + (1.0 - self.xi**2) * r2
        eta = (self.xi + np.sqrt(np.maximum(disc, 0.0))) / (1.0 + r2)
        rays = np.stack([eta * mx, eta * my, eta - self.xi], axis=1)
        ok &= (disc >= 0) & (rays[:, 2] > -self.w)
        return rays, ok

    def kalibr(self) -> dict:
        return {
            "camera_model": "omni",
            "distortion_model": "radtan",
            "intrinsics": [self.xi, self.fu, self.fv, self.cu, self.cv],
            "distortion_coeffs": list(self.d),
            "resolution": [self.width, self.height],
        }


def _alpha_ok(name: str, alpha: float) -> float:
    alpha = float(alpha)
    if not (np.isfinite(alpha) and 0.0 <= alpha <= 1.0):
        raise CameraModelError(f"{name}: alpha must be in [0, 1], got {alpha}")
    return alpha


@dataclass(frozen=True)
class ExtendedUnified(CameraModel):
    """The extended unified camera model (EUCM), ``alpha`` in [0, 1], ``beta`` > 0."""

    alpha: float
    beta: float
    fu: float
    fv: float
    cu: float
    cv: float
    width: int
    height: int

    camera_model = "eucm"
    distortion_model = "none"

    def __post_init__(self) -> None:
        self._check_pinhole()
        object.__setattr__(self, "alpha", _alpha_ok("ExtendedUnified", self.alpha))
        object.__setattr__(self, "beta", float(self.beta))
        if not (np.isfinite(self.beta) and self.beta > 0):
            raise CameraModelError(f"ExtendedUnified: beta must be finite and positive, got {self.beta}")
        w = _w(self.alpha)
        object.__setattr__(self, "w", w)
        # the rim cos = -w sqrt(beta sin^2 + cos^2): tan^2 = (1 - w^2) / (w^2 beta), on the far side
        object.__setattr__(self, "theta_max", float(np.pi - np.arctan2(np.sqrt(1.0 - w * w), w * np.sqrt(self.beta))))

    def _project_normalised(self, p: np.ndarray):
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        rho = np.sqrt(self.beta * (x * x + y * y) + z * z)
        den = self.alpha * rho + (1.0 - self.alpha) * z
        return x / den, y / den, (z > -self.w * rho) & (den > 0)

    def _unproject_normalised(self, a: np.ndarray, b: np.ndarray):
        al, be = self.alpha, self.beta
        r2 = a * a + b * b
        disc = 1.0 - (2.0 * al - 1.0) * be * r2
        ok = disc > 0 if al > 0.5 else np.ones(len(a), dtype=bool)
        mz = (1.0 - be * al * al * r2) / (al * np.sqrt(np.maximum(disc, 0.0)) + 1.0 - al)
        rays = np.stack([a, b, mz], axis=1)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        return rays, ok

    def kalibr(self) -> dict:
        return {
            "camera_model": "eucm",
            "distortion_model": "none",
            "intrinsics": [self.alpha, self.beta, self.fu, self.fv, self.cu, self.cv],
            "distortion_coeffs": [],
            "resolution": [self.width, self.height],
        }


@dataclass(frozen=True)
class DoubleSphere(CameraModel):
    """The double sphere model, ``xi`` (the second sphere's offset) and ``alpha`` in [0, 1]."""

    xi: float
    alpha: float
    fu: float
    fv: float
    cu: float
    cv: float
    width: int
    height: int

    camera_model = "ds"
    distortion_model = "none"

    def __post_init__(self) -> None:
        self._check_pinhole()
        object.__setattr__(self, "xi", float(self.xi))
        if not (np.isfinite(self.xi) and -1.0 < self.xi):
            raise CameraModelError(f"DoubleSphere: xi must be finite and > -1, got {self.xi}")
        object.__setattr__(self, "alpha", _alpha_ok("DoubleSphere", self.alpha))
        w1 = _w(self.alpha)
        w2 = (w1 + self.xi) / np.sqrt(2.0 * w1 * self.xi + self.xi**2 + 1.0)
        object.__setattr__(self, "w2", float(w2))
        object.__setattr__(self, "theta_max", _rim(self._radius, float(np.arccos(np.clip(-w2, -1.0, 1.0)))))

    def _radius(self, theta: np.ndarray) -> np.ndarray:
        """``|m|`` of the ray at ``theta`` from the axis (NaN where the denominator is not positive)."""
        s, c = np.sin(theta), np.cos(theta)
        zx = self.xi + c
        den = self.alpha * np.sqrt(s * s + zx * zx) + (1.0 - self.alpha) * zx
        return np.where(den > 0, s / np.where(den > 0, den, 1.0), np.nan)

    def _project_normalised(self, p: np.ndarray):
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        d1 = np.linalg.norm(p, axis=1)
        zx = self.xi * d1 + z
        d2 = np.sqrt(x * x + y * y + zx * zx)
        den = self.alpha * d2 + (1.0 - self.alpha) * zx
        return x / den, y / den, (z > -self.w2 * d1) & (den > 0) & (z >= np.cos(self.theta_max) * d1)

    def _unproject_normalised(self, a: np.ndarray, b: np.ndarray):
        al, xi = self.alpha, self.xi
        r2 = a * a + b * b
        disc = 1.0 - (2.0 * al - 1.0) * r2
        ok = disc >= 0 if al > 0.5 else np.ones(len(a), dtype=bool)
        mz = (1.0 - al * al * r2) / (al * np.sqrt(np.maximum(disc, 0.0)) + 1.0 - al)
        disc2 = mz * mz + (1.0 - xi * xi) * r2
        ok &= disc2 >= 0
        k = (mz * xi + np.sqrt(np.maximum(disc2, 0.0))) / (mz * mz + r2)
        rays = np.stack([k * a, k * b, k * mz - xi], axis=1)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        ok &= (rays[:, 2] > -self.w2 - 1e-9) & (rays[:, 2] >= np.cos(self.theta_max) - 1e-9)  # rounding at the rim
        return rays, ok

    def kalibr(self) -> dict:
        return {
            "camera_model": "ds",
            "distortion_model": "none",
            "intrinsics": [self.xi, self.alpha, self.fu, self.fv, self.cu, self.cv],
            "distortion_coeffs": [],
            "resolution": [self.width, self.height],
        }
