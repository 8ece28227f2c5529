import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from waterseg.geometry import distort, project, undistort, unproject

K = np.array([[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]])
KITTI_D = np.array([-0.3728755, 0.2037299, 0.002219027, 0.001383707, -0.07233722])
RATIONAL_D = np.array([0.1, -0.05, 0.001, -0.002, 0.01, 0.05, -0.01, 0.002])


def _points(rng, n=500, fov=0.5):
    z = rng.uniform(0.5, 80.0, n)
    xy = rng.uniform(-fov, fov, (n, 2)) * z[:, None]
    return np.column_stack([xy, z])


@pytest.mark.parametrize("dist", [None, KITTI_D[:4], KITTI_D, RATIONAL_D])
def test_unproject_inverts_project(rng, dist):
    X = _points(rng)
    uv = project(X, K, dist)
    back = unproject(uv, X[:, 2], K, dist)
    assert np.allclose(back, X, rtol=0, atol=1e-7 * X[:, 2:].max())


@pytest.mark.parametrize("dist", [None, KITTI_D, RATIONAL_D])
def test_project_matches_opencv(rng, dist):
    X = _points(rng)
    ref, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, np.zeros(5) if dist is None else dist)
    assert np.allclose(project(X, K, dist), ref.reshape(-1, 2), atol=1e-6)


def test_undistort_matches_opencv_undistort_points(rng):
    X = _points(rng, fov=0.45)
    uv = project(X, K, KITTI_D)
    ref = cv2.undistortPoints(
        uv.reshape(-1, 1, 2),
        K,
        KITTI_D,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12),
    )
    ours = undistort((uv - K[:2, 2]) / [K[0, 0], K[1, 1]], KITTI_D)
    assert np.allclose(ours, ref.reshape(-1, 2), atol=1e-6)
    assert np.allclose(ours, X[:, :2] / X[:, 2:], atol=1e-9)


@given(
    xy=arrays(np.float64, (16, 2), elements=st.floats(-0.6, 0.6)),
    k1=st.floats(-0.3, 0.3),
    p=st.floats(-0.005, 0.005),
)
def test_distort_undistort_roundtrip_property(xy, k1, p):
    d = np.array([k1, 0.0, p, -p, 0.0])
    assert np.allclose(undistort(distort(xy, d), d), xy, atol=1e-9)


def test_points_behind_camera_are_nan():
    uv = project(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [1.0, 1.0, 2.0]]), K)
    assert np.isnan(uv[:2]).all() and np.isfinite(uv[2]).all()


def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="points_cam"):
        project(np.zeros((3, 2)), K)
    with pytest.raises(ValueError, match="K"):
        project(np.zeros((3, 3)), np.eye(2))
    with pytest.raises(ValueError, match="uv"):
        unproject(np.zeros((3,)), 1.0, K)
    with pytest.raises(ValueError, match="distortion"):
        project(np.ones((1, 3)), K, np.zeros(3))


def test_unproject_scalar_depth_and_skew():
    Ks = K.copy()
    Ks[0, 1] = 2.0
    X = np.array([[1.0, -0.5, 10.0], [0.2, 0.3, 10.0]])
    assert np.allclose(unproject(project(X, Ks), 10.0, Ks), X)
