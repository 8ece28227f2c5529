"""Training and evaluation of the camera + LiDAR networks and the appearance network (needs the ``nn``
extra).

Layer: pipelines and tasks. It imports from its own layer and the ones below (core, building blocks, inputs
and results, algorithms); never from above (tests/test_architecture.py's LAYERS)."""

from waterseg.errors import DependencyError

try:
    import torch  # noqa: F401
except ImportError:  # pragma: no cover - exercised without the extra
    raise DependencyError("torch", "nn", "Training") from None

from waterseg.train.data import (
    DEGRADATIONS,
    AugmentConfig,
    CMFrames,
    degrade_image,
    prepare_frame,
    scaled_calibration,
)
from waterseg.train.loop import (
    TRAIN_PRESETS,
    TrainConfig,
    class_weights,
    cm_loss,
    create_train_config,
    evaluate_model,
    load_checkpoint,
    load_model,
    model_counts,
    save_model,
    train,
)

__all__ = [
    "DEGRADATIONS",
    "TRAIN_PRESETS",
    "AugmentConfig",
    "CMFrames",
    "TrainConfig",
    "class_weights",
    "cm_loss",
    "create_train_config",
    "degrade_image",
    "evaluate_model",
    "load_checkpoint",
    "load_model",
    "model_counts",
    "prepare_frame",
    "save_model",
    "scaled_calibration",
    "train",
]
