"""RWPS starts right when the mounting is wrong: the first plausible plane is used at once, the mounting
(height, mount roll / pitch) is learned online, an IMU's mount offset too, and a learned mounting carries
over from run to run (--mounting FILE)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from waterseg import Attitude
from waterseg.classes import Label
from waterseg.errors import ConfigError
from waterseg.sim import Simulator, create_config
from waterseg.stereo import RWPS, Mounting, MountingEstimator, RWPSStatus, create_rwps_config
from waterseg.stereo.rwps import period_mean

from .test_rwps import _hz_err, _true_disparity


def _sim(height=1.4, mount_pitch=0.0, frames=60, seed=5, size=(320, 240), preset="harbour-day"):
    cfg = create_config(preset, frames=frames, seed=seed)
    cfg = dataclasses.replace(
        cfg,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(
            cfg.camera, width=size[0], height=size[1], height_above_water=height, mount_pitch_deg=mount_pitch
        ),
    )
    return Simulator(cfg)


_disp = _true_disparity  # the true disparity, sky invalid


def test_period_mean_removes_whole_periods_of_motion():
    t = np.arange(100)
    plain_errors = []
    for phase in np.linspace(0, 2 * np.pi, 7):
        x = 1.5 + 4.0 * np.sin(2 * np.pi * t / 60 + phase) + 1.0 * np.sin(2 * np.pi * t / 23 + 2 * phase)
        assert period_mean(x) == pytest.approx(1.5, abs=0.1)  # 1.67 periods of the slow part
        plain_errors.append(abs(x.mean() - 1.5))
    assert max(plain_errors) > 0.5  # what a plain mean over the same frames keeps of the motion
    noisy = 2.0 + 0.05 * np.random.default_rng(0).standard_normal(50)  # no oscillation: just the mean
    assert period_mean(noisy) == pytest.approx(2.0, abs=0.03)
    assert period_mean(np.array([3.0])) == 3.0 and math.isnan(period_mean(np.zeros(0)))


def test_estimator_prior_counts_until_real_frames_replace_it():
    prior = Mounting(2.0, 0.0, 3.0, frames=50)
    est = MountingEstimator(window=100, prior=prior)
    assert est.estimate() == prior
    for _ in range(50):
        est.update(Attitude.from_degrees(0.0, 1.0, 1.0))
    m = est.estimate()
    assert m is not None and 1.0 < m.height < 2.0 and 1.0 < m.pitch_deg < 3.0
    for _ in range(100):
        est.update(Attitude.from_degrees(0.0, 1.0, 1.0))
    m = est.estimate()
    assert m is not None and m.height == pytest.approx(1.0) and m.pitch_deg == pytest.approx(1.0)
    assert Mounting.from_dict(m.as_dict()) == dataclasses.replace(m, height=round(m.height, 5))
    with pytest.raises(ConfigError, match="height"):
        Mounting.from_dict({"height": -1, "roll_deg": 0, "pitch_deg": 0})


@pytest.mark.parametrize(("height", "pitch"), [(2.5, 0.0), (0.5, 0.0), (1.4, 5.0), (1.6, -5.0)])
def test_locks_on_the_first_frame_when_the_configured_mounting_is_wrong(height, pitch):
    """Configured 1.0 m and a level mount; the true camera is elsewhere: the data decides from frame 0."""
    sim = _sim(height, pitch, frames=6)
    rwps = RWPS(create_rwps_config("waterseg", nominal_height=1.0))
    for i in range(6):
        f = sim.frame(i)
        res = rwps.step_disparity(_disp(f), f.calibration)
        assert res.status == RWPSStatus.OK
        assert _hz_err(res, f) < 0.5 and abs(res.attitude.height - f.attitude.height) < 0.01


def test_paper_preset_keeps_the_papers_start():
    sim = _sim(1.4, frames=6)
    rwps = RWPS(create_rwps_config("fusedwss-paper", nominal_height=1.4))
    statuses = [rwps.step_disparity(_disp(sim.frame(i)), sim.frame(i).calibration).status for i in range(6)]
    assert statuses[:5] == [RWPSStatus.INITIALISING] * 5 and statuses[5] == RWPSStatus.OK
    assert rwps.mounting is None  # the paper has no online mounting


def test_a_wrong_first_lock_is_undone_within_three_frames():
    """Frame 0's points lie on a plausible but wrong plane (0.4 m too high): consistent fits re-lock."""
    sim = _sim(1.4, frames=8)
    rwps = RWPS(create_rwps_config("waterseg", nominal_height=1.4))
    f0 = sim.frame(0)
    pts_wrong = f0.disparity * (1.4 / 1.8)  # disparity scales with 1 / distance: a plane 1.8 m below
    rwps.step_disparity(
        np.where(f0.labels == Label.SKY, np.nan, pts_wrong).astype(np.float32), f0.calibration
    )
    statuses = []
    for i in range(1, 8):
        f = sim.frame(i)
        res = rwps.step_disparity(_disp(f), f.calibration)
        statuses.append(res.status)
    relock = statuses.index(RWPSStatus.OK)
    assert relock <= 2 and abs(res.attitude.height - f.attitude.height) < 0.01


def test_the_mounting_is_learned_and_used_when_stereo_fails():
    """True camera 2.0 m up, tilted 4 deg; configured 1.0 m level. After 100 frames the estimate is within
    3 cm and 0.3 deg, and it is the nominal plane when the disparity is empty."""
    sim = _sim(2.0, 4.0, frames=110, size=(256, 192))
    rwps = RWPS(create_rwps_config("waterseg", nominal_height=1.0))
    for i in range(100):
        f = sim.frame(i)
        rwps.step_disparity(_disp(f), f.calibration)
    m = rwps.mounting
    assert m is not None and m.frames == 100
    assert abs(m.height - 2.0) < 0.03 and abs(m.pitch_deg - 4.0) < 0.3 and abs(m.roll_deg) < 0.3
    f = sim.frame(100)
    empty = np.full(f.disparity.shape, np.nan, np.float32)
    kept = rwps.step_disparity(empty, f.calibration)  # the previous plane first ...
    assert kept.status == RWPSStatus.NO_POINTS and kept.nominal == "learned"
    rwps.reset(keep_mounting=True)
    res = rwps.step_disparity(empty, f.calibration)  # ... and with none, the learned mounting
    assert res.status == RWPSStatus.NO_POINTS and res.plane.d == pytest.approx(m.height, abs=1e-6)
    assert abs(res.attitude.pitch_deg - m.pitch_deg) < 1e-6 and kept.plane.d != res.plane.d
    rwps.reset()  # a plain reset starts again from the configuration
    assert rwps.mounting is None


def test_an_imu_and_the_learned_mount_offset_keep_the_horizon_on_calm_water():
    """The IMU gives the hull's attitude; the camera is tilted 4 deg on it (configured: level). Once the
    offset is learned, frames without disparity (a calm mirror) get the horizon from the IMU."""
    sim = _sim(1.4, 4.0, frames=40)
    rwps = RWPS(create_rwps_config("waterseg", nominal_height=1.0))

    def imu(f):
        return Attitude.from_degrees(f.attitude.roll_deg, f.attitude.pitch_deg - 4.0, 0.0)

    for i in range(25):
        f = sim.frame(i)
        rwps.step_disparity(_disp(f), f.calibration, imu(f))
    m = rwps.mounting
    assert m is not None and m.imu_pitch_offset_deg == pytest.approx(4.0, abs=0.05)
    errs = []
    for i in range(25, 40):  # calm: no disparity at all
        f = sim.frame(i)
        res = rwps.step_disparity(np.full(f.disparity.shape, np.nan, np.float32), f.calibration, imu(f))
        assert res.status == RWPSStatus.NO_POINTS and res.nominal == "imu"
        errs.append(_hz_err(res, f))
    assert np.mean(errs) < 1.0


@pytest.mark.slow
def test_run_stereo_keeps_the_mounting_across_runs(tmp_path):
    from waterseg.cli.main import main
    from waterseg.sim import generate, write_sequence

    cfg = create_config("harbour-day", frames=6, seed=3)
    cfg = dataclasses.replace(
        cfg,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(cfg.camera, width=320, height=240, height_above_water=1.8),
    )
    data = tmp_path / "seq"
    write_sequence(data, cfg, "waterseg", generate(cfg))
    mfile = tmp_path / "boat-mounting.json"
    common = ["--video", "none", "--no-overlays", "--no-bev", "--mounting", str(mfile)]
    assert main(["run", "stereo", "--input", str(data), "--out", str(tmp_path / "a"), *common]) == 0
    saved = json.loads(mfile.read_text())
    assert saved["frames"] == 6 and abs(saved["height"] - 1.8) < 0.1 and saved["waterseg_version"]
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["mounting"]["frames"] == 6
    assert main(["run", "stereo", "--input", str(data), "--out", str(tmp_path / "b"), *common]) == 0
    first = json.loads((tmp_path / "b" / "frames.jsonl").read_text().splitlines()[0])
    assert first["mounting"]["frames"] == 7  # the 6 frames learned before, and this one
    mfile.write_text("{not json")
    assert main(["run", "stereo", "--input", str(data), "--out", str(tmp_path / "c"), *common]) == 3
