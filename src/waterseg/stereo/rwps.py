"""RWPS: RANSAC water-plane segmentation with a temporal prior and a validity check (FusedWSS), and
NHLE: the horizon line and roll / pitch / height from the plane normal.

Per frame: candidate points (first frame: below the nominal horizon; later: the previous water mask AND
below the previous horizon with a margin; beyond a maximum depth dropped) -> RANSAC plane -> validity
check against the previous and the nominal plane (height within ``check_height`` m and tilt within
``check_tilt_deg`` degrees of either) -> accepted plane (or a fallback) -> water mask (pixels whose 3D
point is within ``inlier_threshold`` of the plane, below the horizon) -> horizon and attitude.

How it starts (``start``):

- ``"data"`` (the ``waterseg`` preset; beyond the paper): the data is trusted from the first frame. A fit
  is *plausible* when the camera is ``plausible_height`` (0.3-10 m) above it and its normal is within
  ``plausible_tilt_deg`` (20 deg) of the gravity guess (the configured roll / pitch, or the IMU); the
  configured height is never a veto. The first plausible fit is used at once; later fits must pass the
  validity check against the previous plane (or the nominal one), and ``relock_frames`` consecutive
  plausible fits that agree with each other re-lock it (a wrong first lock is undone so, within 3 frames).
- ``"init"`` (the ``fusedwss-paper`` preset, as the paper): the first ``init_frames`` frames are an
  initialisation phase whose fits must lie near the configured nominal plane; their median becomes the
  nominal plane.

The mounting (the camera's height above the water and its mount roll / pitch) is learned online as slow
states: a Hann-weighted mean of the confirmed planes' attitude over the last ``mounting_window`` frames,
which averages out the boat's wave motion (:class:`MountingEstimator`). Once it rests on
``mounting_min_frames`` frames it is the nominal plane (the one used when stereo fails: calm water,
night) instead of the configured guess, and ``RWPSResult.mounting`` reports it. An IMU attitude passed to
:meth:`RWPS.step` gives roll and pitch for the nominal plane (``nominal_source="imu"``). State is
explicit: :meth:`RWPS.reset` at each new sequence (the mounting restarts from the one handed in, unless
``reset(keep_mounting=True)``); a rerun from a reset is bit-identical.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from waterseg.geometry.horizon import (
    attitude_from_plane,
    below_horizon,
    horizon_from_plane,
    plane_from_attitude,
    plane_from_horizon,
)
from waterseg.geometry.plane import PlaneFit, fit_plane_ransac
from waterseg.geometry.stereo import disparity_to_points
from waterseg.stereo.disparity_plane import median_plane, refine_in_disparity
from waterseg.stereo.mounting import Mounting, MountingEstimator, period_mean
from waterseg.stereo.rwps_config import (
    RWPS_PRESETS,
    RWPSConfig,
    RWPSResult,
    RWPSStatus,
    create_rwps_config,
    planes_agree,
)
from waterseg.types import Attitude, HorizonLine, Plane, StereoCalibration

__all__ = [
    "RWPS",
    "RWPS_PRESETS",
    "Mounting",
    "MountingEstimator",
    "RWPSConfig",
    "RWPSResult",
    "RWPSStatus",
    "create_rwps_config",
    "period_mean",
    "planes_agree",
    "refine_in_disparity",
]


class RWPS:
    """Stateful water-plane tracker. ``step(points_cam, K)`` per frame; ``reset()`` per sequence."""

    def __init__(self, config: RWPSConfig | None = None, mounting: Mounting | None = None) -> None:
        """``mounting``: a mounting learned before (``--mounting FILE``), the start of the estimate."""
        self.config = config or RWPSConfig()
        self._prior_mounting = mounting
        self._mounting = MountingEstimator(self.config.mounting_window, mounting)
        self._grid_key: tuple[int, int, int] | None = None
        self._grid_uv: tuple[np.ndarray, np.ndarray] = (np.empty((0, 0), int), np.empty((0, 0), int))
        self.reset()

    def reset(self, keep_mounting: bool = False) -> None:
        """A new sequence: everything restarts from the config and the mounting handed in (so a rerun
        from a reset is bit-identical); ``keep_mounting`` keeps what was learned (the same camera)."""
        cfg = self.config
        if not keep_mounting:
            self._mounting = MountingEstimator(cfg.mounting_window, self._prior_mounting)
        self._config_nominal = plane_from_attitude(
            Attitude.from_degrees(cfg.nominal_roll_deg, cfg.nominal_pitch_deg, cfg.nominal_height)
        )
        self._nominal = self._config_nominal
        self._nominal_source = "configured"
        self._learned_nominal()
        self._init_planes: list[Plane] = []
        self._rejected: list[Plane] = []
        self._previous: Plane | None = None
        self._previous_age = 0
        self._prev_mask: np.ndarray | None = None
        self._prev_horizon: HorizonLine | None = None
        self._hint: Plane | None = None
        self._hint_used = False
        self._source = "nominal"
        self._frame = 0
        self._rng = np.random.default_rng(cfg.seed)
        self.gated = False  # whether the last frame's candidates were gated by the learned water probability
        #: the share of the last fit's inliers the learned network calls water (with appearance_validity)
        self.inlier_water: float | None = None

    @property
    def nominal_plane(self) -> Plane:
        return self._nominal

    @property
    def initialising(self) -> bool:
        cfg = self.config
        return cfg.start == "init" and cfg.nominal_source == "init" and self._frame < cfg.init_frames

    @property
    def mounting(self) -> Mounting | None:
        """The mounting learned so far (None while learning is off or before the first confirmed plane)."""
        return self._mounting.estimate() if self.config.mounting_window > 0 else None

    def _learned_nominal(self) -> None:
        """The nominal plane from the learned mounting, once it rests on enough frames."""
        cfg = self.config
        m = self.mounting
        learned = m is not None and cfg.mounting_window > 0 and m.frames >= max(cfg.mounting_min_frames, 1)
        if learned and m is not None and self._nominal_source != "imu":
            self._nominal = plane_from_attitude(m.attitude())
            self._nominal_source = "learned"

    # -- public steps ----------------------------------------------------------------------------
    def step_disparity(
        self,
        disparity: np.ndarray,
        calibration: StereoCalibration,
        imu: Attitude | None = None,
        water_prob: np.ndarray | None = None,
        horizon_hint: HorizonLine | None = None,
    ) -> RWPSResult:
        """One frame from a disparity map (H, W) of the rectified left camera (NaN = invalid)."""
        t0 = time.perf_counter()
        assert calibration.Q is not None
        pts = disparity_to_points(disparity, calibration.Q)
        K = calibration.rectified.K
        fB = float(K[0, 0]) * calibration.baseline
        res = self.step(
            pts,
            K,
            imu,
            disparity=disparity,
            focal_baseline=fB,
            water_prob=water_prob,
            horizon_hint=horizon_hint,
        )
        res.timings["points"] = time.perf_counter() - t0 - sum(res.timings.values())
        return res

    def step(
        self,
        points_cam: np.ndarray,
        K: np.ndarray,
        imu: Attitude | None = None,
        disparity: np.ndarray | None = None,
        focal_baseline: float | None = None,
        water_prob: np.ndarray | None = None,
        horizon_hint: HorizonLine | None = None,
    ) -> RWPSResult:
        """One frame. points_cam: (H, W, 3) rectified left-camera points (NaN where stereo failed).
        K: (3, 3) rectified camera matrix. imu: the camera's attitude from an IMU, if any.
        disparity (H, W) and focal_baseline (f * B, px m) enable the disparity-space refinement.
        water_prob (H, W): a learned water probability, the candidates' gate when ``appearance_gate`` > 0
        (``stages``: the result's ``gated`` says whether it was applied). horizon_hint: a horizon seen in
        the image now (the learned network's water-sky boundary), the fallback plane's attitude where the
        plane is lost and no IMU is given (the result's ``nominal`` is then "appearance")."""
        cfg = self.config
        pts = np.asarray(points_cam)
        if pts.ndim != 3 or pts.shape[2] != 3:
            raise ValueError(f"points_cam must have shape (H, W, 3), got {pts.shape}")
        h, w = pts.shape[:2]
        wp = None
        if water_prob is not None and (cfg.appearance_gate > 0 or cfg.appearance_validity > 0):
            wp = np.asarray(water_prob)
            if wp.shape != (h, w):
                raise ValueError(f"water_prob must have shape {(h, w)}, got {wp.shape}")
        timings: dict[str, float] = {}
        t = time.perf_counter()
        if imu is not None and (cfg.nominal_source == "imu" or cfg.start == "data"):
            self._nominal_from_imu(imu)
        self._hint = None
        self._hint_used = False
        self._source = "nominal"
        if horizon_hint is not None and self._nominal_source != "imu":
            hinted = plane_from_horizon(horizon_hint, K, self._nominal.d)
            if math.degrees(hinted.angle_to(self._nominal)) <= cfg.horizon_hint_tilt_deg:
                self._hint = hinted
        cand_pts, cand_uvd, cand_wp = self._candidates(pts, K, disparity, focal_baseline, wp)
        timings["candidates"] = time.perf_counter() - t
        t = time.perf_counter()
        fit = self._fit(cand_pts, cand_uvd, K, focal_baseline, cand_wp)
        timings["ransac"] = time.perf_counter() - t
        t = time.perf_counter()  # validity
        plane, status = self._accept(fit, imu)
        if status == RWPSStatus.OK and self.config.mounting_window > 0:
            self._mounting.update(attitude_from_plane(plane), imu)
            if imu is None:
                self._learned_nominal()
        timings["validity"] = time.perf_counter() - t
        t = time.perf_counter()  # water mask and NHLE
        horizon = horizon_from_plane(plane, K)
        n = plane.normal
        dist = pts[..., 0] * n[0] + pts[..., 1] * n[1] + pts[..., 2] * n[2] + plane.d
        with np.errstate(invalid="ignore"):
            mask = np.abs(dist) < cfg.inlier_threshold
        mask &= below_horizon(horizon, (h, w))
        attitude = attitude_from_plane(plane)
        timings["mask_nhle"] = time.perf_counter() - t
        self._prev_mask = mask
        self._prev_horizon = horizon
        self._frame += 1
        return RWPSResult(
            plane,
            mask,
            horizon,
            attitude,
            status,
            fit,
            int(cand_pts.shape[0]),
            timings,
            pts,
            self.mounting,
            "appearance" if self._hint_used else self._nominal_source,
            self._source,
            self.gated,
            self.inlier_water,
        )

    def _nominal_from_imu(self, imu: Attitude) -> None:
        """The IMU gives the hull's roll and pitch now; the learned mount offset turns it into the camera's,
        the learned (or last confirmed) height completes the nominal plane."""
        cfg = self.config
        m = self.mounting
        height = (
            m.height
            if m is not None and m.frames >= max(cfg.mounting_min_frames, 1)
            else (self._previous.d if self._previous is not None else cfg.nominal_height)
        )
        roll, pitch = imu.roll_deg, imu.pitch_deg
        if m is not None and m.imu_roll_offset_deg is not None and m.imu_pitch_offset_deg is not None:
            roll, pitch = roll + m.imu_roll_offset_deg, pitch + m.imu_pitch_offset_deg
        else:
            roll, pitch = roll + cfg.nominal_roll_deg, pitch + cfg.nominal_pitch_deg
        self._nominal = plane_from_attitude(Attitude.from_degrees(roll, pitch, height))
        self._nominal_source = "imu"

    def _candidates(
        self,
        pts: np.ndarray,
        K: np.ndarray,
        disparity: np.ndarray | None,
        focal_baseline: float | None,
        wp: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """The RANSAC candidates (every ``stride``-th pixel): below the previous horizon (or the nominal
        one) by the margin, within the depth range, inside the previous water mask when that leaves
        enough, gated by the learned water probability when asked. (their points, their (u, v, d) for the
        disparity refinement or None, their water probability or None)."""
        cfg = self.config
        h, w = pts.shape[:2]
        use_prior = self._prev_horizon is not None and self._previous is not None
        horizon_ref = self._prev_horizon if use_prior else horizon_from_plane(self._nominal, K)
        assert horizon_ref is not None
        s = cfg.stride
        sub = pts[::s, ::s]
        vv, uu = self._grid(h, w, s)
        below = horizon_ref.signed_distance(uu, vv) > cfg.horizon_margin_px  # pixel centres
        z = sub[..., 2]
        with np.errstate(invalid="ignore"):
            near = (z > cfg.min_depth) & (z < cfg.max_depth)
        cand = below & near
        if use_prior and cfg.prior_from_mask and self._prev_mask is not None:
            prior = cand & self._prev_mask[::s, ::s]
            if np.count_nonzero(prior) >= cfg.min_points:  # a shrunken mask must not starve the fit
                cand = prior
        self.gated = False
        self.inlier_water = None
        if wp is not None and cfg.appearance_gate > 0:
            gated = cand & (wp[::s, ::s] >= cfg.appearance_gate)
            n_gated = int(np.count_nonzero(gated))
            if n_gated >= max(cfg.min_points, cfg.appearance_min_share * np.count_nonzero(cand)):
                cand = gated
                self.gated = True
        idx = np.flatnonzero(cand)  # one gather per array (a flat take is twice a strided mask's speed)
        cand_uvd = None
        if cfg.refine == "disparity" and disparity is not None and focal_baseline is not None:
            cand_uvd = np.empty((idx.size, 3))
            cand_uvd[:, 0] = uu.ravel()[idx]
            cand_uvd[:, 1] = vv.ravel()[idx]
            cand_uvd[:, 2] = np.ascontiguousarray(np.asarray(disparity)[::s, ::s]).ravel()[idx]
        cand_wp = np.ascontiguousarray(wp[::s, ::s]).ravel()[idx] if wp is not None else None
        flat = np.ascontiguousarray(sub).reshape(-1, 3)
        return np.take(flat, idx, axis=0).astype(np.float64), cand_uvd, cand_wp

    def _grid(self, h: int, w: int, s: int) -> tuple[np.ndarray, np.ndarray]:
        """(rows, columns) of the candidates' pixels, read-only and kept for the image size."""
        if self._grid_key != (h, w, s):
            vv, uu = np.mgrid[0:h:s, 0:w:s]
            vv.flags.writeable = uu.flags.writeable = False
            self._grid_key, self._grid_uv = (h, w, s), (vv, uu)
        return self._grid_uv

    def _fit(
        self,
        cand_pts: np.ndarray,
        cand_uvd: np.ndarray | None,
        K: np.ndarray,
        focal_baseline: float | None,
        cand_wp: np.ndarray | None,
    ) -> PlaneFit | None:
        """RANSAC on the candidates, refined in disparity space when asked; with ``appearance_validity``,
        a fit whose inliers the network does not see as water fails."""
        cfg = self.config
        if cand_pts.shape[0] < cfg.min_points:
            return None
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
        if fit.success and cand_wp is not None and cfg.appearance_validity > 0:
            inl = fit.inliers
            share = float(np.mean(cand_wp[inl] >= 0.5)) if np.any(inl) else 0.0
            self.inlier_water = share
            if share < cfg.appearance_validity:  # not the water: a failed check
                fit = dataclasses.replace(
                    fit, plane=None, success=False, reason=f"appearance: {share:.0%} of the inliers water"
                )
        return fit

    # -- internals -------------------------------------------------------------------------------
    def _accept(self, fit: PlaneFit | None, imu: Attitude | None) -> tuple[Plane, RWPSStatus]:
        cfg = self.config
        fitted = fit.plane if fit is not None and fit.success else None
        if self.initialising:
            ok = fitted is not None and self._plausible(fitted)
            if ok and fitted is not None:
                self._init_planes.append(fitted)
                if self._frame + 1 >= cfg.init_frames:
                    self._nominal = median_plane(self._init_planes)
                self._set_previous(fitted)
                self._source = "fit"
                return fitted, RWPSStatus.INITIALISING
            if self._frame + 1 >= cfg.init_frames and self._init_planes:
                self._nominal = median_plane(self._init_planes)
            return self._fallback(RWPSStatus.NO_POINTS if fitted is None else RWPSStatus.INITIALISING)
        if fitted is not None and cfg.start == "data" and self._previous is None:
            # the first plausible fit is used at once: the data, not the configured mounting, decides
            if self._plausible(fitted):
                self._set_previous(fitted)
                self._source = "fit"
                return fitted, RWPSStatus.OK
            return self._fallback(None)
        if fitted is not None:
            refs = [self._nominal] + ([self._previous] if self._previous is not None else [])
            if any(planes_agree(fitted, r, cfg.check_height, cfg.check_tilt_deg) for r in refs):
                self._set_previous(fitted)
                self._source = "fit"
                return fitted, RWPSStatus.OK
            if cfg.relock_frames > 0 and self._plausible(fitted):
                if self._rejected and not planes_agree(
                    fitted, self._rejected[-1], cfg.check_height, cfg.check_tilt_deg
                ):
                    self._rejected.clear()
                self._rejected.append(fitted)
                if len(self._rejected) >= cfg.relock_frames:
                    self._set_previous(fitted)
                    self._source = "fit"
                    return fitted, RWPSStatus.OK
            else:
                self._rejected.clear()
        not_water = fit is not None and fit.reason.startswith("appearance")
        return self._fallback(RWPSStatus.NO_POINTS if fitted is None and not not_water else None)

    def _plausible(self, plane: Plane) -> bool:
        cfg = self.config
        if cfg.start == "data":  # a loose prior: any height a boat's camera may have, near the gravity guess
            lo, hi = cfg.plausible_height
            guess = self._nominal if self._nominal_source == "imu" else self._config_nominal
            return lo <= plane.d <= hi and math.degrees(plane.angle_to(guess)) <= cfg.plausible_tilt_deg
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
        hint = self._hint
        if hint is not None and (self._previous is None or self._previous_age + 1 >= cfg.horizon_hint_after):
            self._previous_age += 1
            self._hint_used = True
            self._source = "hint"
            kept = cfg.fallback == "previous" and self._previous is not None
            return hint, status or (
                RWPSStatus.PREVIOUS
                if kept and self._previous_age <= cfg.max_previous_age
                else RWPSStatus.NOMINAL
            )
        if (
            cfg.fallback == "previous"
            and self._previous is not None
            and self._previous_age < cfg.max_previous_age
            # an IMU knows the boat's attitude now; a kept plane only knows it as it was
            and not (self._nominal_source == "imu" and cfg.start == "data")
        ):
            self._previous_age += 1
            self._source = "previous"
            return self._previous, status or RWPSStatus.PREVIOUS
        self._previous_age += 1
        self._source = "nominal"
        return self._nominal, status or RWPSStatus.NOMINAL
