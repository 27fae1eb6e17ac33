"""What every camera model shares: the pinhole intrinsics, the image, the valid region, the pixel rays.

A model is a frozen dataclass with ``fu, fv, cu, cv, width, height`` and its own parameters. It
implements :meth:`CameraModel._project_normalised` (camera-frame points -> normalised image
coordinates ``((u - cu) / fu, (v - cv) / fv)`` and the model-valid mask) and
:meth:`CameraModel._unproject_normalised` (the inverse, to unit rays), and sets ``theta_max``:
the largest angle from the optical axis inside its valid region (where the projection is
one-to-one), derived from the calibration. The base class turns those into the public interface:

- ``project(points_cam, check_bounds=True) -> (uv, valid)``: ``(N, 3)`` float64 points in the
  OpenCV camera frame (x right, y down, z forward) to ``(N, 2)`` pixels; invalid: non-finite or
  zero points, points outside the model's valid region (their uv is NaN) and, with
  ``check_bounds``, pixels outside the image (their uv is still the model's value).
- ``unproject(uv) -> (rays, valid)``: ``(N, 2)`` pixels to ``(N, 3)`` unit rays; invalid
  (NaN): non-finite pixels and pixels no ray of the valid region reaches.
- ``pixel_rays()``: the rays of every pixel centre, cached, read-only.
- ``fov_deg``: the field of view, twice the largest angle from the axis at which a valid ray
  lands in the image (the image corners, or the valid region's rim where it lies inside the image).
- ``kalibr()``: the Kalibr camchain entry (``camera_model``, ``distortion_model``, ``intrinsics``,
  ``distortion_coeffs``, ``resolution``) that :func:`curbkit.camera.from_kalibr` reads back.

Pixel convention (OpenCV's): integer coordinates are pixel centres; the image covers
``u in [-0.5, width - 0.5)`` and ``v in [-0.5, height - 0.5)``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from curbkit.errors import CurbkitError

__all__ = ["CameraModel", "CameraModelError"]


class CameraModelError(CurbkitError, ValueError):
    """Camera parameters that cannot describe a camera; the message names the parameter."""


class CameraModel(ABC):
    """Base of the camera models (see the module docstring for the interface)."""

    #: Kalibr's ``camera_model`` and ``distortion_model`` names
    camera_model: ClassVar[str]
    distortion_model: ClassVar[str]

    fu: float
    fv: float
    cu: float
    cv: float
    width: int
    height: int

    # ------------------------------------------------------------------ construction helpers
    def _check_pinhole(self) -> None:
        """Validate and normalise the pinhole part: positive finite focal lengths, a finite
        principal point, a positive integer image size."""
        name = type(self).__name__
        for key in ("fu", "fv", "cu", "cv"):
            object.__setattr__(self, key, float(getattr(self, key)))
        if not (np.isfinite(self.fu) and np.isfinite(self.fv) and self.fu > 0 and self.fv > 0):
            raise CameraModelError(f"{name}: focal lengths must be finite and positive, got fu={self.fu}, fv={self.fv}")
        if not (np.isfinite(self.cu) and np.isfinite(self.cv)):
            raise CameraModelError(f"{name}: principal point must be finite, got ({self.cu}, {self.cv})")
        w, h = self.width, self.height
        if isinstance(w, bool) or isinstance(h, bool) or int(w) != w or int(h) != h or w <= 0 or h <= 0:
            raise CameraModelError(f"{name}: image size must be positive integers, got {w}x{h}")
        object.__setattr__(self, "width", int(w))
        object.__setattr__(self, "height", int(h))

    @staticmethod
    def _coefficients(name: str, field: str, values, allowed_lengths: tuple[int, ...]) -> tuple[float, ...]:
        """``values`` as a tuple of finite floats of one of ``allowed_lengths``, or a named error."""
        try:
            c = tuple(float(x) for x in np.ravel(np.asarray(values, dtype=np.float64)))
        except (TypeError, ValueError):
            c = None
        if c is None or len(c) not in allowed_lengths or not all(np.isfinite(c)):
            n = " or ".join(str(k) for k in allowed_lengths)
            raise CameraModelError(f"{name}: {field}: need {n} finite coefficients, got {values!r}")
        return c

    def __getstate__(self) -> dict:
        return {key: val for key, val in self.__dict__.items() if key != "_pixel_rays"}  # do not pickle the cache

    # ------------------------------------------------------------------ the model's part
    theta_max: float  # set by each model: largest angle from the optical axis in its valid region

    # The two hooks below back the base class's project / unproject; a model with its own faster
    # project / unproject (KannalaBrandt's blocked kernels) overrides those instead.
    def _project_normalised(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(N, 3)`` points -> normalised coordinates ``a, b`` ``(N,)`` and the model-valid mask."""
        raise NotImplementedError(f"{type(self).__name__} overrides neither project nor _project_normalised")

    def _unproject_normalised(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised coordinates -> unit rays ``(N, 3)`` and a valid mask (finite inputs only)."""
        raise NotImplementedError(f"{type(self).__name__} overrides neither unproject nor _unproject_normalised")

    @abstractmethod
    def kalibr(self) -> dict:
        """The Kalibr camchain entry of this camera."""

    # ------------------------------------------------------------------ the public interface
    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix (float64)."""
        return np.array([[self.fu, 0.0, self.cu], [0.0, self.fv, self.cv], [0.0, 0.0, 1.0]])

    @property
    def kalibr_name(self) -> str:
        """``camera_model-distortion_model``, e.g. ``pinhole-radtan``."""
        return f"{self.camera_model}-{self.distortion_model}"

    def in_image(self, uv: np.ndarray) -> np.ndarray:
        """Pixels inside the half-open image ``[-0.5, w - 0.5) x [-0.5, h - 0.5)``."""
        u, v = uv[:, 0], uv[:, 1]
        return (u >= -0.5) & (u < self.width - 0.5) & (v >= -0.5) & (v < self.height - 0.5)

    def project(self, points_cam: np.ndarray, check_bounds: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-frame points ``(N, 3)`` to pixels ``(N, 2)`` and a valid mask (module docstring)."""
        p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore", under="ignore"):
            finite = np.isfinite(p).all(axis=1) & (np.abs(p).max(axis=1, initial=0.0) > 0)
            a, b, valid = self._project_normalised(np.where(finite[:, None], p, 1.0))
            valid &= finite & np.isfinite(a) & np.isfinite(b)
            uv = np.empty((len(p), 2))
            np.multiply(a, self.fu, out=uv[:, 0])
            uv[:, 0] += self.cu
            np.multiply(b, self.fv, out=uv[:, 1])
            uv[:, 1] += self.cv
        if not valid.all():
            uv[~valid] = np.nan
        if check_bounds:
            valid &= self.in_image(uv)
        return uv, valid

    def unproject(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit rays ``(N, 3)`` for pixels ``(N, 2)`` and a valid mask (invalid rays are NaN)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore", under="ignore"):
            finite = np.isfinite(uv).all(axis=1)
            a = np.where(finite, (uv[:, 0] - self.cu) / self.fu, 0.0)
            b = np.where(finite, (uv[:, 1] - self.cv) / self.fv, 0.0)
            rays, valid = self._unproject_normalised(a, b)
            valid &= finite & np.isfinite(rays).all(axis=1)
        rays[~valid] = np.nan
        return rays, valid

    def pixel_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Rays ``(height, width, 3)`` and valid mask ``(height, width)`` for every pixel centre.

        Rays no valid ray reaches are NaN (valid False). Computed once per camera and cached;
        the arrays are shared and read-only.
        """
        cached = self.__dict__.get("_pixel_rays")
        if cached is None:
            v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
            rays, valid = self.unproject(np.stack([u.ravel(), v.ravel()], axis=1))
            rays = rays.reshape(self.height, self.width, 3)
            valid = valid.reshape(self.height, self.width)
            rays.flags.writeable = False
            valid.flags.writeable = False
            cached = (rays, valid)
            object.__setattr__(self, "_pixel_rays", cached)
        return cached

    @property
    def fov_deg(self) -> float:
        """Full field of view (degrees): twice the largest angle from the axis of a valid ray in the image.

        The image border is walked pixel by pixel; where part of it sees nothing (a fisheye's image
        circle inside the frame) the valid region's rim, at ``theta_max``, lies inside the image.
        """
        w, h = self.width, self.height
        u = np.concatenate([np.arange(w), np.arange(w), np.zeros(h), np.full(h, w - 1.0)])
        v = np.concatenate([np.zeros(w), np.full(w, h - 1.0), np.arange(h), np.arange(h)])
        edge = np.stack([u - 0.5 * (u == 0) + 0.4999 * (u == w - 1), v - 0.5 * (v == 0) + 0.4999 * (v == h - 1)], 1)
        rays, valid = self.unproject(edge)
        theta = np.arccos(np.clip(rays[valid, 2], -1.0, 1.0))
        largest = float(theta.max(initial=0.0))
        if not valid.all():
            largest = max(largest, self.theta_max)
        return float(np.degrees(2.0 * largest))


def first_root(poly: np.ndarray, hi: float) -> float:
    """The smallest root in ``(0, hi]`` of the polynomial with coefficients ``poly`` (lowest first)
    at which it changes sign from positive, or ``inf``; ``poly(0)`` must be positive.

    Found on a dense grid and refined by bisection, so a negligible leading coefficient (whose
    companion-matrix roots would overflow) does no harm.
    """
    p = np.polynomial.Polynomial(poly)
    t = np.linspace(0.0, hi, 65537)
    val = p(t)
    bad = np.flatnonzero(val <= 0)
    if not len(bad):
        return float("inf")
    lo_t, hi_t = t[bad[0] - 1], t[bad[0]]
    for _ in range(80):
        mid = 0.5 * (lo_t + hi_t)
        if p(mid) > 0:
            lo_t = mid
        else:
            hi_t = mid
    return float(lo_t)
