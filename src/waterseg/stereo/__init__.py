"""The stereo pipeline: RWPS (water plane), NHLE (horizon, attitude) and FusedWSS end to end. No torch.

Layer: algorithms. It imports from its own layer and the ones below (core, building blocks, inputs and
results); never from above (tests/test_architecture.py's LAYERS)."""

from waterseg.stereo.pipeline import (
    DEFAULT_PRESETS,
    PIPELINE_PRESETS,
    StereoPipelineConfig,
    StereoWaterSegmenter,
    create_pipeline_config,
    default_preset,
)
from waterseg.stereo.rwps import (
    RWPS,
    RWPS_PRESETS,
    Mounting,
    MountingEstimator,
    RWPSConfig,
    RWPSResult,
    RWPSStatus,
    create_rwps_config,
    planes_agree,
)

__all__ = [
    "DEFAULT_PRESETS",
    "PIPELINE_PRESETS",
    "RWPS",
    "RWPS_PRESETS",
    "Mounting",
    "MountingEstimator",
    "RWPSConfig",
    "RWPSResult",
    "RWPSStatus",
    "StereoPipelineConfig",
    "StereoWaterSegmenter",
    "create_pipeline_config",
    "create_rwps_config",
    "default_preset",
    "planes_agree",
]
