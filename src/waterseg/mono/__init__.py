"""The single-camera pipeline's algorithm (the learned appearance network on one image stream, its
horizon, obstacles and planner outputs); :mod:`waterseg.pipelines.mono` registers it as ``mono``.

It imports the building blocks below it (appearance, fusion, geometry, navigation, stream) and never the
pipeline specs or the run."""

from waterseg.mono.pipeline import MONO_PRESETS, MonoPipelineConfig, MonoWaterSegmenter

__all__ = ["MONO_PRESETS", "MonoPipelineConfig", "MonoWaterSegmenter"]
