"""Every Kalibr camera model through curbkit.camera.from_kalibr: against OpenCV where it has the model,
against a scalar re-implementation of the published equations everywhere, round trips, validity."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from curbkit.camera import CameraModelError, from_kalibr
from curbkit.io.rig import CAMERA_PRESETS, camera_preset

HYPO = settings(max_examples=30, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.filter_too_much])


def entry(cam, dist, intr, coeffs=(), res=(1280, 800)):
    return {
        "camera_model": cam,
        "distortion_model": dist,
        "intrinsics": list(intr),
        "distortion_coeffs": list(coeffs),
        "resolution": list(res),
    }


# One calibration per model, of the kind each is used for (the omni and ds values are of the
# order Kalibr and the double-sphere paper report for ~190 degree lenses).
ENTRIES = {
    "pinhole-radtan": entry("pinhole", "radtan", (700.0, 702.0, 640.3, 399.1), (-0.28, 0.07, 0.0011, -0.0007)),
    "pinhole-radtan-k3": entry("pinhole", "radtan", (700.0, 702.0, 640.3, 399.1), (-0.3, 0.1, 0.001, -0.0007, -0.01)),
    "pinhole-equi": entry(
        "pinhole", "equidistant", (558.478, 560.507, 620.459, 381.939), (-0.0015, -0.0033, 0.006, -0.0037)
    ),
    "omni-radtan": entry("omni", "radtan", (1.2, 1000.0, 1001.0, 640.0, 400.0), (-0.2, 0.05, 0.0008, -0.0004)),
    "omni-none": entry("omni", "none", (0.8, 500.0, 500.0, 640.0, 400.0)),
    "ds": entry("ds", "none", (-0.27, 0.57, 350.0, 351.0, 640.5, 399.2)),
    "ds-alpha<0.5": entry("ds", "none", (0.3, 0.4, 300.0, 300.0, 640.0, 400.0)),
    "eucm": entry("eucm", "none", (0.63, 1.04, 380.0, 381.0, 640.5, 399.2)),
    "eucm-alpha<0.5": entry("eucm", "none", (0.4, 0.9, 400.0, 400.0, 640.0, 400.0)),
}
MODELS = pytest.mark.parametrize("name", list(ENTRIES))


# ---------------------------------------------------------------- the published equations, one point at a time


def radtan(x, y, d):
    k1, k2, p1, p2, k3 = (*d, 0.0)[:5] if len(d) == 4 else d
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2**3
    return x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y


def reference_project(e, p):
    """Pixel of point ``p`` by the model's paper/Kalibr equations (no validity test)."""
    x, y, z = p
    cam, dist, i, d = e["camera_model"], e["distortion_model"], e["intrinsics"], e["distortion_coeffs"]
    if cam == "pinhole" and dist == "radtan":
        mx, my = radtan(x / z, y / z, d)
        return i[0] * mx + i[2], i[1] * my + i[3]
    if cam == "pinhole":  # Kannala-Brandt, Kannala & Brandt 2006 eq. (6)
        r = math.hypot(x, y)
        th = math.atan2(r, z)
        thd = th * (1 + d[0] * th**2 + d[1] * th**4 + d[2] * th**6 + d[3] * th**8)
        return i[0] * thd * x / r + i[2], i[1] * thd * y / r + i[3]
    if cam == "omni":  # Mei & Rives 2007: to the unit sphere, project from (0, 0, -xi), distort
        n = math.sqrt(x * x + y * y + z * z)
        xs, ys, zs = x / n, y / n, z / n
        mx, my = xs / (zs + i[0]), ys / (zs + i[0])
        if d:
            mx, my = radtan(mx, my, d)
        return i[1] * mx + i[3], i[2] * my + i[4]
    if cam == "ds":  # Usenko et al. 2018 eq. (40)-(42)
        xi, al = i[0], i[1]
        d1 = math.sqrt(x * x + y * y + z * z)
        d2 = math.sqrt(x * x + y * y + (xi * d1 + z) ** 2)
        den = al * d2 + (1 - al) * (xi * d1 + z)
        return i[2] * x / den + i[4], i[3] * y / den + i[5]
    al, be = i[0], i[1]  # EUCM, Khomutenko et al. 2016 eq. (4)-(5)
    rho = math.sqrt(be * (x * x + y * y) + z * z)
    den = al * rho + (1 - al) * z
    return i[2] * x / den + i[4], i[3] * y / den + i[5]


def directions(theta, phi):
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1)


def inside_points(model, rng, n, edge=False):
    """Random points in the model's valid region that land in the image (``edge``: just inside the rim)."""
    rays, ok = model.pixel_rays()
    rays = rays[ok]
    if edge:  # the valid region's rim, approached from inside
        theta = np.full(n, model.theta_max * (1 - 1e-6))
        return directions(theta, rng.uniform(-np.pi, np.pi, n)) * rng.uniform(0.5, 40.0, (n, 1))
    return rays[rng.integers(0, len(rays), n)] * rng.uniform(0.5, 40.0, (n, 1))


# ---------------------------------------------------------------- agreement


@MODELS
def test_project_matches_the_published_equations(name):
    e = ENTRIES[name]
    model = from_kalibr(e)
    rng = np.random.default_rng(7)
    for edge in (False, True):
        p = inside_points(model, rng, 400, edge)
        uv, valid = model.project(p, check_bounds=False)
        assert valid.all(), name
        ref = np.array([reference_project(e, q) for q in p])
        # at a rim where the image runs off to infinity (no fold) the pixels are 1e30 out: relative there
        np.testing.assert_allclose(uv, ref, atol=1e-6, rtol=1e-9)


@pytest.mark.parametrize("name", ["pinhole-radtan", "pinhole-radtan-k3"])
def test_pinhole_radtan_matches_opencv(name):
    model = from_kalibr(ENTRIES[name])
    p = inside_points(model, np.random.default_rng(3), 5000)
    uv, valid = model.project(p, check_bounds=False)
    ref, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), model.K, model.D)
    assert valid.all()
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-6, rtol=0)
    # cv2.undistortPoints run to convergence agrees with the Newton inverse (in the image's middle,
    # where OpenCV's fixed-point iteration converges)
    pix = uv[np.hypot(uv[:, 0] - 640, uv[:, 1] - 400) < 350][:200]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-15)
    und = cv2.undistortPoints(pix.reshape(-1, 1, 2), model.K, model.D, None, None, None, crit).reshape(-1, 2)
    rays, ok = model.unproject(pix)
    assert ok.all()
    np.testing.assert_allclose(rays[:, :2] / rays[:, 2:], und, atol=1e-7)


def test_pinhole_equi_matches_cv2_fisheye():
    model = from_kalibr(ENTRIES["pinhole-equi"])
    p = inside_points(model, np.random.default_rng(4), 5000)
    p = p[p[:, 2] > 0.05 * np.linalg.norm(p, axis=1)]  # cv2.fisheye divides by z (see kannala_brandt.py)
    uv, valid = model.project(p, check_bounds=False)
    ref, _ = cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), model.K, model.D)
    assert valid.all()
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-6, rtol=0)


# ---------------------------------------------------------------- round trips and validity


@MODELS
def test_round_trips_inside_the_valid_region(name):
    model = from_kalibr(ENTRIES[name])
    rng = np.random.default_rng(11)
    for edge in (False, True):
        p = inside_points(model, rng, 2000, edge)
        uv, valid = model.project(p, check_bounds=False)
        rays, ok = model.unproject(uv)
        assert valid.all() and ok.all(), name
        np.testing.assert_allclose(rays, p / np.linalg.norm(p, axis=1, keepdims=True), atol=1e-9)
        back, ok2 = model.project(rays, check_bounds=False)
        assert ok2.all()
        # near the rim the sphere models image far outside the frame (1e8 px): relative there
        np.testing.assert_allclose(back, uv, atol=1e-6, rtol=1e-9)


@MODELS
def test_every_valid_pixel_has_a_ray_that_projects_back_to_it(name):
    model = from_kalibr(ENTRIES[name])
    rays, ok = model.pixel_rays()
    v, u = np.mgrid[0 : model.height, 0 : model.width]
    uv, valid = model.project(rays[ok])
    assert valid.all()
    np.testing.assert_allclose(uv, np.stack([u[ok], v[ok]], 1), atol=1e-6, rtol=0)
    np.testing.assert_allclose(np.linalg.norm(rays[ok], axis=1), 1.0, atol=1e-12)
    assert np.isnan(rays[~ok]).all()


@MODELS
def test_points_beyond_the_rim_are_invalid(name):
    model = from_kalibr(ENTRIES[name])
    rng = np.random.default_rng(5)
    theta = rng.uniform(model.theta_max * (1 + 1e-6), np.pi, 500) if model.theta_max < np.pi - 1e-6 else None
    if theta is None:
        pytest.skip("the valid region is the whole sphere")
    uv, valid = model.project(directions(theta, rng.uniform(-np.pi, np.pi, 500)), check_bounds=False)
    assert not valid.any()
    assert np.isnan(uv).all()
    bad = np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 1.0], [np.inf, 1.0, 1.0]])
    assert not model.project(bad, check_bounds=False)[1].any()
    far = np.array([[np.nan, 1.0], [1e12, 1e12]])
    rays, ok = model.unproject(far)
    assert not ok[0]
    if ok[1]:  # a model whose valid region images onto the whole plane (EUCM and DS with alpha <= 1/2)
        np.testing.assert_allclose(model.project(rays[1:], check_bounds=False)[0], far[1:], rtol=1e-6)


@given(
    xi=st.floats(0.0, 2.0),
    k1=st.floats(-0.3, 0.3),
    k2=st.floats(-0.05, 0.05),
    p=st.tuples(st.floats(-2e-3, 2e-3), st.floats(-2e-3, 2e-3)),
    f=st.floats(50.0, 300.0),
)
@HYPO
def test_mei_round_trips_for_any_calibration(xi, k1, k2, p, f):
    model = from_kalibr(entry("omni", "radtan", (xi, f, f * 1.01, 160.0, 100.0), (k1, k2, *p), res=(320, 200)))
    rays, ok = model.pixel_rays()
    if not ok.any():
        return
    uv, valid = model.project(rays[ok][::7])
    assert valid.all()
    v, u = np.mgrid[0 : model.height, 0 : model.width]
    np.testing.assert_allclose(uv, np.stack([u[ok][::7], v[ok][::7]], 1), atol=1e-6, rtol=0)


def rays_round_trip(model) -> None:
    """Rays from the axis to just inside the rim come back to themselves, and their pixels too (those
    within 1e5 px of the centre: a sphere model images a ray a hair off straight back 1e8 px out).

    Where the rim is a fold (the image radius stops growing: DS with xi < 0) a pixel fixes the ray
    ever less well towards it, so rays are compared up to 0.999 of the rim and pixels right up to it."""
    phi = np.linspace(-np.pi, np.pi, 300)
    for frac, compare_rays in ((1 - 1e-3, True), (1 - 1e-6, False)):
        p = directions(np.linspace(0.0, model.theta_max * frac, 300), phi)
        uv, valid = model.project(p, check_bounds=False)
        rays, ok = model.unproject(uv)
        assert valid.all() and ok.all()
        if compare_rays:
            np.testing.assert_allclose(rays, p, atol=1e-7)
        back = model.project(rays, check_bounds=False)[0]
        near = np.abs(uv - [model.cu, model.cv]).max(axis=1) < 1e5  # image-sized: to 1e-6 px
        np.testing.assert_allclose(back[near], uv[near], atol=1e-6, rtol=1e-9)
        assert np.isfinite(back).all()  # beyond 1e5 px (rays a hair off straight back) only validity counts


@given(xi=st.floats(-0.6, 1.0), alpha=st.floats(0.0, 0.95), f=st.floats(150.0, 800.0))
@HYPO
def test_double_sphere_round_trips_for_any_calibration(xi, alpha, f):
    rays_round_trip(from_kalibr(entry("ds", "none", (xi, alpha, f, f, 640.0, 400.0))))


@given(alpha=st.floats(0.0, 0.95), beta=st.floats(0.3, 3.0), f=st.floats(150.0, 800.0))
@HYPO
def test_eucm_round_trips_for_any_calibration(alpha, beta, f):
    rays_round_trip(from_kalibr(entry("eucm", "none", (alpha, beta, f, f, 640.0, 400.0))))


@given(k=st.tuples(st.floats(-0.5, 0.1), st.floats(-0.05, 0.05)), f=st.floats(300.0, 1500.0))
@HYPO
def test_pinhole_radtan_valid_region_stops_at_the_fold(k, f):
    model = from_kalibr(entry("pinhole", "radtan", (f, f, 640.0, 400.0), (*k, 0.0, 0.0)))
    r = np.linspace(0.0, min(np.tan(model.theta_max), 100.0), 2000)  # a lens that never folds: to 89.4 deg
    g = r * (1 + k[0] * r**2 + k[1] * r**4)
    assert (np.diff(g) > 0).all()  # one-to-one up to the limit
    uv, valid = model.project(np.stack([r, np.zeros_like(r), np.ones_like(r)], 1), check_bounds=False)
    assert valid.all()


# ---------------------------------------------------------------- field of view from the calibration


def test_opencv_fisheye_test_calibration_is_accepted():
    # cv2's own fisheye test lens (opencv/modules/calib3d/test/test_fisheye.cpp, 1280x800):
    # theta_d(theta) turns back near 95 degrees, which a model assuming 190 degrees refuses
    e = entry("pinhole", "equidistant", (558.478087865323, 560.506767351568, 620.458515360843, 381.939424848348))
    e["distortion_coeffs"] = [-0.0014613319981768, -0.00329861110580401, 0.00605760088590183, -0.00374209380722371]
    model = from_kalibr(e)
    k = e["distortion_coeffs"]
    theta = np.linspace(0, np.pi, 200001)
    slope = 1 + 3 * k[0] * theta**2 + 5 * k[1] * theta**4 + 7 * k[2] * theta**6 + 9 * k[3] * theta**8
    turn = theta[np.argmax(slope <= 0)]
    assert model.theta_max == pytest.approx(turn, abs=1e-4)
    assert 80 < np.degrees(model.theta_max) < 100
    rays, ok = model.pixel_rays()
    assert ok.mean() > 0.9
    with pytest.raises(CameraModelError, match="non-monotonic"):
        from_kalibr(e, lens_fov_deg=230.0)


def test_field_of_view():
    plain = from_kalibr(entry("pinhole", "none", (500.0, 500.0, 639.5, 399.5)))
    half_diagonal = math.hypot(640.0, 400.0)
    assert plain.fov_deg == pytest.approx(2 * math.degrees(math.atan(half_diagonal / 500.0)), abs=0.01)
    fisheye = camera_preset("pinhole-equi")
    assert fisheye.fov_deg == pytest.approx(190.0, abs=0.01)  # the image circle lies inside the frame
    for name in CAMERA_PRESETS:
        model = camera_preset(name)
        assert 120 < model.fov_deg <= 2 * np.degrees(model.theta_max) + 1e-6
        assert model.kalibr() == from_kalibr(model.kalibr()).kalibr()


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "change, pattern",
    [
        ({"camera_model": "fisheye"}, r"field 'camera_model': expected one of \['ds', 'eucm', 'omni', 'pinhole'\]"),
        ({"distortion_model": "fov"}, r"field 'distortion_model': camera_model 'pinhole' takes one of"),
        ({"camera_model": "ds", "distortion_model": "radtan"}, r"camera_model 'ds' takes one of \['none'\]"),
        ({"intrinsics": [1.0, 2.0, 3.0]}, r"field 'intrinsics': pinhole needs 4 values \(fu, fv, cu, cv\), got 3"),
        ({"distortion_coeffs": [0.1]}, r"field 'distortion_coeffs': radtan needs 4 or 5 coefficients, got 1"),
        ({"resolution": [1280.5, 800]}, r"field 'resolution': expected \[width, height\]"),
        ({"intrinsics": [-1.0, 700.0, 640.0, 400.0]}, r"focal lengths must be finite and positive"),
        ({"intrinsics": "700 700 640 400"}, r"field 'intrinsics': expected a list of numbers"),
    ],
)
def test_bad_entries_name_the_field(change, pattern):
    e = {**ENTRIES["pinhole-radtan"], **change}
    with pytest.raises(CameraModelError, match=r"cam0: .*" + pattern):
        from_kalibr(e, where="camchain.yaml: cam0")
    with pytest.raises(CameraModelError, match="alpha must be in"):
        from_kalibr(entry("ds", "none", (0.1, 1.2, 300.0, 300.0, 640.0, 400.0)))  # alpha > 1
    with pytest.raises(CameraModelError, match="missing field 'intrinsics'"):
        from_kalibr({"camera_model": "eucm", "resolution": [640, 480]})
