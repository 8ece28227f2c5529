"""The appearance training's per-instance weights: a small obstacle on the water weighs by the inverse of
its area (the LaRS proxy's dynamic obstacles), clipped; the loss applies them; off by default."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from waterseg.train.appearance import (  # noqa: E402
    AppearanceFrames,
    LabelledImage,
    appearance_loss,
    create_appearance_config,
    instance_pixel_weights,
)


def _labels():
    lab = np.full((64, 96), 1, np.uint8)  # water
    lab[:20] = 2  # sky
    lab[20:28] = 0  # shore (touches the sky: static)
    lab[40:44, 10:15] = 0  # a 20-pixel buoy
    lab[45:55, 50:70] = 0  # a 200-pixel boat
    return lab


def test_small_obstacles_weigh_by_their_inverse_area_clipped():
    cfg = create_appearance_config(
        "tiny", instance_weight=1.0, instance_ref_area=1000.0, instance_max_weight=30.0
    )
    w = instance_pixel_weights(_labels(), cfg)
    assert w.dtype == np.float32 and w.shape == (64, 96)
    assert w[42, 12] == pytest.approx(30.0)  # 1000 / 20 = 50, clipped to 30
    assert w[50, 60] == pytest.approx(5.0)  # 1000 / 200
    assert w[24, 50] == 1.0 and w[60, 5] == 1.0 and w[5, 5] == 1.0  # shore, water, sky
    big = create_appearance_config("tiny", instance_weight=1.0, instance_ref_area=100.0)
    assert instance_pixel_weights(_labels(), big)[50, 60] == 1.0  # larger than the reference: never below 1


def test_the_loss_weighs_the_instances_and_the_frames_carry_the_weights():
    cfg = create_appearance_config("tiny", instance_weight=1.0, size=(96, 64))
    lab = _labels()
    target = torch.from_numpy(lab.astype(np.int64))[None]
    logits = torch.zeros(1, 3, 64, 96)
    logits[:, 1] = 2.0  # water everywhere: the obstacles are wrong
    plain, _ = appearance_loss(logits, target, cfg, None)
    w = torch.from_numpy(instance_pixel_weights(lab, cfg))[None]
    weighted, _ = appearance_loss(logits, target, cfg, None, w)
    assert weighted > plain * 1.5
    # the weights only add emphasis: all ones give the plain loss
    ones, _ = appearance_loss(logits, target, cfg, None, torch.ones_like(w))
    assert ones == pytest.approx(float(plain))
    item = LabelledImage(id="x", image=np.full((64, 96, 3), 100, np.uint8), labels=lab)
    frames = AppearanceFrames([item], cfg, augment=False)
    assert "pixel_weight" in frames[0] and frames[0]["pixel_weight"].max() > 1
    off = AppearanceFrames([item], create_appearance_config("tiny", size=(96, 64)), augment=False)
    assert "pixel_weight" not in off[0]


def test_band_crops_zoom_on_the_waters_far_edge():
    from waterseg.train.appearance import AppearanceAugment, augment_frame

    lab = np.full((384, 512), 1, np.uint8)
    lab[:150] = 2  # sky down to row 150: the far edge of the water
    img = np.zeros((384, 512, 3), np.uint8)
    aug = AppearanceAugment(band=1.0, band_scale=(0.3, 0.3), roll_deg=0.0, flip=0.0)
    rows = []
    for seed in range(20):
        _, out, _ = augment_frame(img, lab, None, (128, 96), np.random.default_rng(seed), aug)
        water = (out == 1).any(axis=1)
        assert water.any() and (~water).any()  # every crop holds the edge
        rows.append(int(water.argmax()))
    assert 96 * 0.25 - 1 <= np.mean(rows) <= 96 * 0.75 + 1  # the edge near the crop's middle
    # without water there is no edge to zoom on: a plain scale crop
    _, out, _ = augment_frame(
        img, np.full((384, 512), 2, np.uint8), None, (128, 96), np.random.default_rng(0), aug
    )
    assert out.shape == (96, 128)
