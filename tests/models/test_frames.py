"""prepare_frame and its augmentation: flips move every modality together, camera degradations touch the
image alone, evaluation frames are deterministic."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from waterseg import ConfigError
from waterseg.train.data import DEGRADATIONS, AugmentConfig, CMFrames, degrade_image, prepare_frame

NO_AUG = AugmentConfig(hflip=0.0, brightness=0.0, contrast=0.0, point_jitter=0.0, intensity_jitter=0.0)


def _scene():
    rng = np.random.default_rng(0)
    img = np.zeros((64, 128, 3), np.uint8)
    img[:32] = (200, 210, 230)  # sky
    img[32:] = (30, 60, 90)  # water
    img[32:, 100:] = (180, 40, 40)  # an obstacle on the right
    return np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def frame(cm_data):
    frames = CMFrames(cm_data / "train", "kitti-object", (64, 32), 256)
    return frames.datasets[0][0]


@pytest.mark.parametrize("kind", DEGRADATIONS)
def test_each_degradation_changes_the_image_within_range_and_repeats(kind):
    img = _scene()
    rgb = img.astype(np.float32) / 255
    a = degrade_image(rgb, kind, np.random.default_rng(5))
    b = degrade_image(rgb, kind, np.random.default_rng(5))
    assert a.shape == rgb.shape and a.dtype == np.float32
    assert a.min() >= 0.0 and a.max() <= 1.0
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - rgb).mean() > 0.01


def test_degradations_do_what_their_names_say():
    img = _scene()
    rgb = img.astype(np.float32) / 255
    rng = np.random.default_rng(1)
    assert degrade_image(rgb, "overexpose", rng).mean() > rgb.mean() + 0.15
    assert (degrade_image(rgb, "overexpose", rng) >= 0.999).mean() > 0.3  # saturated
    assert degrade_image(rgb, "underexpose", rng).mean() < rgb.mean() * 0.4
    hazy = degrade_image(rgb, "haze", rng)
    # haze is thicker at the top: the sky-water contrast across rows 28-36 shrinks, more at the top rows
    top_spread = hazy[:8].std() / max(rgb[:8].std(), 1e-6)
    bottom_spread = hazy[-8:].std() / max(rgb[-8:].std(), 1e-6)
    assert top_spread < bottom_spread < 1.0
    blurred = degrade_image(rgb, "blur", rng)
    assert np.abs(np.diff(blurred, axis=1)).mean() < 0.6 * np.abs(np.diff(rgb, axis=1)).mean()
    with pytest.raises(ConfigError, match="unknown degradation"):
        degrade_image(rgb, "rain", rng)


def test_augment_config_is_checked():
    with pytest.raises(ConfigError, match="probability"):
        AugmentConfig(degrade=1.5)
    with pytest.raises(ConfigError, match="unknown"):
        AugmentConfig(degrade=0.5, degrade_kinds=("overexpose", "sepia"))
    with pytest.raises(ConfigError, match="empty"):
        AugmentConfig(degrade=0.5, degrade_kinds=())


def test_degradation_touches_the_image_not_the_points(frame):
    kw = dict(calib=frame.lidar_calibration, size=(64, 32), num_points=256)
    args = (frame.image, frame.points)
    plain = prepare_frame(*args, **kw, labels=frame.labels, rng=np.random.default_rng(3), augment=NO_AUG)
    always = dataclasses.replace(NO_AUG, degrade=1.0, degrade_kinds=("overexpose",))
    deg = prepare_frame(*args, **kw, labels=frame.labels, rng=np.random.default_rng(3), augment=always)
    for key in ("points", "pixels", "valid", "index", "target_2d"):
        np.testing.assert_array_equal(plain[key], deg[key])
    assert deg["image"].mean() > plain["image"].mean() + 0.3  # normalised units


def test_hflip_moves_image_labels_pixels_and_points_together(frame):
    kw = dict(calib=frame.lidar_calibration, size=(64, 32), num_points=256, labels=frame.labels)
    plain = prepare_frame(frame.image, frame.points, **kw, rng=np.random.default_rng(0), augment=NO_AUG)
    flip = prepare_frame(
        frame.image,
        frame.points,
        **kw,
        rng=np.random.default_rng(0),
        augment=dataclasses.replace(NO_AUG, hflip=1.0),
    )
    np.testing.assert_allclose(flip["image"], plain["image"][:, :, ::-1])
    np.testing.assert_array_equal(flip["target_2d"], plain["target_2d"][:, ::-1])
    n = int(plain["valid"].sum())
    assert n > 0
    np.testing.assert_array_equal(flip["pixels"][:n, 0], 63 - plain["pixels"][:n, 0])
    np.testing.assert_array_equal(flip["pixels"][:n, 1], plain["pixels"][:n, 1])
    np.testing.assert_allclose(flip["points"][:n, 0], -plain["points"][:n, 0])
    np.testing.assert_allclose(flip["points"][:n, 1:], plain["points"][:n, 1:])
    # a flipped point still lands on the flipped image's pixel: the label under it is unchanged
    t_plain = plain["target_2d"][plain["pixels"][:n, 1], plain["pixels"][:n, 0]]
    t_flip = flip["target_2d"][flip["pixels"][:n, 1], flip["pixels"][:n, 0]]
    np.testing.assert_array_equal(t_plain, t_flip)


def test_evaluation_frames_are_deterministic_and_padded(frame):
    kw = dict(calib=frame.lidar_calibration, size=(64, 32), num_points=4096)
    a = prepare_frame(frame.image, frame.points, **kw)
    b = prepare_frame(frame.image, frame.points, **kw)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    n = int(a["valid"].sum())
    assert 0 < n < 4096  # more slots than in-image points: the rest is padding
    assert (a["index"][n:] == -1).all() and not a["valid"][n:].any() and (a["points"][n:] == 0).all()
    assert (a["pixels"][:n, 0] < 64).all() and (a["pixels"][:n, 1] < 32).all()
