"""A thermal-camera pipeline in one file, as a team with a long-wave infrared camera would add one: a new
sensor role (its topic, flag and message kind: one row), its config and presets, the pipeline and its spec.
Registering the role and the spec are the only lines that plug it in (tests/pipelines/test_thermal.py).

The method is deliberately plain: water radiates little and evenly, so the horizon is the row where the
image's row means change most, and below it a pixel clearly warmer than the water's median is an obstacle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from waterseg.classes import Label
from waterseg.errors import ConfigError
from waterseg.pipelines import ConfigFlag, PipelineSpec
from waterseg.results import FrameResult
from waterseg.roles import Role
from waterseg.types import Frame, HorizonLine

#: the new sensor: a thermal camera's image (mono16 or mono8 on its topic), keyed like any camera
THERMAL = Role(
    "thermal", "image", "image", "/thermal/image_raw", ("--thermal-topic",), "the thermal camera image"
)


@dataclass(frozen=True)
class ThermalConfig:
    """warm: how many grey levels above the water's median a pixel below the horizon is an obstacle;
    search: the share of the image height, from the top, searched for the horizon."""

    warm: float = 40.0
    search: float = 0.8

    def __post_init__(self) -> None:
        if not 0.0 < self.search <= 1.0 or not self.warm > 0:
            raise ConfigError(
                f"search must lie in (0, 1] and warm be positive, got {self.search}, {self.warm}"
            )


THERMAL_PRESETS = {"default": ThermalConfig(), "sensitive": ThermalConfig(warm=20.0)}


class ThermalPipeline:
    def __init__(self, config: ThermalConfig) -> None:
        self.config = config

    def reset(self) -> None:
        pass

    def close(self) -> None:
        pass

    def step(self, frame: Frame) -> FrameResult:
        img = np.asarray(frame.image)
        if img.ndim != 3 or img.dtype != np.uint8:
            raise ValueError(f"image must be (H, W, 3) uint8, got {img.shape} {img.dtype}")
        h, w = img.shape[:2]
        grey = img.mean(axis=2)
        rows = grey.mean(axis=1)
        last = max(2, round(self.config.search * h))
        row = int(np.argmax(np.abs(np.diff(rows[:last])))) + 1
        labels = np.full((h, w), Label.SKY, np.uint8)
        water = grey[row:]
        labels[row:] = np.where(water > np.median(water) + self.config.warm, Label.OBSTACLE, Label.WATER)
        prob = (labels == Label.WATER).astype(np.float32)
        horizon = HorizonLine(0.0, 1.0, -float(row))  # the row v = row
        return FrameResult(
            labels, prob, horizon=horizon, stages={"thermal_horizon_row": str(row)}, id=frame.id
        )


def build(config: object, calibration: object) -> ThermalPipeline:
    if not isinstance(config, ThermalConfig):
        raise ConfigError(f"the thermal pipeline takes a ThermalConfig, not {type(config).__name__}")
    return ThermalPipeline(config)


SPEC = PipelineSpec(
    name="thermal",
    summary="Water, sky and warm obstacles from a thermal camera",
    config=ThermalConfig,
    presets=THERMAL_PRESETS,
    build=build,
    source="mono",  # frames as a single camera's: an image, a folder, a video or a bag topic
    inputs=("thermal",),
    flags=(
        ConfigFlag(
            "--warm", "warm", "Grey levels above the water's median that are an obstacle", kind="float"
        ),
    ),
    run_defaults={"bev": False},
    input_help="Thermal images: a file, a folder, a video or a ROS bag.",
)
