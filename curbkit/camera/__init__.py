"""Camera models: every model Kalibr calibrates, behind one interface (see :mod:`curbkit.camera.base`).

| Kalibr ``camera_model-distortion_model`` | class | intrinsics | unproject |
|---|---|---|---|
| ``pinhole-radtan`` (OpenCV's standard) | :class:`PinholeRadtan` | ``[fu, fv, cu, cv]`` | Newton on the distortion |
| ``pinhole-none`` | :class:`PinholeRadtan` (zero coefficients) | ``[fu, fv, cu, cv]`` | closed form |
| ``pinhole-equi(distant)`` (``cv2.fisheye``) | :class:`KannalaBrandt` | ``[fu, fv, cu, cv]`` | Newton on ``theta_d`` |
| ``omni-radtan`` (Mei), ``omni-none`` | :class:`Mei` | ``[xi, fu, fv, cu, cv]`` | Newton, then closed-form lift |
| ``ds`` (double sphere) | :class:`DoubleSphere` | ``[xi, alpha, fu, fv, cu, cv]`` | closed form |
| ``eucm`` (extended unified) | :class:`ExtendedUnified` | ``[alpha, beta, fu, fv, cu, cv]`` | closed form |

:func:`from_kalibr` builds a model from one camera entry of a Kalibr camchain YAML; each model's
``kalibr()`` writes the entry back. ``benchmarks/bench_camera.py`` measures each model's project
and unproject.
"""

from __future__ import annotations

from typing import Any

from curbkit.camera.base import CameraModel, CameraModelError
from curbkit.camera.kannala_brandt import KannalaBrandt
from curbkit.camera.pinhole import PinholeRadtan
from curbkit.camera.unified import DoubleSphere, ExtendedUnified, Mei

__all__ = [
    "CameraModel",
    "CameraModelError",
    "KannalaBrandt",
    "PinholeRadtan",
    "Mei",
    "DoubleSphere",
    "ExtendedUnified",
    "from_kalibr",
    "KALIBR_MODELS",
]

#: ``(camera_model, distortion_model)`` -> (number of intrinsics, allowed numbers of distortion coefficients)
KALIBR_MODELS: dict[tuple[str, str], tuple[int, tuple[int, ...]]] = {
    ("pinhole", "radtan"): (4, (4, 5)),
    ("pinhole", "none"): (4, (0,)),
    ("pinhole", "equidistant"): (4, (4,)),
    ("pinhole", "equi"): (4, (4,)),
    ("omni", "radtan"): (5, (4, 5)),
    ("omni", "none"): (5, (0,)),
    ("ds", "none"): (6, (0,)),
    ("eucm", "none"): (6, (0,)),
}


def _numbers(entry: dict, key: str, where: str) -> list[float]:
    value = entry.get(key, [] if key == "distortion_coeffs" else None)
    if value is None:
        raise CameraModelError(f"{where}: missing field '{key}'")
    if not isinstance(value, (list, tuple)) or not all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in value
    ):
        raise CameraModelError(f"{where}: field '{key}': expected a list of numbers, got {value!r}")
    return [float(x) for x in value]


def from_kalibr(entry: dict[str, Any], where: str = "camera entry", lens_fov_deg: float | None = None) -> CameraModel:
    """The camera model of one Kalibr camchain entry (``camera_model``, ``distortion_model``,
    ``intrinsics``, ``distortion_coeffs``, ``resolution``); other keys (``rostopic``,
    ``T_cam_imu``, ``cam_overlaps``, ...) are ignored here.

    ``where`` names the entry in errors (``"camchain.yaml: cam0"``). ``lens_fov_deg`` caps a
    Kannala-Brandt lens' field of view (``KannalaBrandt.lens_fov_deg``). Raises
    :class:`CameraModelError` naming the field for an unknown model, a wrong number of
    intrinsics or coefficients, a bad resolution or parameters no camera can have.
    """
    if not isinstance(entry, dict):
        raise CameraModelError(f"{where}: expected a mapping with camera_model, intrinsics, ..., got {entry!r}")
    cam, dist = entry.get("camera_model"), entry.get("distortion_model", "none")
    known_cams = sorted({c for c, _ in KALIBR_MODELS})
    if cam not in known_cams:
        raise CameraModelError(f"{where}: field 'camera_model': expected one of {known_cams}, got {cam!r}")
    dists = sorted(d for c, d in KALIBR_MODELS if c == cam)
    if (cam, dist) not in KALIBR_MODELS:
        raise CameraModelError(
            f"{where}: field 'distortion_model': camera_model {cam!r} takes one of {dists}, got {dist!r}"
        )
    n_intr, n_dist = KALIBR_MODELS[(cam, dist)]
    intr = _numbers(entry, "intrinsics", where)
    if len(intr) != n_intr:
        raise CameraModelError(
            f"{where}: field 'intrinsics': {cam} needs {n_intr} values ({_INTRINSICS[cam]}), got {len(intr)}: {intr}"
        )
    coeffs = _numbers(entry, "distortion_coeffs", where)
    if len(coeffs) not in n_dist:
        want = " or ".join(str(n) for n in n_dist)
        raise CameraModelError(
            f"{where}: field 'distortion_coeffs': {dist} needs {want} coefficients, got {len(coeffs)}: {coeffs}"
        )
    res = entry.get("resolution")
    if not (
        isinstance(res, (list, tuple))
        and len(res) == 2
        and all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in res)
    ):
        raise CameraModelError(
            f"{where}: field 'resolution': expected [width, height] as two positive integers, got {res!r}"
        )
    w, h = res
    try:
        if cam == "pinhole" and dist in ("equidistant", "equi"):
            return KannalaBrandt(*intr, tuple(coeffs), w, h, lens_fov_deg)
        if cam == "pinhole":
            return PinholeRadtan(*intr, tuple(coeffs) or (0.0, 0.0, 0.0, 0.0), w, h)
        if cam == "omni":
            return Mei(*intr, tuple(coeffs) or (0.0, 0.0, 0.0, 0.0), w, h)
        if cam == "ds":
            return DoubleSphere(*intr, w, h)
        return ExtendedUnified(*intr, w, h)
    except CameraModelError as e:
        raise CameraModelError(f"{where}: field 'intrinsics'/'distortion_coeffs': {e}") from None


_INTRINSICS = {
    "pinhole": "fu, fv, cu, cv",
    "omni": "xi, fu, fv, cu, cv",
    "ds": "xi, alpha, fu, fv, cu, cv",
    "eucm": "alpha, beta, fu, fv, cu, cv",
}
