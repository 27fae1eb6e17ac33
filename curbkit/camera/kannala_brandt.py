"""Kannala-Brandt (equidistant) fisheye camera model: Kalibr's ``pinhole-equi``, OpenCV's ``cv2.fisheye``.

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

**Valid region** (from the calibration, not an assumed angle): ``theta`` up to where
``theta_d(theta)`` stops increasing (``d theta_d / d theta = 1 + 3 k1 theta^2 + ... + 9 k4 theta^8``
reaches zero; beyond it the image folds back and a pixel no longer fixes a ray), at most 180
degrees, and at most half of ``lens_fov_deg`` where the lens is known to see less (a mask, a
housing). OpenCV's own fisheye test calibration (1280x800) turns back at 93.28 degrees: its
``theta_max`` is that turning point.

Pixel convention (OpenCV's): integer coordinates are pixel centres, so the image covers
``u in [-0.5, width - 0.5)`` and ``v in [-0.5, height - 0.5)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from curbkit.camera.base import CameraModel, CameraModelError, first_root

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
class KannalaBrandt(CameraModel):
    """Kannala-Brandt fisheye camera; intrinsics and ``k1..k4`` as Kalibr/OpenCV give them.

    ``lens_fov_deg`` (optional) is the lens' full field-of-view angle: rays with
    ``theta > lens_fov_deg / 2`` are outside it, and ``theta_d(theta)`` must be strictly
    increasing up to there. Without it the valid region ends where ``theta_d`` turns back
    (module docstring); ``theta_max`` is the resulting limit either way.
    """

    fu: float
    fv: float
    cu: float
    cv: float
    k: tuple[float, float, float, float]
    width: int
    height: int
    lens_fov_deg: float | None = None

    camera_model = "pinhole"
    distortion_model = "equidistant"

    def __post_init__(self) -> None:
        self._check_pinhole()
        try:
            k = tuple(float(c) for c in np.ravel(np.asarray(self.k, dtype=np.float64)))
        except (TypeError, ValueError):
            k = ()
        if len(k) != 4 or not all(np.isfinite(k)):
            raise CameraModelError(f"KannalaBrandt: need 4 finite distortion coefficients k1..k4, got {self.k!r}")
        object.__setattr__(self, "k", k)
        # where theta_d turns back: the first root of its derivative, a polynomial in theta^2, on (0, pi^2]
        turn = first_root(np.array([1.0, 3 * k[0], 5 * k[1], 7 * k[2], 9 * k[3]]), np.pi**2)
        theta_max = min(np.pi, np.sqrt(turn) * (1.0 - 1e-7))
        if self.lens_fov_deg is not None:
            object.__setattr__(self, "lens_fov_deg", float(self.lens_fov_deg))
            if not 0.0 < self.lens_fov_deg <= 360.0:
                raise CameraModelError(f"KannalaBrandt: lens_fov_deg must be in (0, 360], got {self.lens_fov_deg}")
            theta_max = min(np.pi, np.deg2rad(self.lens_fov_deg) / 2.0)
        object.__setattr__(self, "theta_max", float(theta_max))
        # d theta_d / d theta = p(theta^2) must stay positive on [0, theta_max]. In t = theta^2 / theta_max^2,
        # sample it densely and at every root of it and of its derivative (found from the coefficients that
        # matter on [0, 1]: a negligible leading one would make the roots overflow).
        with np.errstate(over="ignore"):
            c = np.array([1.0, 3 * k[0], 5 * k[1], 7 * k[2], 9 * k[3]]) * self.theta_max ** (2.0 * np.arange(5))
        if not np.isfinite(c).all():
            raise CameraModelError(f"KannalaBrandt: distortion coefficients k={k} overflow theta_d")
        q = np.polynomial.Polynomial(c)
        q_main = np.polynomial.Polynomial(np.polynomial.polyutils.trimcoef(c, 1e-12 * np.abs(c).max()))
        t = np.concatenate([np.linspace(0.0, 1.0, 4097), np.real(q_main.roots()), np.real(q_main.deriv().roots())])
        slope = q(np.clip(t, 0.0, 1.0))
        min_slope = float(np.min(slope))
        if not min_slope > 0:
            raise CameraModelError(
                f"KannalaBrandt: distortion coefficients k={k} make theta_d(theta) non-monotonic on "
                f"[0, {np.degrees(self.theta_max):g} deg]; the model cannot be inverted over the lens' field of view"
            )
        # theta at evenly spaced theta_d (initial guess for Newton) and the step below which Newton has converged
        theta_fine = np.linspace(0.0, self.theta_max, 16385)
        td_fine = self._theta_d(theta_fine)
        theta_tab = np.interp(np.linspace(0.0, td_fine[-1], 4097), td_fine, theta_fine)
        object.__setattr__(self, "_inverse_table", (float(td_fine[-1]), theta_tab[:-1], np.diff(theta_tab)))
        object.__setattr__(self, "_newton_tol", 16 * np.finfo(np.float64).eps * max(1.0, self.theta_max) / min_slope)

    def kalibr(self) -> dict:
        return {
            "camera_model": "pinhole",
            "distortion_model": "equidistant",
            "intrinsics": [self.fu, self.fv, self.cu, self.cv],
            "distortion_coeffs": list(self.k),
            "resolution": [self.width, self.height],
        }

    @property
    def D(self) -> np.ndarray:
        """Distortion coefficients as the ``(4, 1)`` float64 array ``cv2.fisheye`` expects."""
        return np.array(self.k, dtype=np.float64).reshape(4, 1)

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
