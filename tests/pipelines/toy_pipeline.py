"""A fourth pipeline in one file, as a user would add one (say for a thermal camera): its config, its
presets, the pipeline, and its spec. ``register_pipeline(SPEC)`` is the one line that plugs it in."""

from __future__ import annotations

from concurrent.futures import Future
from dataclasses import dataclass

import numpy as np

from waterseg.classes import Label
from waterseg.errors import ConfigError
from waterseg.pipelines import ConfigFlag, PipelineSpec
from waterseg.results import FrameResult
from waterseg.stream.ahead import frame_of
from waterseg.stream.health import camera_health
from waterseg.types import Frame


@dataclass(frozen=True)
class ToyConfig:
    """horizon: the share of the image height above the water; dark: the grey level under which a pixel
    below the horizon is water (a thermal camera sees cold water dark)."""

    horizon: float = 0.4
    dark: float = 128.0

    def __post_init__(self) -> None:
        if not 0.0 < self.horizon < 1.0:
            raise ConfigError(f"horizon must lie in (0, 1), got {self.horizon}")


TOY_PRESETS = {"default": ToyConfig(), "low-horizon": ToyConfig(horizon=0.6)}


class ToyPipeline:
    def __init__(self, config: ToyConfig) -> None:
        self.config = config
        self.frames = 0
        self.closed = 0
        self.ahead: list[Frame | Future[Frame]] = []

    def reset(self) -> None:
        self.frames = 0

    # Prefetching: the run loop hands it each frame (or the future of one being read) before its step
    @property
    def lookahead(self) -> int:
        return 1

    def prefetch(self, frame: Frame | Future[Frame]) -> None:
        self.ahead.append(frame)

    def close(self) -> None:
        self.closed += 1

    def step(self, frame: Frame) -> FrameResult:
        img = np.asarray(frame.image)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
        h, w = img.shape[:2]
        why = camera_health(img)
        if why is not None:
            return FrameResult.camera_degraded((h, w), why, self.frames, frame.id)
        grey = img.mean(axis=2)
        top = round(self.config.horizon * h)
        labels = np.full((h, w), Label.SKY, np.uint8)
        below = np.zeros((h, w), bool)
        below[top:] = True
        labels[below] = np.where(grey[below] < self.config.dark, Label.WATER, Label.OBSTACLE)
        prob = (labels == Label.WATER).astype(np.float32)
        self.frames += 1
        seen = any(getattr(frame_of(a, wait=True), "id", None) == frame.id for a in self.ahead)
        self.ahead = [a for a in self.ahead if getattr(frame_of(a, wait=True), "id", None) != frame.id]
        stages = {"toy": f"frame {self.frames}", "prefetched": "yes" if seen else "no"}
        return FrameResult(labels, prob, stages=stages, id=frame.id)


def build(config: object, calibration: object) -> ToyPipeline:
    assert isinstance(config, ToyConfig)
    return ToyPipeline(config)


SPEC = PipelineSpec(
    name="toy",
    summary="A toy single-camera pipeline (dark pixels below a fixed horizon are water)",
    config=ToyConfig,
    presets=TOY_PRESETS,
    build=build,
    source="mono",
    inputs=("image",),
    flags=(ConfigFlag("--dark", "dark", "Grey level under which a pixel is water", kind="float"),),
    run_defaults={"bev": False},
    summarize=lambda records: {"toy_frames": len(records)},
)
