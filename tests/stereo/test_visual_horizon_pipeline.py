"""Appearance into geometry in the stereo pipeline, without torch: where the plane is lost, the seen
horizon (here a stand-in segmenter that returns the simulator's labels) keeps the horizon on the truth."""

from __future__ import annotations

import numpy as np

from tests.stereo.test_rwps import _hz_err, _sim, _true_disparity
from waterseg.stereo import StereoWaterSegmenter, create_pipeline_config


class _Labels:
    """A segmenter that sees perfectly: one-hot of the frame's true labels."""

    labels: np.ndarray | None = None

    def predict(self, image, horizon=None):
        assert self.labels is not None
        return np.eye(3, dtype=np.float32)[np.minimum(self.labels, 2)]


class _Recording(_Labels):
    """Sees perfectly and records the prior each call was given."""

    def __init__(self):
        self.priors = []

    def predict(self, image, horizon=None):
        self.priors.append(horizon)
        return super().predict(image, horizon)


def test_lost_plane_takes_the_seen_horizon(monkeypatch):
    import waterseg.appearance.learned as learned

    fake = _Labels()
    monkeypatch.setattr(learned, "create_segmenter", lambda *a, **k: fake)
    sim = _sim("open-sea", frames=40, seed=4)
    h = sim.config.camera.height_above_water
    on = StereoWaterSegmenter(sim.calibration, create_pipeline_config("fused", rwps={"nominal_height": h}))
    off = StereoWaterSegmenter(
        sim.calibration,
        create_pipeline_config("fused", rwps={"nominal_height": h}, appearance_horizon=False),
    )
    err_on, err_off, kinds = [], [], set()
    for i in range(40):
        f = sim.frame(i)
        fake.labels = f.labels
        lost = i >= 20
        disp = np.full(f.disparity.shape, np.nan, np.float32) if lost else _true_disparity(f)
        r_on = on.step_disparity(f.left, disp)
        r_off = off.step_disparity(f.left, disp)
        kinds.add(r_on.stages["visual_horizon"])
        assert "visual_horizon" not in r_off.stages
        if not lost:
            assert r_on.stages["rwps"] == "ok" and r_on.stages["nominal"] != "appearance"
        elif i >= 22:  # the kept plane is stale: the seen line
            assert r_on.stages["nominal"] == "appearance"
            err_on.append(_hz_err(r_on, f))
            err_off.append(_hz_err(r_off, f))
    assert "sky" in kinds  # open sea: water meets sky
    assert np.mean(err_on) < 3.0 and np.mean(err_on) < 0.5 * np.mean(err_off), (
        np.mean(err_on),
        np.mean(err_off),
    )


def test_the_network_gets_no_prior_from_a_guessed_horizon(monkeypatch):
    """The prior channel is the last frame's horizon while that came from a fitted (or kept) plane; once
    RWPS falls back on a guess (the nominal plane, here given the seen horizon's attitude), the network
    runs without a prior."""
    import waterseg.appearance.learned as learned

    fake = _Recording()
    monkeypatch.setattr(learned, "create_segmenter", lambda *a, **k: fake)
    sim = _sim("open-sea", frames=30, seed=4)
    h = sim.config.camera.height_above_water
    cfg = create_pipeline_config("fused", rwps={"nominal_height": h}, learned={"use_prior": True})
    seg = StereoWaterSegmenter(sim.calibration, cfg)
    statuses, sources, horizons = [], [], []
    for i in range(30):
        f = sim.frame(i)
        fake.labels = f.labels
        disp = np.full(f.disparity.shape, np.nan, np.float32) if i >= 15 else _true_disparity(f)
        r = seg.step_disparity(f.left, disp)
        statuses.append(r.stages["rwps"])
        sources.append(r.stages["plane"])
        horizons.append(r.horizon)
    assert statuses[:15] == ["ok"] * 15 and set(statuses[15:]) == {"no_usable_points"}
    assert sources[:15] == ["fit"] * 15 and sources[15] == "previous" and sources[-1] == "hint"
    assert fake.priors[0] is None
    for i in range(1, 30):
        trusted = sources[i - 1] in ("fit", "previous")
        assert (fake.priors[i] == horizons[i - 1]) if trusted else fake.priors[i] is None, i


def test_learned_use_prior_false_never_fills_the_prior_channel(monkeypatch):
    """learned.use_prior=False: no prior, even from fitted planes (the fused preset's default feeds one)."""
    import waterseg.appearance.learned as learned

    fake = _Recording()
    monkeypatch.setattr(learned, "create_segmenter", lambda *a, **k: fake)
    sim = _sim("open-sea", frames=6, seed=4)
    h = sim.config.camera.height_above_water
    assert create_pipeline_config("fused").learned.use_prior is True
    cfg = create_pipeline_config("fused", rwps={"nominal_height": h}, learned={"use_prior": False})
    seg = StereoWaterSegmenter(sim.calibration, cfg)
    for i in range(6):
        f = sim.frame(i)
        fake.labels = f.labels
        r = seg.step_disparity(f.left, _true_disparity(f))
        assert r.stages["rwps"] == "ok"  # fitted planes, whose horizon would otherwise be the prior
    assert fake.priors == [None] * 6
