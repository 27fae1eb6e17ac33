"""Tests for curbkit.camera.KannalaBrandt against OpenCV's cv2.fisheye and the model's own formula."""

from __future__ import annotations

import dataclasses
import pickle
import warnings

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from curbkit.camera import KannalaBrandt, from_kalibr

# A 1024x640 190-degree rig camera and a second one with other coefficients and fu != fv.
CAM_A = KannalaBrandt(310.0, 310.0, 511.5, 319.5, (0.05, -0.01, 0.002, -0.0005), 1024, 640, 190.0)
CAM_B = KannalaBrandt(305.2, 308.9, 515.3, 322.8, (-0.02, 0.003, -0.0004, 0.00002), 1024, 640, 190.0)
CAMS = pytest.mark.parametrize("cam", [CAM_A, CAM_B], ids=["A", "B"])
HYPO = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])


def directions(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1)


def random_directions(rng, n, theta_lo, theta_hi):
    """Directions uniform on the sphere's zone theta_lo <= theta <= theta_hi."""
    theta = np.arccos(rng.uniform(np.cos(theta_hi), np.cos(theta_lo), n))
    return directions(theta, rng.uniform(-np.pi, np.pi, n))


def theta_d_k(k, theta):
    k1, k2, k3, k4 = k
    return theta * (1 + k1 * theta**2 + k2 * theta**4 + k3 * theta**6 + k4 * theta**8)


def theta_d(cam, theta):
    return theta_d_k(cam.k, theta)


# Rounding can put a point built at exactly theta_max an ulp outside the field of view.
INSIDE = 1.0 - 1e-12


@pytest.fixture
def no_warnings():
    """Any warning, and any numpy floating-point error outside the module's own errstate, raises."""
    with warnings.catch_warnings(), np.errstate(all="raise"):
        warnings.simplefilter("error")
        yield


# ---------------------------------------------------------------- agreement with OpenCV


@CAMS
def test_project_matches_opencv(cam):
    rng = np.random.default_rng(1)
    pts = random_directions(rng, 10_000, 0.0, np.radians(89.9)) * rng.uniform(0.05, 80.0, (10_000, 1))
    uv, valid = cam.project(pts, check_bounds=False)
    ref, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.D)
    assert valid.all()
    assert uv.dtype == np.float64 and uv.shape == (10_000, 2)
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), rtol=0, atol=1e-6)
    # with check_bounds, exactly the pixels inside the image stay valid
    _, in_image = cam.project(pts)
    u, v = uv.T
    np.testing.assert_array_equal(in_image, (u >= -0.5) & (u < 1023.5) & (v >= -0.5) & (v < 639.5))


@CAMS
def test_unproject_matches_opencv_where_defined(cam):
    # OpenCV clamps theta_d to pi/2 and returns x/z = tan(theta) * direction: it is only defined (and
    # well conditioned) for theta_d < pi/2 and theta well below 90 degrees.
    u, v = np.meshgrid(np.linspace(-0.5, 1023.5, 160), np.linspace(-0.5, 639.5, 100))
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    td = np.hypot((uv[:, 0] - cam.cu) / cam.fu, (uv[:, 1] - cam.cv) / cam.fv)
    uv = uv[td < min(np.pi / 2, theta_d(cam, np.radians(80.0)))]
    assert len(uv) > 5000
    rays, valid = cam.unproject(uv)
    assert valid.all()
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-15)
    ref = cv2.fisheye.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.D, criteria=criteria).reshape(-1, 2)
    np.testing.assert_allclose(rays[:, :2] / rays[:, 2:], ref, rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------- special points


@CAMS
def test_optical_axis_maps_to_principal_point(cam, no_warnings):
    pts = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1e-300], [0.0, 0.0, 1e300], [1e-300, 0.0, 1.0], [0.0, -1e-320, 5.0]])
    uv, valid = cam.project(pts)
    assert valid.all()
    np.testing.assert_allclose(uv, [[cam.cu, cam.cv]] * len(pts), rtol=0, atol=1e-12)
    rays, valid = cam.unproject([[cam.cu, cam.cv]])
    assert valid.all()
    np.testing.assert_array_equal(rays, [[0.0, 0.0, 1.0]])


def test_95_degrees_off_axis_behind_the_camera(no_warnings):
    theta, phi = np.radians(95.0), np.radians(30.0)
    p = directions(theta, phi) * 3.0
    assert p[2] < 0
    uv, valid = CAM_A.project(p[None])
    du, dv = uv[0] - (CAM_A.cu, CAM_A.cv)
    assert np.all(np.isfinite(uv)) and valid[0]  # inside the 1024x640 image, towards the lower right corner
    assert np.hypot(du, dv) == pytest.approx(CAM_A.fu * theta_d(CAM_A, theta), abs=1e-9)
    assert np.arctan2(dv, du) == pytest.approx(phi, abs=1e-12)  # same side as the point, not mirrored
    narrow = dataclasses.replace(CAM_A, lens_fov_deg=180.0)
    for check_bounds in (True, False):
        assert not narrow.project(p[None], check_bounds=check_bounds)[1][0]
        assert CAM_A.project(p[None], check_bounds=check_bounds)[1][0]


@CAMS
def test_points_beyond_theta_max_are_invalid(cam, no_warnings):
    rng = np.random.default_rng(2)
    pts = random_directions(rng, 2000, cam.theta_max + 1e-9, np.pi) * rng.uniform(0.1, 50.0, (2000, 1))
    pts = np.vstack([pts, [[0.0, 0.0, -1.0], [0.0, 0.0, -1e-300], [1e-300, 0.0, -1.0]]])
    for check_bounds in (True, False):
        assert not cam.project(pts, check_bounds=check_bounds)[1].any()
    # and just inside the field of view is valid
    edge = directions(np.full(8, cam.theta_max * INSIDE), np.linspace(0, 2 * np.pi, 8))
    assert cam.project(edge, check_bounds=False)[1].all()


def test_degenerate_and_non_finite_input_is_invalid_without_warnings(no_warnings):
    nan, inf = np.nan, np.inf
    bad = np.array(
        [
            [0.0, 0.0, 0.0],
            [-0.0, 0.0, -0.0],
            [nan, 0.0, 1.0],
            [0.0, 0.0, nan],
            [inf, 0.0, 1.0],
            [0.0, -inf, 1.0],
            [0.0, 0.0, inf],
            [inf, inf, inf],
            [nan, nan, nan],
        ]
    )
    for check_bounds in (True, False):
        uv, valid = CAM_A.project(bad, check_bounds=check_bounds)
        assert uv.shape == (len(bad), 2) and not valid.any()
    good = np.array([[1e-200, 0.0, 0.0], [0.0, 1e200, 1e200], [1e-170, 1e-170, 1e-170]])  # tiny and huge are fine
    uv, valid = CAM_A.project(good, check_bounds=False)
    assert valid.all()
    expected, _ = CAM_A.project(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0], [1.0, 1.0, 1.0]]), check_bounds=False)
    np.testing.assert_allclose(uv, expected, rtol=0, atol=1e-9)
    rays, valid = CAM_A.unproject([[nan, 3.0], [3.0, inf], [-inf, -inf], [nan, nan]])
    assert not valid.any() and rays.shape == (4, 3)
    assert CAM_A.project(np.empty((0, 3)))[0].shape == (0, 2)
    assert CAM_A.unproject(np.empty((0, 2)))[0].shape == (0, 3)


def test_unproject_outside_image_circle_is_invalid(no_warnings):
    r_max = CAM_A.fu * theta_d(CAM_A, CAM_A.theta_max)
    inside = np.array([[CAM_A.cu + r_max * (1 - 1e-9), CAM_A.cv], [CAM_A.cu, CAM_A.cv - r_max * (1 - 1e-9)]])
    outside = np.array([[CAM_A.cu + r_max * (1 + 1e-9), CAM_A.cv], [0.0, 0.0], [1023.0, 639.0], [-1e9, 1e9]])
    assert CAM_A.unproject(inside)[1].all()
    assert not CAM_A.unproject(outside)[1].any()
    rays, _ = CAM_A.unproject(inside)
    assert rays[0] @ [0.0, 0.0, 1.0] == pytest.approx(np.cos(CAM_A.theta_max), abs=1e-8)


# ---------------------------------------------------------------- round trips (hypothesis)

angle = st.floats(-np.pi, np.pi, allow_nan=False)
unit = st.floats(0.0, 1.0, allow_nan=False)


@HYPO
@given(st.lists(st.tuples(unit, angle), min_size=1, max_size=64), st.sampled_from([CAM_A, CAM_B]))
def test_pixel_round_trip_inside_image_circle(polar, cam):
    frac, phi = np.array(polar).T
    td = frac * INSIDE * theta_d(cam, cam.theta_max)
    uv = np.stack([cam.cu + cam.fu * td * np.cos(phi), cam.cv + cam.fv * td * np.sin(phi)], axis=1)
    rays, valid = cam.unproject(uv)
    assert valid.all()
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, rtol=0, atol=1e-12)
    back, valid = cam.project(rays, check_bounds=False)
    assert valid.all()
    np.testing.assert_allclose(back, uv, rtol=0, atol=1e-6)


@HYPO
@given(st.lists(st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0)), min_size=1, max_size=64))
def test_pixel_round_trip_inside_image(frac):
    uv = np.array(frac) * (1024.0, 640.0) - 0.5
    rays, valid = CAM_A.unproject(uv)
    back, valid_back = CAM_A.project(rays[valid], check_bounds=False)
    assert valid_back.all()
    np.testing.assert_allclose(back, uv[valid], rtol=0, atol=1e-6)


@HYPO
@given(st.lists(st.tuples(unit, angle, st.floats(1e-3, 1e4)), min_size=1, max_size=64), st.sampled_from([CAM_A, CAM_B]))
def test_direction_round_trip_within_fov_including_behind(samples, cam):
    frac, phi, dist = np.array(samples).T
    theta = frac * INSIDE * cam.theta_max  # up to 95 degrees: z < 0 included
    pts = directions(theta, phi) * dist[:, None]
    uv, valid = cam.project(pts, check_bounds=False)
    assert valid.all()
    rays, valid = cam.unproject(uv)
    assert valid.all()
    np.testing.assert_allclose(rays, pts / np.linalg.norm(pts, axis=1, keepdims=True), rtol=0, atol=1e-9)


@HYPO
@given(
    st.tuples(*[st.floats(-0.2, 0.2) for _ in range(4)]).map(lambda k: (k[0], k[1] / 4, k[2] / 30, k[3] / 300)),
    st.floats(60.0, 220.0),
)
def test_round_trip_for_any_monotonic_coefficients(k, fov_deg):
    theta = np.linspace(0.0, np.radians(fov_deg / 2), 2000)
    slope = np.gradient(theta_d_k(k, theta), theta)
    assume(slope.min() > 1e-3)  # well conditioned (the inverse's error grows like 1 / slope)
    cam = KannalaBrandt(300.0, 300.0, 500.0, 300.0, k, 1000, 600, lens_fov_deg=fov_deg)
    pts = random_directions(np.random.default_rng(3), 500, 0.0, cam.theta_max * INSIDE)
    uv, valid = cam.project(pts, check_bounds=False)
    rays, valid_back = cam.unproject(uv)
    assert valid.all() and valid_back.all()
    np.testing.assert_allclose(rays, pts, rtol=0, atol=1e-9)


def test_round_trip_with_nearly_flat_theta_d():
    # d theta_d / d theta = 1 - 6.66 k2 theta^2 + 5 k2 theta^4 dips to 0.001 at theta = sqrt(2) rad (81 deg):
    # plain Newton overshoots there, the bisection safeguard has to catch it.
    k2 = 0.04995
    cam = KannalaBrandt(310.0, 310.0, 511.5, 319.5, (-20 * k2 / 3, k2, 0.0, 0.0), 1024, 640)
    pts = random_directions(np.random.default_rng(4), 20_000, 0.0, cam.theta_max * INSIDE)
    pts[:5000] = directions(np.linspace(1.3, 1.5, 5000), np.zeros(5000))  # the flat stretch, densely
    uv, valid = cam.project(pts, check_bounds=False)
    rays, valid_back = cam.unproject(uv)
    assert valid.all() and valid_back.all()
    np.testing.assert_allclose(rays, pts, rtol=0, atol=1e-9)


# ---------------------------------------------------------------- image bounds, pixel rays


def test_check_bounds_at_the_image_edge():
    cam, eps = CAM_A, 1e-7  # CAM_A's image circle (radius 552 px) reaches all four edges
    w, h = cam.width - 0.5, cam.height - 0.5
    inside = [[-0.5 + eps, cam.cv], [w - eps, cam.cv], [cam.cu, -0.5 + eps], [cam.cu, h - eps], [200.0, h - eps]]
    outside = [[-0.5 - eps, cam.cv], [w + eps, cam.cv], [cam.cu, -0.5 - eps], [cam.cu, h + eps], [200.0, h + eps]]
    pix = np.array(inside + outside)
    rays, valid = cam.unproject(pix)
    assert valid.all()  # all these pixels are inside the image circle
    uv, valid = cam.project(rays)
    np.testing.assert_array_equal(valid, [True] * 5 + [False] * 5)
    uv_free, valid_free = cam.project(rays, check_bounds=False)
    assert valid_free.all()
    np.testing.assert_array_equal(uv, uv_free)  # rejected points keep the formula value
    np.testing.assert_allclose(uv, pix, rtol=0, atol=1e-8)
    # exactly on the boundary (the principal point moved there; the optical axis maps onto it exactly):
    # the image is the half-open [-0.5, width - 0.5) x [-0.5, height - 0.5)
    for (cu, cv), expected in [((-0.5, -0.5), True), ((1023.5, 100.0), False), ((100.0, 639.5), False)]:
        moved = dataclasses.replace(cam, cu=cu, cv=cv)
        uv, valid = moved.project([[0.0, 0.0, 1.0]])
        np.testing.assert_array_equal(uv, [[cu, cv]])
        assert valid[0] == expected


def test_pixel_rays():
    rays, valid = CAM_A.pixel_rays()
    assert rays.shape == (640, 1024, 3) and valid.shape == (640, 1024)
    assert rays.dtype == np.float64 and valid.dtype == bool
    np.testing.assert_allclose(np.linalg.norm(rays[valid], axis=1), 1.0, rtol=0, atol=1e-12)
    assert valid[320, 512] and not valid[0, 0] and not valid[639, 1023]  # corners are outside the image circle
    pix = np.array([[0, 320], [1023, 320], [512, 0], [700, 100], [300, 600], [511, 319]])
    expected, expected_valid = CAM_A.unproject(pix)
    np.testing.assert_array_equal(rays[pix[:, 1], pix[:, 0]], expected)  # row v, column u
    np.testing.assert_array_equal(valid[pix[:, 1], pix[:, 0]], expected_valid)
    u, v = np.meshgrid(np.arange(1024.0), np.arange(640.0))
    all_rays, all_valid = CAM_A.unproject(np.stack([u.ravel(), v.ravel()], axis=1))
    np.testing.assert_array_equal(rays, all_rays.reshape(640, 1024, 3))
    np.testing.assert_array_equal(valid, all_valid.reshape(640, 1024))
    again = CAM_A.pixel_rays()
    assert again[0] is rays and again[1] is valid
    with pytest.raises(ValueError):
        rays[0, 0, 0] = 1.0
    with pytest.raises(ValueError):
        valid[0, 0] = True
    clone = pickle.loads(pickle.dumps(CAM_A))  # the cache is not pickled
    assert clone == CAM_A and "_pixel_rays" not in clone.__dict__ and len(pickle.dumps(CAM_A)) < 200_000


# ---------------------------------------------------------------- construction


def test_from_kalibr_and_matrices():
    entry = {"camera_model": "pinhole", "distortion_model": "equidistant", "intrinsics": [310.0, 310.0, 511.5, 319.5]}
    entry |= {"distortion_coeffs": [0.05, -0.01, 0.002, -0.0005], "resolution": [1024, 640]}
    cam = from_kalibr(entry, lens_fov_deg=190.0)
    assert cam == CAM_A and hash(cam) == hash(CAM_A)
    assert cam.K.dtype == np.float64 and cam.D.dtype == np.float64
    np.testing.assert_array_equal(cam.K, [[310.0, 0.0, 511.5], [0.0, 310.0, 319.5], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(cam.D, [[0.05], [-0.01], [0.002], [-0.0005]])
    assert cam.D.shape == (4, 1)
    assert cam.theta_max == pytest.approx(np.radians(95.0))
    assert cam.kalibr() == entry
    small = {**entry, "intrinsics": [1, 2, 3, 4], "distortion_coeffs": [0, 0, 0, 0], "resolution": [10, 20]}
    assert from_kalibr(small, lens_fov_deg=120).theta_max == pytest.approx(np.pi / 3)
    assert from_kalibr(small).theta_max == pytest.approx(np.pi)  # theta_d = theta never turns back


def test_constructor_validation():
    args = dict(fu=310.0, fv=310.0, cu=511.5, cv=319.5, k=(0.0, 0.0, 0.0, -0.05), width=1024, height=640)
    with pytest.raises(ValueError, match=r"k=\(0\.0, 0\.0, 0\.0, -0\.05\).*non-monotonic"):
        KannalaBrandt(**args, lens_fov_deg=190.0)  # theta_d turns over before 95 degrees ...
    KannalaBrandt(**args, lens_fov_deg=120.0)  # ... but not before 60
    turn = (1 / (9 * 0.05)) ** (1 / 8)  # 1 - 0.45 theta^8 = 0: without a lens angle, the valid region ends there
    assert KannalaBrandt(**args).theta_max == pytest.approx(turn, rel=1e-6)
    with pytest.raises(ValueError, match="non-monotonic"):
        KannalaBrandt(**{**args, "k": (-0.2, 0.0, 0.0, 0.0)}, lens_fov_deg=190.0)
    for fov in (0.0, -10.0, 400.0, np.nan):
        with pytest.raises(ValueError, match="lens_fov_deg"):
            KannalaBrandt(**{**args, "k": (0, 0, 0, 0)}, lens_fov_deg=fov)
    for k in ((0.1, 0.0, 0.0), (0.1, 0.0, 0.0, 0.0, 0.0), (), (0.0, np.nan, 0.0, 0.0)):
        with pytest.raises(ValueError, match="4 finite distortion coefficients"):
            KannalaBrandt(**{**args, "k": k})
    for fu in (0.0, -310.0, np.inf, np.nan):
        with pytest.raises(ValueError, match="focal"):
            KannalaBrandt(**{**args, "k": (0, 0, 0, 0), "fu": fu})
    for size in ({"width": 0}, {"height": -640}, {"width": 1024.5}):
        with pytest.raises(ValueError, match="image size"):
            KannalaBrandt(**{**args, "k": (0, 0, 0, 0), **size})
