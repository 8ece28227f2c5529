"""The loop every run shares (:func:`run_sequence`): frames from a source -> a pipeline's ``step`` -> the
sinks, with the run folder's bookkeeping (manifest, ``frames.jsonl``, ``config.yaml``, ``summary.json``),
resume and the per-frame error policy. :func:`waterseg.run.run` builds its arguments from a
registered pipeline.
"""

from __future__ import annotations

import contextlib
import contextvars
import time
from collections import Counter, defaultdict, deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from waterseg._version import __version__
from waterseg.config import to_dict
from waterseg.errors import ConfigError, DataError, FrameError, WatersegError, WriteError, os_error
from waterseg.io import atomic_write_text, dumps_json, record_writes
from waterseg.pipelines import PIPELINES, Checkpointable, Pipeline, Prefetching, Selective
from waterseg.results import FAILED_STATUSES, FrameResult
from waterseg.run.folder import RunFolder, check_records, read_frame_log
from waterseg.run.state import load_frame, restore_state, save_state
from waterseg.run_config import RunOptions, run_file_text
from waterseg.sinks import SINKS, RunContext, Sink, create_sink
from waterseg.sinks.files import mask_path
from waterseg.sources import Frame, FrameRef

__all__ = ["READ_AHEAD", "run_sequence"]

#: how many frames after the one being stepped are read ahead (a pipeline's ``lookahead`` of them get its
#: ``prefetch``: the mono network runs two frames at once)
READ_AHEAD = 2


def run_sequence(
    frames: Iterable[FrameRef],
    make: Callable[[Any], Pipeline],
    out: str | Path,
    cfg: Any,
    layout: str,
    input: Path,
    options: RunOptions | None = None,
    *,
    pipeline: str = "",
    check: Callable[[Any, Frame], None] | None = None,
    progress: Callable[[FrameRef, FrameResult], None] | None = None,
    sinks: Sequence[Sink] = (),
) -> dict[str, Any]:
    """Frames -> ``make(calibration).step(frame)`` -> sinks; returns the summary.

    ``make`` builds the pipeline for a calibration (again when the calibration changes; the one before is
    closed); the pipeline is reset at each new sequence and closed at the end. The sinks are those
    ``options`` asks for (:func:`_default_sinks`) followed by ``sinks``. Every processed frame gets one
    flushed frames.jsonl line; a frame that cannot be read is logged ``unreadable``, one that
    ``check(calibration, frame)`` refuses with a :class:`~waterseg.errors.FrameError` gets that error's
    status (``bad_size``), one whose step raises ``failed``, and the run goes on; a set-up error
    (``ConfigError``, or a ``FrameError`` on the run's first frame) ends it. ``options.resume`` keeps the
    logged frames whose mask is whole and warms the pipeline up on the ``options.warmup`` frames before the
    first new one; ``options.overwrite`` replaces an earlier run; ``options.lock_wait`` waits that long for
    another run still writing ``out``."""
    opts = options or RunOptions(input=str(input))
    loop = _Loop(Path(out), opts, make, check, _default_sinks(opts) + list(sinks), progress)
    loop.open(layout, input, pipeline, cfg)
    # every file written from here on is checked and logged by the folder first (paths.inside)
    with record_writes(loop.folder.record):
        try:
            loop.process(frames)
        except BaseException as exc:  # an interrupt or a set-up error: the sinks keep what they have, whole
            loop.abort(exc)
            raise
        return loop.finish(cfg, layout, input)


class _Loop:
    """One run's state: the folder, the sinks, the pipeline, the records so far."""

    def __init__(
        self,
        out: Path,
        opts: RunOptions,
        make: Callable[[Any], Pipeline],
        check: Callable[[Any, Frame], None] | None,
        sinks: list[Sink],
        progress: Callable[[FrameRef, FrameResult], None] | None,
    ) -> None:
        self.out, self.opts, self.make, self.check, self.sinks, self.progress = (
            out,
            opts,
            make,
            check,
            sinks,
            progress,
        )
        self.seg: Pipeline | None = None
        self.seg_calib: Any = None
        self.records: list[dict[str, Any]] = []
        self.done: set[str] = set()
        self.succeeded = 0
        self.processed = 0
        self.resume = False
        self._stepped: dict[str, int] = {}  # frames the pipeline stepped, by sequence (its state's count)
        self.t_start = time.perf_counter()

    # -- the run folder ----------------------------------------------------------------------------------
    def open(self, layout: str, input: Path, pipeline: str, cfg: Any) -> None:
        """Claim the folder, start the sinks, keep what a resumed run already has, write config.yaml."""
        out, opts = self.out, self.opts
        self.layout, self.pipeline = layout, pipeline
        frame_keys = tuple(k for sink in SINKS.values() for k in sink.keys)
        self.folder = folder = RunFolder.open(
            out,
            command=layout,
            input=input,
            resume=opts.resume,
            overwrite=opts.overwrite,
            frame_keys=frame_keys,
            lock_wait=opts.lock_wait,
        )
        self.ctx = RunContext(
            out, opts.mask_format, opts.method, opts.mask_dir, input, layout, opts.overwrite, folder
        )
        try:
            for sink in self.sinks:
                sink.start(self.ctx)
        except BaseException:
            folder.release()
            raise
        try:
            self._continue(pipeline, cfg, opts.resume)
        except BaseException:
            folder.close()
            raise

    def _continue(self, pipeline: str, cfg: Any, resume: bool) -> None:
        """What a resumed run keeps (the frames logged whole), then the frame log and config.yaml."""
        out, opts, folder = self.out, self.opts, self.folder
        self.resume = resume
        self.log_path = folder.claim("frames.jsonl")
        previous = read_frame_log(self.log_path) if resume else []
        keys = tuple(k for sink in SINKS.values() for k in sink.keys)
        check_records(out, previous, keys, self.log_path)  # no path in it leads out of the folder
        folder.own(previous, keys)
        self.done = {r["id"] for r in previous if "id" in r and self._kept(r)}
        self.records = [r for r in previous if r.get("id") in self.done]
        self.succeeded = sum(1 for r in self.records if r.get("status") not in FAILED_STATUSES)
        try:
            with record_writes(folder.record):
                atomic_write_text(self.log_path, "".join(dumps_json(r) + "\n" for r in self.records))
                text = run_file_text(pipeline or self.layout, opts, cfg)
                atomic_write_text(folder.claim("config.yaml"), text)
        except OSError as exc:
            raise _write_error(exc, out) from None

    def _kept(self, r: dict[str, Any]) -> bool:
        """A frame a resumed run keeps: processed (a frame that failed is tried again) with a whole mask."""
        if r.get("status") in FAILED_STATUSES:
            return False
        if r.get("mask"):
            return _whole_image(self.out / str(r["mask"]))
        stem = str(r.get("stem", r.get("id", "")))
        return _whole_image(mask_path(self.ctx, str(r.get("sequence", "")), stem))

    # -- the frames --------------------------------------------------------------------------------------
    def process(self, frames: Iterable[FrameRef]) -> None:
        """Each frame read ahead (``waterseg-read``; ``READ_AHEAD`` frames), stepped here, and written one behind
        (``waterseg-write``: the sinks of a frame run while the next one steps); a frame's frames.jsonl line
        is written, in the source's order, once its outputs are all written, so a stopped run logs no frame
        whose mask is missing."""
        sequence: str | None = None
        history: list[FrameRef] = []
        pending: _Written | None = None
        with (
            self.log_path.open("a", encoding="utf-8") as log,
            ThreadPoolExecutor(1, thread_name_prefix="waterseg-read") as reader,
            ThreadPoolExecutor(1, thread_name_prefix="waterseg-write") as writer,
        ):
            try:
                for ref, loaded, upcoming in self._read_ahead(frames, reader):
                    if ref.sequence != sequence:
                        sequence, history = ref.sequence, []
                        if self.seg is not None:
                            self.seg.reset()
                    if loaded is not None:
                        before, pending = pending, self._frame(ref, loaded, upcoming, history, writer)
                        if before is not None:
                            try:
                                self._log(log, before)
                            except BaseException:
                                pending = None  # no frame is logged after one whose outputs failed
                                raise
                    history.append(ref)
            except BaseException:
                if pending is not None:  # the last frame stepped keeps its outputs when they are written
                    with contextlib.suppress(Exception):
                        self._log(log, pending)
                raise
            if pending is not None:
                self._log(log, pending)

    def _log(self, log: IO[str], written: _Written) -> None:
        """A frame's frames.jsonl line once its outputs are written (a write error is raised here)."""
        if written.outputs is not None:
            written.outputs.result()
        log.write(dumps_json(written.rec) + "\n")
        log.flush()
        self.records.append(written.rec)
        if self.progress is not None and written.result is not None:
            self.progress(written.ref, written.result)

    def _read_ahead(
        self, frames: Iterable[FrameRef], reader: ThreadPoolExecutor
    ) -> Iterator[tuple[FrameRef, Future[Frame] | None, tuple[Future[Frame], ...]]]:
        """The frames to take (``max_frames``), each with its decoding under way on ``reader`` (None for a
        frame a resumed run already has: it is not read) and the reads of the next ``READ_AHEAD`` frames
        (fewer at the end, and none of a frame not read): the next frames decode while this one steps.
        The frames and their order are the source's."""
        window: deque[tuple[FrameRef, Future[Frame] | None]] = deque()
        for n, ref in enumerate(frames):
            if self.opts.max_frames is not None and n >= self.opts.max_frames:
                break
            window.append((ref, None if ref.id in self.done else reader.submit(load_frame, ref)))
            if len(window) > READ_AHEAD:
                yield (*window.popleft(), tuple(f for _, f in window if f is not None))
        while window:
            yield (*window.popleft(), tuple(f for _, f in window if f is not None))

    def _frame(
        self,
        ref: FrameRef,
        loaded: Future[Frame],
        upcoming: tuple[Future[Frame], ...],
        history: list[FrameRef],
        writer: ThreadPoolExecutor,
    ) -> _Written:
        """One frame read, checked and stepped, its outputs being written on ``writer``; a pipeline with a
        ``prefetch`` method is given this frame and the first ``lookahead`` (its attribute; 1 without it)
        of the ``upcoming`` ones first (their network can run while this frame's post-processing does)."""
        try:
            frame = loaded.result()
        except (DataError, OSError, ValueError) as exc:
            return _Written(ref, _unreadable(ref, exc))
        t0 = time.perf_counter()
        result = self._checked(frame, ref)
        if result is None:
            if self._pipeline(frame, history):
                t0 = time.perf_counter()  # building the pipeline is not the frame's time
            elif self.resume and history and history[-1].id in self.done:
                # a new frame after frames the earlier run did: the state it would have had after them
                assert self.seg is not None
                self._restore(self.seg, history)
                t0 = time.perf_counter()
            assert self.seg is not None
            if isinstance(self.seg, Prefetching):
                self.seg.prefetch(frame)
                for nxt in upcoming[: max(1, self.seg.lookahead)]:
                    self.seg.prefetch(nxt)
            result = _step(self.seg, frame, ref)
        state = self._state_due(ref)
        result.timings["total"] = time.perf_counter() - t0
        result.index = ref.index
        rec = result.log_record() | {"sequence": ref.sequence, "stem": ref.stem}
        self.processed += 1
        self.succeeded += result.status not in FAILED_STATUSES
        # the writer thread runs in this thread's context: its writes go through the folder's check too
        context = contextvars.copy_context()
        return _Written(
            ref, rec, result, writer.submit(context.run, self._write, ref, frame, result, rec, state)
        )

    def _state_due(self, ref: FrameRef) -> dict[str, Any] | None:
        """The pipeline's state after this frame when it is to be saved (every ``state_every`` frames of
        the sequence that the pipeline stepped), else None."""
        seg = self.seg
        if seg is None or not isinstance(seg, Checkpointable):
            return None
        self._stepped[ref.sequence] = n = self._stepped.get(ref.sequence, 0) + 1
        if n % self.opts.state_every:
            return None
        try:
            return seg.state_dict()
        except Exception:  # no state this time: --resume replays further back
            return None

    def _checked(self, frame: Frame, ref: FrameRef) -> FrameResult | None:
        """The failed result of a frame that does not fit its calibration (``check``), else None."""
        if self.check is None:
            return None
        try:
            self.check(frame.calibration, frame)
        except FrameError as exc:
            if not self.succeeded:  # the run's first frame decides a set-up error: all would fail alike
                raise ConfigError(str(exc)) from None
            return FrameResult.failed(frame.image.shape[:2], exc.status, str(exc), ref.index, ref.id)
        except (DataError, ValueError) as exc:  # e.g. a stereo frame without its right image
            return FrameResult.failed(frame.image.shape[:2], "unreadable", str(exc), ref.index, ref.id)
        return None

    def _pipeline(self, frame: Frame, history: list[FrameRef]) -> bool:
        """Build the pipeline for this frame's calibration when there is none yet or it changed (set-up: a
        missing or unsafe weights file, a missing calibration end the run here with their error instead of
        failing every frame alike); True when it was built."""
        if self.seg is not None and frame.calibration == self.seg_calib:
            return False
        if self.seg is not None:
            self.seg.close()
            self.seg = None
        self.seg = self.make(frame.calibration)
        self.seg_calib = frame.calibration
        if isinstance(self.seg, Selective):  # the optional results no sink reads are left out
            self.seg.select_outputs(frozenset().union(*(sink.reads for sink in self.sinks)))
        if self.resume and history:  # rebuild the temporal state from the frames before this one
            self._restore(self.seg, history)
        return True

    def _restore(self, seg: Pipeline, history: list[FrameRef]) -> None:
        """The temporal state a run never stopped would have before this frame (:func:`restore_state`)."""
        restore_state(seg, history, self.opts.warmup, self.out)

    def _write(
        self,
        ref: FrameRef,
        frame: Frame,
        result: FrameResult,
        rec: dict[str, Any],
        state: dict[str, Any] | None = None,
    ) -> None:
        if state is not None:  # before the frame's log line: a logged frame's state is whole
            save_state(self.out, ref, state)
        for sink in self.sinks:
            try:
                sink.write(self.ctx, ref, frame, result, rec)
            except (OSError, WatersegError):
                raise
            except Exception as exc:  # one output of one frame: noted, the run goes on
                if sink.essential:
                    raise
                rec.setdefault("output_errors", {})[sink.name] = f"{type(exc).__name__}: {exc}"

    # -- the end -----------------------------------------------------------------------------------------
    def abort(self, exc: BaseException) -> None:
        """After an interrupt or a set-up error (re-raised by the caller; an OSError as a one-line
        DataError)."""
        if self.seg is not None:
            with contextlib.suppress(Exception):  # the error that ended the run is the one to report
                self.seg.close()  # its threads stopped, its learned state (the stereo mounting) kept
        for sink in self.sinks:
            sink.abort(self.ctx)
        if isinstance(exc, WatersegError) and not self.records:  # a set-up error before the first frame
            self.folder.release()  # leaves no run behind
        self.folder.close()
        if isinstance(exc, OSError):
            raise _write_error(exc, self.out) from None

    def finish(self, cfg: Any, layout: str, input: Path) -> dict[str, Any]:
        try:
            if self.seg is not None:
                self.seg.close()
            wall = time.perf_counter() - self.t_start
            summary = _summary(self.records, cfg, layout, input, self.out, wall, self.processed)
            spec = PIPELINES.get(self.pipeline)  # the pipeline's own keys (stereo: its mounting)
            if spec is not None and spec.summarize is not None:
                summary |= spec.summarize(self.records)
            for sink in self.sinks:
                sink.finish(self.ctx, self.records, summary)
            atomic_write_text(self.folder.claim("summary.json"), dumps_json(summary, indent=2))
        except OSError as exc:
            raise _write_error(exc, self.out) from None
        finally:
            self.folder.close()
        return summary


@dataclass
class _Written:
    """A frame on its way to frames.jsonl: its record, its result and the sinks' writing of its outputs
    (None for a frame that could not be read: it has none)."""

    ref: FrameRef
    rec: dict[str, Any]
    result: FrameResult | None = None
    outputs: Future[None] | None = None


def _default_sinks(opts: RunOptions) -> list[Sink]:
    """The sinks the run options ask for (masks, points and free space always: points and free space
    write only what the frames have)."""
    names = ["masks"]
    names += ["overlays"] if opts.overlays else []
    names += ["water_prob"] if opts.water_prob else []
    names += ["bev"] if opts.bev else []
    names += ["points", "free_space"]
    names += ["variants"] if opts.variants else []
    sinks = [create_sink(n) for n in names]
    sinks.append(create_sink("video", format=opts.video))
    if opts.out_bag is not None:
        sinks.append(create_sink("ros-bag", path=Path(opts.out_bag)))
    if opts.rerun is not None:
        sinks.append(create_sink("rerun", path=Path(opts.rerun)))
    return sinks


def _step(seg: Pipeline, frame: Frame, ref: FrameRef) -> FrameResult:
    """One frame through the pipeline; a frame's own error becomes its failed result (a set-up error, a
    ``ConfigError``, ends the run)."""
    try:
        return seg.step(frame)
    except ConfigError:
        raise  # a set-up error (a weights file, a config that does not fit): end the run
    except FrameError as exc:
        return FrameResult.failed(frame.image.shape[:2], exc.status, str(exc), ref.index, ref.id)
    except (WatersegError, ValueError) as exc:
        return FrameResult.failed(
            frame.image.shape[:2], "failed", f"{type(exc).__name__}: {exc}", ref.index, ref.id
        )


def _write_error(exc: OSError, out: Path) -> DataError:
    """A file the run could not write (a full disk: exit 7, a read-only folder: exit 8, a lost mount: 3):
    one line; the frames already logged are kept, so the run continues with ``--resume`` once the cause is
    fixed."""
    err = os_error(exc, "cannot write the run's outputs", "fix it and continue with --resume")
    if exc.filename is None:
        err = WriteError(str(err), out, exc.errno)
    return err


def _unreadable(ref: FrameRef, exc: BaseException) -> dict[str, Any]:
    return {
        "id": ref.id,
        "index": ref.index,
        "sequence": ref.sequence,
        "stem": ref.stem,
        "status": "unreadable",
        "error": str(exc),
    }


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
    return out_summary
