import math

import numpy as np
import pytest

from waterseg import (
    Attitude,
    CameraIntrinsics,
    HorizonLine,
    Label,
    LidarCameraCalibration,
    Plane,
    StereoCalibration,
)
from waterseg.classes import colorize_labels

K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])


def test_labels_values():
    assert (Label.OBSTACLE, Label.WATER, Label.SKY, Label.IGNORE) == (0, 1, 2, 255)
    rgb = colorize_labels(np.array([[0, 1], [2, 255]], dtype=np.uint8))
    assert rgb.shape == (2, 2, 3)
    assert tuple(rgb[0, 1]) == (255, 127, 0)
    assert tuple(rgb[1, 1]) == (0, 0, 0)


def test_intrinsics_frozen_readonly_and_equal():
    cam = CameraIntrinsics(K=K, image_size=(640, 480))
    assert cam.fx == 800 and cam.cy == 240 and cam.width == 640 and cam.height == 480
    assert cam == CameraIntrinsics(K=K.copy(), image_size=(640, 480))
    assert cam != CameraIntrinsics(K=K * [[2], [2], [1]], image_size=(640, 480))
    with pytest.raises(ValueError):
        cam.K[0, 0] = 1.0
    with pytest.raises(AttributeError):
        cam.image_size = (1, 1)  # type: ignore[misc]
    assert not cam.has_distortion
    assert CameraIntrinsics(K=K, image_size=(640, 480), distortion=[0, 0, 0, 0, 0]).distortion.size == 0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"K": np.eye(2), "image_size": (640, 480)},
        {"K": K, "image_size": (0, 480)},
        {"K": K, "image_size": (640,)},
        {"K": -K, "image_size": (640, 480)},
        {"K": K, "image_size": (640, 480), "distortion": [0.1, 0.2, 0.3]},
        {"K": np.where(K == 800, np.nan, K), "image_size": (640, 480)},
    ],
)
def test_intrinsics_rejects_bad_values(kwargs):
    with pytest.raises(ValueError):
        CameraIntrinsics(**kwargs)


def test_intrinsics_resized_maps_pixel_centres():
    cam = CameraIntrinsics(K=K, image_size=(640, 480))
    half = cam.resized((320, 240))
    # pixel centre (u + 0.5) scales exactly: u' + 0.5 = (u + 0.5) / 2
    assert half.cx + 0.5 == pytest.approx((cam.cx + 0.5) / 2)
    assert half.fx == pytest.approx(400)


def test_stereo_from_rectified_has_identity_rectification():
    calib = StereoCalibration.from_rectified(K, 0.12, (640, 480))
    assert calib.baseline == pytest.approx(0.12)
    assert calib.is_rectified
    assert np.allclose(calib.R1, np.eye(3))
    # Q maps (u, v, d) to depth f*B/d
    X = calib.Q @ np.array([320.0, 240.0, 8.0, 1.0])
    assert X[2] / X[3] == pytest.approx(800 * 0.12 / 8.0)
    assert calib.rectified.fx == pytest.approx(800)


def test_stereo_rejects_non_rotation():
    cam = CameraIntrinsics(K=K, image_size=(640, 480))
    with pytest.raises(ValueError, match="rotation"):
        StereoCalibration(left=cam, right=cam, R=np.diag([1.0, 1.0, -1.0]), T=[-0.1, 0, 0])
    with pytest.raises(ValueError, match="baseline"):
        StereoCalibration(left=cam, right=cam, R=np.eye(3), T=[0, 0, 0])


def test_lidar_camera_calibration_checks():
    P = np.column_stack([K, np.zeros(3)])
    calib = LidarCameraCalibration(P=P, T_cam_lidar=np.eye(4), image_size=(640, 480))
    assert np.array_equal(calib.K, K)
    bad = np.eye(4)
    bad[:3, :3] *= 2
    with pytest.raises(ValueError, match="rotation"):
        LidarCameraCalibration(P=P, T_cam_lidar=bad)
    P_t = P.copy()
    P_t[0, 3] = 10
    with pytest.raises(ValueError, match="distortion"):
        LidarCameraCalibration(P=P_t, T_cam_lidar=np.eye(4), distortion=[0.1, 0, 0, 0])


def test_plane_orientation_and_distance():
    plane = Plane.from_coefficients(0, -2, 0, 3)  # y = 1.5 below a level camera
    assert plane.d == pytest.approx(1.5)
    assert np.allclose(plane.normal, [0, -1, 0])
    flipped = Plane.from_coefficients(0, 2, 0, -3)
    assert flipped == plane
    assert plane.signed_distance(np.array([[0, 1.5, 10], [0, 0, 0]])) == pytest.approx([0, 1.5])
    assert Plane.horizontal(1.5) == plane
    with pytest.raises(ValueError):
        Plane(np.array([0, 2.0, 0]), 1.0)
    with pytest.raises(ValueError):
        Plane.from_coefficients(0, 0, 0, 1)


def test_plane_transformed_keeps_points_on_it(rng):
    from waterseg.geometry import make_transform, rotation_from_euler

    plane = Plane.from_coefficients(0.1, -1, 0.05, 2.0)
    # points on the plane
    xz = rng.uniform(-5, 5, (20, 2))
    y = -(plane.normal[0] * xz[:, 0] + plane.normal[2] * xz[:, 1] + plane.d) / plane.normal[1]
    pts = np.column_stack([xz[:, 0], y, xz[:, 1]])
    T = make_transform(rotation_from_euler(0.1, -0.2, 0.3), [1.0, 2.0, -0.5])
    moved = pts @ T[:3, :3].T + T[:3, 3]
    assert np.allclose(plane.transformed(T).signed_distance(moved), 0, atol=1e-9)
    assert plane.angle_to(plane) == pytest.approx(0)


def test_horizon_line_normalised_and_v_at():
    line = HorizonLine(0, -2, 400)  # v = 200
    assert (line.a, line.b, line.c) == pytest.approx((0, 1, -200))
    assert line.v_at(10.0) == pytest.approx(200)
    assert np.allclose(line.v_at(np.array([0.0, 100.0])), 200)
    tilted = HorizonLine.from_points((0, 100), (100, 110))
    assert tilted.v_at(50.0) == pytest.approx(105)
    assert tilted.angle == pytest.approx(math.atan2(10, 100))
    assert tilted.signed_distance(np.array([50.0]), np.array([115.0]))[0] > 0  # below the line
    (u0, v0), (u1, v1) = tilted.endpoints(101)
    assert (u0, v0, u1, v1) == pytest.approx((0, 100, 100, 110))
    with pytest.raises(ValueError):
        HorizonLine(0, 0, 1)


def test_attitude_degrees():
    att = Attitude.from_degrees(5, -3, 1.2)
    assert att.roll == pytest.approx(math.radians(5))
    assert att.pitch_deg == pytest.approx(-3)
