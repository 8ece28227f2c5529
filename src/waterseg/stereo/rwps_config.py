"""RWPS's config and presets, its per-frame result and status, and the validity check of two planes."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Literal

import numpy as np

from waterseg.errors import ConfigError
from waterseg.geometry.plane import PlaneFit
from waterseg.stereo.mounting import Mounting
from waterseg.types import Attitude, HorizonLine, Plane

__all__ = ["RWPS_PRESETS", "RWPSConfig", "RWPSResult", "RWPSStatus", "create_rwps_config", "planes_agree"]


class RWPSStatus(str, Enum):
    OK = "ok"  # a fitted plane passed the validity check
    PREVIOUS = "previous_plane_kept"  # the fit failed or was invalid: the previous plane is kept
    NOMINAL = "nominal_plane_used"  # ... and no recent previous plane: the nominal plane is used
    NO_POINTS = "no_usable_points"  # too few candidate points to fit (the fallback plane is used)
    INITIALISING = "initialising"  # within the initialisation phase


@dataclass(frozen=True)
class RWPSConfig:
    """RWPS parameters; defaults are the FusedWSS paper's where it gives them."""

    inlier_threshold: float = 0.1  # m, RANSAC inlier distance and water-mask distance
    ransac_n: int = 3  # points per hypothesis (a plane needs 3; kept for parity with the paper)
    check_height: float = 0.1  # m, validity check on the plane offset
    check_tilt_deg: float = 5.0  # degrees (a published implementation compared 5 against a cosine; we do not)
    max_depth: float = 60.0  # m, candidate points farther than this are dropped
    min_depth: float = 0.5
    stride: int = 2  # candidate subsampling in rows and columns
    horizon_margin_px: float = 10.0  # candidates lie at least this far below the (previous) horizon
    min_points: int = 300  # fewer candidates than this: no fit
    nominal_height: float = 1.0  # m
    nominal_roll_deg: float = 0.0
    nominal_pitch_deg: float = 0.0
    nominal_source: Literal["config", "init", "imu"] = "init"
    init_frames: int = 5
    init_tilt_deg: float = 20.0  # during initialisation a fit must be within this of the config nominal
    init_height_ratio: float = 0.5  # ... and its height within this fraction of the nominal height
    fallback: Literal["previous", "nominal"] = "previous"
    # beyond the paper: after a gap the boat may have rolled past the check; this many consecutive fits
    # that agree with each other (and are plausible: within init_tilt_deg / init_height_ratio of the config
    # nominal) re-lock the tracker. 0 disables it.
    relock_frames: int = 3
    max_previous_age: int = 15  # frames a previous plane may be kept before the nominal one is used
    prior_from_mask: bool = True  # later frames take candidates from the previous water mask
    # beyond the paper: refit the RANSAC inliers as a plane in (u, v, disparity), where stereo noise is
    # nearly constant, instead of in metres, where it grows with the square of the depth
    refine: Literal["none", "disparity"] = "disparity"
    ransac_confidence: float = 0.999
    ransac_max_iterations: int = 500
    seed: int = 0
    #: how the tracker starts: "data" (the first plausible fit, the configured mounting only a loose prior)
    #: or "init" (the paper: an initialisation phase gated by the configured nominal plane)
    start: Literal["data", "init"] = "data"
    plausible_height: tuple[float, float] = (0.3, 10.0)  # m, a fit's height must lie in this range ...
    plausible_tilt_deg: float = 20.0  # ... and its normal within this of the gravity guess
    #: the online mounting estimate: frames averaged (Hann-weighted), and frames before it replaces the
    #: configured nominal plane (0 turns the learning off)
    mounting_window: int = 300
    mounting_min_frames: int = 20
    #: appearance into geometry (0: off): with a learned water probability, RANSAC's candidates are the
    #: points it calls water (probability >= this), as a water-surface detector masks its points before the
    #: fit; when fewer than ``appearance_min_share`` of the candidates (or ``min_points``) remain, the gate
    #: is not applied (a wrong appearance mask must not starve or steer the fit)
    appearance_gate: float = 0.0
    appearance_min_share: float = 0.3
    #: appearance into geometry, where the plane is lost (no IMU): a horizon seen in the image (the learned
    #: network's water-sky boundary, ``step(horizon_hint=...)``) gives the fallback plane its roll and pitch
    #: (the height stays the learned / configured one), once the kept plane is ``horizon_hint_after`` frames
    #: old; a hint more than ``horizon_hint_tilt_deg`` from the nominal plane is ignored (a shore line, a
    #: wrong segmentation)
    horizon_hint_after: int = 2
    horizon_hint_tilt_deg: float = 15.0
    #: appearance in the validity check (0: off): a fit whose RANSAC inliers the learned network calls
    #: water (probability >= 0.5) for less than this share is not the water surface (a pier deck, a quay
    #: top, a flat hull: level planes at another height) and is rejected as a failed check is
    appearance_validity: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.appearance_gate < 1.0 or not 0.0 <= self.appearance_min_share <= 1.0:
            raise ConfigError("appearance_gate must be in [0, 1) and appearance_min_share in [0, 1]")
        if not 0.0 <= self.appearance_validity <= 1.0:
            raise ConfigError("appearance_validity must be in [0, 1]")
        if self.ransac_n != 3:
            raise ConfigError("ransac_n must be 3 (a plane hypothesis needs three points)")
        if self.inlier_threshold <= 0 or self.check_height <= 0 or self.check_tilt_deg <= 0:
            raise ConfigError("inlier_threshold, check_height and check_tilt_deg must be positive")
        if self.stride < 1 or self.init_frames < 0 or self.min_points < 3:
            raise ConfigError("stride >= 1, init_frames >= 0 and min_points >= 3 are required")
        if self.nominal_height <= 0:
            raise ConfigError("nominal_height must be positive")
        lo, hi = self.plausible_height
        if not 0 < lo < hi:
            raise ConfigError("plausible_height must be (low, high) with 0 < low < high")
        if self.mounting_window < 0 or self.mounting_min_frames < 0:
            raise ConfigError("mounting_window and mounting_min_frames must be >= 0")
        if self.horizon_hint_after < 0 or self.horizon_hint_tilt_deg <= 0:
            raise ConfigError("horizon_hint_after must be >= 0 and horizon_hint_tilt_deg positive")


#: Named presets. "fusedwss-paper" follows the paper (an invalid plane is replaced by the nominal plane);
#: "waterseg" keeps the previous plane for a while first, which rides out short stereo failures.
RWPS_PRESETS: dict[str, RWPSConfig] = {
    "fusedwss-paper": RWPSConfig(
        fallback="nominal",
        max_previous_age=0,
        refine="none",
        relock_frames=0,
        start="init",
        mounting_window=0,
    ),
    "waterseg": RWPSConfig(),
}


def create_rwps_config(name: str = "waterseg", **overrides: object) -> RWPSConfig:
    try:
        base = RWPS_PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown RWPS preset {name!r}; choose one of {sorted(RWPS_PRESETS)}") from None
    try:
        return dataclasses.replace(base, **overrides)  # type: ignore[arg-type]
    except TypeError as exc:
        raise ConfigError(str(exc)) from None


@dataclass
class RWPSResult:
    """One frame: accepted plane (camera frame), water mask (H, W) bool, horizon, attitude, status."""

    plane: Plane
    mask: np.ndarray
    horizon: HorizonLine
    attitude: Attitude
    status: RWPSStatus
    fit: PlaneFit | None = None
    candidates: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    points: np.ndarray | None = None  # (H, W, 3) the camera-frame points the frame was fitted on
    #: the learned mounting after this frame (None while learning is off), and where the nominal plane
    #: comes from: "configured", "learned" (the mounting estimate) or "imu"
    mounting: Mounting | None = None
    nominal: str = "configured"
    #: which plane the frame uses: "fit" (this frame's, accepted), "previous" (the kept one), "hint" (the
    #: fallback given the seen horizon's attitude) or "nominal" (the configured / learned / IMU plane)
    source: str = "fit"
    #: whether this frame's RANSAC candidates were gated by the learned water probability
    #: (``appearance_gate``), and the learned water share of the fit's inliers (``appearance_validity``;
    #: None when not checked)
    gated: bool = False
    inlier_water: float | None = None

    @property
    def ok(self) -> bool:
        return self.status in (RWPSStatus.OK, RWPSStatus.INITIALISING)


def planes_agree(a: Plane, b: Plane, height: float, tilt_deg: float) -> bool:
    """The validity check: offsets within ``height`` m and normals within ``tilt_deg`` degrees (not cosines)."""
    return abs(a.d - b.d) <= height and math.degrees(a.angle_to(b)) <= tilt_deg
