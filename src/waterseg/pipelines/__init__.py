"""Pipelines: each is built from its config, has ``reset()`` and ``step(...) -> FrameResult``, and knows
nothing of files (sources and sinks live in :mod:`waterseg.runner`).

- stereo (FusedWSS): :class:`waterseg.stereo.StereoWaterSegmenter`;
- camera + LiDAR (CM): :class:`waterseg.lidar.LidarCameraWaterSegmenter` (``nn`` extra);
- single camera: :class:`waterseg.pipelines.mono.MonoWaterSegmenter` (``nn`` extra).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from waterseg.results import FrameResult

__all__ = ["Pipeline"]


@runtime_checkable
class Pipeline(Protocol):
    """What every pipeline offers: the config it was built from, ``reset()`` and a per-frame ``step``."""

    config: Any

    def reset(self) -> None: ...

    def step(self, *args: Any, **kwargs: Any) -> FrameResult: ...
