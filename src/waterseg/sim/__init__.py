"""Synthetic maritime scenes with exact ground truth: stereo pair, LiDAR scan, labels, depth,
water plane, horizon, attitude, water edge and obstacle boxes, in several condition presets.

>>> from waterseg.sim import create_config, generate
>>> for frame in generate(create_config("harbour-day", frames=3, seed=1)):
...     frame.left.shape
(480, 640, 3)
(480, 640, 3)
(480, 640, 3)

Layer: building blocks. It imports from its own layer and the ones below (core); never from above
(tests/test_architecture.py's LAYERS).
"""

from waterseg.sim.config import (
    PRESETS,
    CameraConfig,
    ConditionConfig,
    LidarConfig,
    MotionConfig,
    SceneConfig,
    SimConfig,
    create_config,
)
from waterseg.sim.generator import InstanceInfo, ObstacleBox, SimFrame, Simulator, generate
from waterseg.sim.layouts import LAYOUTS, write_frame, write_sequence

__all__ = [
    "LAYOUTS",
    "PRESETS",
    "CameraConfig",
    "ConditionConfig",
    "InstanceInfo",
    "LidarConfig",
    "MotionConfig",
    "ObstacleBox",
    "SceneConfig",
    "SimConfig",
    "SimFrame",
    "Simulator",
    "create_config",
    "generate",
    "write_frame",
    "write_sequence",
]
