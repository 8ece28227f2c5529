"""``waterseg run stereo``: a whole sequence (folder layout or ROS bag) through the stereo pipeline, with
every output a user needs, written atomically, resumable.

Inputs (``layout``, detected when "auto"):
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

import json
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from waterseg._version import __version__
from waterseg.config import dump_yaml, to_dict
from waterseg.errors import ConfigError, DataError, FrameError, WatersegError
from waterseg.io import atomic_write_text, dumps_json
from waterseg.results import FAILED_STATUSES, FrameResult
from waterseg.run_folder import RunFolder, read_frame_log
from waterseg.sinks import SINKS, RunContext, Sink, create_sink
from waterseg.sinks.files import VIDEO_FORMATS, mask_path
from waterseg.sources import Frame, FrameRef, SourceOptions, open_source, source_names
from waterseg.sources.mono import imu_horizon_lookup
from waterseg.sources.stereo import load_stereo_calibration
from waterseg.types import StereoCalibration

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
    "read_mounting",
    "run_lidar",
    "run_mono",
    "run_sequence",
    "run_stereo",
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
    for src in SOURCES[kind].values():
        if src.detect is not None and src.detect(path):
            return src.name
    expected = "; ".join(s.describe for s in SOURCES[kind].values() if s.describe)
    raise DataError(f"cannot tell the input's layout (expected {expected}); pass --layout", path)


def stereo_frames(
    path: str | Path,
    layout: str = "auto",
    calib: str | Path | None = None,
    topics: dict[str, str | None] | None = None,
) -> tuple[str, Iterator[FrameRef]]:
    """(layout, frames) of a stereo input; ``calib`` overrides the calibration found in the layout."""
    cal = load_stereo_calibration(Path(calib)) if calib is not None else None
    source, frames = open_source("stereo", path, layout, SourceOptions(cal, dict(topics or {})))
    return source.name, frames


def lidar_frames(
    path: str | Path,
    layout: str = "auto",
    calib: str | Path | None = None,
    topics: dict[str, str | None] | None = None,
) -> tuple[str, Iterator[FrameRef]]:
    """(layout, frames) of a camera + LiDAR input: KITTI object (and the simulator's kitti layout), a KITTI
    raw drive, or a bag with an image and a PointCloud2 topic (``calib`` then required)."""
    from waterseg.calibration import load_lidar_camera

    cal = load_lidar_camera(Path(calib)) if calib is not None else None
    source, frames = open_source("lidar", path, layout, SourceOptions(cal, dict(topics or {})))
    return source.name, frames


def mono_frames(
    path: str | Path, topic: str | None = None, imu: str | Path | None = None, layout: str = "auto"
) -> tuple[str, Iterator[FrameRef], int | None]:
    """(kind, frames, count) of a single-camera input: an image file, a folder of images (recursive; a
    sub-folder is a sequence), a video file, or a ROS bag (``topic``, or its one image topic). ``imu``: a
    folder of IMU horizon masks by image stem."""
    path = Path(path)
    horizon_of = imu_horizon_lookup(Path(imu) if imu is not None else None)
    options = SourceOptions(topics={"left": topic}, horizon_of=horizon_of)
    source, frames = open_source("mono", path, layout, options)
    return source.name, frames, source.count(path) if source.count is not None else None


def run_stereo(
    input: str | Path,
    out: str | Path,
    config: Any = None,
    *,
    layout: str = "auto",
    calib: str | Path | None = None,
    topics: dict[str, str | None] | None = None,
    variants: bool = False,
    mounting: str | Path | None = None,
    **options: Any,
) -> dict[str, Any]:
    """Run the stereo pipeline over ``input`` and write everything to ``out``; returns the summary.
    ``mounting``: a JSON file with the camera mounting learned before (read at the start when it exists;
    the run's final estimate is written back to it atomically).
    Options: mask_format, method, overlays, bev, video, resume, warmup, max_frames, progress, overwrite,
    sinks; ``variants`` also writes the RWPS-alone and point-prompt masks under ``variants/``."""
    import dataclasses

    from waterseg.stereo.pipeline import StereoPipelineConfig, StereoWaterSegmenter

    cfg: StereoPipelineConfig = config or StereoPipelineConfig()
    if variants and not cfg.variants:
        cfg = dataclasses.replace(cfg, variants=True)
    layout, frames = stereo_frames(input, layout, calib, topics)
    prior = read_mounting(Path(mounting)) if mounting is not None and Path(mounting).is_file() else None

    def make(cal: Any) -> Any:
        if not isinstance(cal, StereoCalibration):
            raise ConfigError("no stereo calibration for this frame (pass --calib FILE)")
        return StereoWaterSegmenter(cal, cfg, mounting=prior)

    def check(cal: Any, data: Frame, id: str) -> None:
        """Before the pipeline (and its rectification maps) is built: the frame fits the calibration."""
        if data.right is None:
            raise DataError(f"frame {id} has no right image")
        if not isinstance(cal, StereoCalibration):
            return  # make() says so
        want = tuple(cal.image_size)
        for side, img in (("left", data.image), ("right", data.right)):
            got = (img.shape[1], img.shape[0])
            if want != got:  # this frame's failure; on the run's first frame, a set-up error
                raise FrameError(
                    f"the calibration is for {want[0]}x{want[1]} images but the {side} image of frame {id} is "
                    f"{got[0]}x{got[1]}; pass the calibration of this camera (--calib)",
                    status="bad_size",
                )

    def step(seg: Any, data: Frame, id: str) -> FrameResult:
        return seg.step(data.image, data.right, data.imu, id)

    summary = run_sequence(
        frames, make, step, out, cfg, layout, Path(input), variants=variants, check=check, **options
    )
    if mounting is not None and summary.get("mounting"):
        atomic_write_text(
            Path(mounting), dumps_json(summary["mounting"] | {"waterseg_version": __version__}, indent=2)
        )
        summary["mounting_file"] = str(mounting)
    return summary


def read_mounting(path: Path) -> Any:
    """The camera mounting a stereo run wrote (``--mounting FILE``), as a :class:`~waterseg.stereo.Mounting`."""
    from waterseg.stereo.rwps import Mounting

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"cannot read the mounting file: {exc}", path) from None
    if isinstance(data, dict):
        data = {k: v for k, v in data.items() if k != "waterseg_version"}
    return Mounting.from_dict(data, str(path))


def run_lidar(
    input: str | Path,
    out: str | Path,
    config: Any = None,
    *,
    layout: str = "auto",
    calib: str | Path | None = None,
    topics: dict[str, str | None] | None = None,
    device: str | None = None,
    **options: Any,
) -> dict[str, Any]:
    """The camera + LiDAR network over ``input``: the same outputs as :func:`run_stereo` (no bird's-eye
    view: there is no water plane). ``config``: a :class:`~waterseg.lidar.LidarPipelineConfig`, or a
    checkpoint path (None: the shipped checkpoint)."""
    import dataclasses

    from waterseg.lidar import LidarCameraWaterSegmenter, LidarPipelineConfig

    cfg = (
        config
        if isinstance(config, LidarPipelineConfig)
        else LidarPipelineConfig(checkpoint=str(config) if config is not None else None)
    )
    if not cfg.uses_onnx:
        import waterseg.models  # noqa: F401 - without torch: a DependencyError naming the nn extra, first
    if device is not None:
        cfg = dataclasses.replace(cfg, device=device)
    layout, frames = lidar_frames(input, layout, calib, topics)

    def make(cal: Any) -> Any:
        if cal is None:
            raise ConfigError("no LiDAR-to-camera calibration for this frame (pass --calib FILE)")
        return LidarCameraWaterSegmenter.from_config(cfg, cal)

    def step(seg: Any, data: Frame, id: str) -> FrameResult:
        if data.points is None:
            raise DataError(f"frame {id} has no LiDAR points")
        return seg.step(data.image, data.points, id)

    options.setdefault("bev", False)
    return run_sequence(frames, make, step, out, cfg, layout, Path(input), **options)


def run_mono(
    input: str | Path,
    out: str | Path,
    config: Any = None,
    *,
    topic: str | None = None,
    imu: str | Path | None = None,
    layout: str = "auto",
    **options: Any,
) -> dict[str, Any]:
    """The learned appearance network over a single-camera input (see :func:`mono_frames`): class-id
    masks at ``out/masks/<path relative to the input>.png`` (a single image: ``out/masks/<stem>.png``; video
    and bag frames: ``out/masks/<6-digit index>.png``), water probabilities under ``water_prob/``, overlays,
    frames.jsonl, a video and summary.json, as the other runs."""
    from waterseg.pipelines.mono import MonoPipelineConfig, MonoWaterSegmenter

    cfg: MonoPipelineConfig = config or MonoPipelineConfig()
    kind, frames, _count = mono_frames(input, topic, imu, layout)
    seg = MonoWaterSegmenter(cfg)  # built before the first frame: a bad checkpoint is a set-up error

    def make(cal: Any) -> Any:
        return seg

    def step(s: Any, data: Frame, id: str) -> FrameResult:
        return s.step(data.image, data.horizon, id)

    options.setdefault("bev", False)
    options.setdefault("water_prob", True)
    options.setdefault("mask_dir", "masks")
    return run_sequence(frames, make, step, out, cfg, kind, Path(input), **options)


def _default_sinks(overlays: bool, bev: bool, water_prob: bool, video: str, variants: bool) -> list[Sink]:
    """The sinks the ``run`` options ask for (masks and points always: points writes only what a frame
    has)."""
    names = ["masks"]
    names += ["overlays"] if overlays else []
    names += ["water_prob"] if water_prob else []
    names += ["bev"] if bev else []
    names += ["points"]
    names += ["variants"] if variants else []
    sinks = [create_sink(n) for n in names]
    sinks.append(create_sink("video", format=video))
    return sinks


def run_sequence(
    frames: Iterable[FrameRef],
    make: Callable[[Any], Any],
    step: Callable[[Any, Frame, str], FrameResult],
    out: str | Path,
    cfg: Any,
    layout: str,
    input: Path,
    *,
    mask_format: str = "ids",
    method: str = "waterseg",
    overlays: bool = True,
    bev: bool = True,
    video: str = "mp4",
    resume: bool = False,
    warmup: int = 10,
    max_frames: int | None = None,
    progress: Callable[[FrameRef, FrameResult], None] | None = None,
    mask_dir: str = "",
    water_prob: bool = False,
    overwrite: bool = False,
    variants: bool = False,
    sinks: Sequence[Sink] | None = None,
    check: Callable[[Any, Frame, str], None] | None = None,
) -> dict[str, Any]:
    """The loop every ``waterseg run`` shares: frames -> ``step(make(calibration), frame, id)`` -> sinks.

    ``make`` builds a pipeline for a calibration (again when the calibration changes); a pipeline with
    ``reset()`` is reset at each new sequence. The sinks are those the options ask for
    (:func:`_default_sinks`) followed by ``sinks``. Every processed frame gets one flushed frames.jsonl
    line; a frame that cannot be read is logged ``unreadable``, one that ``check(calibration, frame, id)``
    refuses with a :class:`~waterseg.errors.FrameError` gets that error's status (``bad_size``), one whose
    step raises ``failed``, and the run goes on; a set-up error (``ConfigError``, or a ``FrameError`` on
    the run's first frame) ends it. ``resume`` keeps the logged frames whose mask
    is whole and warms the pipeline up on the ``warmup`` frames before the first new one."""
    if video not in VIDEO_FORMATS:
        raise ConfigError(f"unknown video format {video!r} ({', '.join(VIDEO_FORMATS)})")
    out = Path(out)
    all_sinks = _default_sinks(overlays, bev, water_prob, video, variants) + list(sinks or [])
    frame_keys = tuple(k for sink in SINKS.values() for k in sink.keys)
    folder = RunFolder.open(
        out, command=layout, input=input, resume=resume, overwrite=overwrite, frame_keys=frame_keys
    )
    ctx = RunContext(out, mask_format, method, mask_dir, input, layout, overwrite, folder)
    try:
        for sink in all_sinks:
            sink.start(ctx)
    except BaseException:
        folder.release()
        raise
    log_path = folder.claim("frames.jsonl")
    previous = read_frame_log(log_path) if resume else []

    def finished(r: dict[str, Any]) -> bool:
        """A kept frame: processed (a frame that failed is tried again) with a whole mask."""
        if r.get("status") in FAILED_STATUSES:
            return False
        if r.get("mask"):
            return _whole_image(out / str(r["mask"]))
        stem = str(r.get("stem", r.get("id", "")))
        return _whole_image(mask_path(ctx, str(r.get("sequence", "")), stem))

    done = {r["id"]: r for r in previous if "id" in r and finished(r)}
    kept = [r for r in previous if r.get("id") in done]
    try:
        atomic_write_text(log_path, "".join(dumps_json(r) + "\n" for r in kept))
        atomic_write_text(folder.claim("config.yaml"), dump_yaml(cfg))
    except OSError as exc:
        raise _write_error(exc, out) from None
    seg: Any = None
    seg_calib: Any = None
    sequence: str | None = None
    history: list[FrameRef] = []
    records: list[dict[str, Any]] = list(kept)
    succeeded = sum(1 for r in kept if r.get("status") not in FAILED_STATUSES)
    t_start = time.perf_counter()
    processed = 0
    try:
        with log_path.open("a", encoding="utf-8") as log:

            def append(rec: dict[str, Any]) -> None:
                log.write(dumps_json(rec) + "\n")
                log.flush()
                records.append(rec)

            for n, ref in enumerate(frames):
                if max_frames is not None and n >= max_frames:
                    break
                if ref.sequence != sequence:
                    sequence = ref.sequence
                    history = []
                    if seg is not None and hasattr(seg, "reset"):
                        seg.reset()
                if ref.id in done:
                    history.append(ref)
                    continue
                try:
                    frame = _camera_frame(ref.load())
                except (DataError, OSError, ValueError) as exc:
                    append(_unreadable(ref, exc))
                    history.append(ref)
                    continue
                t0 = time.perf_counter()
                result: FrameResult | None = None
                try:
                    if check is not None:  # the frame against its calibration, before any pipeline is built
                        check(frame.calibration, frame, ref.id)
                except FrameError as exc:
                    if not succeeded:  # the run's first frame decides a set-up error: all would fail alike
                        raise ConfigError(str(exc)) from None
                    result = FrameResult.failed(
                        frame.image.shape[:2], exc.status, str(exc), ref.index, ref.id
                    )
                except (DataError, ValueError) as exc:  # e.g. a stereo frame without its right image
                    result = FrameResult.failed(
                        frame.image.shape[:2], "unreadable", str(exc), ref.index, ref.id
                    )
                if result is None:
                    if seg is None or frame.calibration != seg_calib:
                        # building the pipeline is set-up: a missing or unsafe weights file, a missing
                        # calibration end the run here with their error instead of failing every frame alike
                        seg = make(frame.calibration)
                        seg_calib = frame.calibration
                        if resume and history:  # rebuild the temporal state from the frames before this one
                            _warm_up(seg, step, history[-warmup:] if warmup > 0 else [])
                        t0 = time.perf_counter()
                    result = _step(step, seg, frame, ref)
                result.timings["total"] = time.perf_counter() - t0
                result.index = ref.index
                rec = result.log_record() | {"sequence": ref.sequence, "stem": ref.stem}
                for sink in all_sinks:
                    try:
                        sink.write(ctx, ref, frame, result, rec)
                    except (OSError, WatersegError):
                        raise
                    except Exception as exc:  # one output of one frame: noted, the run goes on
                        if sink.name == "masks":
                            raise
                        rec.setdefault("output_errors", {})[sink.name] = f"{type(exc).__name__}: {exc}"
                append(rec)
                history.append(ref)
                processed += 1
                succeeded += result.status not in FAILED_STATUSES
                if progress is not None:
                    progress(ref, result)
    except BaseException as exc:  # an interrupt or a set-up error: the sinks keep what they have, whole
        for sink in all_sinks:
            sink.abort(ctx)
        if isinstance(exc, WatersegError) and not records:  # a set-up error before the first frame
            folder.release()  # leaves no run behind
        if isinstance(exc, OSError):
            raise _write_error(exc, out) from None
        raise
    wall = time.perf_counter() - t_start
    summary = _summary(records, cfg, layout, input, out, wall, processed)
    try:
        for sink in all_sinks:
            sink.finish(ctx, records, summary)
        atomic_write_text(folder.claim("summary.json"), dumps_json(summary, indent=2))
    except OSError as exc:
        raise _write_error(exc, out) from None
    return summary


def _step(
    step: Callable[[Any, Frame, str], FrameResult], seg: Any, frame: Frame, ref: FrameRef
) -> FrameResult:
    """One frame through the pipeline; a frame's own error becomes its failed result (a set-up error, a
    ``ConfigError``, ends the run)."""
    try:
        return step(seg, frame, ref.id)
    except ConfigError:
        raise  # a set-up error (a weights file, a config that does not fit): end the run
    except FrameError as exc:
        return FrameResult.failed(frame.image.shape[:2], exc.status, str(exc), ref.index, ref.id)
    except (WatersegError, ValueError) as exc:
        return FrameResult.failed(
            frame.image.shape[:2], "failed", f"{type(exc).__name__}: {exc}", ref.index, ref.id
        )


def _write_error(exc: OSError, out: Path) -> DataError:
    """A file the run could not write (a full disk, a lost mount): one line, exit 3; the frames already
    logged are kept, so the run continues with ``--resume`` once the cause is fixed."""
    what = exc.strerror or str(exc)
    where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
    return DataError(f"cannot write the run's outputs: {what}{where}; fix it and continue with --resume", out)


def _unreadable(ref: FrameRef, exc: BaseException) -> dict[str, Any]:
    return {
        "id": ref.id,
        "index": ref.index,
        "sequence": ref.sequence,
        "stem": ref.stem,
        "status": "unreadable",
        "error": str(exc),
    }


def _camera_frame(frame: Frame) -> Frame:
    """The frame with its camera images as (H, W, 3) uint8 RGB (:func:`waterseg.io.as_rgb8`: grey, 16-bit
    and RGBA frames are converted); a DataError (the frame unreadable) for anything that is no image."""
    from waterseg.io import as_rgb8

    frame.image = as_rgb8(frame.image)
    if frame.right is not None:
        frame.right = as_rgb8(frame.right)
    return frame


def _warm_up(seg: Any, step: Callable[[Any, Frame, str], FrameResult], refs: Sequence[FrameRef]) -> None:
    for old in refs:
        try:
            step(seg, _camera_frame(old.load()), old.id)
        except (WatersegError, ValueError, OSError):
            continue


def _whole_image(path: Path) -> bool:
    """The file is there, not empty, and decodes (a truncated PNG does not)."""
    if not path.is_file() or path.stat().st_size == 0:
        return False
    import cv2

    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED) is not None


def _summary(
    records: list[dict[str, Any]], cfg: Any, layout: str, input: Path, out: Path, wall: float, processed: int
) -> dict[str, Any]:
    statuses = Counter(str(r.get("status")) for r in records)
    stage_ms: dict[str, list[float]] = defaultdict(list)
    for r in records:
        for k, v in r.get("timings_ms", {}).items():
            stage_ms[k].append(float(v))
    mean_ms = {k: float(np.mean(v)) for k, v in stage_ms.items()}
    total = mean_ms.get("total")
    mounting = next((r["mounting"] for r in reversed(records) if r.get("mounting")), None)
    out_summary = {
        "waterseg_version": __version__,
        "input": str(input),
        "layout": layout,
        "output": str(out),
        "frames": len(records),
        "frames_processed_this_run": processed,
        "statuses": dict(sorted(statuses.items())),
        "failed_frames": [r["id"] for r in records if r.get("status") in FAILED_STATUSES],
        "frames_succeeded": sum(1 for r in records if r.get("status") not in FAILED_STATUSES),
        "mean_stage_ms": mean_ms,
        "frames_per_second": (1000.0 / total) if total else None,
        "wall_s_this_run": wall,
        "config": to_dict(cfg),
    }
    if mounting is not None:  # the camera mounting as learned by the end of the run (stereo)
        out_summary["mounting"] = mounting
    return out_summary
