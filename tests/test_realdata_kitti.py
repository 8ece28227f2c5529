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


def _road_calibration_from_lidar(root, frame, tmp_path):
    """A KITTI-road calibration for a real object frame: its Tr_cam_to_road built, in the devkit's
    convention (unrectified camera 0 -> road frame, road at y = 0), from the frame's own LiDAR road."""
    from waterseg.geometry import fit_plane_ransac

    calib = cal.load(root / "calib" / f"{frame}.txt")
    scan = read_kitti_velodyne(root / "velodyne" / f"{frame}.bin")
    velo = np.column_stack([scan[:, :3], np.ones(len(scan))])
    cam = (velo @ calib.T_velo_to_cam.T)[:, :3]  # the unrectified camera-0 frame
    ahead = (cam[:, 2] > 4) & (cam[:, 2] < 25) & (np.abs(cam[:, 0]) < 4) & (cam[:, 1] > 1.0)
    fit = fit_plane_ransac(cam[ahead], threshold=0.05, final_refit=True)
    assert fit.success
    n, h = fit.plane.normal, fit.plane.d  # towards the camera (up), height
    y_axis = -n  # road frame y points down, as the camera's
    x_axis = np.cross(y_axis, [0.0, 0.0, 1.0])
    x_axis /= np.linalg.norm(x_axis)
    z_axis = np.cross(x_axis, y_axis)
    T = np.eye(4)
    T[:3, :3] = np.stack([x_axis, y_axis, z_axis])
    T[1, 3] = -h  # y_road = y_axis . X_cam - h: zero on the road, the camera h above it
    path = tmp_path / f"{frame}_road.txt"
    cal.write_kitti_object(
        path,
        cal.KittiRoadCalibration(
            P=calib.P, R0_rect=calib.R0_rect, T_velo_to_cam=calib.T_velo_to_cam, T_cam_to_road=T
        ),
    )
    road_velo = velo[ahead][fit.inliers]
    return path, road_velo


@pytest.mark.parametrize("frame", sorted(EXPECTED_VALID))
def test_kitti_road_plane_is_the_devkits_road(frame, tmp_path):
    """road_plane() is the road as the devkit maps it (x = P2 R0_rect inv(Tr_cam_to_road) X), and its
    horizon in image 2 lies above every real road pixel (the frame's LiDAR road returns)."""
    from waterseg.geometry import horizon_from_plane

    root = realdata_path("kitti-object")
    path, road_velo = _road_calibration_from_lidar(root, frame, tmp_path)
    assert cal.detect_format(path) == "kitti-road"
    calib = cal.load(path)
    plane = calib.road_plane()
    assert 1.4 < plane.d < 2.0 and plane.normal[1] < -0.99  # the camera 1.4-2.0 m above it, normal up
    R0 = np.eye(4)
    R0[:3, :3] = calib.R0_rect
    xs, zs = np.meshgrid(np.linspace(-8, 8, 9), np.linspace(5, 40, 8))
    road = np.column_stack([xs.ravel(), np.zeros(xs.size), zs.ravel(), np.ones(xs.size)])
    rect = road @ (R0 @ np.linalg.inv(calib.T_cam_to_road)).T  # the devkit's chain, without P2
    assert np.abs(rect[:, :3] @ plane.normal + plane.d).max() < 1e-6  # the file keeps 12 digits
    # reading Tr_cam_to_road as a rectified-camera transform (the old docstring) misses the road
    wrong = road @ np.linalg.inv(calib.T_cam_to_road).T
    assert np.abs(wrong[:, :3] @ plane.normal + plane.d).max() > 0.05
    # every LiDAR road return projects below the road plane's horizon in image 2
    image = read_image(root / "image_2" / f"{frame}.png")
    h, w = image.shape[:2]
    proj = project_lidar(road_velo[:, :3].astype(np.float32), calib.lidar_camera(2), image_size=(w, h))
    uv = proj.pixels[proj.valid]
    assert len(uv) > 500
    horizon = horizon_from_plane(plane, calib.P[2][:, :3])
    assert (uv[:, 1] > np.asarray(horizon.v_at(uv[:, 0].astype(float)))).all()
    assert abs(horizon.v_at(w / 2) - calib.P[2][1, 2]) < 0.1 * h  # near the principal row, as on a level car
