"""Kannala-Brandt (equidistant) fisheye camera model for ~190 degree lenses.

The model of Kannala & Brandt, "A Generic Camera Model and Calibration Method for
Conventional, Wide-Angle, and Fish-Eye Lenses", IEEE TPAMI 28(8), 2006, in the
four-coefficient form used by OpenCV ``cv2.fisheye`` and Kalibr's ``equidistant``
distortion model.  A point ``(x, y, z)`` in the OpenCV camera frame (x right, y down,
z forward) at angle ``theta`` from the optical axis projects to::

    theta   = atan2(sqrt(x^2 + y^2), z)
    theta_d = theta * (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
    u = fu * theta_d * x / r + cu,   v = fv * theta_d * y / r + cv,   r = sqrt(x^2 + y^2)

with ``r -> 0`` mapping to the principal point.

Why ``atan2`` and not OpenCV's ``atan(r / z)``: ``cv2.fisheye.projectPoints`` first divides
by ``z``, so a point more than 90 degrees off axis (``z < 0``, which a 190 degree lens does
see) gets ``theta = 180 deg - true theta`` and the opposite azimuth: it lands, silently, on
the wrong side of the image (and ``z = 0`` divides by zero).  ``atan2`` gives the true angle
in ``[0, pi]``; for ``z > 0`` both agree.  Likewise ``cv2.fisheye.undistortPoints`` clamps
``theta_d`` to ``pi / 2`` and returns ``tan(theta)``-scaled points, so it is wrong for pixels
beyond ``theta_d = pi / 2``; :meth:`KannalaBrandt.unproject` returns unit rays instead.

Pixel convention (OpenCV's): integer coordinates are pixel centres, so the image covers
``u in [-0.5, width - 0.5)`` and ``v in [-0.5, height - 0.5)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["KannalaBrandt"]

_BLOCK = 32768  # points per block in project(): seven float64 rows of it fit in L2
_TINY = np.finfo(np.float64).tiny


def _polar_block(
    q: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray, r: np.ndarray, theta: np.ndarray, t2: np.ndarray
) -> float:
    """Copy the ``(3, n)`` coordinates ``q`` into ``x, y, z``, fill ``r`` and ``theta``; return the least ``r^2``."""
    np.copyto(x, q[0])
    np.copyto(y, q[1])
    np.copyto(z, q[2])
    np.multiply(x, x, out=r)
    np.multiply(y, y, out=t2)
    r += t2
    lo, hi = r.min(), r.max()
    np.sqrt(r, out=r)
    if not (lo >= 1e-290 and hi <= 1e290):  # x*x under- or overflowed (or NaN): exact hypot there
        ext = ~((r >= 1e-145) & (r <= 1e145))
        r[ext] = np.hypot(x[ext], y[ext])
    np.arctan2(r, z, out=theta)
    return lo


@dataclass(frozen=True)
class KannalaBrandt:
    """Kannala-Brandt fisheye camera; intrinsics and ``k1..k4`` as Kalibr/OpenCV give them.

    ``fov_deg`` is the full field-of-view angle: rays with ``theta > fov_deg / 2`` are
    outside the lens.  ``theta_d(theta)`` must be strictly increasing on
    ``[0, theta_max]`` so that the model can be inverted there.
    """

    fu: float
    fv: float
    cu: float
    cv: float
    k: tuple[float, float, float, float]
    width: int
    height: int
    fov_deg: float = 190.0

    def __post_init__(self) -> None:
        for name in ("fu", "fv", "cu", "cv", "fov_deg"):
            object.__setattr__(self, name, float(getattr(self, name)))
        if not (np.isfinite(self.fu) and np.isfinite(self.fv) and self.fu > 0 and self.fv > 0):
            raise ValueError(
                f"KannalaBrandt: focal lengths must be finite and positive, got fu={self.fu}, fv={self.fv}"
            )
        if not (np.isfinite(self.cu) and np.isfinite(self.cv)):
            raise ValueError(f"KannalaBrandt: principal point must be finite, got ({self.cu}, {self.cv})")
        k = tuple(float(c) for c in np.ravel(np.asarray(self.k, dtype=np.float64)))
        if len(k) != 4 or not all(np.isfinite(k)):
            raise ValueError(f"KannalaBrandt: need 4 finite distortion coefficients k1..k4, got {self.k!r}")
        object.__setattr__(self, "k", k)
        if int(self.width) != self.width or int(self.height) != self.height or self.width <= 0 or self.height <= 0:
            raise ValueError(f"KannalaBrandt: image size must be positive integers, got {self.width}x{self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        if not 0.0 < self.fov_deg < 360.0:
            raise ValueError(f"KannalaBrandt: fov_deg must be in (0, 360), got {self.fov_deg}")
        # d theta_d / d theta = p(theta^2) must stay positive on [0, theta_max]. In t = theta^2 / theta_max^2,
        # sample it densely and at every root of it and of its derivative (found from the coefficients that
        # matter on [0, 1]: a negligible leading one would make the roots overflow).
        with np.errstate(over="ignore"):
            c = np.array([1.0, 3 * k[0], 5 * k[1], 7 * k[2], 9 * k[3]]) * self.theta_max ** (2.0 * np.arange(5))
        if not np.isfinite(c).all():
            raise ValueError(f"KannalaBrandt: distortion coefficients k={k} overflow theta_d")
        q = np.polynomial.Polynomial(c)
        q_main = np.polynomial.Polynomial(np.polynomial.polyutils.trimcoef(c, 1e-12 * np.abs(c).max()))
        t = np.concatenate([np.linspace(0.0, 1.0, 4097), np.real(q_main.roots()), np.real(q_main.deriv().roots())])
        slope = q(np.clip(t, 0.0, 1.0))
        min_slope = float(np.min(slope))
        if not min_slope > 0:
            raise ValueError(
                f"KannalaBrandt: distortion coefficients k={k} make theta_d(theta) non-monotonic on "
                f"[0, {self.fov_deg / 2:g} deg]; the model cannot be inverted over the field of view"
            )
        # theta at evenly spaced theta_d (initial guess for Newton) and the step below which Newton has converged
        theta_fine = np.linspace(0.0, self.theta_max, 16385)
        td_fine = self._theta_d(theta_fine)
        theta_tab = np.interp(np.linspace(0.0, td_fine[-1], 4097), td_fine, theta_fine)
        object.__setattr__(self, "_inverse_table", (float(td_fine[-1]), theta_tab[:-1], np.diff(theta_tab)))
        object.__setattr__(self, "_newton_tol", 16 * np.finfo(np.float64).eps * max(1.0, self.theta_max) / min_slope)

    def __getstate__(self) -> dict:
        return {key: val for key, val in self.__dict__.items() if key != "_pixel_rays"}  # do not pickle the cache

    @classmethod
    def from_kalibr(cls, intrinsics, distortion_coeffs, resolution, fov_deg: float = 190.0) -> KannalaBrandt:
        """From a Kalibr camchain entry: ``intrinsics [fu, fv, cu, cv]``, ``distortion_coeffs
        [k1..k4]``, ``resolution [w, h]``."""
        if len(intrinsics) != 4 or len(resolution) != 2:
            raise ValueError(
                f"from_kalibr: need intrinsics [fu, fv, cu, cv] and resolution [w, h], "
                f"got {intrinsics!r}, {resolution!r}"
            )
        fu, fv, cu, cv = intrinsics
        return cls(fu, fv, cu, cv, tuple(distortion_coeffs), resolution[0], resolution[1], fov_deg)

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix (float64)."""
        return np.array([[self.fu, 0.0, self.cu], [0.0, self.fv, self.cv], [0.0, 0.0, 1.0]])

    @property
    def D(self) -> np.ndarray:
        """Distortion coefficients as the ``(4, 1)`` float64 array ``cv2.fisheye`` expects."""
        return np.array(self.k, dtype=np.float64).reshape(4, 1)

    @property
    def theta_max(self) -> float:
        """Largest angle from the optical axis inside the field of view (radians)."""
        return float(np.deg2rad(self.fov_deg)) / 2.0

    def _theta_d(self, theta: np.ndarray) -> np.ndarray:
        k1, k2, k3, k4 = self.k
        t2 = theta * theta
        return theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    def project(self, points_cam: np.ndarray, check_bounds: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-frame points ``(N, 3)`` to pixels ``uv (N, 2)`` and a ``valid (N,)`` mask.

        Invalid: non-finite or zero points, ``theta > theta_max`` (their uv is NaN) and, with
        ``check_bounds``, pixels outside the image (their uv is still the model's value).

        The work runs in cache-sized blocks of contiguous coordinates: numpy's strided
        column arithmetic and the page faults of full-size temporaries cost more than the
        arithmetic itself (see ``benchmarks/bench_associate.py``).
        """
        p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        n = len(p)
        uv = np.empty((n, 2))
        valid = np.empty(n, dtype=bool)
        inside = np.empty(n, dtype=bool) if check_bounds else None
        buf = np.empty((7, min(_BLOCK, max(n, 1))))
        with np.errstate(invalid="ignore", divide="ignore", over="ignore", under="ignore"):
            for i in range(0, n, _BLOCK):
                j = min(i + _BLOCK, n)
                x, y, z, r, theta, t2, a = (row[: j - i] for row in buf)
                lo = _polar_block(p[i:j].T, x, y, z, r, theta, t2)
                self._radial_scale_block(theta, r, t2, a)
                self._pixel_block(x, y, a, t2, uv[i:j], None if inside is None else inside[i:j])
                self._valid_block(theta, z, r, lo, valid[i:j])
        if not valid.all():
            uv[~valid] = np.nan
        if inside is not None:
            valid &= inside
        return uv, valid

    def _radial_scale_block(self, theta: np.ndarray, r: np.ndarray, t2: np.ndarray, a: np.ndarray) -> None:
        """``a = theta_d(theta) / r`` in place for one block of project() (``t2`` is scratch)."""
        k1, k2, k3, k4 = self.k
        np.multiply(theta, theta, out=t2)
        np.multiply(t2, k4, out=a)  # theta_d by Horner's rule
        a += k3
        a *= t2
        a += k2
        a *= t2
        a += k1
        a *= t2
        a += 1.0
        a *= theta
        # theta_d / r; on the axis (r == 0) x = y = 0, so any finite factor gives the principal point
        np.maximum(r, _TINY, out=t2)  # r > 0 below _TINY only for coordinates under 1e-308 m
        a /= t2

    def _pixel_block(
        self, x: np.ndarray, y: np.ndarray, a: np.ndarray, t2: np.ndarray, uv: np.ndarray, inside: np.ndarray | None
    ) -> None:
        """Pixels ``uv`` of one block of project() and, if given, its in-image mask ``inside``."""
        np.multiply(x, a, out=t2)
        t2 *= self.fu
        t2 += self.cu
        uv[:, 0] = t2
        if inside is not None:  # half-open image [-0.5, w - 0.5) x [-0.5, h - 0.5)
            np.greater_equal(t2, -0.5, out=inside)
            inside &= t2 < self.width - 0.5
        np.multiply(y, a, out=t2)
        t2 *= self.fv
        t2 += self.cv
        uv[:, 1] = t2
        if inside is not None:
            inside &= t2 >= -0.5
            inside &= t2 < self.height - 0.5

    def _valid_block(self, theta: np.ndarray, z: np.ndarray, r: np.ndarray, lo: float, ok: np.ndarray) -> None:
        """The model-valid mask ``ok`` of one block of project(); ``lo`` is the block's smallest ``x^2 + y^2``."""
        np.less_equal(theta, self.theta_max, out=ok)  # NaN -> False
        ok &= np.abs(z) < np.inf
        ok &= r < np.inf
        if not lo > 0:  # the zero vector projects nowhere
            ok &= (r > 0) | (z != 0)

    def unproject(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit rays ``(N, 3)`` for pixels ``(N, 2)`` and a ``valid (N,)`` mask (invalid rays are NaN).

        Invalid: non-finite pixels and pixels beyond the image circle ``theta_d(theta_max)``.
        The azimuth comes from the normalised offsets ``((u - cu) / fu, (v - cv) / fv)``;
        ``theta_d -> theta`` is inverted by Newton's method from a table guess, safeguarded by
        bisection on ``[0, theta_max]`` (where ``theta_d`` is increasing), run to convergence.
        """
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        with np.errstate(invalid="ignore", over="ignore"):
            a = (uv[:, 0] - self.cu) / self.fu
            b = (uv[:, 1] - self.cv) / self.fv
            td = np.sqrt(a * a + b * b)
        td_max, theta_tab, dtheta_tab = self._inverse_table
        valid = np.isfinite(td) & (td <= td_max)
        target = np.where(valid, td, 0.0)
        x = target * (len(theta_tab) / td_max)
        i = np.minimum(x.astype(np.intp), len(theta_tab) - 1)
        theta = theta_tab[i] + (x - i) * dtheta_tab[i]
        k1, k2, k3, k4 = self.k
        lo, hi = np.zeros_like(theta), np.full_like(theta, self.theta_max)
        for _ in range(100):
            t2 = theta * theta
            f = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - target
            step = f / (1.0 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4))))
            np.copyto(hi, theta, where=f > 0)
            np.copyto(lo, theta, where=f <= 0)
            theta -= step
            if np.abs(step).max(initial=0.0) <= self._newton_tol:
                break
            out = (theta < lo) | (theta > hi)  # a Newton step that leaves the bracket falls back to bisection
            if out.any():
                theta[out] = 0.5 * (lo[out] + hi[out])
        scale = np.divide(np.sin(theta), target, out=np.ones_like(target), where=target > 0)  # sin(th)/th_d -> 1
        rays = np.empty((len(uv), 3))
        np.multiply(a, scale, out=rays[:, 0])
        np.multiply(b, scale, out=rays[:, 1])
        np.cos(theta, out=rays[:, 2])
        rays[~valid] = np.nan
        return rays, valid

    def pixel_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Rays ``(height, width, 3)`` and valid mask ``(height, width)`` for every pixel centre.

        Rays outside the image circle are NaN (valid False).  Computed once per camera and
        cached; the arrays are shared and read-only.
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
