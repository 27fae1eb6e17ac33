import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from curbkit.geometry.transforms import PoseStream, invert, is_rotation, make_T, rpy_to_matrix, transform_points


def random_T(rng, n=None):
    R = Rotation.random(n, random_state=rng).as_matrix()
    t = rng.normal(size=(3,) if n is None else (n, 3)) * 10
    return make_T(R, t)


def test_invert_and_transform_roundtrip():
    rng = np.random.default_rng(0)
    T = random_T(rng)
    p = rng.normal(size=(100, 3))
    np.testing.assert_allclose(transform_points(invert(T), transform_points(T, p)), p, atol=1e-12)
    np.testing.assert_allclose(invert(T) @ T, np.eye(4), atol=1e-12)


def test_per_point_transforms_match_loop():
    rng = np.random.default_rng(1)
    Ts = random_T(rng, 5)
    p = rng.normal(size=(5, 3))
    expected = np.array([T[:3, :3] @ q + T[:3, 3] for T, q in zip(Ts, p)])
    np.testing.assert_allclose(transform_points(Ts, p), expected, atol=1e-12)


def test_utm_precision_is_kept():
    T = make_T(t=[650123.456789, 6563123.456789, 12.0])
    p = transform_points(T, np.array([[0.001, 0.002, 0.0]], dtype=np.float32))
    assert p.dtype == np.float64
    np.testing.assert_allclose(p[0, :2], [650123.457789, 6563123.458789], atol=1e-6)


def test_is_rotation():
    assert is_rotation(rpy_to_matrix(0.1, -0.2, 3.0))
    assert not is_rotation(np.diag([1.0, 1.0, -1.0]))  # a reflection
    assert not is_rotation(np.eye(3) * 1.01)


def test_rpy_convention():
    # yaw turns x towards y; pitch (positive) turns x towards -z (nose down); roll turns y towards z
    np.testing.assert_allclose(rpy_to_matrix(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(rpy_to_matrix(0, np.pi / 2, 0) @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(rpy_to_matrix(np.pi / 2, 0, 0) @ [0, 1, 0], [0, 0, 1], atol=1e-12)


def test_pose_stream_interpolates_on_se3():
    T0 = make_T(rpy_to_matrix(0, 0, 0.0), [0, 0, 0])
    T1 = make_T(rpy_to_matrix(0, 0, 1.0), [10, 20, 2])
    ps = PoseStream(np.array([0.0, 2.0]), np.stack([T0, T1]))
    mid = ps.at(1.0)
    np.testing.assert_allclose(mid[:3, 3], [5, 10, 1])
    np.testing.assert_allclose(mid[:3, :3], rpy_to_matrix(0, 0, 0.5), atol=1e-12)
    np.testing.assert_allclose(ps.at(np.array([0.0, 2.0])), np.stack([T0, T1]), atol=1e-12)
    assert ps.at(np.array([0.5, 1.5])).shape == (2, 4, 4)


def test_pose_stream_never_extrapolates():
    ps = PoseStream(np.array([0.0, 1.0]), np.stack([np.eye(4), np.eye(4)]))
    assert list(ps.covers(np.array([-0.1, 0.0, 1.0, 1.1]))) == [False, True, True, False]
    with pytest.raises(ValueError, match="outside the pose stream"):
        ps.at(1.5)


def test_pose_stream_validates():
    with pytest.raises(ValueError, match="strictly increasing"):
        PoseStream(np.array([0.0, 0.0]), np.stack([np.eye(4)] * 2))
    with pytest.raises(ValueError, match="shape"):
        PoseStream(np.array([0.0, 1.0]), np.eye(4)[None])


def test_relative_motion():
    T0 = make_T(t=[0, 0, 0])
    T1 = make_T(t=[1, 0, 0])
    ps = PoseStream(np.array([0.0, 1.0]), np.stack([T0, T1]))
    # a point seen at t=0 one metre ahead is at the origin of the base frame at t=1
    T = ps.relative(np.array([0.0]), 1.0)[0]
    np.testing.assert_allclose(transform_points(T, np.array([[1.0, 0, 0]])), [[0, 0, 0]], atol=1e-12)
