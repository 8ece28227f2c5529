"""The next stereo frame's network and graph proposals, started as soon as this frame's RWPS has fitted.

They need only the next left image and this frame's horizon (the network's prior, the proposals' crop),
so they run on a thread of their own (``waterseg-ahead``) while this frame's fusion and outputs go on,
and the next step finds them under way. The results are the same as a step that starts them itself.
The run loop hands the pipeline the next frame (``prefetch``); a user's own loop that does not gets the
pipeline as before."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from waterseg.stream.ahead import frame_of
from waterseg.types import Frame, HorizonLine

__all__ = ["NextFrame"]


@dataclass
class _Jobs:
    left: np.ndarray  # the frame's own left image: the step that gets this object takes the jobs
    horizon: HorizonLine | None  # the horizon they were started with: the step's must be the same
    network: Future[Any] | None
    proposals: Future[Any] | None

    def wait(self) -> None:
        for job in (self.network, self.proposals):
            if job is not None:
                job.exception()


class NextFrame:
    """``upcoming``: what the run loop handed (the next frame, or its read); ``stepping``: the frame being
    stepped (never started ahead). One thread runs every job, in order, so the network and the proposer
    are never called by two threads at once: a job that is not taken is waited for before anything else
    calls them (:meth:`take`, :meth:`drop`)."""

    def __init__(self) -> None:
        self.upcoming: Frame | Future[Frame] | None = None
        self.stepping: Frame | None = None
        self._pool: ThreadPoolExecutor | None = None
        self._jobs: _Jobs | None = None

    def start(
        self,
        horizon: HorizonLine | None,
        fits: Callable[[Frame], bool],
        rectify: Callable[[np.ndarray], np.ndarray],
        network: Callable[[np.ndarray, HorizonLine | None], Any] | None,
        proposals: Callable[[np.ndarray, HorizonLine | None], Any] | None,
    ) -> None:
        """Start the upcoming frame's jobs with ``horizon`` (when it has been read and ``fits``)."""
        source, self.upcoming = self.upcoming, None
        frame = frame_of(source) if source is not None else None
        if frame is None or frame is self.stepping or frame.right is None:
            return
        if (network is None and proposals is None) or not fits(frame):
            return
        self.drop()
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="waterseg-ahead")
        left = frame.image
        rect = self._pool.submit(rectify, left)
        net = self._pool.submit(lambda: network(rect.result(), horizon)) if network is not None else None
        prop = self._pool.submit(lambda: proposals(rect.result(), horizon)) if proposals is not None else None
        self._jobs = _Jobs(left, horizon, net, prop)

    def take(self, left: np.ndarray, horizon: HorizonLine | None) -> _Jobs | None:
        """The jobs started for this left image with this horizon, else None (others are waited for and
        dropped)."""
        jobs, self._jobs = self._jobs, None
        if jobs is None:
            return None
        if jobs.left is left and jobs.horizon == horizon:
            return jobs
        jobs.wait()
        return None

    def drop(self) -> None:
        """Forget the jobs started (after they end) and the upcoming frame."""
        jobs, self._jobs = self._jobs, None
        if jobs is not None:
            jobs.wait()

    def close(self) -> None:
        self.drop()
        self.upcoming = None
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
