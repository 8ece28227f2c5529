"""torch models of the camera + LiDAR method (needs the ``nn`` extra). Only models/, train/ and the LiDAR
pipeline import torch.

>>> from waterseg.models import create_model
>>> model = create_model("cm-unet")                      # doctest: +SKIP
>>> out = model({"image": ..., "points": ..., "pixels": ..., "valid": ...})   # doctest: +SKIP

Layer: building blocks. It imports from its own layer and the ones below (core); never from above
(tests/test_architecture.py's LAYERS).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from waterseg._cm_archs import CM_ARCHITECTURES
from waterseg.errors import ConfigError, DependencyError
from waterseg.registry import Registry

try:
    import torch  # noqa: F401
except ImportError:  # pragma: no cover - exercised without the extra
    raise DependencyError("torch", "nn", "The camera + LiDAR networks") from None

from waterseg.models.cm import CMModelConfig, CMNet
from waterseg.models.fusion import CBAM, IMAGE_FUSIONS, PREDICTION_FUSIONS, CENFusion
from waterseg.models.nets2d import NETS_2D, create_net2d
from waterseg.models.pointnet2 import PointNet2Seg, farthest_point_sample, knn_group

__all__ = [
    "CBAM",
    "IMAGE_FUSIONS",
    "MODELS",
    "NETS_2D",
    "PREDICTION_FUSIONS",
    "CENFusion",
    "CMModelConfig",
    "CMNet",
    "PointNet2Seg",
    "create_model",
    "create_net2d",
    "farthest_point_sample",
    "knn_group",
]

#: architecture name -> model config fields (CM networks and their image-only twins)
MODELS: Registry[dict[str, Any]] = CM_ARCHITECTURES


def create_model(arch: str, config: CMModelConfig | None = None, **overrides: Any) -> CMNet:
    """Build ``arch`` (see :data:`MODELS`) from ``config`` (defaults) with keyword overrides."""
    fields = MODELS.lookup(arch)
    try:
        cfg = dataclasses.replace(config or CMModelConfig(), **{**fields, **overrides})
    except TypeError as exc:
        raise ConfigError(f"model config: {exc}") from None
    return CMNet(cfg)
