"""Frames handed to a pipeline ahead of its step (``prefetch``): a :class:`~waterseg.types.Frame`, or the
future of one still being read by the run loop."""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

from waterseg.types import Frame, HorizonLine

__all__ = ["NetworkAhead", "frame_of", "same_frame"]


def frame_of(source: Frame | Future[Frame], wait: bool = False) -> Frame | None:
    """The frame itself, or that of a future read (None while it is being read, unless ``wait``, or when
    the read failed: the run loop logs that frame unreadable and never steps it)."""
    if not isinstance(source, Future):
        return source
    if not wait and not source.done():
        return None
    try:
        return source.result()
    except Exception:
        return None


def same_frame(a: Frame | Future[Frame], b: Frame | Future[Frame]) -> bool:
    """The same frame: the same object, or a read's future and the frame it gave."""
    if a is b:
        return True
    fa = frame_of(a)
    return fa is not None and fa is frame_of(b)


class NetworkAhead:
    """The network on a worker thread, frames ahead: :meth:`start` queues a frame (or the future of one
    being read), :meth:`take` hands the step its probabilities' future. Every call of the network goes
    through the worker once it exists: one thread, so that a backend (one OpenVINO request, one
    onnxruntime session) is never used by two threads at once, until :meth:`widen` hands later frames to a
    backend that several threads may call (OpenVINO's streams) on as many threads. At most four frames are
    kept queued (the run loop queues the one it steps next and the ``lookahead`` after it); a frame that is
    never stepped (it failed its check) is dropped as later ones come."""

    def __init__(self, predict: Callable[[np.ndarray, HorizonLine | None], np.ndarray]) -> None:
        self._predict = predict
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="waterseg-network")
        self._retired: list[ThreadPoolExecutor] = []
        self._queued: list[tuple[Frame | Future[Frame], Future[Any]]] = []

    def queued(self) -> int:
        return len(self._queued)

    def widen(self, predict: Callable[[np.ndarray, HorizonLine | None], np.ndarray], workers: int) -> None:
        """Later frames go to ``predict`` (a backend that ``workers`` threads may call at once) on that
        many worker threads; the frames already under way finish on the thread they started on (their
        backend is used by that one thread alone)."""
        self._predict = predict
        self._pool.shutdown(wait=False)  # its thread ends once its frames are done
        self._retired.append(self._pool)
        self._pool = ThreadPoolExecutor(workers, thread_name_prefix="waterseg-network")

    def start(
        self,
        source: Frame | Future[Frame],
        inputs: Callable[[Frame], tuple[np.ndarray, HorizonLine | None] | None],
    ) -> None:
        if any(same_frame(s, source) for s, _ in self._queued):
            return
        job = self._pool.submit(self._run, self._predict, source, inputs)
        self._queued = [*self._queued[-3:], (source, job)]

    @staticmethod
    def _run(
        predict: Callable[[np.ndarray, HorizonLine | None], np.ndarray],
        source: Frame | Future[Frame],
        inputs: Callable[[Frame], tuple[np.ndarray, HorizonLine | None] | None],
    ) -> tuple[np.ndarray, float] | None:
        frame = frame_of(source, wait=True)
        work = inputs(frame) if frame is not None else None
        if work is None:
            return None
        t = time.perf_counter()
        prob = predict(*work)
        return prob, time.perf_counter() - t

    def take(self, frame: Frame) -> Future[Any] | None:
        """The queued network job of this frame (None when it was not queued or could not be run)."""
        for k, (s, job) in enumerate(self._queued):
            if same_frame(s, frame):
                del self._queued[k]
                if job.done() and job.exception() is None and job.result() is None:
                    return None
                return job
        return None

    def predict(self, img: np.ndarray, horizon: HorizonLine | None) -> tuple[np.ndarray, float]:
        """The network now, on the worker (after what is queued)."""
        t = time.perf_counter()
        job = self._pool.submit(self._predict, img, horizon)
        return job.result(), time.perf_counter() - t

    def close(self) -> None:
        self._queued = []
        for pool in (*self._retired, self._pool):
            pool.shutdown(wait=True, cancel_futures=True)
        self._retired = []
