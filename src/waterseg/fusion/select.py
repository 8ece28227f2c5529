"""FusedWSS mask selection and refinement: each appearance segment is classified against the plane mask.

Rules (``FusionConfig.rule``):

- ``iou`` (the paper): a segment whose IoU with the plane mask is above ``iou_threshold`` (0.1) is water,
  at or below it an obstacle. Suits proposers that return whole objects (FastSAM).
- ``coverage``: the share of the segment's pixels *with a 3D point* that lie on the plane; at or above
  ``coverage_threshold`` water, below ``obstacle_threshold`` an obstacle, in between mixed and left
  undecided (a segment that merged water with fog or shore); a segment with too few 3D points (stereo
  failed there: calm water, the strip only one camera sees) is undecided too. Suits over-segmenting
  proposers.
- ``point``: the segments under a prompt pixel (bottom centre), ignoring the plane: the paper's
  FastSAM-alone baseline.

Water = union of water segments and the plane mask, minus obstacle segments. If no segment is water the
plane mask alone is the answer; if there is no usable plane (none, or its mask covers less than
``min_plane_coverage`` of the image below the horizon), the segments below the horizon that touch the
bottom edge, and the status says so.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import Enum
from typing import Literal, get_args

import numpy as np

from waterseg.appearance.base import Proposals
from waterseg.classes import Label
from waterseg.errors import ConfigError
from waterseg.geometry.horizon import below_horizon
from waterseg.types import HorizonLine

__all__ = [
    "FUSION_RULES",
    "FusionConfig",
    "FusionResult",
    "FusionRule",
    "FusionStatus",
    "TemporalFilter",
    "below_horizon",
    "compose_labels",
    "fuse",
    "point_prompt",
    "prompt_pixel",
    "segment_means",
]


class FusionStatus(str, Enum):
    FUSED = "fused"  # at least one segment was selected as water
    PLANE_ONLY = "plane_only"  # no segment is water: the plane mask alone
    NO_PROPOSALS = "no_proposals"  # the proposer returned nothing: the plane mask alone
    APPEARANCE_ONLY = "appearance_only"  # no usable plane: bottom-touching segments below the horizon
    POINT = "point_prompt"  # the point-prompt baseline
    NOTHING = "nothing"  # neither a plane nor segments
    AGREED = "agreed"  # the agree rule: plane and appearance, each where it is sure


#: how a segment is judged against the plane mask (``fusion.rule``, ``run stereo --rule``)
FusionRule = Literal["iou", "coverage", "point", "agree"]
FUSION_RULES: tuple[str, ...] = get_args(FusionRule)


@dataclass(frozen=True)
class FusionConfig:
    #: "agree" combines each segment's plane support with the learned network's water probability (the
    #: learned proposer): where the segment has enough 3D points and the plane is confirmed, the plane
    #: decides; elsewhere (far water, a mirror, no confirmed plane) appearance does
    rule: FusionRule = "coverage"
    iou_threshold: float = 0.1  # the paper's
    coverage_threshold: float = 0.5
    # coverage rule: below this a decided segment is an obstacle; between it and coverage_threshold it is
    # mixed (under-segmented: water merged with fog, shore or sky) and left undecided, keeping the plane mask
    obstacle_threshold: float = 0.2
    # coverage rule: a segment touching the bottom edge that the 3D points do not call an obstacle is water
    # (stereo is sparse and noisy at night and in glare, but the boat always floats on what is below it)
    bottom_prior: bool = True
    min_valid_fraction: float = 0.05  # coverage rule: below this share of 3D pixels a segment is undecided
    min_valid_pixels: int = 20
    min_plane_coverage: float = 0.05  # share of the image below the horizon the plane mask must cover
    fallback: Literal["bottom", "plane"] = "bottom"  # without a usable plane
    # a plane RWPS did not confirm this frame (previous / nominal kept) is used for the horizon only, not to
    # select segments: a stale plane's mask agrees with little and would turn the water into obstacles
    trust_fallback_plane: bool = False
    prompt_offset_px: int = 4  # the point prompt sits this far above the bottom-centre pixel
    temporal_frames: int = 1  # >1: majority vote of the water masks of the last N frames
    min_obstacle_area: int = 30  # connected obstacles smaller than this (pixels) are not reported
    #: agree rule: a segment is water for appearance when its mean learned water probability reaches this
    appearance_threshold: float = 0.5
    #: agree rule, per pixel: segments left to appearance (no confirmed plane, too few 3D points, a mixed
    #: plane verdict) take the network's verdict per pixel instead of their mean, and in a segment the
    #: plane calls water a pixel is water when the network calls it so or it lies on the plane (a graph
    #: segment that merges far water with a fogged shore band is split where the network splits it)
    appearance_pixels: bool = False
    #: agree rule: a frame whose plane and appearance disagree on more than this share of the pixels below
    #: the horizon is flagged (``stages["agreement"] = "disagree"``)
    disagreement_fraction: float = 0.02

    def __post_init__(self) -> None:
        if self.rule not in ("iou", "coverage", "point", "agree"):
            raise ConfigError(f"fusion: unknown rule {self.rule!r} (iou, coverage, point or agree)")
        if not 0 < self.appearance_threshold < 1 or not 0 <= self.disagreement_fraction <= 1:
            raise ConfigError(
                "fusion: appearance_threshold must be in (0, 1), disagreement_fraction in [0, 1]"
            )
        if not 0 <= self.iou_threshold < 1 or not 0 < self.coverage_threshold <= 1:
            raise ConfigError("fusion: iou_threshold must be in [0, 1) and coverage_threshold in (0, 1]")
        if not 0 <= self.obstacle_threshold <= self.coverage_threshold:
            raise ConfigError("fusion: obstacle_threshold must be in [0, coverage_threshold]")
        if self.temporal_frames < 1:
            raise ConfigError("fusion: temporal_frames must be at least 1")


@dataclass
class FusionResult:
    water: np.ndarray  # (H, W) bool
    obstacle_segments: np.ndarray  # (H, W) bool, pixels of segments classified as obstacles
    status: FusionStatus
    water_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    obstacle_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per segment: IoU or coverage
    #: (H, W) bool: the segments where the plane and appearance disagree (the agree rule), else None
    disagreement: np.ndarray | None = None


def prompt_pixel(shape: tuple[int, int], offset_px: int = 4) -> tuple[int, int]:
    """(u, v) of the point prompt: the bottom-centre pixel, ``offset_px`` rows up."""
    h, w = shape
    return w // 2, max(h - 1 - offset_px, 0)


def point_prompt(proposals: Proposals, offset_px: int = 4) -> np.ndarray:
    """The paper's FastSAM-alone baseline: the union of the segments under the bottom-centre prompt."""
    u, v = prompt_pixel(proposals.shape, offset_px)
    return proposals.union(proposals.containing(u, v))


def _valid_share(
    proposals: Proposals, part: np.ndarray, valid_3d: np.ndarray | None, below: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per segment: its pixels with a 3D point below the horizon, and the share of them in ``part``."""
    valid = (np.ones(below.shape, bool) if valid_3d is None else np.asarray(valid_3d, bool)) & below
    counts = proposals.overlaps_of(valid, part)
    n_valid, inside = counts[0].astype(np.float64), counts[1].astype(np.float64)
    return n_valid, np.divide(inside, n_valid, out=np.zeros_like(inside), where=n_valid > 0)


def fuse(
    plane_mask: np.ndarray | None,
    proposals: Proposals | None,
    horizon: HorizonLine | None,
    valid_3d: np.ndarray | None = None,
    config: FusionConfig | None = None,
    mirrored: np.ndarray | None = None,
    water_prob: np.ndarray | None = None,
    horizon_guessed: bool = False,
) -> FusionResult:
    """One frame's selection and refinement.

    water_prob: (H, W) the learned network's water probability (the agree rule needs it).

    horizon_guessed: the horizon is the fallback plane's (no confirmed plane, no IMU). The agree rule with
    ``appearance_pixels`` then lets the network's water stand above it too: a guessed horizon is often
    tens of pixels off on a calm mirror, and cutting the water there loses the far water.

    mirrored: (H, W) bool pixels whose 3D point lies clearly *below* the water plane (kept or nominal):
    stereo matched a reflection, which no real obstacle produces. Without a usable plane, segments whose
    3D pixels below the horizon are mostly mirrored are water too (calm mirrors).

    plane_mask: (H, W) bool RWPS water mask, or None when there is no plane.
    proposals: segments of the same image (None or empty: none).
    valid_3d: (H, W) bool pixels with a 3D point (finite disparity); the coverage rule needs it
    (all pixels when None).
    """
    cfg = config or FusionConfig()
    shape = proposals.shape if proposals is not None else None
    if plane_mask is not None:
        plane_mask = np.asarray(plane_mask, bool)
        shape = plane_mask.shape
    if shape is None and water_prob is not None and cfg.rule == "agree":
        shape = np.shape(water_prob)
    if shape is None:
        raise ValueError("fuse needs a plane mask or proposals")
    below = below_horizon(horizon, shape)
    none = np.zeros(shape, bool)
    have_props = proposals is not None and len(proposals) > 0
    if cfg.rule == "point":
        if not have_props:
            return FusionResult(none, none.copy(), FusionStatus.NOTHING)
        assert proposals is not None
        u, v = prompt_pixel(shape, cfg.prompt_offset_px)
        sel = proposals.containing(u, v)
        return FusionResult(
            proposals.union(sel), proposals.union(~sel), FusionStatus.POINT, np.flatnonzero(sel)
        )
    below_px = max(int(np.count_nonzero(below)), 1)
    plane_ok = plane_mask is not None and np.count_nonzero(plane_mask) >= cfg.min_plane_coverage * below_px
    if cfg.rule == "agree":
        if water_prob is None:
            raise ConfigError(
                "fusion rule 'agree' needs the learned network's water probability (proposer learned)"
            )
        return _agree(
            plane_mask if plane_ok else None,
            proposals,
            water_prob,
            below,
            valid_3d,
            cfg,
            mirrored,
            horizon_guessed,
        )
    if not plane_ok:
        return _without_plane(plane_mask, proposals if have_props else None, below, valid_3d, cfg, mirrored)
    assert plane_mask is not None
    if not have_props:
        return FusionResult(plane_mask.copy(), none, FusionStatus.NO_PROPOSALS)
    assert proposals is not None
    return _select(plane_mask, proposals, below, valid_3d, cfg)


def _without_plane(
    plane_mask: np.ndarray | None,
    proposals: Proposals | None,
    below: np.ndarray,
    valid_3d: np.ndarray | None,
    cfg: FusionConfig,
    mirrored: np.ndarray | None,
) -> FusionResult:
    """No usable plane: the bottom-touching segments (and, on a calm mirror, the mirrored ones) are water
    (``fallback: bottom``), else the plane mask as it is."""
    none = np.zeros(below.shape, bool)
    if proposals is not None and cfg.fallback == "bottom":
        sel = proposals.touching_bottom()
        if mirrored is not None:
            n_valid, share = _valid_share(proposals, mirrored, valid_3d, below)
            sel = sel | ((n_valid >= cfg.min_valid_pixels) & (share >= cfg.coverage_threshold))
        water = proposals.union(sel) & below
        return FusionResult(water, proposals.union(~sel), FusionStatus.APPEARANCE_ONLY, np.flatnonzero(sel))
    base = plane_mask if plane_mask is not None else none
    return FusionResult(
        base.copy(), none, FusionStatus.PLANE_ONLY if plane_mask is not None else FusionStatus.NOTHING
    )


def _select(
    plane_mask: np.ndarray,
    proposals: Proposals,
    below: np.ndarray,
    valid_3d: np.ndarray | None,
    cfg: FusionConfig,
) -> FusionResult:
    """The paper's selection: each segment scored against the plane mask (``iou`` or ``coverage``), the
    water segments refining the plane mask."""
    area = proposals.areas().astype(np.float64)
    if cfg.rule == "iou":
        inter = proposals.overlaps(plane_mask).astype(np.float64)
        union = area + float(np.count_nonzero(plane_mask)) - inter
        score = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
        is_water = score > cfg.iou_threshold
        is_obstacle = ~is_water
    else:
        # water lies below the horizon: judge each segment by its part down there
        n_valid, score = _valid_share(proposals, plane_mask, valid_3d, below)
        decided = (n_valid >= cfg.min_valid_pixels) & (n_valid >= cfg.min_valid_fraction * area)
        is_water = decided & (score >= cfg.coverage_threshold)
        is_obstacle = decided & (score < cfg.obstacle_threshold)
        if cfg.bottom_prior:  # the boat floats: a bottom-touching segment is water unless 3D says obstacle
            is_water |= proposals.touching_bottom() & ~is_obstacle
    obstacle = proposals.union(is_obstacle)
    if not is_water.any():  # the paper: the plane mask alone
        return FusionResult(plane_mask.copy(), obstacle, FusionStatus.PLANE_ONLY, scores=score)
    water = (proposals.union(is_water) | plane_mask) & ~obstacle & below
    return FusionResult(
        water, obstacle, FusionStatus.FUSED, np.flatnonzero(is_water), np.flatnonzero(is_obstacle), score
    )


def segment_means(proposals: Proposals, values: np.ndarray) -> np.ndarray:
    """(N,) mean of ``values`` (H, W) over each segment (0 for an empty one)."""
    vals = np.asarray(values, np.float64)
    area = proposals.areas().astype(np.float64)
    if proposals.labels is not None:
        # bin 0 collects the pixels of no segment; each segment's sum adds its pixels in the same order
        sums = np.bincount(proposals.flat_ids(), weights=vals.ravel(), minlength=proposals.count + 1)[1:]
    else:
        assert proposals.masks is not None
        sums = (proposals.masks * vals[None]).reshape(proposals.count, -1).sum(axis=1)
    return np.divide(sums, area, out=np.zeros_like(sums), where=area > 0)


def _agree(
    plane_mask: np.ndarray | None,
    proposals: Proposals | None,
    water_prob: np.ndarray,
    below: np.ndarray,
    valid_3d: np.ndarray | None,
    cfg: FusionConfig,
    mirrored: np.ndarray | None = None,
    horizon_guessed: bool = False,
) -> FusionResult:
    """The agree rule: per segment, the plane's verdict (coverage of its 3D pixels by the plane mask) and
    appearance's (its mean learned water probability). Where they agree, that; where they disagree, the
    plane if it is confirmed (a plane mask is given) and the segment has enough 3D pixels to judge, else
    appearance. Without a confirmed plane, geometry still speaks where stereo matched reflections
    (``mirrored``: most of a segment's 3D pixels under the kept plane is water, as in :func:`fuse`'s
    fallback). The disagreeing segments are returned as ``disagreement``. ``horizon_guessed`` (no confirmed
    plane; see :func:`fuse`): with ``appearance_pixels`` the network's water is not cut at the horizon."""
    shape = below.shape
    prob = np.asarray(water_prob, np.float32)
    if prob.shape != shape:
        raise ValueError(f"water_prob must have shape {shape}, got {prob.shape}")
    free = horizon_guessed and plane_mask is None and cfg.appearance_pixels
    if proposals is None or len(proposals) == 0:  # no segments: appearance per pixel
        water = (prob >= cfg.appearance_threshold) & (below | free)
        return FusionResult(water, np.zeros(shape, bool), FusionStatus.APPEARANCE_ONLY)
    area = proposals.areas().astype(np.float64)
    app_water = segment_means(proposals, prob) >= cfg.appearance_threshold
    is_water = app_water.copy()
    disagree = np.zeros(len(proposals), bool)
    score = np.zeros(len(proposals))
    status = FusionStatus.APPEARANCE_ONLY
    by_app = np.ones(len(proposals), bool)  # the segments appearance decides
    if plane_mask is not None:
        n_valid, score = _valid_share(proposals, plane_mask, valid_3d, below)
        decided = (n_valid >= cfg.min_valid_pixels) & (n_valid >= cfg.min_valid_fraction * area)
        plane_water = decided & (score >= cfg.coverage_threshold)
        plane_obstacle = decided & (score < cfg.obstacle_threshold)
        sure = plane_water | plane_obstacle  # a mixed segment (between the thresholds) is left to appearance
        is_water = np.where(sure, plane_water, app_water)
        disagree = sure & (plane_water != app_water)
        status = FusionStatus.AGREED
        by_app = ~sure
    elif mirrored is not None:
        n_valid, score = _valid_share(proposals, mirrored, valid_3d, below)
        mirror_water = (n_valid >= cfg.min_valid_pixels) & (score >= cfg.coverage_threshold)
        disagree = mirror_water & ~app_water
        is_water = app_water | mirror_water
        by_app = ~mirror_water
    if cfg.appearance_pixels:
        # segments split where the network splits them, unless the plane holds the pixel
        app_px = prob >= cfg.appearance_threshold
        left = proposals.union(by_app) & below
        on_plane = plane_mask if plane_mask is not None else np.zeros(shape, bool)
        plane_px = proposals.union(is_water & ~by_app) & below & (app_px | on_plane)
        water = plane_px | (left & app_px)
        if free:  # no plane and a guessed horizon: the network's water wherever it sees it
            water |= app_px
        obstacle = below & ~water & proposals.union(np.ones(len(proposals), bool))
    else:
        water = proposals.union(is_water) & below
        obstacle = proposals.union(~is_water) & below
    return FusionResult(
        water,
        obstacle,
        status,
        np.flatnonzero(is_water),
        np.flatnonzero(~is_water),
        score,
        proposals.union(disagree) & below,
    )


class TemporalFilter:
    """Majority vote over the water masks of the last ``frames`` frames; ``reset()`` per sequence."""

    def __init__(self, frames: int = 1) -> None:
        if frames < 1:
            raise ValueError("frames must be at least 1")
        self.frames = frames
        self._history: deque[np.ndarray] = deque(maxlen=frames)

    def reset(self) -> None:
        self._history.clear()

    def __call__(self, water: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add this frame's mask; returns (filtered water mask, water probability in [0, 1] float32)."""
        if self._history and self._history[-1].shape != water.shape:
            self._history.clear()
        self._history.append(np.asarray(water, bool))
        if len(self._history) == 1:
            return self._history[0].copy(), self._history[0].astype(np.float32)
        prob = np.mean(np.stack(self._history), axis=0, dtype=np.float32)
        return np.asarray(prob > 0.5), np.asarray(prob)


def compose_labels(
    water: np.ndarray,
    horizon: HorizonLine | None,
    proposals: Proposals | None = None,
    obstacle_ids: np.ndarray | None = None,
    straddle_share: float = 0.1,
) -> np.ndarray:
    """The label map of a fused frame: sky above the horizon, obstacle below it, water where ``water``;
    obstacle segments that straddle the horizon (boats, quays) keep their part above it when at least
    ``straddle_share`` of them lies below; segments wholly above it (sky in the crop band) stay sky."""
    below = below_horizon(horizon, water.shape)
    labels = np.where(below, np.uint8(Label.OBSTACLE), np.uint8(Label.SKY))
    if proposals is not None and obstacle_ids is not None and obstacle_ids.size:
        ids = obstacle_ids
        share_below = proposals.overlaps(below)[ids] / np.maximum(proposals.areas()[ids], 1)
        sel = np.zeros(len(proposals), bool)
        sel[ids[share_below >= straddle_share]] = True
        labels[proposals.union(sel)] = Label.OBSTACLE
    labels[water] = Label.WATER
    return labels
