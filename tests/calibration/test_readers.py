import numpy as np
import pytest

import waterseg.calibration as cal
from waterseg import CalibrationError, LidarCameraCalibration, StereoCalibration

from .samples import SAMPLES


def _write(tmp_path, fmt):
    text, name = SAMPLES[fmt]
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("fmt", sorted(SAMPLES))
def test_detect_format(tmp_path, fmt):
    assert cal.detect_format(_write(tmp_path, fmt)) == fmt


def test_kitti_object_values_and_projection(tmp_path):
    c = cal.load(_write(tmp_path, "kitti-object"))
    assert isinstance(c, cal.KittiObjectCalibration)
    assert c.P.shape == (4, 3, 4) and c.P[2][0, 3] == pytest.approx(45.75831)
    assert c.T_velo_to_cam.shape == (4, 4) and c.T_velo_to_cam[3, 3] == 1
    lc = c.lidar_camera(2, (1242, 375))
    assert isinstance(lc, LidarCameraCalibration)
    # KITTI: P2 @ R0_rect @ Tr_velo_to_cam
    R0 = np.eye(4)
    R0[:3, :3] = c.R0_rect
    X = np.array([10.0, 1.0, -1.0, 1.0])
    expect = c.P[2] @ R0 @ c.T_velo_to_cam @ X
    got = lc.P @ (lc.T_cam_lidar @ X)
    assert np.allclose(got, expect)
    assert c.baseline() == pytest.approx((45.75831 + 334.1081) / 707.0493)
    st = c.stereo((1242, 375))
    assert isinstance(st, StereoCalibration) and st.is_rectified


def test_kitti_tracking_aliases(tmp_path):
    text = (
        SAMPLES["kitti-object"][0].replace("R0_rect:", "R_rect:").replace("Tr_velo_to_cam:", "Tr_velo_cam:")
    )
    text = text.replace("Tr_imu_to_velo:", "Tr_imu_velo:")
    p = tmp_path / "0000.txt"
    p.write_text(text)
    assert cal.detect_format(p) == "kitti-object"
    assert cal.load(p) == cal.load(_write(tmp_path, "kitti-object"))


def test_kitti_road_has_cam_to_road(tmp_path):
    c = cal.load(_write(tmp_path, "kitti-road"))
    assert isinstance(c, cal.KittiRoadCalibration)
    assert c.T_cam_to_road[1, 3] == pytest.approx(-1.65)
    plane = c.road_plane()  # road frame y = 0, seen from the rectified camera 0: 1.65 m below it
    assert plane.d == pytest.approx(1.65)
    np.testing.assert_allclose(plane.normal, -(c.R0_rect @ c.T_cam_to_road[1, :3]), atol=1e-12)
    road_point = np.linalg.inv(c.T_cam_to_road) @ [3.0, 0.0, 20.0, 1.0]  # unrectified camera 0
    assert plane.normal @ (c.R0_rect @ road_point[:3]) + plane.d == pytest.approx(0.0, abs=1e-6)  # 7 digits
    with pytest.raises(ValueError, match="Tr_cam_to_road"):
        cal.KittiRoadCalibration(P=c.P, R0_rect=c.R0_rect, T_velo_to_cam=c.T_velo_to_cam).road_plane()


def test_kitti_raw_cam_to_cam(tmp_path):
    c = cal.load(_write(tmp_path, "kitti-raw-cam"))
    assert sorted(c.cameras) == [0, 1]
    assert c.rectified_camera(1).fx == pytest.approx(721.5377)
    assert c.rectified_camera(0).image_size == (1242, 375)
    raw = c.raw_camera(0)
    assert raw.has_distortion and raw.image_size == (1392, 512)
    pair = c.stereo(0, 1)
    assert pair.baseline == pytest.approx(np.linalg.norm([-0.537, 0.004822061, -0.01252488]))
    with pytest.raises(ValueError, match="no camera 02"):
        c.rectified_camera(2)


def test_kitti_raw_rigid(tmp_path):
    c = cal.load(_write(tmp_path, "kitti-raw-rigid"))
    assert c.T.shape == (4, 4) and c.T[2, 3] == pytest.approx(-0.2717806)
    assert c.calib_time.startswith("15-Mar-2012")


def test_opencv_modd2_millimetres_to_metres(tmp_path):
    p = _write(tmp_path, "opencv-yaml")
    c = cal.load(p)
    assert isinstance(c, StereoCalibration)
    assert c.image_size == (1278, 958)
    assert pytest.approx([-0.30125, 0.0012, -0.0023]) == c.T
    assert c.baseline == pytest.approx(0.3013, abs=1e-3)
    assert c.left.distortion.size == 5
    # read as metres, the same file is a 301 m baseline: no stereo camera's, so it is refused by name
    with pytest.raises(CalibrationError, match="baseline of 301.26"):
        cal.read_opencv_stereo(p, translation_unit="m")
    # the rectified baseline from P2 matches, in metres
    assert -c.P2[0, 3] / c.P2[0, 0] == pytest.approx(c.baseline, rel=1e-6)


def test_opencv_yaml_written_by_opencv_itself(tmp_path):
    import cv2

    p = str(tmp_path / "cv.yaml")
    fs = cv2.FileStorage(p, cv2.FILE_STORAGE_WRITE)
    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    for key, value in (
        ("M1", K),
        ("D1", np.zeros((1, 5))),
        ("M2", K),
        ("D2", np.zeros((1, 5))),
        ("R", np.eye(3)),
        ("T", np.array([[-120.0], [0.0], [0.0]])),
    ):
        fs.write(key, value)
    fs.write("imageSize", np.array([640, 480]))
    fs.release()
    c = cal.load(p)
    assert c.baseline == pytest.approx(0.12)
    assert c.image_size == (640, 480)


def test_ros_camera_info(tmp_path):
    c = cal.load(_write(tmp_path, "ros-camera-info"))
    assert isinstance(c, cal.RosCameraInfo)
    assert c.image_size == (1280, 960) and c.camera_name == "zed_left"
    assert c.intrinsics.fx == pytest.approx(1050.2) and c.intrinsics.distortion.size == 5
    right_text = SAMPLES["ros-camera-info"][0].replace(
        "data: [1050.2, 0, 640.5, 0, 0, 1049.8", "data: [1050.2, 0, 640.5, -126.024, 0, 1049.8"
    )
    rp = tmp_path / "right.yaml"
    rp.write_text(right_text)
    pair = cal.stereo_from_ros(c, cal.load(rp))
    assert pair.baseline == pytest.approx(0.12)


def test_ros_unsupported_model(tmp_path):
    p = tmp_path / "fish.yaml"
    p.write_text(SAMPLES["ros-camera-info"][0].replace("plumb_bob", "equidistant"))
    with pytest.raises(CalibrationError, match="distortion_model"):
        cal.load(p)


def test_plain_stereo_and_lidar(tmp_path):
    p = _write(tmp_path, "plain")
    c = cal.load(p)
    assert c.is_stereo and c.image_size == (640, 480)
    st = cal.load_stereo(p)
    assert st.baseline == pytest.approx(0.12) and st.left.distortion[0] == pytest.approx(-0.1)
    single = tmp_path / "lidar.txt"
    single.write_text(
        "K: 700 0 320 0 700 240 0 0 1\nR: 1 0 0 0 1 0 0 0 1\nT: 0.1 -0.2 0.3\nimage_size: 640 480\n"
    )
    lc = cal.load_lidar_camera(single)
    assert lc.T_cam_lidar[:3, 3] == pytest.approx([0.1, -0.2, 0.3])
    with pytest.raises(CalibrationError, match="not a stereo"):
        cal.load_stereo(single)


def test_load_stereo_conversions(tmp_path):
    assert cal.load_stereo(_write(tmp_path, "opencv-yaml")).baseline == pytest.approx(0.3013, abs=1e-3)
    assert cal.load_stereo(_write(tmp_path, "kitti-object"), image_size=(1242, 375)).baseline > 0.5
    assert cal.load_stereo(_write(tmp_path, "kitti-raw-cam")).baseline > 0.5
    with pytest.raises(ValueError, match="image_size"):
        cal.load_stereo(_write(tmp_path, "kitti-object"))
    with pytest.raises(CalibrationError, match="does not describe"):
        cal.load_lidar_camera(_write(tmp_path, "ros-camera-info"))


def test_unrecognised_and_unreadable(tmp_path):
    p = tmp_path / "x.txt"
    p.write_text("hello: world\n")
    with pytest.raises(CalibrationError, match="unrecognised"):
        cal.load(p)
    with pytest.raises(CalibrationError, match="file not found"):
        cal.load(tmp_path / "missing.txt")
    b = tmp_path / "bin.txt"
    b.write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(CalibrationError, match="not a text file"):
        cal.load(b)
    with pytest.raises(CalibrationError, match="unknown format"):
        cal.load(_write(tmp_path, "plain"), format="nope")
