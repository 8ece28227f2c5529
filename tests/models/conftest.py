"""Fixtures of the torch tests: tiny model configs and a tiny simulated camera + LiDAR dataset."""

from __future__ import annotations

import dataclasses
import os

import pytest

if not os.environ.get("CI"):  # in CI a missing extra is a failure, not a skip
    pytest.importorskip("torch", reason="the 'nn' extra (torch) is not installed")
    pytest.importorskip("segmentation_models_pytorch", reason="the 'nn' extra is not installed")

TINY_POINTS = ((64, 8, (16, 16, 32)), (16, 8, (32, 32, 64)), (4, 4, (64, 64, 64)))


def tiny_config(**kw):
    from waterseg.models import CMModelConfig

    base = dict(
        point_levels=TINY_POINTS,
        unet_widths=(8, 16, 32),
        image_features=8,
        point_features=16,
        fusion_channels=8,
    )
    return CMModelConfig(**{**base, **kw})


def tiny_batch(b=2, n=256, h=48, w=64, seed=0):
    import torch

    g = torch.Generator().manual_seed(seed)
    pixels = torch.stack(
        [torch.randint(0, w, (b, n), generator=g), torch.randint(0, h, (b, n), generator=g)], -1
    )
    points = torch.randn(b, n, 4, generator=g)
    points[..., 2] = points[..., 2].abs() * 10 + 1  # in front of the camera
    valid = torch.rand(b, n, generator=g) > 0.2
    return {
        "image": torch.randn(b, 3, h, w, generator=g),
        "points": points,
        "pixels": pixels,
        "valid": valid,
        "target_2d": torch.randint(0, 2, (b, h, w), generator=g),
        "target_3d": torch.where(valid, torch.randint(0, 2, (b, n), generator=g), torch.full((b, n), 255)),
    }


@pytest.fixture(scope="session")
def cm_data(tmp_path_factory):
    """A simulated train / val split in the kitti layout (image, LiDAR scan, per-point labels)."""
    from waterseg.sim import create_config, generate, write_sequence

    root = tmp_path_factory.mktemp("cmdata")
    for split, n, seed, preset in (("train", 4, 1, "harbour-day"), ("val", 2, 2, "fog")):
        cfg = create_config(preset, frames=n, seed=seed)
        cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=128, height=64))
        write_sequence(root / split, cfg, "kitti", generate(cfg))
    return root
