"""FusedWSS end to end: rectify -> SGBM disparity -> RWPS plane + NHLE -> mask proposals -> fusion ->
labels, obstacles, water edge, bird's-eye view. Stereo only: this module never imports torch.

>>> seg = StereoWaterSegmenter(calibration, create_pipeline_config("waterseg"))   # doctest: +SKIP
>>> result = seg.segment(left, right)                                               # doctest: +SKIP
>>> result.labels, result.horizon, result.attitude, result.status                  # doctest: +SKIP
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from waterseg.appearance import (
    MaskProposer,
    Proposals,
    create_proposer,
)
from waterseg.classes import Label, argmax_labels
from waterseg.fusion import (
    FusionResult,
    TemporalFilter,
    below_horizon,
    compose_labels,
    fuse,
    point_prompt,
)
from waterseg.fusion.visual_horizon import VisualHorizon
from waterseg.geometry.stereo import (
    rectification_maps,
    rectify_left,
)
from waterseg.navigation import Navigator
from waterseg.results import FrameResult
from waterseg.stereo.ahead import NextFrame, PairMatcher
from waterseg.stereo.config import (
    DEFAULT_PRESETS,
    PIPELINE_PRESETS,
    StereoPipelineConfig,
    create_pipeline_config,
    default_preset,
)
from waterseg.stereo.mounting import read_mounting, write_mounting
from waterseg.stereo.outputs import StereoOutputs, checked_image, checked_pair, overall_status
from waterseg.stereo.rwps import RWPS, Mounting, RWPSResult
from waterseg.stream.health import FrozenDetector, camera_health
from waterseg.timing import Stopwatch
from waterseg.types import Attitude, Frame, HorizonLine, StereoCalibration

__all__ = [
    "DEFAULT_PRESETS",
    "PIPELINE_PRESETS",
    "StereoPipelineConfig",
    "StereoWaterSegmenter",
    "create_pipeline_config",
    "default_preset",
]


class StereoWaterSegmenter:
    """The FusedWSS pipeline with its temporal state. ``step(Frame(left, right))`` (or ``segment(left,
    right)``) per frame, ``reset()`` per sequence. Images are (H, W, 3) uint8 RGB as the cameras give
    them: rectified here when the calibration says they are not."""

    def __init__(
        self,
        calibration: StereoCalibration,
        config: StereoPipelineConfig | None = None,
        proposer: MaskProposer | None = None,
        mounting: Mounting | None = None,
    ) -> None:
        """``mounting``: a camera mounting learned in an earlier run (``--mounting FILE``), where RWPS's
        estimate starts."""
        self.calibration = calibration
        self.config = config or StereoPipelineConfig()
        cfg = self.config
        if mounting is None and cfg.mounting_file and Path(cfg.mounting_file).is_file():
            mounting = read_mounting(Path(cfg.mounting_file))
        self.rwps = RWPS(cfg.rwps, mounting)
        self.proposer: MaskProposer | None = proposer
        if proposer is None and cfg.proposer != "none":  # by registered name, with its config
            self.proposer = create_proposer(cfg.proposer, getattr(cfg, cfg.proposer))
        #: the learned network as the agree rule's appearance cue, when the proposer is not it already
        self._appearance: Any = None
        self._last_horizon: HorizonLine | None = None
        self._visual = VisualHorizon()
        self._worker: ThreadPoolExecutor | None = None
        self._next = NextFrame()  # the next frame's network and proposals, once this frame's RWPS fits
        if cfg.fusion.rule == "agree" and hasattr(self.proposer, "propose_from"):
            # the learned proposer's own network is the appearance cue: it runs beside SGBM and its
            # probabilities give the segments too (one pass)
            self._appearance = self.proposer.segmenter  # type: ignore[union-attr]
        elif cfg.fusion.rule == "agree" and not hasattr(self.proposer, "last_prob"):
            from waterseg.appearance.learned import segmenter_for

            # learned.weights may be an .onnx export: onnxruntime then runs it (about twice torch's speed);
            # beside SGBM: onnxruntime's spinning threads took its core (3.46x -> 2.66x)
            self._appearance = segmenter_for(cfg.learned, beside=True)
        self._rectify = not calibration.is_rectified
        self._maps = rectification_maps(calibration) if self._rectify else None
        self.navigator = Navigator(self.config.navigation)
        self._out = StereoOutputs(cfg, calibration, self.navigator, self._rectify)
        self._match = PairMatcher(cfg.sgbm, self._maps)  # this thread's; the next frame's has its own
        self._match_ahead = PairMatcher(cfg.sgbm, self._maps)
        self._temporal = TemporalFilter(cfg.fusion.temporal_frames)
        self._frozen = FrozenDetector()
        self._index = 0

    def _appearance_first(self) -> bool:
        """Whether the learned network runs before RWPS (its water gates or checks the fit, or its horizon
        is the fallback plane's attitude)."""
        cfg = self.config
        return self._appearance is not None and (
            cfg.rwps.appearance_gate > 0 or cfg.rwps.appearance_validity > 0 or cfg.appearance_horizon
        )

    def _predict_appearance(self, left: np.ndarray, horizon: HorizonLine | None) -> tuple[np.ndarray, float]:
        """(the network's (H, W, 3) probabilities, its seconds)."""
        t = time.perf_counter()
        prob = self._appearance.predict(left, horizon if self.config.learned.use_prior else None)
        return prob, time.perf_counter() - t

    def close(self) -> None:
        """Stop the appearance worker thread and the next frame's (a later step starts them again) and write
        the mounting learned so far to ``config.mounting_file`` (atomically), when there is one."""
        self._next.close()
        if self._worker is not None:
            self._worker.shutdown(wait=True)
            self._worker = None
        m = self.rwps.mounting
        if self.config.mounting_file and m is not None:
            write_mounting(Path(self.config.mounting_file), m)

    def select_outputs(self, names: frozenset[str]) -> None:
        """:class:`~waterseg.pipelines.Selective`: the bird's-eye grid only where ``names`` has "bev"."""
        self._out.grid = "bev" in names

    def reset(self) -> None:
        """Forget all temporal state (call at every new sequence)."""
        self.rwps.reset()
        self.navigator.reset()
        self._temporal.reset()
        self._frozen.reset()
        self._index = 0
        self._last_horizon = None
        self._visual.reset()
        self._next.drop()

    # -- steps -------------------------------------------------------------------------------------
    def step(self, frame: Frame) -> FrameResult:
        """One frame (its ``image`` the left camera's, ``right`` the right's, ``imu`` optional) -> FrameResult:
        the :class:`~waterseg.pipelines.Pipeline` protocol."""
        if frame.right is None:
            raise ValueError("a stereo frame needs its right image (Frame.right)")
        self._next.stepping = frame
        return self.segment(frame.image, frame.right, frame.imu, frame.id)

    @property
    def lookahead(self) -> int:
        """One frame: the next one's proposals start as soon as this one's RWPS has fitted."""
        return 1

    def prefetch(self, frame: Frame | Future[Frame]) -> None:
        """The frame a later step will get (a Frame, or the future of one being read): its network and
        graph proposals start on a thread of their own as soon as this frame's RWPS has fitted (they need
        its horizon), while this frame's fusion and outputs go on; the same results. The run loop calls it
        with the frame it steps and then the next one (the last call is the one kept)."""
        self._next.upcoming = frame

    def segment(
        self, left: np.ndarray, right: np.ndarray, imu: Attitude | None = None, id: str = ""
    ) -> FrameResult:
        """One stereo pair -> FrameResult (:meth:`step` from arrays)."""
        given, frame_right = left, right  # the caller's arrays: the next frame's jobs were started for them
        left, right = checked_pair(left, right)
        want = self.calibration.left.image_size
        if (left.shape[1], left.shape[0]) != tuple(want):
            raise ValueError(
                f"images are {left.shape[1]}x{left.shape[0]} but the calibration is for {want[0]}x{want[1]}"
            )
        why = camera_health(left)
        if why is None and self._frozen.update(left):
            why = "frozen"
        if why is not None:  # a dead camera: no confident water (everything obstacle, probability 0)
            self._index += 1
            return FrameResult.camera_degraded(left.shape[:2], why, self._index - 1, id)
        sw = Stopwatch()
        matched = self._next.take_pair(given, frame_right)  # matched beside the step before, if it was
        with sw("rectify"):
            left_r, right_r = matched[:2] if matched is not None else self._match.rectify(left, right)
        ahead = self._next.take(given, self._last_horizon)  # started by the step before, if any
        pending = ahead.network if ahead is not None else None
        early = ahead.proposals if ahead is not None else None
        if self._appearance_first() and pending is None:
            # the network needs only the image and the last frame's horizon: it runs on a worker thread
            # while SGBM (one core) matches; both release the GIL
            pending = self._pool().submit(self._predict_appearance, left_r, self._last_horizon)
        if self._early_proposals() and early is None:  # after the network on the same thread
            early = self._pool().submit(self._propose, left_r, self._last_horizon)
        try:
            with sw("disparity"):
                disparity = matched[2] if matched is not None else self._match.disparity(left_r, right_r)
            if matched is not None:
                sw.timings["disparity_beside"] = matched[3]
            if self.config.match_ahead:  # the next pair, beside what follows
                self._next.start_pair(self._fits, self._match_ahead)
        finally:
            if pending is not None:
                with sw("appearance_wait"):
                    pending.exception()  # never leave the worker running past this step
        try:
            return self._finish(
                left_r,
                disparity,
                imu,
                id,
                sw.timings,
                input_shape=left.shape[:2],
                pending=pending,
                early=early,
                right=right_r,
            )
        finally:
            if early is not None:
                early.exception()  # never leave the worker running past this step

    def _start_next(self) -> None:
        """The next frame's network and proposals, with the horizon this frame has just given them."""
        if self._next.upcoming is None:
            return

        def rectify(left: np.ndarray) -> np.ndarray:  # as the step rectifies its left image
            left = checked_image(left, "left")
            return rectify_left(left, self._maps) if self._maps is not None else left

        self._next.start(
            self._last_horizon,
            self._fits,
            rectify,
            self._predict_appearance if self._appearance_first() else None,
            self._propose if self._early_proposals() else None,
        )

    def _fits(self, frame: Frame) -> bool:
        """The frame's images have the calibration's size (what is started ahead for it)."""
        w, h = self.calibration.left.image_size
        return np.asarray(frame.image).shape[:2] == (h, w) and np.asarray(frame.right).shape[:2] == (h, w)

    def _pool(self) -> ThreadPoolExecutor:
        if self._worker is None:
            self._worker = ThreadPoolExecutor(1, thread_name_prefix="waterseg-appearance")
        return self._worker

    def _early_proposals(self) -> bool:
        """Whether the proposer runs beside SGBM (``early_proposals``, a proposer that needs the image only:
        not the learned one reusing the network's probabilities)."""
        if not self.config.early_proposals or self.proposer is None:
            return False
        return not (self._appearance is not None and hasattr(self.proposer, "propose_from"))

    def _propose(
        self, left: np.ndarray, horizon: HorizonLine | None
    ) -> tuple[Proposals | None, str | None, float]:
        """(the proposals, or the error that stopped them; the seconds) of ``left`` cropped at ``horizon``."""
        assert self.proposer is not None
        t = time.perf_counter()
        try:
            return (
                self.proposer.propose(left, horizon, self.config.crop_margin_px),
                None,
                time.perf_counter() - t,
            )
        except Exception as exc:  # a proposer failure degrades the frame, never ends the run
            return None, f"proposer: {type(exc).__name__}: {exc}", time.perf_counter() - t

    def step_disparity(
        self, left: np.ndarray, disparity: np.ndarray, imu: Attitude | None = None, id: str = ""
    ) -> FrameResult:
        """One frame from the rectified left image and its disparity (H, W) float, NaN = invalid."""
        left = checked_image(left, "left")
        disparity = np.asarray(disparity, np.float32)
        if disparity.shape != left.shape[:2]:
            raise ValueError(f"disparity must have shape {left.shape[:2]}, got {disparity.shape}")
        # the proposals as step() makes them (beside the rest, at the last frame's horizon): the same result
        early = (
            self._pool().submit(self._propose, left, self._last_horizon) if self._early_proposals() else None
        )
        try:
            return self._finish(left, disparity, imu, id, {}, input_shape=None, early=early)
        finally:
            if early is not None:
                early.exception()

    # -- internals ---------------------------------------------------------------------------------
    def _finish(
        self,
        left: np.ndarray,
        disparity: np.ndarray,
        imu: Attitude | None,
        id: str,
        timings: dict[str, float],
        input_shape: tuple[int, int] | None,
        pending: Future[tuple[np.ndarray, float]] | None = None,
        early: Future[tuple[Proposals | None, str | None, float]] | None = None,
        right: np.ndarray | None = None,
    ) -> FrameResult:
        """One frame after its disparity: the plane (RWPS, with the network first where it informs it),
        the proposals (``early``: made beside SGBM), their fusion, and the outputs in the frame the caller
        asked for. ``right``: the rectified right image (the obstacles' disparity is refined against it)."""
        sw = Stopwatch(timings)
        rw, app_prob, guessed, stages = self._geometry(left, disparity, imu, timings, sw, pending)
        proposals: Proposals | None = None
        error = None
        with sw("proposals"):
            if early is not None:
                proposals, error, seconds = early.result()
                timings["proposals_beside"] = seconds
                if error is not None:
                    stages["proposer"] = "failed"
            elif self.proposer is not None:
                try:
                    if app_prob is not None and hasattr(self.proposer, "propose_from"):
                        proposals = self.proposer.propose_from(
                            app_prob, rw.horizon, self.config.crop_margin_px
                        )
                    else:
                        proposals = self.proposer.propose(left, rw.horizon, self.config.crop_margin_px)
                except Exception as exc:  # a proposer failure degrades the frame, never ends the run
                    error = f"proposer: {type(exc).__name__}: {exc}"
                    stages["proposer"] = "failed"
        with sw("fusion"):
            fused, labels, prob, variants = self._fuse(
                left, disparity, rw, proposals, app_prob, guessed, stages
            )
        with sw("outputs"):
            out = self._out.build(
                labels,
                prob,
                variants,
                fused.disagreement,
                rw,
                input_shape,
                self._worker,
                pair=(left, right) if right is not None else None,
            )
        result = FrameResult(
            labels=out["labels"],
            water_prob=out["prob"],
            plane=rw.plane,
            horizon=rw.horizon,
            attitude=rw.attitude,
            status=overall_status(rw.status, fused.status, error),
            stages=stages,
            obstacles=out["obstacles"],
            water_edge=out["edge"],
            bev=out["bev"],
            timings=timings | {f"rwps_{k}": v for k, v in rw.timings.items()},
            variants=out["variants"],
            error=error,
            index=self._index,
            id=id,
            mounting=rw.mounting.as_dict() if rw.mounting is not None else None,
            cloud=out["cloud"],
            cloud_labels=out["cloud_labels"],
            disagreement=out["disagreement"],
            free_space=out.get("free_space"),
            tracks=out.get("tracks"),
            obstacle_points=out.get("obstacle_points"),
        )
        self._index += 1
        return result

    def _geometry(
        self,
        left: np.ndarray,
        disparity: np.ndarray,
        imu: Attitude | None,
        timings: dict[str, float],
        sw: Stopwatch,
        pending: Future[tuple[np.ndarray, float]] | None,
    ) -> tuple[RWPSResult, np.ndarray | None, bool, dict[str, str]]:
        """(RWPS's result, the network's probabilities when it ran first, whether the horizon is a guess,
        the frame's stages so far)."""
        cfg = self.config
        app_prob = None  # the learned network's (H, W, 3) probabilities, when the agree rule runs it
        gate = self._appearance is not None and cfg.rwps.appearance_gate > 0
        validity = self._appearance is not None and cfg.rwps.appearance_validity > 0
        hint = None
        if self._appearance_first():
            # appearance into geometry: the network first (prior: the last frame's horizon unless it was a
            # guess), then RANSAC; "appearance" is the network's own time (alongside the disparity when
            # step started it)
            if pending is not None:
                app_prob, seconds = pending.result()
            else:
                app_prob, seconds = self._predict_appearance(left, self._last_horizon)
            timings["appearance"] = timings.get("appearance", 0.0) + seconds
            with sw("visual_horizon"):
                if cfg.appearance_horizon and imu is None:
                    hint = self._visual.observe(
                        argmax_labels(app_prob),
                        disparity,
                        self.calibration.baseline,
                        self.rwps.nominal_plane.d,
                    )
        with sw("rwps"):
            rw = self.rwps.step_disparity(
                disparity,
                self.calibration,
                imu,
                app_prob[..., Label.WATER] if app_prob is not None and (gate or validity) else None,
                horizon_hint=hint,
            )
        # a horizon from neither a fitted nor a kept plane, nor an IMU, is a guess: it neither cuts the
        # network's water nor fills its prior channel (a prior tens of pixels off costs more than none)
        guessed = imu is None and rw.source in ("nominal", "hint")
        self._last_horizon = None if guessed else rw.horizon
        self._start_next()
        stages = {"rwps": rw.status.value, "nominal": rw.nominal, "plane": rw.source}
        if cfg.appearance_horizon and app_prob is not None and imu is None:
            stages["visual_horizon"] = self._visual.kind
            if rw.ok:  # learn how far the seen line lies from the confirmed plane's horizon
                self._visual.confirm(rw.horizon, left.shape[1])
        if gate:
            stages["rwps_gate"] = "gated" if rw.gated else "not_gated"
        if validity and rw.inlier_water is not None:  # the fit's inliers, as the network sees them
            water_share = rw.inlier_water
            stages["rwps_inlier_water"] = (
                "not_water" if water_share < cfg.rwps.appearance_validity else "water"
            )
        return rw, app_prob, guessed, stages

    def _fuse(
        self,
        left: np.ndarray,
        disparity: np.ndarray,
        rw: RWPSResult,
        proposals: Proposals | None,
        app_prob: np.ndarray | None,
        guessed: bool,
        stages: dict[str, str],
    ) -> tuple[FusionResult, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """(the fusion's result, the labels, the temporally smoothed water probability, the variant masks
        when the config asks for them)."""
        cfg = self.config
        plane_mask = rw.mask
        usable = rw.ok or cfg.fusion.trust_fallback_plane or not proposals
        mirrored = None
        if not usable and cfg.mirror_depth > 0:  # reflections put stereo points under the water surface
            assert rw.points is not None
            with np.errstate(invalid="ignore"):
                mirrored = rw.plane.signed_distance(rw.points) < -cfg.mirror_depth
        water_prob = None
        if cfg.fusion.rule == "agree":
            if self._appearance is not None:
                last = (
                    app_prob if app_prob is not None else self._appearance.predict(left, self._last_horizon)
                )
            else:
                last = getattr(self.proposer, "last_prob", None) if proposals else None
            water_prob = last[..., Label.WATER] if last is not None else None
            if water_prob is None:  # the proposer failed this frame: appearance is the plane's
                water_prob = plane_mask.astype(np.float32)
        fused = fuse(
            plane_mask if usable else None,
            proposals,
            rw.horizon,
            np.isfinite(disparity),
            cfg.fusion,
            mirrored,
            water_prob,
            horizon_guessed=guessed,
        )
        stages["fusion"] = fused.status.value
        if fused.disagreement is not None:
            below_px = max(int(np.count_nonzero(below_horizon(rw.horizon, fused.disagreement.shape))), 1)
            share = np.count_nonzero(fused.disagreement) / below_px
            stages["agreement"] = "disagree" if share > cfg.fusion.disagreement_fraction else "agree"
        water, prob = self._temporal(fused.water)
        labels = compose_labels(water, rw.horizon, proposals, fused.obstacle_ids)
        variants: dict[str, np.ndarray] = {}
        if cfg.variants:
            variants["rwps"] = plane_mask
            variants["point"] = (
                point_prompt(proposals, cfg.fusion.prompt_offset_px) if proposals else plane_mask
            )
        return fused, labels, prob, variants
