"""Radial-tangential (Brown-Conrady) distortion of normalised image coordinates, OpenCV's and Kalibr's ``radtan``.

With ``r^2 = x^2 + y^2`` and coefficients ``(k1, k2, p1, p2[, k3])`` in OpenCV's order::

    radial = 1 + k1 r^2 + k2 r^4 + k3 r^6
    x_d = x radial + 2 p1 x y + p2 (r^2 + 2 x^2)
    y_d = y radial + p1 (r^2 + 2 y^2) + 2 p2 x y

Kalibr writes four coefficients (``k3 = 0``); OpenCV and Argoverse 2 may use ``k3``.

**Valid region.** The map is one-to-one only up to the radius where it folds: where the radial
profile ``g(r) = r radial(r)`` stops increasing (``g'(r) = 1 + 3 k1 r^2 + 5 k2 r^4 + 7 k3 r^6 = 0``)
or the Jacobian determinant of the full map (tangential terms included) reaches zero on some
azimuth. Beyond the fold, far points map back into the image: :func:`radial_limit` finds the
fold from the coefficients (bisected to 1e-12); a distortion that never folds is valid for
every ``z > 0``, as Kalibr and OpenCV take it.

**Inverse** (:func:`undistort`): no closed form. Newton's method on the 2-D map with its
analytic Jacobian, from the radial-only inverse read off a table of ``g`` (so it starts on the
unfolded branch); run to rounding (relative to the undistorted point), 60 iterations at most
(3-6 in practice). Pixels whose
iteration does not converge inside the valid radius are invalid.
"""

from __future__ import annotations

import numpy as np

__all__ = ["distort", "undistort", "radial_limit", "padded"]


def padded(d: tuple[float, ...]) -> tuple[float, float, float, float, float]:
    """``(k1, k2, p1, p2, k3)`` from 4 or 5 coefficients."""
    return (*d, 0.0) if len(d) == 4 else tuple(d)  # type: ignore[return-value]


def distort(x: np.ndarray, y: np.ndarray, d: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Distorted normalised coordinates of undistorted ``x, y``."""
    k1, k2, p1, p2, k3 = padded(d)
    xx, yy, xy = x * x, y * y, x * y
    r2 = xx + yy
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xx), y * radial + p1 * (r2 + 2.0 * yy) + 2.0 * p2 * xy


def _jacobian(x: np.ndarray, y: np.ndarray, d: tuple[float, ...]):
    """The four entries of the Jacobian of :func:`distort`."""
    k1, k2, p1, p2, k3 = padded(d)
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r^2
    jxx = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
    jxy = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
    jyx = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
    jyy = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
    return jxx, jxy, jyx, jyy


def _folds(d: tuple[float, ...], r: np.ndarray) -> np.ndarray:
    """Whether the map has folded at undistorted radius ``r``: the radial profile's slope
    ``1 + 3 k1 r^2 + 5 k2 r^4 + 7 k3 r^6`` or the Jacobian determinant on some azimuth is <= 0."""
    k1, k2, _, _, k3 = padded(d)
    r = np.atleast_1d(np.asarray(r, dtype=np.float64))
    r2 = r * r
    slope = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
    phi = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)
    jxx, jxy, jyx, jyy = _jacobian(r[:, None] * np.cos(phi), r[:, None] * np.sin(phi), d)
    return (slope <= 0) | ((jxx * jyy - jxy * jyx).min(axis=1) <= 0)


def radial_limit(d: tuple[float, ...]) -> float:
    """The undistorted radius at which :func:`distort` first folds (stops being one-to-one), ``inf``
    when it never does (searched to 1e4, 89.994 degrees off axis; bisected to 1e-12 relative)."""
    r = np.concatenate([[0.0], np.geomspace(1e-3, 1e4, 8001)])
    bad = np.flatnonzero(_folds(d, r))
    if not len(bad):
        return float("inf")
    lo, hi = float(r[bad[0] - 1]), float(r[bad[0]])
    while hi - lo > 1e-12 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _folds(d, mid)[0] else (mid, hi)
    return lo


def undistort(
    xd: np.ndarray, yd: np.ndarray, d: tuple[float, ...], r_max: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undistorted ``x, y`` and a converged-inside-``r_max`` mask for distorted ``xd, yd``."""
    k1, k2, _, _, k3 = padded(d)
    rd = np.hypot(xd, yd)
    # the radial-only inverse as the start, read off a table of g up to the fold (or far enough out)
    r_hi = min(r_max, 4.0 * float(rd.max(initial=0.0)) + 1.0)
    r_tab = np.concatenate([[0.0], np.geomspace(min(1e-6, r_hi), r_hi, 4096)])  # fine near the axis and far out
    g_tab = r_tab * (1.0 + r_tab**2 * (k1 + r_tab**2 * (k2 + r_tab**2 * k3)))
    scale = np.divide(np.interp(rd, g_tab, r_tab), rd, out=np.ones_like(rd), where=rd > 0)
    x, y = xd * scale, yd * scale
    for _ in range(60):
        fx, fy = distort(x, y, d)
        fx -= xd
        fy -= yd
        jxx, jxy, jyx, jyy = _jacobian(x, y, d)
        det = jxx * jyy - jxy * jyx
        dx = (jyy * fx - jxy * fy) / det
        dy = (jxx * fy - jyx * fx) / det
        x -= dx
        y -= dy
        if (np.abs(dx) + np.abs(dy) <= 1e-14 * np.maximum(1.0, np.abs(x) + np.abs(y))).all():
            break  # converged to rounding, relative to the undistorted point
    fx, fy = distort(x, y, d)
    ok = (np.abs(fx - xd) + np.abs(fy - yd) <= 1e-12 * np.maximum(1.0, rd)) & (x * x + y * y <= r_max * r_max)
    return x, y, ok
