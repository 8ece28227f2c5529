"""A run: a sequence through a registered pipeline, every output written atomically into one folder,
resumable.

- :mod:`~waterseg.run.runner`: :func:`run` (a pipeline by name, its :class:`~waterseg.run_config.RunOptions`
  and config) and the sequence readers (``stereo_frames``, ``lidar_frames``, ``mono_frames``);
- :mod:`~waterseg.run.loop`: :func:`run_sequence`, the loop itself (frames in, sinks out, the summary);
- :mod:`~waterseg.run.folder`: the run's claim on its folder, ``frames.jsonl`` and the manifest;
- :mod:`~waterseg.run.state`: what ``--resume`` reads back (the pipeline's state, the frames done);
- :mod:`~waterseg.run.paths`: the one rule of every write (inside ``--out``, through no link).

It imports the pipelines, sources and sinks below it; the CLI, the fleet, the demo and ``eval`` import it.
The run's settings (:class:`~waterseg.run_config.RunOptions`, ``config.yaml``) stay below the pipelines,
whose specs name their run defaults, and so does :class:`~waterseg.results.FrameResult`, which every
pipeline makes and every sink writes. The names below load on first use: reading a run's folder needs no
pipeline.

Layer: the run. It imports from its own layer and the ones below (core, building blocks, inputs and results,
algorithms, pipelines and tasks, outputs); never from above (tests/test_architecture.py's LAYERS)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the names as mypy sees them; at run time they load on first use (below)
    from waterseg.run.runner import (
        LAYOUTS,
        LIDAR_LAYOUTS,
        MONO_LAYOUTS,
        Frame,
        FrameData,
        FrameRef,
        detect_layout,
        lidar_frames,
        mono_frames,
        read_frame_log,
        run,
        run_options,
        run_sequence,
        stereo_frames,
    )

__all__ = [
    "LAYOUTS",
    "LIDAR_LAYOUTS",
    "MONO_LAYOUTS",
    "Frame",
    "FrameData",
    "FrameRef",
    "detect_layout",
    "lidar_frames",
    "mono_frames",
    "read_frame_log",
    "run",
    "run_options",
    "run_sequence",
    "stereo_frames",
]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from waterseg.run import runner

        return getattr(runner, name)
    raise AttributeError(f"module 'waterseg.run' has no attribute {name!r}")
