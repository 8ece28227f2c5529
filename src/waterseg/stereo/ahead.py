"""The next stereo frame's work, started while this frame's is under way.

- Its pair, rectified and matched by SGBM (:class:`PairMatcher`), as soon as this frame's own disparity is
  there: the match needs nothing of this frame, so it runs on a thread of its own (``waterseg-match``)
  beside this frame's plane, fusion and outputs.
- Its network and graph proposals, as soon as this frame's RWPS has fitted: they need only the next left
  image and this frame's horizon (the network's prior, the proposals' crop), on ``waterseg-ahead``.

The next step finds them under way. The results are the same as a step that does the work itself. The
run loop hands the pipeline the next frame (``prefetch``); a user's own loop that does not gets the
pipeline as before."""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from waterseg.geometry.stereo import (
    RectificationMaps,
    SGBMSettings,
    compute_disparity,
    create_sgbm,
    create_sgbm_config,
    rectify_pair,
)
from waterseg.stereo.outputs import checked_pair
from waterseg.stream.ahead import frame_of
from waterseg.types import Frame, HorizonLine

__all__ = ["NextFrame", "PairMatcher"]


class PairMatcher:
    """A stereo pair rectified (``maps``: None where the calibration says it is rectified already) and
    matched by SGBM with ``settings``, its matcher made again where the images' width changes. One per
    thread: an OpenCV matcher is not shared."""

    def __init__(self, settings: str | SGBMSettings, maps: RectificationMaps | None) -> None:
        self.settings = settings
        self.maps = maps
        self._matcher: Any = None
        self._width = -1

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return rectify_pair(left, right, self.maps) if self.maps is not None else (left, right)

    def disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """(H, W) float32 of the rectified pair, NaN = invalid."""
        if self._matcher is None or self._width != left.shape[1]:
            self._matcher = create_sgbm(create_sgbm_config(self.settings, left.shape[1]))
            self._width = left.shape[1]
        return compute_disparity(left, right, matcher=self._matcher)

    def __call__(
        self, left: np.ndarray, right: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(rectified left, rectified right, disparity, the seconds it took) of a pair as the step checks
        it (its images as (H, W, 3) uint8, a ValueError where they differ in size)."""
        t = time.perf_counter()
        left, right = checked_pair(left, right)
        left_r, right_r = self.rectify(left, right)
        return left_r, right_r, self.disparity(left_r, right_r), time.perf_counter() - t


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
    stepped (never started ahead). One thread runs every network and proposer job, in order, so the
    network and the proposer are never called by two threads at once: a job that is not taken is waited
    for before anything else calls them (:meth:`take`, :meth:`drop`). The pair's match runs on a thread of
    its own, with its own matcher (:meth:`start_pair`, :meth:`take_pair`)."""

    def __init__(self) -> None:
        self.upcoming: Frame | Future[Frame] | None = None
        self.stepping: Frame | None = None
        self._pool: ThreadPoolExecutor | None = None
        self._jobs: _Jobs | None = None
        self._match_pool: ThreadPoolExecutor | None = None
        #: (left, right, the match's future) of the upcoming frame's pair
        self._pair: tuple[np.ndarray, np.ndarray, Future[Any]] | None = None

    def start_pair(self, fits: Callable[[Frame], bool], match: PairMatcher) -> None:
        """Start matching the upcoming frame's pair on ``waterseg-match`` (once it has been read and where
        it ``fits``). A match is a pure function of the two images: it is kept across :meth:`drop` (a
        reset), and a step takes it only for the same two arrays."""
        frame = frame_of(self.upcoming) if self.upcoming is not None else None
        if frame is None or frame is self.stepping or frame.right is None:
            return
        if self._pair is not None and self._pair[0] is frame.image and self._pair[1] is frame.right:
            return
        if not fits(frame):
            return
        self.take_pair(None, None)  # one match at a time: the one started before ends first
        if self._match_pool is None:
            self._match_pool = ThreadPoolExecutor(1, thread_name_prefix="waterseg-match")
        self._pair = (frame.image, frame.right, self._match_pool.submit(match, frame.image, frame.right))

    def take_pair(
        self, left: np.ndarray | None, right: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
        """The match (:meth:`PairMatcher.__call__`) started for these very arrays, else None (one that
        is not theirs, or that failed, is waited for and dropped: the step then matches the pair itself,
        and raises its own error where there is one)."""
        pair, self._pair = self._pair, None
        if pair is None:
            return None
        ok = pair[2].exception() is None
        return pair[2].result() if ok and pair[0] is left and pair[1] is right else None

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
        self.take_pair(None, None)
        self.upcoming = None
        for pool in (self._pool, self._match_pool):
            if pool is not None:
                pool.shutdown(wait=True)
        self._pool = self._match_pool = None
