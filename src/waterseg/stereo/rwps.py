"""RWPS: RANSAC water-plane segmentation with a temporal prior and a validity check (FusedWSS), and
NHLE: the horizon line and roll / pitch / height from the plane normal.

Per frame: candidate points (first frame: below the nominal horizon; later: the previous water mask AND
below the previous horizon with a margin; beyond a maximum depth dropped) -> RANSAC plane -> validity
check against the previous and the nominal plane (height within ``check_height`` m and tilt within
``check_tilt_deg`` degrees of either) -> accepted plane (or a fallback) -> water mask (pixels whose 3D
point is within ``inlier_threshold`` of the plane, below the horizon) -> horizon and attitude.

The nominal plane comes from the config (camera height, roll, pitch), from the first ``init_frames``
frames (an initialisation phase: the median of their fits), or from an IMU attitude passed to
:meth:`RWPS.step` (beyond the paper: IMU roll and pitch then also give the horizon when stereo has
nothing). State is explicit: :meth:`RWPS.reset` at each new sequence; a rerun from a reset is
bit-identical.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from enum import Enum
from typing import Literal

import numpy as np

from waterseg.errors import ConfigError
from waterseg.geometry.horizon import attitude_from_plane, horizon_from_plane, plane_from_attitude
from waterseg.geometry.plane import PlaneFit, fit_plane_ransac
from waterseg.geometry.stereo import disparity_to_points
from waterseg.types import Attitude, HorizonLine, Plane, StereoCalibration

__all__ = ["RWPS", "RWPS_PRESETS", "RWPSConfig", "RWPSResult", "RWPSStatus", "create_rwps_config"]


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

    def __post_init__(self) -> None:
        if self.ransac_n != 3:
            raise ConfigError("ransac_n must be 3 (a plane hypothesis needs three points)")
        if self.inlier_threshold <= 0 or self.check_height <= 0 or self.check_tilt_deg <= 0:
            raise ConfigError("inlier_threshold, check_height and check_tilt_deg must be positive")
        if self.stride < 1 or self.init_frames < 0 or self.min_points < 3:
            raise ConfigError("stride >= 1, init_frames >= 0 and min_points >= 3 are required")
        if self.nominal_height <= 0:
            raise ConfigError("nominal_height must be positive")


#: Named presets. "fusedwss-paper" follows the paper (an invalid plane is replaced by the nominal plane);
#: "waterseg" keeps the previous plane for a while first, which rides out short stereo failures.
RWPS_PRESETS: dict[str, RWPSConfig] = {
    "fusedwss-paper": RWPSConfig(fallback="nominal", max_previous_age=0, refine="none", relock_frames=0),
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

    @property
    def ok(self) -> bool:
        return self.status in (RWPSStatus.OK, RWPSStatus.INITIALISING)


def planes_agree(a: Plane, b: Plane, height: float, tilt_deg: float) -> bool:
    """The validity check: offsets within ``height`` m and normals within ``tilt_deg`` degrees (not cosines)."""
    return abs(a.d - b.d) <= height and math.degrees(a.angle_to(b)) <= tilt_deg


class RWPS:
    """Stateful water-plane tracker. ``step(points_cam, K)`` per frame; ``reset()`` per sequence."""

    def __init__(self, config: RWPSConfig | None = None) -> None:
        self.config = config or RWPSConfig()
        self.reset()

    def reset(self) -> None:
        cfg = self.config
        self._config_nominal = plane_from_attitude(
            Attitude.from_degrees(cfg.nominal_roll_deg, cfg.nominal_pitch_deg, cfg.nominal_height)
        )
        self._nominal = self._config_nominal
        self._init_planes: list[Plane] = []
        self._rejected: list[Plane] = []
        self._previous: Plane | None = None
        self._previous_age = 0
        self._prev_mask: np.ndarray | None = None
        self._prev_horizon: HorizonLine | None = None
        self._frame = 0
        self._rng = np.random.default_rng(cfg.seed)

    @property
    def nominal_plane(self) -> Plane:
        return self._nominal

    @property
    def initialising(self) -> bool:
        return self.config.nominal_source == "init" and self._frame < self.config.init_frames

    # -- public steps ----------------------------------------------------------------------------
    def step_disparity(
        self, disparity: np.ndarray, calibration: StereoCalibration, imu: Attitude | None = None
    ) -> RWPSResult:
        """One frame from a disparity map (H, W) of the rectified left camera (NaN = invalid)."""
        t0 = time.perf_counter()
        assert calibration.Q is not None
        pts = disparity_to_points(disparity, calibration.Q)
        K = calibration.rectified.K
        fB = float(K[0, 0]) * calibration.baseline
        res = self.step(pts, K, imu, disparity=disparity, focal_baseline=fB)
        res.timings["points"] = time.perf_counter() - t0 - sum(res.timings.values())
        return res

    def step(
        self,
        points_cam: np.ndarray,
        K: np.ndarray,
        imu: Attitude | None = None,
        disparity: np.ndarray | None = None,
        focal_baseline: float | None = None,
    ) -> RWPSResult:
        """One frame. points_cam: (H, W, 3) rectified left-camera points (NaN where stereo failed).
        K: (3, 3) rectified camera matrix. imu: the camera's attitude from an IMU, if any.
        disparity (H, W) and focal_baseline (f * B, px m) enable the disparity-space refinement."""
        cfg = self.config
        pts = np.asarray(points_cam)
        if pts.ndim != 3 or pts.shape[2] != 3:
            raise ValueError(f"points_cam must have shape (H, W, 3), got {pts.shape}")
        h, w = pts.shape[:2]
        timings: dict[str, float] = {}
        t = time.perf_counter()
        if imu is not None and cfg.nominal_source == "imu":
            height = self._previous.d if self._previous is not None else cfg.nominal_height
            self._nominal = plane_from_attitude(Attitude(imu.roll, imu.pitch, height))
        # candidates
        use_prior = self._prev_horizon is not None and self._previous is not None
        horizon_ref = self._prev_horizon if use_prior else horizon_from_plane(self._nominal, K)
        assert horizon_ref is not None
        s = cfg.stride
        sub = pts[::s, ::s]
        vv, uu = np.mgrid[0:h:s, 0:w:s]
        below = horizon_ref.signed_distance(uu, vv) > cfg.horizon_margin_px
        z = sub[..., 2]
        with np.errstate(invalid="ignore"):
            near = (z > cfg.min_depth) & (z < cfg.max_depth)
        cand = below & near
        if use_prior and cfg.prior_from_mask and self._prev_mask is not None:
            prior = cand & self._prev_mask[::s, ::s]
            if np.count_nonzero(prior) >= cfg.min_points:  # a shrunken mask must not starve the fit
                cand = prior
        cand_pts = sub[cand].astype(np.float64)
        cand_uvd = None
        if cfg.refine == "disparity" and disparity is not None and focal_baseline is not None:
            cand_uvd = np.column_stack([uu[cand], vv[cand], np.asarray(disparity)[::s, ::s][cand]]).astype(
                np.float64
            )
        timings["candidates"] = time.perf_counter() - t
        # fit
        t = time.perf_counter()
        fit: PlaneFit | None = None
        if cand_pts.shape[0] >= cfg.min_points:
            fit = fit_plane_ransac(
                cand_pts,
                cfg.inlier_threshold,
                confidence=cfg.ransac_confidence,
                max_iterations=cfg.ransac_max_iterations,
                rng=self._rng,
            )
            if fit.success and cand_uvd is not None and focal_baseline is not None:
                refined = refine_in_disparity(cand_uvd[fit.inliers], K, focal_baseline)
                if refined is not None:
                    fit = dataclasses.replace(fit, plane=refined)
        timings["ransac"] = time.perf_counter() - t
        # validity
        t = time.perf_counter()
        plane, status = self._accept(fit, imu)
        timings["validity"] = time.perf_counter() - t
        # water mask and NHLE
        t = time.perf_counter()
        horizon = horizon_from_plane(plane, K)
        dist = pts[..., 0] * plane.normal[0] + pts[..., 1] * plane.normal[1] + pts[..., 2] * plane.normal[2]
        dist += plane.d
        with np.errstate(invalid="ignore"):
            mask = np.abs(dist) < cfg.inlier_threshold
        u = np.arange(w, dtype=np.float64)[None, :]
        v = np.arange(h, dtype=np.float64)[:, None]
        mask &= horizon.signed_distance(u, v) > 0
        attitude = attitude_from_plane(plane)
        timings["mask_nhle"] = time.perf_counter() - t
        self._prev_mask = mask
        self._prev_horizon = horizon
        self._frame += 1
        return RWPSResult(plane, mask, horizon, attitude, status, fit, int(cand_pts.shape[0]), timings, pts)

    # -- internals -------------------------------------------------------------------------------
    def _accept(self, fit: PlaneFit | None, imu: Attitude | None) -> tuple[Plane, RWPSStatus]:
        cfg = self.config
        fitted = fit.plane if fit is not None and fit.success else None
        if self.initialising:
            ok = fitted is not None and self._plausible(fitted)
            if ok and fitted is not None:
                self._init_planes.append(fitted)
                if self._frame + 1 >= cfg.init_frames:
                    self._nominal = _median_plane(self._init_planes)
                self._set_previous(fitted)
                return fitted, RWPSStatus.INITIALISING
            if self._frame + 1 >= cfg.init_frames and self._init_planes:
                self._nominal = _median_plane(self._init_planes)
            return self._fallback(RWPSStatus.NO_POINTS if fitted is None else RWPSStatus.INITIALISING)
        if fitted is not None:
            refs = [self._nominal] + ([self._previous] if self._previous is not None else [])
            if any(planes_agree(fitted, r, cfg.check_height, cfg.check_tilt_deg) for r in refs):
                self._set_previous(fitted)
                return fitted, RWPSStatus.OK
            if cfg.relock_frames > 0 and self._plausible(fitted):
                if self._rejected and not planes_agree(
                    fitted, self._rejected[-1], cfg.check_height, cfg.check_tilt_deg
                ):
                    self._rejected.clear()
                self._rejected.append(fitted)
                if len(self._rejected) >= cfg.relock_frames:
                    self._set_previous(fitted)
                    return fitted, RWPSStatus.OK
            else:
                self._rejected.clear()
        return self._fallback(RWPSStatus.NO_POINTS if fitted is None else None)

    def _plausible(self, plane: Plane) -> bool:
        cfg = self.config
        return (
            math.degrees(plane.angle_to(self._config_nominal)) <= cfg.init_tilt_deg
            and abs(plane.d - cfg.nominal_height) <= cfg.init_height_ratio * cfg.nominal_height
        )

    def _set_previous(self, plane: Plane) -> None:
        self._previous = plane
        self._previous_age = 0
        self._rejected.clear()

    def _fallback(self, status: RWPSStatus | None) -> tuple[Plane, RWPSStatus]:
        cfg = self.config
        if (
            cfg.fallback == "previous"
            and self._previous is not None
            and self._previous_age < cfg.max_previous_age
        ):
            self._previous_age += 1
            return self._previous, status or RWPSStatus.PREVIOUS
        self._previous_age += 1
        return self._nominal, status or RWPSStatus.NOMINAL


def refine_in_disparity(
    uvd: np.ndarray, K: np.ndarray, focal_baseline: float, rounds: int = 3
) -> Plane | None:
    """Least-squares plane d = a u + b v + c through (u, v, disparity) samples (M, 3), trimmed at 3 MAD,
    returned as the 3D plane in the rectified camera frame (normal up, d = height).

    For rectified stereo a 3D plane is exactly a plane in (u, v, d): substituting u = f X / Z + cx,
    v = f Y / Z + cy, d = f B / Z gives (a f) X + (b f) Y + (a cx + b cy + c) Z - f B = 0.
    """
    if uvd.shape[0] < 10:
        return None
    if uvd.shape[0] > 20000:  # 2e4 samples pin a 3-parameter plane down far below the stereo noise
        uvd = uvd[:: uvd.shape[0] // 20000]
    A = np.column_stack([uvd[:, 0], uvd[:, 1], np.ones(len(uvd))])
    y = uvd[:, 2]
    keep = np.isfinite(y)
    coef = None
    for _ in range(rounds):
        if keep.sum() < 10:
            return None
        coef, *_ = np.linalg.lstsq(A[keep], y[keep], rcond=None)
        r = y - A @ coef
        mad = float(np.median(np.abs(r[keep]))) * 1.4826
        new = np.isfinite(r) & (np.abs(r) <= 3.0 * max(mad, 1e-3))
        if np.array_equal(new, keep):
            break
        keep = new
    if coef is None:
        return None
    a, b, c = (float(v) for v in coef)
    f = float(K[0, 0])
    cx, cy = float(K[0, 2]), float(K[1, 2])
    n = np.array([a * f, b * f * (K[0, 0] / K[1, 1]), a * cx + b * cy + c])
    norm = float(np.linalg.norm(n))
    if not math.isfinite(norm) or norm == 0:
        return None
    # n . X - f B = 0  ->  flip so the camera (origin) is on the positive side
    return Plane(-n / norm, focal_baseline / norm)


def _median_plane(planes: list[Plane]) -> Plane:
    normals = np.array([p.normal for p in planes])
    n = np.median(normals, axis=0)
    return Plane(n / np.linalg.norm(n), float(np.median([p.d for p in planes])))
