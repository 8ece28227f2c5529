"""Geometry and calibration on real KITTI data from ../shared/realdata (skipped when absent)."""

import numpy as np
import pytest

import waterseg.calibration as cal
from waterseg.geometry import project_lidar
from waterseg.io import read_image, read_kitti_velodyne

from .conftest import realdata_path

pytestmark = pytest.mark.realdata

EXPECTED_VALID = {"000000": 20285, "000001": 18630, "000002": 20210}


@pytest.mark.parametrize(("frame", "expected"), sorted(EXPECTED_VALID.items()))
def test_kitti_object_projection_counts(frame, expected):
    root = realdata_path("kitti-object")
    calib = cal.load(root / "calib" / f"{frame}.txt")
    assert cal.detect_format(root / "calib" / f"{frame}.txt") == "kitti-object"
    image = read_image(root / "image_2" / f"{frame}.png")
    h, w = image.shape[:2]
    scan = read_kitti_velodyne(root / "velodyne" / f"{frame}.bin")
    assert 100_000 < scan.shape[0] < 130_000 and scan.dtype == np.float32
    proj = project_lidar(scan, calib.lidar_camera(2), image_size=(w, h))
    assert int(proj.valid.sum()) == expected
    # the valid points hit the image and lie in front of the camera
    assert proj.pixels[proj.valid, 0].max() < w and proj.pixels[proj.valid, 1].max() < h
    assert (proj.depth[proj.valid] > 0).all()


def test_kitti_road_plane_below_camera():
    """The lowest LiDAR points in front of the car lie about 1.5-1.9 m below the camera (the road)."""
    root = realdata_path("kitti-object")
    calib = cal.load(root / "calib" / "000000.txt")
    scan = read_kitti_velodyne(root / "velodyne" / "000000.bin")
    cam = scan[:, :3] @ calib.rect_from_velo()[:3, :3].T + calib.rect_from_velo()[:3, 3]
    ahead = cam[(cam[:, 2] > 5) & (cam[:, 2] < 20) & (np.abs(cam[:, 0]) < 3)]
    road_y = np.percentile(ahead[:, 1], 90)  # y points down: the road is the largest y
    assert 1.4 < road_y < 2.0


def test_kitti_raw_cam_to_cam_rectified_fx():
    path = realdata_path("kitti-raw-calib", "calib_cam_to_cam.txt")
    assert cal.detect_format(path) == "kitti-raw-cam"
    raw = cal.load(path)
    assert sorted(raw.cameras) == [0, 1, 2, 3]
    cam2 = raw.rectified_camera(2)
    assert cam2.fx == pytest.approx(721.5377)
    assert cam2.image_size == (1242, 375)
    pair = raw.stereo(2, 3)
    assert 0.5 < pair.baseline < 0.56  # KITTI's colour cameras are ~0.53 m apart
