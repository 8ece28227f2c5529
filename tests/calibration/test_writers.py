"""Write -> read round trips for every writable format."""

import numpy as np
import pytest

import waterseg.calibration as cal
from waterseg import CameraIntrinsics, StereoCalibration
from waterseg.geometry import rotation_from_euler

from .samples import SAMPLES


def _read_sample(tmp_path, fmt):
    text, name = SAMPLES[fmt]
    p = tmp_path / f"in_{name}"
    p.write_text(text)
    return cal.load(p)


@pytest.mark.parametrize(
    ("fmt", "writer"),
    [
        ("kitti-object", cal.write_kitti_object),
        ("kitti-road", cal.write_kitti_object),
        ("kitti-raw-cam", cal.write_kitti_raw_cam_to_cam),
        ("kitti-raw-rigid", cal.write_kitti_raw_rigid),
        ("ros-camera-info", cal.write_ros_camera_info),
        ("plain", cal.write_plain),
    ],
)
def test_roundtrip(tmp_path, fmt, writer):
    original = _read_sample(tmp_path, fmt)
    out = tmp_path / "out" / SAMPLES[fmt][1]
    writer(out, original)
    assert cal.detect_format(out) == fmt
    again = cal.load(out)
    assert type(again) is type(original)
    assert again == original


def test_opencv_stereo_roundtrip_in_mm(tmp_path):
    K = np.array([[845.0, 0, 639.5], [0, 844.0, 479.5], [0, 0, 1]])
    left = CameraIntrinsics(K=K, image_size=(1280, 960), distortion=[-0.1, 0.05, 0.0, 0.0, 0.0])
    right = CameraIntrinsics(
        K=K * [[1.01], [1.01], [1]], image_size=(1280, 960), distortion=[-0.1, 0.04, 0, 0, 0]
    )
    calib = StereoCalibration(
        left=left, right=right, R=rotation_from_euler(0.002, -0.01, 0.001), T=[-0.3, 0.001, 0.002]
    )
    p = tmp_path / "calibration.yaml"
    cal.write_opencv_stereo(p, calib)
    text = p.read_text()
    assert text.startswith("%YAML:1.0") and "-3.0000000000000000e+02" in text  # millimetres on disk
    back = cal.load(p)
    assert np.allclose(back.T, calib.T) and np.allclose(back.R, calib.R)
    for name in ("R1", "R2", "P1", "P2", "Q"):
        assert np.allclose(getattr(back, name), getattr(calib, name), rtol=1e-9, atol=1e-9), name
    # without a stored rectification it is recomputed to the same values
    cal.write_opencv_stereo(p, calib, include_rectification=False)
    assert np.allclose(cal.load(p).Q, calib.Q, atol=1e-9)
    # and OpenCV itself reads what we write
    import cv2

    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    assert np.allclose(fs.getNode("T").mat().ravel(), calib.T * 1000)
    fs.release()
