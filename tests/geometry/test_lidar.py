import numpy as np
import pytest

from waterseg import LidarCameraCalibration
from waterseg.geometry import gather, project, project_lidar, scatter, scatter_index

K = np.array([[100.0, 0, 32], [0, 100, 24], [0, 0, 1]])
SIZE = (64, 48)


def _calib(dist=None):
    return LidarCameraCalibration(
        P=np.column_stack([K, np.zeros(3)]),
        T_cam_lidar=np.eye(4),
        image_size=SIZE,
        distortion=np.zeros(0) if dist is None else dist,
    )


def test_project_lidar_floor_and_validity():
    pts = np.array(
        [
            [0.0, 0.0, 10.0],  # centre -> (32, 24)
            [-0.001, 0.0, 10.0],  # u = 31.99 -> floor 31
            [0.0, 0.0, -5.0],  # behind
            [10.0, 0.0, 1.0],  # outside right
            [-3.2, -2.4, 10.0],  # exactly (0, 0)
            [3.2, 2.4, 10.0],  # exactly (64, 48): outside
        ]
    )
    proj = project_lidar(pts, _calib())
    assert proj.valid.tolist() == [True, True, False, False, True, False]
    assert proj.pixels[0].tolist() == [32, 24]
    assert proj.pixels[1].tolist() == [31, 24]
    assert proj.pixels[4].tolist() == [0, 0]
    assert proj.depth[0] == 10.0
    assert proj.pixels.dtype == np.int64


def test_project_lidar_with_distortion_matches_camera_project(rng):
    d = np.array([-0.1, 0.01, 0.0, 0.0, 0.0])
    pts = np.column_stack([rng.uniform(-2, 2, 100), rng.uniform(-1.5, 1.5, 100), rng.uniform(4, 9, 100)])
    proj = project_lidar(np.column_stack([pts, np.ones(100)]), _calib(d))
    uv = project(pts, K, d)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < 64) & (uv[:, 1] >= 0) & (uv[:, 1] < 48)
    assert np.array_equal(proj.valid, inside)
    assert np.array_equal(proj.pixels[inside], np.floor(uv[inside]).astype(int))


def test_scatter_then_gather_returns_nearest_point_value(rng):
    n = 2000
    pix = np.column_stack([rng.integers(0, 64, n), rng.integers(0, 48, n)])
    depth = rng.uniform(1, 50, n)
    valid = rng.random(n) > 0.1
    values = rng.normal(size=(n, 3))
    img = scatter(values, pix, valid, depth, SIZE, fill=np.nan)
    back = gather(img, pix, valid, fill=np.nan)
    # brute force: per pixel, the valid point of least depth
    for i in np.flatnonzero(valid)[:300]:
        same = valid & (pix[:, 0] == pix[i, 0]) & (pix[:, 1] == pix[i, 1])
        j = np.flatnonzero(same)[np.argmin(depth[same])]
        assert np.allclose(back[i], values[j])
        if j == i:
            assert np.allclose(back[i], values[i])
    assert np.isnan(back[~valid]).all()
    # pixels without any valid point keep the fill value
    hit = np.zeros((48, 64), bool)
    hit[pix[valid, 1], pix[valid, 0]] = True
    assert np.isnan(img[~hit]).all() and np.isfinite(img[hit]).all()


def test_scatter_index_ties_go_to_lower_index():
    pix = np.array([[1, 1], [1, 1], [2, 2]])
    idx = scatter_index(pix, np.array([True, True, True]), np.array([5.0, 5.0, 1.0]), (4, 4))
    assert idx[1, 1] == 0 and idx[2, 2] == 2 and (idx >= 0).sum() == 2


def test_scatter_dilation_fills_neighbours_with_nearest_depth():
    pix = np.array([[5, 5], [7, 5]])
    depth = np.array([10.0, 2.0])
    vals = np.array([1.0, 2.0])
    img0 = scatter(vals, pix, np.array([True, True]), depth, (12, 10), dilation=0)
    assert (img0 != 0).sum() == 2
    img = scatter(vals, pix, np.array([True, True]), depth, (12, 10), dilation=1)
    assert img[5, 5] == 1.0 and img[5, 7] == 2.0  # hit pixels keep their point
    assert img[5, 6] == 2.0  # between both: the nearer point wins
    assert img[4, 4] == 1.0 and img[6, 8] == 2.0
    assert img[5, 9] == 0.0 and img[2, 5] == 0.0  # beyond the radius
    assert (img != 0).sum() == 9 + 9 - 3


def test_gather_shapes_and_errors():
    fmap = np.arange(48 * 64 * 2, dtype=np.float32).reshape(48, 64, 2)
    pix = np.array([[3, 4], [100, 100]])
    out = gather(fmap, pix, np.array([True, False]))
    assert out.shape == (2, 2) and out.dtype == np.float32
    assert np.array_equal(out[0], fmap[4, 3]) and np.array_equal(out[1], [0, 0])
    with pytest.raises(ValueError, match="outside"):
        gather(fmap, pix, np.array([True, True]))
    with pytest.raises(ValueError, match="pixels"):
        gather(fmap, np.zeros((3, 3), int), np.ones(3, bool))
    with pytest.raises(ValueError, match="valid"):
        gather(fmap, pix, np.ones(3, bool))
    with pytest.raises(ValueError, match="values"):
        scatter(np.zeros(5), pix, np.array([True, False]), np.ones(2), SIZE)
    with pytest.raises(ValueError, match="image_size"):
        project_lidar(
            np.zeros((3, 3)),
            LidarCameraCalibration(P=np.column_stack([K, np.zeros(3)]), T_cam_lidar=np.eye(4)),
        )
