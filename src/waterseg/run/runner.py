"""``waterseg run <pipeline>``: a whole sequence through a registered pipeline
(:data:`waterseg.pipelines.PIPELINES`), with every output a user needs, written atomically, resumable:
:func:`run` (the loop itself: :mod:`waterseg.run.loop`), with the run's settings as
:class:`~waterseg.run_config.RunOptions` (:func:`run_options`: a pipeline's defaults, then keywords).

Inputs of the stereo pipeline (``layout``, detected when "auto"; each pipeline's are its source kind's,
:mod:`waterseg.sources`):
- ``modd2``: video_data/<seq>/frames/NNNNNNNN{L,R}.jpg + calibration.yaml per sequence (MODD2, MODS-style);
- ``sim``: the simulator's own layout (left/, right/, meta/, calibration/stereo.yaml);
- ``stereo-folder``: left/ and right/ folders of images paired by sorted order (+ ``--calib`` or a
  calibration.yaml / calib.yaml / calib.txt beside them);
- ``bag``: a ROS 1 bag, ROS 2 folder or MCAP file (topics given or guessed from "left" / "right").

Outputs in ``out``:
- masks: ``<seq>/<frame>.png`` class ids 0 obstacle / 1 water / 2 sky (``mask_format="ids"``, what
  ``waterseg eval --predictions out`` reads), or MODS colours ``<method>/<seq>/<frame>.png``, or LaRS
  palette ``<frame>.png``;
- ``frames.jsonl``: one JSON line per frame (id, status, stages, plane, horizon, attitude, obstacles,
  stage timings), appended and flushed per frame;
- ``overlays/<seq>/<frame>.jpg``, ``bev/<seq>/<frame>.png``, ``video.mp4`` (or .gif);
- ``variants/{rwps,point}/<seq>/<frame>.png``: the RWPS-alone and point-prompt masks (``variants=True``);
- ``config.yaml`` and ``summary.json`` (statuses, mean stage timings, frames per second, version).

A frame that cannot be read or processed is logged with status "unreadable" / "failed" and an error,
and the run goes on. ``resume=True`` keeps the frames already logged (and whose mask exists) and
continues after them; the tracker is warmed up on the ``warmup`` frames before the first new one.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from waterseg.errors import ConfigError, DataError
from waterseg.pipelines import PipelineSpec, get_pipeline
from waterseg.results import FrameResult
from waterseg.run.folder import read_frame_log
from waterseg.run.loop import run_sequence
from waterseg.run_config import RunOptions
from waterseg.sinks import Sink
from waterseg.sources import Frame, FrameRef, SourceOptions, open_source, source_names
from waterseg.sources.mono import imu_horizon_lookup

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

#: the --layout choices of each pipeline, from the source registry (waterseg.sources)
LAYOUTS = source_names("stereo")
LIDAR_LAYOUTS = source_names("lidar")
MONO_LAYOUTS = source_names("mono")
FrameData = Frame  # the name before the sources package


def detect_layout(path: Path, kind: str = "stereo") -> str:
    """The name of the registered ``kind`` source that ``path`` looks like (DataError when none)."""
    from waterseg.sources import SOURCES

    path = Path(path)
    if not path.exists():
        raise DataError("input not found", path)
    for src in SOURCES.get(kind, {}).values():
        if src.detect is not None and src.detect(path):
            return src.name
    expected = "; ".join(s.describe for s in SOURCES.get(kind, {}).values() if s.describe)
    raise DataError(f"cannot tell the input's layout (expected {expected}); pass --layout", path)


def stereo_frames(
    path: str | Path,
    layout: str = "auto",
    calib: str | Path | None = None,
    topics: dict[str, str | None] | None = None,
) -> tuple[str, Iterator[FrameRef]]:
    """(layout, frames) of a stereo input; ``calib`` overrides the calibration found in the layout."""
    return _frames("stereo", path, layout, calib, topics)


def lidar_frames(
    path: str | Path,
    layout: str = "auto",
    calib: str | Path | None = None,
    topics: dict[str, str | None] | None = None,
) -> tuple[str, Iterator[FrameRef]]:
    """(layout, frames) of a camera + LiDAR input: KITTI object (and the simulator's kitti layout), a KITTI
    raw drive, or a bag with an image and a PointCloud2 topic (``calib`` then required)."""
    return _frames("lidar", path, layout, calib, topics)


def _frames(
    kind: str,
    path: str | Path,
    layout: str,
    calib: str | Path | None,
    topics: dict[str, str | None] | None,
) -> tuple[str, Iterator[FrameRef]]:
    spec = get_pipeline(kind)
    load = spec.load_calibration
    cal = load(Path(calib)) if calib is not None and load is not None else None
    options = SourceOptions(cal, spec.topics_of(topics or {}), camera=spec.master)
    source, frames = open_source(spec.source, path, layout, options)
    return source.name, frames


def mono_frames(
    path: str | Path, topic: str | None = None, imu: str | Path | None = None, layout: str = "auto"
) -> tuple[str, Iterator[FrameRef], int | None]:
    """(kind, frames, count) of a single-camera input: an image file, a folder of images (recursive; a
    sub-folder is a sequence), a video file, or a ROS bag (``topic``, or its one image topic). ``imu``: a
    folder of IMU horizon masks by image stem."""
    path = Path(path)
    horizon_of = imu_horizon_lookup(Path(imu) if imu is not None else None)
    options = SourceOptions(topics={"image": topic}, horizon_of=horizon_of)
    source, frames = open_source("mono", path, layout, options)
    return source.name, frames, source.count(path) if source.count is not None else None


def run_options(pipeline: str | PipelineSpec, **options: Any) -> RunOptions:
    """:class:`RunOptions` for ``pipeline``: its defaults (no bird's-eye view without a water plane, ...),
    then ``options``."""
    spec = get_pipeline(pipeline) if isinstance(pipeline, str) else pipeline
    merged: dict[str, Any] = dict(spec.run_defaults) | options
    return RunOptions(**merged)


def run(
    pipeline: str | PipelineSpec,
    options: RunOptions,
    out: str | Path,
    config: Any = None,
    *,
    resume: bool | None = None,
    overwrite: bool | None = None,
    progress: Callable[[FrameRef, FrameResult], None] | None = None,
    sinks: Sequence[Sink] = (),
    lock_wait: float | None = None,
) -> dict[str, Any]:
    """Run a registered pipeline (:data:`waterseg.pipelines.PIPELINES`) over ``options.input`` and write
    everything to ``out``; returns the summary. ``config``: the pipeline's config (None: its default
    preset). ``sinks``: outputs beside the ones ``options`` asks for. ``resume``, ``overwrite`` and
    ``lock_wait``, when given, set those :class:`RunOptions` fields (the per-invocation ones). The run's ``config.yaml`` holds the
    pipeline, ``options`` and ``config``: ``waterseg run --config OUT/config.yaml`` repeats it."""
    spec = get_pipeline(pipeline) if isinstance(pipeline, str) else pipeline
    options = options.with_(resume=resume, overwrite=overwrite, lock_wait=lock_wait)
    cfg = config if config is not None else spec.resolve_config()
    if not isinstance(cfg, spec.config):
        raise ConfigError(
            f"the {spec.name} pipeline takes a {spec.config.__name__}, not a {type(cfg).__name__}"
        )
    if spec.adapt is not None:
        cfg = spec.adapt(cfg, options)
    if not options.input:
        raise ConfigError("no input (RunOptions.input, --input)")
    calibration = None
    if options.calib is not None:
        if spec.load_calibration is None:
            raise ConfigError(f"the {spec.name} pipeline takes no calibration file (--calib)")
        calibration = spec.load_calibration(Path(options.calib))
    horizon_of = imu_horizon_lookup(Path(options.imu)) if options.imu is not None else None
    source_options = SourceOptions(calibration, spec.topics_of(options.topics), horizon_of, spec.master)
    if spec.prepare is not None:
        spec.prepare(cfg)
    source, frames = open_source(spec.source, Path(options.input), options.layout, source_options)
    built = None
    if not spec.calibration_required:  # one pipeline for the run, built before the first frame: a bad
        built = spec.build(cfg, None)  # weights file is a set-up error before anything is written

    def make(cal: Any) -> Any:
        return built if built is not None else spec.build(cfg, cal)

    return run_sequence(
        frames,
        make,
        out,
        cfg,
        source.name,
        Path(options.input),
        options,
        pipeline=spec.name,
        check=spec.check,
        progress=progress,
        sinks=sinks,
    )
