"""The camera + LiDAR pipeline (CM): a trained network over an image and its LiDAR scan (needs ``nn``).

Layer: algorithms. It imports from its own layer and the ones below (core, building blocks, inputs and
results); never from above (tests/test_architecture.py's LAYERS)."""

from waterseg.lidar.pipeline import (
    LIDAR_PRESETS,
    SHIPPED_CHECKPOINT,
    LidarCameraWaterSegmenter,
    LidarPipelineConfig,
)

__all__ = ["LIDAR_PRESETS", "SHIPPED_CHECKPOINT", "LidarCameraWaterSegmenter", "LidarPipelineConfig"]
