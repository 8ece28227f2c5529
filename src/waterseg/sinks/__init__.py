"""Sinks: the registered writers of a run's outputs (masks, overlays, water probabilities, bird's-eye
views, per-point probabilities, variant masks, the video).

``waterseg.run.run_sequence`` hands every processed frame to each sink of the run; a sink writes its
files and records their paths in the frame's frames.jsonl record. A new output (rerun, a ROS bag, ...) is
one :class:`Sink` subclass with :func:`register_sink`.

Layer: outputs. It imports from its own layer and the ones below (core, building blocks, inputs and results,
algorithms, pipelines and tasks); never from above (tests/test_architecture.py's LAYERS).
"""

import waterseg.sinks.files  # the built-in sinks register themselves
import waterseg.sinks.robotics  # noqa: F401
from waterseg.sinks.base import SINKS, RunContext, Sink, create_sink, register_sink, sink_names

__all__ = ["SINKS", "RunContext", "Sink", "create_sink", "register_sink", "sink_names"]
