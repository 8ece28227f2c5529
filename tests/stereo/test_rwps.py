"""RWPS + NHLE on simulated sequences: temporal prior, validity check, fallbacks, recovery, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from waterseg import Attitude, ConfigError, Plane
from waterseg.classes import Label
from waterseg.geometry import compute_disparity, create_sgbm_config, disparity_to_points
from waterseg.geometry.horizon import horizon_from_plane, plane_from_attitude
from waterseg.sim import Simulator, create_config
from waterseg.stereo import RWPS, RWPSStatus, create_rwps_config
from waterseg.stereo.rwps import planes_agree, refine_in_disparity


def _sim(preset="harbour-day", frames=40, seed=2, size=(320, 240)):
    cfg = create_config(preset, frames=frames, seed=seed)
    cfg = dataclasses.replace(
        cfg,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(cfg.camera, width=size[0], height=size[1]),
    )
    return Simulator(cfg)


def _true_disparity(f):
    return np.where(f.labels == Label.SKY, np.nan, f.disparity).astype(np.float32)


def _hz_err(res, f):
    u = np.arange(0, f.labels.shape[1], 8.0)
    return float(np.sqrt(np.mean((res.horizon.v_at(u) - f.horizon.v_at(u)) ** 2)))


@pytest.fixture(scope="module")
def sequence():
    sim = _sim()
    return [sim.frame(i) for i in range(0, 40, 2)]


def test_temporal_prior_follows_a_rolling_boat(sequence):
    rwps = RWPS(create_rwps_config("waterseg", nominal_height=1.4))
    rolls = []
    for f in sequence:
        res = rwps.step_disparity(_true_disparity(f), f.calibration)
        assert res.status == RWPSStatus.OK  # the first plausible plane is used at once
        # NHLE from the plane: horizon, roll, pitch and height match the truth at every attitude
        assert _hz_err(res, f) < 0.2
        assert abs(res.attitude.roll_deg - f.attitude.roll_deg) < 0.02
        assert abs(res.attitude.pitch_deg - f.attitude.pitch_deg) < 0.02
        assert abs(res.attitude.height - f.attitude.height) < 0.005
        water = f.labels == Label.WATER
        assert (res.mask & water).sum() / water.sum() > 0.95
        # the plane mask leaks only into what lies within the threshold of the water (boat bottoms, quay feet)
        assert (res.mask & ~water).sum() < 0.02 * res.mask.sum()
        rolls.append(f.attitude.roll_deg)
        assert set(res.timings) >= {"candidates", "ransac", "validity", "mask_nhle", "points"}
    assert np.ptp(rolls) > 2.0  # the sequence really rolls


@pytest.mark.slow
def test_rwps_on_sgbm_disparity():
    sim = _sim(size=(640, 480))
    rwps = RWPS(create_rwps_config("waterseg", nominal_height=1.4))
    sgbm = create_sgbm_config("fusedwss-modd2", 640)
    errs = []
    for i in range(0, 30, 3):
        f = sim.frame(i)
        res = rwps.step_disparity(compute_disparity(f.left, f.right, sgbm), f.calibration)
        errs.append(
            (
                _hz_err(res, f),
                abs(res.attitude.roll_deg - f.attitude.roll_deg),
                abs(res.attitude.height - f.attitude.height),
            )
        )
    e = np.array(errs)
    assert np.median(e[:, 0]) < 3.0 and np.median(e[:, 1]) < 0.3 and np.median(e[:, 2]) < 0.05


def test_fallback_and_recovery_when_disparity_is_empty(sequence):
    rwps = RWPS(create_rwps_config("waterseg", nominal_height=1.4, max_previous_age=3))
    statuses = []
    for i, f in enumerate(sequence):
        disp = _true_disparity(f) if not 8 <= i < 13 else np.full(f.disparity.shape, np.nan, np.float32)
        res = rwps.step_disparity(disp, f.calibration)
        statuses.append(res.status)
        if 8 <= i < 13:
            assert res.candidates == 0 and res.fit is None
    assert statuses[8:11] == [RWPSStatus.NO_POINTS] * 3
    # the previous plane is kept for max_previous_age frames, then the nominal plane (from initialisation)
    assert rwps.nominal_plane.d == pytest.approx(1.4, abs=0.2)
    # the boat rolled past the 5 degree check during the gap: consistent fits re-lock the tracker
    assert statuses[-1] == RWPSStatus.OK
    relock = next(i for i in range(13, len(statuses)) if statuses[i] == RWPSStatus.OK)
    assert relock <= 13 + 3 - 1


def test_paper_preset_uses_the_nominal_plane():
    sim = _sim(frames=12)
    rwps = RWPS(create_rwps_config("fusedwss-paper", nominal_height=1.4))
    for i in range(6):
        f = sim.frame(i)
        rwps.step_disparity(_true_disparity(f), f.calibration)
    f = sim.frame(6)
    res = rwps.step_disparity(np.full(f.disparity.shape, np.nan, np.float32), f.calibration)
    assert res.status == RWPSStatus.NO_POINTS and res.plane == rwps.nominal_plane


def test_reset_gives_bit_identical_results(sequence):
    rwps = RWPS(create_rwps_config("waterseg", nominal_height=1.4))

    def run():
        out = []
        for f in sequence[:8]:
            r = rwps.step_disparity(_true_disparity(f), f.calibration)
            out.append((r.plane.normal.copy(), r.plane.d, r.mask.copy(), r.status))
        return out

    a = run()
    rwps.reset()
    b = run()
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x[0], y[0]) and x[1] == y[1] and np.array_equal(x[2], y[2]) and x[3] == y[3]


def test_quay_wall_filling_the_view_is_not_water():
    """Most candidates lie on a vertical wall 6 m ahead: RANSAC finds the wall; the validity check rejects it."""
    K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
    h, w = 240, 320
    level = Plane.horizontal(1.4)
    rwps = RWPS(create_rwps_config("waterseg", nominal_source="config", nominal_height=1.4))
    v, u = np.mgrid[0:h, 0:w].astype(float)
    rays = np.stack([(u - 160) / 300, (v - 120) / 300, np.ones_like(u)], axis=-1)

    def frame(wall: bool):
        t_water = np.where(rays[..., 1] > 0, 1.4 / np.maximum(rays[..., 1], 1e-9), np.inf)
        t = t_water.copy()
        if wall:
            t = np.minimum(t, 6.0)  # the wall plane z = 6 m
        pts = rays * np.where(np.isfinite(t), t, np.nan)[..., None]
        return pts

    ok = rwps.step(frame(False), K)
    assert ok.status == RWPSStatus.OK and planes_agree(ok.plane, level, 0.01, 0.1)
    res = rwps.step(frame(True), K)
    assert res.fit is not None and res.fit.success
    assert np.degrees(res.fit.plane.angle_to(level)) > 45  # the fit found the wall ...
    assert res.status in (RWPSStatus.PREVIOUS, RWPSStatus.NOMINAL)  # ... which the check rejected
    assert planes_agree(res.plane, level, 0.01, 0.1)
    wall_rows = rays[..., 1] * 6.0 < 1.4 - 0.15  # pixels of the wall more than the threshold above water
    assert not res.mask[wall_rows].any()


def test_imu_gives_the_horizon_when_stereo_has_nothing():
    K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
    rwps = RWPS(create_rwps_config("fusedwss-paper", nominal_source="imu", nominal_height=1.2))
    empty = np.full((240, 320, 3), np.nan)
    imu = Attitude.from_degrees(3.0, -2.0, 0.0)
    res = rwps.step(empty, K, imu=imu)
    assert res.status == RWPSStatus.NO_POINTS
    assert res.attitude.roll_deg == pytest.approx(3.0) and res.attitude.pitch_deg == pytest.approx(-2.0)
    expect = horizon_from_plane(plane_from_attitude(Attitude(imu.roll, imu.pitch, 1.2)), K)
    assert res.horizon.v_at(10.0) == pytest.approx(expect.v_at(10.0))


def test_refine_in_disparity_is_exact_for_a_plane():
    sim = _sim(frames=3)
    f = sim.frame(1)
    water = f.labels == Label.WATER
    v, u = np.nonzero(water)
    uvd = np.column_stack([u, v, f.disparity[water]]).astype(float)
    K = f.calibration.rectified.K
    plane = refine_in_disparity(uvd, K, K[0, 0] * f.calibration.baseline)
    assert plane is not None and planes_agree(plane, f.plane, 1e-4, 1e-3)
    pts = disparity_to_points(_true_disparity(f), f.calibration.Q)
    assert np.nanmax(np.abs(pts[water] @ plane.normal + plane.d)) < 1e-3


def test_refine_in_disparity_is_the_trimmed_least_squares_fit():
    # noisy samples of d = a u + b v + c with 10 % gross outliers: the result is numpy's SVD least squares
    # on the samples within 3 MAD of that fit (the trimming rounds converge), to float precision
    rng = np.random.default_rng(4)
    n = 6000
    u, v = rng.uniform(0, 640, n), rng.uniform(250, 480, n)
    d = 0.002 * u + 0.21 * v - 40.0 + rng.normal(0, 0.3, n)
    d[: n // 10] += rng.uniform(5, 30, n // 10)
    uvd = np.column_stack([u, v, d])
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    fb = 500.0 * 0.3
    plane = refine_in_disparity(uvd, K, fb, rounds=20)
    A = np.column_stack([u, v, np.ones(n)])
    keep = np.ones(n, bool)
    for _ in range(20):
        coef = np.linalg.lstsq(A[keep], d[keep], rcond=None)[0]
        r = np.abs(d - A @ coef)
        new = r <= 3.0 * max(float(np.median(r[keep])) * 1.4826, 1e-3)
        if np.array_equal(new, keep):
            break
        keep = new
    assert not keep[: n // 10].any() and keep[n // 10 :].mean() > 0.98  # the outliers are trimmed
    a, b, c = coef
    want = np.array([a * 500.0, b * 500.0, a * 320 + b * 240 + c])
    want_plane = Plane(-want / np.linalg.norm(want), fb / np.linalg.norm(want))
    assert plane is not None
    np.testing.assert_allclose(plane.normal, want_plane.normal, rtol=0, atol=1e-10)
    assert plane.d == pytest.approx(want_plane.d, rel=1e-10)
    # samples on one line of the image pin no plane down
    line = np.column_stack([u, 2 * u + 5, d])
    assert refine_in_disparity(line, K, fb) is None
    assert refine_in_disparity(uvd[:9], K, fb) is None  # too few


def test_presets_and_config_errors():
    assert create_rwps_config("fusedwss-paper").fallback == "nominal"
    assert create_rwps_config("fusedwss-paper").check_tilt_deg == 5.0
    with pytest.raises(ConfigError, match="unknown RWPS preset"):
        create_rwps_config("nope")
    with pytest.raises(ConfigError, match="ransac_n"):
        create_rwps_config(ransac_n=4)
    with pytest.raises(ValueError, match="points_cam"):
        RWPS().step(np.zeros((10, 3)), np.eye(3))


def test_appearance_gate_fits_the_water_and_survives_a_wrong_mask():
    """Appearance into geometry: with the learned water probability as the candidates' gate, RANSAC fits
    the water even where a quay wall holds most of the points; a wrong mask (the wall called water, or
    nothing called water) never steers the plane away: the gate is skipped or the validity check holds."""
    K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
    h, w = 240, 320
    level = Plane.horizontal(1.4)
    v, u = np.mgrid[0:h, 0:w].astype(float)
    rays = np.stack([(u - 160) / 300, (v - 120) / 300, np.ones_like(u)], axis=-1)
    t_water = np.where(rays[..., 1] > 0, 1.4 / np.maximum(rays[..., 1], 1e-9), np.inf)
    t = np.minimum(t_water, 6.0)
    pts = rays * np.where(np.isfinite(t), t, np.nan)[..., None]
    on_wall = np.isfinite(t_water) & (t_water > 6.0)
    water_prob = np.where(np.isfinite(t_water) & ~on_wall, 0.9, 0.1).astype(np.float32)
    cfg = create_rwps_config("waterseg", nominal_source="config", nominal_height=1.4, mounting_window=0)

    plain = RWPS(cfg).step(pts, K)
    assert plain.fit is not None and np.degrees(plain.fit.plane.angle_to(level)) > 45  # the wall wins
    gated_rwps = RWPS(dataclasses.replace(cfg, appearance_gate=0.5))
    gated = gated_rwps.step(pts, K, water_prob=water_prob)
    assert gated_rwps.gated and gated.status == RWPSStatus.OK
    assert planes_agree(gated.plane, level, 0.01, 0.05)  # the water, from the first frame
    # the wall called water: from the start, the gate hands RANSAC the wall, which the check rejects
    wrong = RWPS(dataclasses.replace(cfg, appearance_gate=0.5))
    res = wrong.step(pts, K, water_prob=1.0 - water_prob)
    assert wrong.gated and res.fit is not None and np.degrees(res.fit.plane.angle_to(level)) > 45
    assert res.status != RWPSStatus.OK and planes_agree(res.plane, level, 0.01, 0.1)
    # ... and once tracking, the wrong mask leaves too few of the prior's candidates: not applied, the
    # plane stays the water's
    wrong = RWPS(dataclasses.replace(cfg, appearance_gate=0.5))
    assert wrong.step(pts, K, water_prob=water_prob).status == RWPSStatus.OK
    res = wrong.step(pts, K, water_prob=1.0 - water_prob)
    assert not wrong.gated and planes_agree(res.plane, level, 0.1, 1.0)
    # nothing called water: the gate would starve the fit, so it is not applied
    none = RWPS(dataclasses.replace(cfg, appearance_gate=0.5))
    none.step(pts, K, water_prob=np.zeros((h, w), np.float32))
    assert not none.gated
    with pytest.raises(ValueError, match="water_prob"):
        gated_rwps.step(pts, K, water_prob=np.zeros((10, 10), np.float32))
    with pytest.raises(ConfigError):
        create_rwps_config("waterseg", appearance_gate=1.5)


def test_horizon_hint_gives_the_lost_plane_its_attitude(sequence):
    """Appearance into geometry where stereo has nothing: a horizon seen in the image (the learned
    network's water-sky line) gives the fallback plane its roll and pitch, the height stays the tracked
    one; a hint far from the nominal plane, or one given with an IMU, is ignored."""
    from waterseg.geometry.horizon import plane_from_horizon

    rwps = RWPS(create_rwps_config("waterseg", nominal_height=1.4, horizon_hint_after=2))
    for f in sequence[:8]:  # confirmed planes first
        assert rwps.step_disparity(_true_disparity(f), f.calibration).ok
    empty = np.full(sequence[0].disparity.shape, np.nan, np.float32)
    K = sequence[0].calibration.rectified.K
    for i, f in enumerate(sequence[8:14]):
        res = rwps.step_disparity(empty, f.calibration, horizon_hint=f.horizon)
        if i == 0:  # one frame old: the kept plane still wins
            assert res.nominal != "appearance" and res.status == RWPSStatus.NO_POINTS
            continue
        assert res.nominal == "appearance" and not res.ok
        assert _hz_err(res, f) < 0.05  # the seen horizon, exactly
        assert res.plane.d == pytest.approx(rwps.mounting.height if rwps.mounting else 1.4, abs=0.15)
        want = plane_from_horizon(f.horizon, K, res.plane.d)
        assert res.attitude.roll_deg == pytest.approx(
            np.degrees(np.arctan2(-want.normal[0], -want.normal[1]))
        )
    # 25 degrees off the gravity guess: not a horizon, the fallback plane is kept as it was
    wrong = plane_from_attitude(Attitude.from_degrees(25.0, 0.0, 1.4))
    res = rwps.step_disparity(empty, sequence[14].calibration, horizon_hint=horizon_from_plane(wrong, K))
    assert res.nominal != "appearance" and abs(res.attitude.roll_deg) < 10
    # an IMU knows the attitude better than any picture: the hint is not used
    imu = RWPS(create_rwps_config("waterseg", nominal_height=1.4, nominal_source="imu"))
    r = imu.step(
        np.full((*empty.shape, 3), np.nan),
        K,
        imu=Attitude.from_degrees(2, 1, 0),
        horizon_hint=sequence[0].horizon,
    )
    assert r.nominal == "imu" and r.attitude.roll_deg == pytest.approx(2.0)


def test_plane_from_horizon_inverts_horizon_from_plane():
    from waterseg.geometry.horizon import attitude_from_plane, plane_from_horizon

    K = np.array([[450.0, 0, 330], [0, 455, 235], [0, 0, 1]])
    for roll, pitch in ((0, 0), (4, -2.5), (-7, 3)):
        p = plane_from_attitude(Attitude.from_degrees(roll, pitch, 1.3))
        q = plane_from_horizon(horizon_from_plane(p, K), K, 1.3)
        assert np.allclose(q.normal, p.normal, atol=1e-12) and q.d == 1.3
        att = attitude_from_plane(q)
        assert att.roll_deg == pytest.approx(roll) and att.pitch_deg == pytest.approx(pitch)


def test_appearance_validity_rejects_a_level_deck_that_is_not_water():
    """A pier deck 0.5 m above the water fills most of the view at the start: level and plausible, RANSAC
    fits it and the data start takes it. With the learned water fraction of the inliers in the validity
    check it is rejected (the network calls it not water), and the water's plane wins once it is fitted."""
    K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
    h, w = 240, 320
    v, u = np.mgrid[0:h, 0:w].astype(float)
    rays = np.stack([(u - 160) / 300, (v - 120) / 300, np.ones_like(u)], axis=-1)
    down = np.maximum(rays[..., 1], 1e-9)
    deck = (u < 230) & (v > 130)  # the deck covers the left, near part of the view
    t = np.where(rays[..., 1] > 0, np.where(deck, 0.9, 1.4) / down, np.nan)
    pts = rays * t[..., None]
    water_prob = np.where(deck, 0.05, 0.95).astype(np.float32)
    cfg = create_rwps_config("waterseg", nominal_height=1.4, mounting_window=0)
    plain = RWPS(cfg).step(pts, K)
    assert plain.status == RWPSStatus.OK and plain.plane.d == pytest.approx(0.9, abs=0.02)  # the deck
    check = RWPS(dataclasses.replace(cfg, appearance_validity=0.5))
    res = check.step(pts, K, water_prob=water_prob)
    assert check.inlier_water is not None and check.inlier_water < 0.1
    assert res.status == RWPSStatus.NOMINAL and res.fit is not None and not res.fit.success
    assert "appearance" in res.fit.reason
    # the network calls the water water: the same check passes the water plane
    water_only = np.where(deck, np.nan, t)
    res = check.step(rays * water_only[..., None], K, water_prob=water_prob)
    assert res.status == RWPSStatus.OK and res.plane.d == pytest.approx(1.4, abs=0.02)
    assert check.inlier_water > 0.9
    with pytest.raises(ConfigError):
        create_rwps_config("waterseg", appearance_validity=1.5)
