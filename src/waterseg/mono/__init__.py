"""The single-camera pipeline's algorithm (the learned appearance network on one image stream, its
horizon, obstacles and planner outputs); :mod:`waterseg.pipelines.mono` registers it as ``mono``.

It imports the building blocks below it (appearance, fusion, geometry, navigation, stream) and never the
pipeline specs or the run.

Layer: algorithms. It imports from its own layer and the ones below (core, building blocks, inputs and
results); never from above (tests/test_architecture.py's LAYERS)."""

from waterseg.mono.pipeline import MONO_PRESETS, MonoPipelineConfig, MonoWaterSegmenter

__all__ = ["MONO_PRESETS", "MonoPipelineConfig", "MonoWaterSegmenter"]
