"""FusedWSS end to end: rectify -> SGBM disparity -> RWPS plane + NHLE -> mask proposals -> fusion ->
labels, obstacles, water edge, bird's-eye view. Stereo only: this module never imports torch.

>>> seg = StereoWaterSegmenter(calibration, create_pipeline_config("waterseg"))   # doctest: +SKIP
>>> result = seg.segment(left, right)                                               # doctest: +SKIP
>>> result.labels, result.horizon, result.attitude, result.status                  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from waterseg.appearance import (
    PROPOSERS,
    FastSAMConfig,
    GraphProposerConfig,
    LearnedProposerConfig,
    MaskProposer,
    Proposals,
    create_proposer,
)
from waterseg.classes import Label, argmax_labels
from waterseg.errors import ConfigError, DataError
from waterseg.fusion import (
    FusionConfig,
    FusionResult,
    FusionStatus,
    Obstacle,
    TemporalFilter,
    below_horizon,
    compose_labels,
    connected_obstacles,
    fuse,
    obstacle_position,
    point_prompt,
    water_edge,
)
from waterseg.fusion.visual_horizon import VisualHorizon
from waterseg.geometry.bev import BEVConfig, bev_grid
from waterseg.geometry.stereo import (
    SGBM_PRESETS,
    compute_disparity,
    create_sgbm,
    create_sgbm_config,
    rectification_maps,
    rectify_left,
    rectify_pair,
)
from waterseg.navigation import NavigationConfig, NavigationOutputs, Navigator
from waterseg.navigation.measure import EVIDENCE_POINTS_STEREO, Evidence
from waterseg.navigation.navigator import free_space_points
from waterseg.results import FrameResult
from waterseg.stereo.ahead import NextFrame
from waterseg.stereo.rwps import RWPS, Mounting, RWPSConfig, RWPSResult, RWPSStatus, create_rwps_config
from waterseg.stream.health import FrozenDetector, camera_health
from waterseg.timing import Stopwatch
from waterseg.types import Attitude, Frame, HorizonLine, Plane, StereoCalibration

__all__ = [
    "DEFAULT_PRESETS",
    "PIPELINE_PRESETS",
    "StereoPipelineConfig",
    "StereoWaterSegmenter",
    "create_pipeline_config",
    "default_preset",
]


@dataclass(frozen=True)
class StereoPipelineConfig:
    """Every parameter of the stereo pipeline (recorded with results; YAML round trip)."""

    sgbm: str = "fusedwss-modd2"  # SGBM preset (geometry.SGBM_PRESETS), sized to the image width
    rwps: RWPSConfig = field(default_factory=RWPSConfig)
    #: a registered proposer (waterseg.appearance.PROPOSERS) or "none"; its config is the field of the
    #: same name below
    proposer: str = "graph"
    graph: GraphProposerConfig = field(default_factory=GraphProposerConfig)
    fastsam: FastSAMConfig = field(default_factory=FastSAMConfig)
    learned: LearnedProposerConfig = field(default_factory=LearnedProposerConfig)
    crop_margin_px: float = 50.0  # proposals cover the image below the horizon minus this (FusedWSS: 50)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    bev: BEVConfig | None = field(default_factory=BEVConfig)
    variants: bool = True  # also return the RWPS-alone and point-prompt water masks
    # without a confirmed plane, segments whose stereo points lie this far below the kept plane (m) are
    # reflections, i.e. water; 0 disables the cue
    mirror_depth: float = 0.3
    #: with the learned appearance network (the agree rule): where the plane is lost and no IMU is given,
    #: the network's water-sky boundary gives the fallback plane its roll and pitch (RWPS's horizon_hint);
    #: the network then runs before RWPS, with the last frame's horizon as its prior
    appearance_horizon: bool = False
    #: a JSON file of the camera mounting (height, roll, pitch) learned before: where RWPS's estimate
    #: starts when the file exists; :meth:`StereoWaterSegmenter.close` writes the estimate back to it
    mounting_file: str | None = None
    output_frame: Literal["input", "rectified"] = (
        "input"  # raw input pairs: masks mapped back to the raw image
    )
    #: the proposer runs on the worker thread beside SGBM (after the appearance network, when it runs
    #: there), its crop at the last frame's horizon instead of this frame's: the step is shorter by the
    #: proposals' time where a core is free (fused: 2.77x SGBM -> 2.25x; waterseg: 2.42x -> 1.77x), the
    #: segments those of a crop a few rows different (nine simulator presets: every one within 0.0005
    #: mIoU of the late proposals; docs/benchmarks.md). False: after RWPS, cropped at this frame's horizon
    early_proposals: bool = True
    #: the planner outputs: obstacles measured from their disparity, free space by bearing, tracks
    navigation: NavigationConfig = field(default_factory=NavigationConfig)

    def __post_init__(self) -> None:
        if self.sgbm not in SGBM_PRESETS:
            raise ConfigError(f"unknown SGBM preset {self.sgbm!r}; choose one of {', '.join(SGBM_PRESETS)}")
        if self.proposer != "none" and (self.proposer not in PROPOSERS or not hasattr(self, self.proposer)):
            raise ConfigError(f"unknown proposer {self.proposer!r} ({', '.join((*PROPOSERS, 'none'))})")


#: "waterseg": offline graph proposer + coverage rule + the waterseg RWPS preset (the default);
#: "fusedwss-paper": the paper's FastSAM + IoU 0.1 + paper RWPS (needs fastsam.weights);
#: "fast": the fast SGBM preset and a smaller proposer resolution for small computers.
PIPELINE_PRESETS: dict[str, StereoPipelineConfig] = {
    "waterseg": StereoPipelineConfig(),
    "fusedwss-paper": StereoPipelineConfig(
        rwps=create_rwps_config("fusedwss-paper"),
        proposer="fastsam",
        fusion=FusionConfig(rule="iou", iou_threshold=0.1),
        early_proposals=False,  # the paper's order: FastSAM on the crop at this frame's horizon
    ),
    # the graph proposer's segments judged by the plane and by the learned appearance network (nn extra)
    # (rwps.appearance_gate=0.5 also gates RANSAC by the network's water: measured on the nine presets it
    # lowers the night horizon RMSD from 3.19 to 3.03 px but raises five others by 0.01-0.02 px, so it
    # stays an option, off here). learned.use_prior stays on: without the prior the simulator's fog and rain
    # gain 0.005 / 0.002, but a calm stretch after texture loses its horizon (7.1 px on one sequence of
    # four, 3.4 with the prior) and real photos gain from a right prior; docs/benchmarks.md
    "fused": StereoPipelineConfig(
        fusion=FusionConfig(rule="agree", appearance_pixels=True), appearance_horizon=True
    ),
    "fast": StereoPipelineConfig(
        sgbm="fast",
        rwps=dataclasses.replace(RWPSConfig(), stride=3),
        graph=GraphProposerConfig(max_width=192),
    ),
}


#: the preset `waterseg run stereo` (and the ROS 2 node) runs without --preset / --config, per install:
#: the core install (no torch) keeps the graph proposer + coverage rule; with the nn extra the `fused`
#: preset, measured at least as good on every simulator preset (docs/benchmarks.md)
DEFAULT_PRESETS = {"core": "waterseg", "nn": "fused"}


def default_preset() -> tuple[str, str]:
    """(preset, why): the stereo preset used when none is named, by what is installed (found without
    importing torch)."""
    import importlib.util

    from waterseg._shipped import SHIPPED_APPEARANCE_WEIGHTS, shipped_appearance_int8, shipped_path

    nn = all(
        importlib.util.find_spec(m) is not None for m in ("torch", "segmentation_models_pytorch", "timm")
    )
    if nn and shipped_path(SHIPPED_APPEARANCE_WEIGHTS).is_file():
        return DEFAULT_PRESETS["nn"], (
            "the nn extra is installed: the graph proposer's segments judged by the plane and by the learned "
            "appearance network"
        )
    from waterseg.onnxrt import installed

    if installed("openvino") and shipped_appearance_int8() is not None:
        return DEFAULT_PRESETS["nn"], (
            "the openvino extra is installed: the graph proposer's segments judged by the plane and by the "
            "learned appearance network (its INT8 graph on OpenVINO)"
        )
    why = "no torch" if not nn else "no shipped appearance weights"
    return DEFAULT_PRESETS["core"], f"core install ({why}): graph proposer + coverage rule"


def create_pipeline_config(name: str = "waterseg", **overrides: Any) -> StereoPipelineConfig:
    """A preset with top-level overrides; nested ones by ``rwps={"nominal_height": 1.2}`` style dicts."""
    try:
        base = PIPELINE_PRESETS[name]
    except KeyError:
        raise ConfigError(
            f"unknown pipeline preset {name!r}; choose one of {', '.join(PIPELINE_PRESETS)}"
        ) from None
    changes: dict[str, Any] = {}
    for key, value in overrides.items():
        if not hasattr(base, key):
            raise ConfigError(f"pipeline config has no field {key!r}")
        current = getattr(base, key)
        if isinstance(value, dict) and dataclasses.is_dataclass(current):
            try:
                value = dataclasses.replace(current, **value)  # type: ignore[type-var]
            except TypeError as exc:
                raise ConfigError(f"pipeline config {key}: {exc}") from None
        changes[key] = value
    return dataclasses.replace(base, **changes)


def _unrectify_maps(calib: StereoCalibration) -> tuple[np.ndarray, np.ndarray]:
    """For every raw left pixel, its position in the rectified left image (for mapping masks back)."""
    w, h = calib.left.image_size
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
    pts = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
    dist = calib.left.distortion if calib.left.has_distortion else np.zeros(5)
    assert calib.R1 is not None and calib.P1 is not None
    rect = cv2.undistortPoints(pts, calib.left.K, dist, R=calib.R1, P=calib.P1).reshape(h, w, 2)
    return rect[..., 0].astype(np.float32), rect[..., 1].astype(np.float32)


class StereoWaterSegmenter:
    """The FusedWSS pipeline with its temporal state. ``step(Frame(left, right))`` (or ``segment(left,
    right)``) per frame, ``reset()`` per
    sequence. Images are (H, W, 3) uint8 RGB as the cameras give them: rectified here when the
    calibration says they are not."""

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
        if proposer is not None:
            self.proposer: MaskProposer | None = proposer
        elif cfg.proposer != "none":  # looked up by its registered name, its config by the same name
            self.proposer = create_proposer(cfg.proposer, getattr(cfg, cfg.proposer))
        else:
            self.proposer = None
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
            from waterseg.appearance.learned import create_segmenter

            # learned.weights may be an .onnx export: onnxruntime then runs it (about twice torch's speed)
            self._appearance = create_segmenter(
                cfg.learned.weights,
                backend=cfg.learned.backend,
                threads=cfg.learned.threads,
                device=cfg.learned.device,
                size=cfg.learned.size,
                optimize=cfg.learned.optimize,
                tta=cfg.learned.tta,
                beside=True,  # beside SGBM: onnxruntime's spinning threads took its core (3.46x -> 2.66x)
            )
        self._rectify = not calibration.is_rectified
        self._maps = rectification_maps(calibration) if self._rectify else None
        self._unmaps: tuple[np.ndarray, np.ndarray] | None = None
        self.navigator = Navigator(self.config.navigation)
        self._matcher: Any = None
        self._matcher_width = -1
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
        given = left  # the caller's array: the next frame's jobs were started for it
        left = _check_image(left, "left")
        right = _check_image(right, "right")
        if left.shape != right.shape:
            raise ValueError(f"left and right images differ in size: {left.shape} vs {right.shape}")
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
        with sw("rectify"):
            if self._maps is not None:
                left_r, right_r = rectify_pair(left, right, self._maps)
            else:
                left_r, right_r = left, right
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
                if self._matcher is None or self._matcher_width != left.shape[1]:
                    self._matcher = create_sgbm(create_sgbm_config(self.config.sgbm, left.shape[1]))
                    self._matcher_width = left.shape[1]
                disparity = compute_disparity(left_r, right_r, matcher=self._matcher)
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
            )
        finally:
            if early is not None:
                early.exception()  # never leave the worker running past this step

    def _start_next(self) -> None:
        """The next frame's network and proposals, with the horizon this frame has just given them."""
        if self._next.upcoming is None:
            return
        w, h = self.calibration.left.image_size

        def fits(frame: Frame) -> bool:
            img = np.asarray(frame.image)
            return img.shape[:2] == (h, w) and np.asarray(frame.right).shape[:2] == (h, w)

        def rectify(left: np.ndarray) -> np.ndarray:  # as the step rectifies its left image
            left = _check_image(left, "left")
            return rectify_left(left, self._maps) if self._maps is not None else left

        self._next.start(
            self._last_horizon,
            fits,
            rectify,
            self._predict_appearance if self._appearance_first() else None,
            self._propose if self._early_proposals() else None,
        )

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
        left = _check_image(left, "left")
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
    ) -> FrameResult:
        """One frame after its disparity: the plane (RWPS, with the network first where it informs it),
        the proposals (``early``: made beside SGBM), their fusion, and the outputs in the frame the caller
        asked for."""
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
            out = self._outputs(labels, prob, variants, fused.disagreement, rw, input_shape)
        result = FrameResult(
            labels=out["labels"],
            water_prob=out["prob"],
            plane=rw.plane,
            horizon=rw.horizon,
            attitude=rw.attitude,
            status=_overall_status(rw.status, fused.status, error),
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

    def _outputs(
        self,
        labels: np.ndarray,
        prob: np.ndarray,
        variants: dict[str, np.ndarray],
        disagreement: np.ndarray | None,
        rw: RWPSResult,
        input_shape: tuple[int, int] | None,
    ) -> dict[str, Any]:
        """The frame's outputs: the point cloud sample and the bird's-eye grid (rectified frame) on the worker
        thread; labels, probability, variants and disagreement mapped back to the input frame when asked,
        obstacles (with their range on the plane), and the water edge of the labels returned."""
        cfg = self.config
        K = self.calibration.rectified.K
        remap = input_shape is not None and self._rectify and cfg.output_frame == "input"

        def side() -> dict[str, Any]:
            cloud, cloud_labels = _cloud_sample(rw.points, labels, CLOUD_STRIDE)
            out = {
                "cloud": cloud,
                "cloud_labels": cloud_labels,
                "bev": bev_grid(labels, rw.plane, K, cfg.bev) if cfg.bev is not None else None,
                # free space needs only the rectified labels and the plane: here, beside the obstacles
                "free_space": self.navigator.free_space(labels, rw.plane, K)
                if cfg.navigation.enabled
                else None,
            }
            if not remap:  # the labels are returned as they are: their water's edge here too
                out["edge"] = water_edge(labels == Label.WATER)
            return out

        # the point sample, the bird's-eye grid and the water's edge (all from the rectified labels) on the
        # worker thread, idle by now, while this one finds the obstacles
        pending = self._worker.submit(side) if self._worker is not None else None
        try:
            out = self._frame_outputs(labels, prob, variants, disagreement, rw, remap)
        except BaseException:
            if pending is not None:
                pending.exception()  # never leave the worker running past this step
            raise
        out |= pending.result() if pending is not None else side()
        if out["obstacle_points"] is not None and not out["obstacle_points"].size and out["free_space"]:
            out["obstacle_points"] = free_space_points(out["free_space"])
        if remap:  # the water's edge of the labels in the input frame
            out["edge"] = water_edge(out["labels"] == Label.WATER)
        return out

    def _frame_outputs(
        self,
        labels: np.ndarray,
        prob: np.ndarray,
        variants: dict[str, np.ndarray],
        disagreement: np.ndarray | None,
        rw: RWPSResult,
        remap: bool,
    ) -> dict[str, Any]:
        """Labels, probability, variants and disagreement in the frame the caller asked for (``remap``: the
        input frame) and the obstacles (the free space comes from the worker's side outputs)."""
        cfg = self.config
        K = self.calibration.rectified.K
        obstacle_mask = (labels == Label.OBSTACLE) & below_horizon(rw.horizon, labels.shape)
        rectified = labels
        if remap:
            extra = {"_disagreement": disagreement} if disagreement is not None else {}
            labels, prob, variants = self._to_input_frame(labels, prob, variants | extra)
            disagreement = variants.pop("_disagreement", None)
            obstacle_mask = self._to_input_frame(obstacle_mask, prob, {})[0]
            assert self._unmaps is not None
        nav = None
        if cfg.navigation.enabled:
            nav = self._navigate(labels, obstacle_mask, prob, rw, rectified if remap else None)
            obstacles = nav.obstacles
        elif remap:
            assert self._unmaps is not None
            obstacles = connected_obstacles(obstacle_mask, cfg.fusion.min_obstacle_area)
            obstacles = [_with_distance(o, rw.plane, K, self._unmaps) for o in obstacles]
        else:
            obstacles = connected_obstacles(obstacle_mask, cfg.fusion.min_obstacle_area, rw.plane, K)
        return {
            "tracks": nav.tracks if nav is not None else None,
            "obstacle_points": nav.points if nav is not None else None,
            "labels": labels,
            "prob": prob,
            "variants": variants,
            "disagreement": disagreement,
            "obstacles": obstacles,
        }

    def _navigate(
        self,
        labels: np.ndarray,
        obstacle_mask: np.ndarray,
        prob: np.ndarray,
        rw: RWPSResult,
        rectified: np.ndarray | None,
    ) -> NavigationOutputs:
        """The planner outputs: obstacles measured from their own stereo points (mapped into the input
        frame with the labels when ``rectified``, the rectified labels, is given), free space on the
        rectified labels."""
        points = rw.points
        shape = labels.shape
        if points is not None and rectified is not None:
            assert self._unmaps is not None
            mx, my = self._unmaps
            points = cv2.remap(
                np.ascontiguousarray(points, np.float32),
                mx,
                my,
                cv2.INTER_NEAREST,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=(np.nan, np.nan, np.nan, np.nan),
            )
        evidence = None
        if points is not None and points.shape[:2] == shape:
            evidence = Evidence(EVIDENCE_POINTS_STEREO, points=points)
        return self.navigator.update(
            labels,
            obstacle_mask,
            plane=rw.plane,
            K=self.calibration.rectified.K,
            min_area=self.config.fusion.min_obstacle_area,
            evidence=evidence,
            water_prob=prob,
            pixel_map=self._unmaps if rectified is not None else None,
            free=False,  # on the worker, beside this (side())
        )

    def _to_input_frame(
        self, labels: np.ndarray, prob: np.ndarray, variants: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        if self._unmaps is None:
            self._unmaps = _unrectify_maps(self.calibration)
        mx, my = self._unmaps

        def back(a: np.ndarray, border: float) -> np.ndarray:
            src = a.astype(np.uint8) if a.dtype == bool else a
            out = cv2.remap(
                src, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=border
            )
            return out.astype(bool) if a.dtype == bool else out

        return (
            back(labels, float(Label.OBSTACLE)),
            back(prob, 0.0),
            {k: back(v, 0.0) for k, v in variants.items()},
        )


def _with_distance(
    o: Obstacle, plane: Plane, K: np.ndarray, unmaps: tuple[np.ndarray, np.ndarray]
) -> Obstacle:
    """Distance of a raw-frame obstacle: its bottom-centre pixel mapped into the rectified frame."""
    x0, _, x1, y1 = o.box
    u, v = (x0 + x1) // 2, y1
    ur, vr = float(unmaps[0][v, u]), float(unmaps[1][v, u])
    pos, r = obstacle_position(ur, vr, plane, K)
    return dataclasses.replace(o, distance_m=r, position=pos)


#: every how many pixels (in u and v) a stereo point goes into ``FrameResult.cloud``
CLOUD_STRIDE = 4


def _cloud_sample(
    points: np.ndarray | None, labels: np.ndarray, stride: int
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The finite points of every ``stride``-th pixel of an (H, W, 3) point image, with the label of their
    pixel (both in the rectified frame)."""
    if points is None or points.shape[:2] != labels.shape:
        return None, None
    pts = points[::stride, ::stride].reshape(-1, 3)
    lab = labels[::stride, ::stride].reshape(-1)
    keep = np.all(np.isfinite(pts), axis=1)
    return np.ascontiguousarray(pts[keep], np.float32), np.ascontiguousarray(lab[keep], np.uint8)


def _check_image(image: np.ndarray, name: str) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"{name} must be an (H, W, 3) uint8 RGB image, got {img.shape} {img.dtype}")
    return img


def _overall_status(rwps: RWPSStatus, fusion: FusionStatus, error: str | None) -> str:
    if error is not None:
        return "proposer_failed"
    if rwps not in (RWPSStatus.OK, RWPSStatus.INITIALISING):
        return rwps.value
    if fusion in (FusionStatus.APPEARANCE_ONLY, FusionStatus.NOTHING):
        return fusion.value
    return rwps.value if rwps == RWPSStatus.INITIALISING else "ok"


def read_mounting(path: Path) -> Mounting:
    """The camera mounting a stereo run wrote (``mounting_file``, ``--mounting FILE``)."""
    import json

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"cannot read the mounting file: {exc}", path) from None
    if isinstance(data, dict):
        data = {k: v for k, v in data.items() if k != "waterseg_version"}
    return Mounting.from_dict(data, str(path))


def write_mounting(path: Path, mounting: Mounting) -> None:
    """``mounting`` to ``path`` as JSON, atomically, with the version that learned it."""
    from waterseg._version import __version__
    from waterseg.io import atomic_write_text, dumps_json, user_named

    with user_named():  # the user's own file (--mounting), wherever they keep it: not the run folder's
        atomic_write_text(path, dumps_json(mounting.as_dict() | {"waterseg_version": __version__}, indent=2))
