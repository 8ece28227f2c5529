"""The camera + LiDAR architectures by name: plain data, importable without torch, so the CLI lists them
in its help (``train cm --arch``) from the one registry :data:`waterseg.models.MODELS` is."""

from __future__ import annotations

from typing import Any

from waterseg.registry import Registry

__all__ = ["CM_ARCHITECTURES"]

_LITE0 = {"encoder_name": "tu-efficientnet_lite0", "encoder_weights": "lite0"}

#: architecture name -> model config fields (CM networks and their image-only twins)
CM_ARCHITECTURES: Registry[dict[str, Any]] = Registry(
    "architecture",
    {
        "cm-unet": {"net2d": "unet"},
        "cm-fcn": {"net2d": "fcn"},
        "cm-deeplabv3plus": {"net2d": "deeplabv3plus"},
        "cm-smp-unet": {"net2d": "smp-unet"},
        "unet": {"net2d": "unet", "point_branch": False},
        "fcn": {"net2d": "fcn", "point_branch": False},
        "deeplabv3plus": {"net2d": "deeplabv3plus", "point_branch": False},
        "smp-unet": {"net2d": "smp-unet", "point_branch": False},
        # EfficientNet-Lite0 as the 2D encoder, started from ImageNet (issue 13; "--set
        # model.encoder_weights=appearance" starts it from the shipped appearance network's encoder instead)
        "cm-unet-lite0": {**_LITE0, "net2d": "smp-unet"},
        "cm-deeplabv3plus-lite0": {**_LITE0, "net2d": "deeplabv3plus"},
        "unet-lite0": {**_LITE0, "net2d": "smp-unet", "point_branch": False},
        "deeplabv3plus-lite0": {**_LITE0, "net2d": "deeplabv3plus", "point_branch": False},
    },
)
