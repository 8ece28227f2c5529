"""The camera + LiDAR pipeline (CM): a trained network over an image and its LiDAR scan (needs ``nn``)."""

from waterseg.lidar.pipeline import LidarCameraWaterSegmenter

__all__ = ["LidarCameraWaterSegmenter"]
