"""FusedWSS fusion: segment selection against the plane mask, fallbacks, temporal filtering, and the
outputs a USV consumes (connected obstacles, water edge).

Layer: building blocks. It imports from its own layer and the ones below (core); never from above
(tests/test_architecture.py's LAYERS)."""

from waterseg.fusion.outputs import (
    Obstacle,
    connected_obstacles,
    ground_point,
    ground_range,
    obstacle_position,
    water_edge,
)
from waterseg.fusion.select import (
    FusionConfig,
    FusionResult,
    FusionStatus,
    TemporalFilter,
    below_horizon,
    compose_labels,
    fuse,
    point_prompt,
    prompt_pixel,
)

__all__ = [
    "FusionConfig",
    "FusionResult",
    "FusionStatus",
    "Obstacle",
    "TemporalFilter",
    "below_horizon",
    "compose_labels",
    "connected_obstacles",
    "fuse",
    "ground_point",
    "ground_range",
    "obstacle_position",
    "point_prompt",
    "prompt_pixel",
    "water_edge",
]
