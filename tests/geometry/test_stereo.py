import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from waterseg import CameraIntrinsics, ConfigError, StereoCalibration
from waterseg.geometry import (
    SGBMConfig,
    compute_disparity,
    create_sgbm_config,
    depth_to_disparity,
    disparity_to_depth,
    disparity_to_points,
    project,
    rectification_maps,
    rectify_pair,
    rotation_from_euler,
)

K = np.array([[700.0, 0, 320], [0, 700, 240], [0, 0, 1]])


@given(st.floats(0.1, 500.0), st.floats(100, 2000), st.floats(0.05, 1.0))
def test_depth_disparity_depth_identity(z, f, b):
    d = depth_to_disparity(np.array([z]), f, b)
    assert disparity_to_depth(d, f, b)[0] == pytest.approx(z, rel=1e-12)


def test_invalid_disparity_and_depth_are_nan():
    assert np.isnan(disparity_to_depth(np.array([0.0, -1.0, np.nan]), 700, 0.1)).all()
    assert np.isnan(depth_to_disparity(np.array([0.0, -2.0, np.nan]), 700, 0.1)).all()
    assert depth_to_disparity(np.array([np.inf]), 700, 0.1)[0] == 0


def test_fusedwss_preset_values():
    cfg = create_sgbm_config("fusedwss-modd2", 1280)
    assert cfg.min_disparity == 1
    assert cfg.num_disparities == 96  # 8 % of 1280 = 102.4 -> nearest multiple of 16
    assert cfg.block_size == 4
    assert (cfg.p1, cfg.p2) == (8 * 3 * 16, 32 * 3 * 16)
    assert (cfg.uniqueness_ratio, cfg.speckle_window_size, cfg.speckle_range) == (0, 200, 1)
    assert create_sgbm_config("fusedwss-modd2", 640).num_disparities == 48
    assert create_sgbm_config("fusedwss-modd2", 100).num_disparities == 16
    with pytest.raises(ConfigError, match="unknown SGBM preset"):
        create_sgbm_config("nope", 640)
    with pytest.raises(ConfigError):
        SGBMConfig(num_disparities=20)
    with pytest.raises(ConfigError):
        SGBMConfig(p1=100, p2=50)


def test_disparity_to_points_matches_depth_formula():
    calib = StereoCalibration.from_rectified(K, 0.12, (640, 480))
    disp = np.full((480, 640), 10.0, dtype=np.float32)
    disp[0, 0] = np.nan
    disp[0, 1] = 0.0
    pts = disparity_to_points(disp, calib.Q)
    assert pts.shape == (480, 640, 3) and pts.dtype == np.float32
    assert np.isnan(pts[0, 0]).all() and np.isnan(pts[0, 1]).all()
    z = 700 * 0.12 / 10.0
    assert pts[100, 200, 2] == pytest.approx(z, rel=1e-5)
    # reprojecting the 3D point lands on its pixel
    uv = project(pts[100:101, 200].astype(np.float64), K)
    assert uv[0] == pytest.approx([200, 100], abs=1e-3)


def test_sgbm_on_real_stereo_pair_matches_ground_truth():
    skdata = pytest.importorskip("skimage.data")
    left, right, gt = skdata.stereo_motorcycle()
    cfg = SGBMConfig(
        min_disparity=0,
        num_disparities=80,
        block_size=5,
        p1=8 * 3 * 25,
        p2=32 * 3 * 25,
        uniqueness_ratio=10,
        speckle_window_size=100,
        speckle_range=2,
    )
    disp = compute_disparity(left, right, cfg)
    assert disp.shape == gt.shape and disp.dtype == np.float32
    both = np.isfinite(disp) & np.isfinite(gt)
    assert both.mean() > 0.5
    err = np.abs(disp[both] - gt[both])
    assert np.median(err) < 1.0  # SGBM is within a pixel on most of this real pair
    assert (err < 3).mean() > 0.8


def test_compute_disparity_rejects_mismatched_pair():
    with pytest.raises(ValueError, match="same size"):
        compute_disparity(np.zeros((10, 20), np.uint8), np.zeros((10, 21), np.uint8))
    with pytest.raises(ValueError, match="left"):
        compute_disparity(np.zeros((10, 20, 4), np.uint8), np.zeros((10, 20, 4), np.uint8))


def test_rectification_aligns_rows(rng):
    """Points seen by a rotated, distorted rig land on the same row after rectification."""
    size = (640, 480)
    d = np.array([-0.2, 0.05, 0.001, -0.001, 0.0])
    left = CameraIntrinsics(K=K, image_size=size, distortion=d)
    K2 = K.copy()
    K2[0, 0] = K2[1, 1] = 710
    right = CameraIntrinsics(K=K2, image_size=size, distortion=d * 0.8)
    R = rotation_from_euler(0.01, -0.02, 0.005)
    T = np.array([-0.12, 0.002, -0.001])
    calib = StereoCalibration(left=left, right=right, R=R, T=T)
    X = np.column_stack([rng.uniform(-2, 2, 30), rng.uniform(-1.5, 1.5, 30), rng.uniform(5, 20, 30)])
    # rectified frames: X_r1 = R1 X_l ; X_r2 = R2 (R X_l + T)
    XL = X @ calib.R1.T
    XR = (X @ R.T + T) @ calib.R2.T
    uvl = XL @ calib.P1[:, :3].T + calib.P1[:, 3]
    uvr = XR @ calib.P2[:, :3].T
    vl = uvl[:, 1] / uvl[:, 2]
    vr = uvr[:, 1] / uvr[:, 2]
    assert np.allclose(vl, vr, atol=1e-6)
    maps = rectification_maps(calib)
    assert maps.left_x.shape == (480, 640)
    # the map inverts the distortion: the raw pixel of a rectified pixel projects back to it
    u_rect, v_rect = uvl[0, 0] / uvl[0, 2], vl[0]
    ui, vi = round(u_rect), round(v_rect)
    if 0 <= ui < 640 and 0 <= vi < 480:
        raw_u, raw_v = maps.left_x[vi, ui], maps.left_y[vi, ui]
        expect = project(X[:1], K, d)[0]
        assert abs(raw_u - expect[0]) < 1.5 and abs(raw_v - expect[1]) < 1.5
    img = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    rl, rr = rectify_pair(img, img, maps)
    assert rl.shape == img.shape and rr.shape == img.shape


@pytest.mark.parametrize("general", [False, True])
def test_disparity_to_points_equals_q_times_uvd1_bit_for_bit(general):
    """Q (u, v, d, 1) in float32 as the full sum has it, divided by W; the terms a rectified Q lacks are
    skipped, which changes no value. Invalid disparities (NaN, inf, 0, negative) give NaN points, also for
    a Q whose W does not depend on the disparity."""
    rng = np.random.default_rng(3)
    Q = StereoCalibration.from_rectified(K, 0.12, (64, 48)).Q.copy()
    if general:  # every coefficient non-zero, and W without the disparity
        Q = Q + rng.uniform(0.01, 0.1, (4, 4))
        Q[3, 2] = 0.0
        Q[3, 3] = 2.0
    disp = rng.uniform(0.5, 60, (48, 64)).astype(np.float32)
    disp[0, :4] = [np.nan, np.inf, 0.0, -3.0]
    pts = disparity_to_points(disp, Q)
    q = Q.astype(np.float32)
    v, u = np.mgrid[0:48, 0:64].astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        rows = [q[i, 0] * u + q[i, 1] * v + q[i, 2] * disp + q[i, 3] for i in range(4)]
        inv = np.float32(1.0) / rows[3]
        want = np.stack([r * inv for r in rows[:3]], axis=-1)
    want[0, :4] = np.nan
    np.testing.assert_array_equal(pts, want)  # NaN where NaN, every other value the same float
    assert pts.dtype == np.float32
