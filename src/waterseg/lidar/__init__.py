"""The camera + LiDAR pipeline (CM): a trained network over an image and its LiDAR scan (needs ``nn``)."""

from waterseg.lidar.pipeline import (
    LIDAR_PRESETS,
    SHIPPED_CHECKPOINT,
    LidarCameraWaterSegmenter,
    LidarPipelineConfig,
)

__all__ = ["LIDAR_PRESETS", "SHIPPED_CHECKPOINT", "LidarCameraWaterSegmenter", "LidarPipelineConfig"]
