"""Determinism, presets, and the two physical facts the simulator must reproduce for stereo."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from waterseg import ConfigError
from waterseg.classes import Label
from waterseg.config import dump_yaml, load_yaml
from waterseg.geometry import compute_disparity, create_sgbm_config
from waterseg.sim import PRESETS, SimConfig, Simulator, create_config, generate


def _small(preset: str, seed: int, frames: int = 3, **kw) -> SimConfig:
    cfg = create_config(preset, frames=frames, seed=seed, **kw)
    return dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=192, height=144))


def test_same_seed_bit_identical():
    a = list(generate(_small("harbour-day", 5)))
    b = list(generate(_small("harbour-day", 5)))
    for fa, fb in zip(a, b, strict=True):
        for name in ("left", "right", "labels", "instances", "depth", "points", "point_labels"):
            assert np.array_equal(getattr(fa, name), getattr(fb, name)), name
        assert fa.plane == fb.plane and fa.horizon == fb.horizon


def test_threads_do_not_change_results():
    one = Simulator(dataclasses.replace(_small("rain", 2), threads=1)).frame(1)
    two = Simulator(dataclasses.replace(_small("rain", 2), threads=2)).frame(1)
    assert np.array_equal(one.left, two.left) and np.array_equal(one.points, two.points)


def test_random_access_equals_sequential():
    cfg = _small("open-sea", 9, frames=4)
    seq = list(generate(cfg))
    assert np.array_equal(Simulator(cfg).frame(2).left, seq[2].left)


def test_different_seeds_different_scenes():
    a = Simulator(_small("harbour-day", 1))
    b = Simulator(_small("harbour-day", 2))
    pa = [o.position for o in a.scene.objects]
    pb = [o.position for o in b.scene.objects]
    assert pa != pb
    assert not np.array_equal(a.frame(0).left, b.frame(0).left)


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_renders_plausibly(preset):
    f = Simulator(_small(preset, 3)).frame(1)
    assert f.left.shape == (144, 192, 3) and f.left.dtype == np.uint8
    assert {Label.WATER, Label.SKY} <= set(np.unique(f.labels))
    mean = f.left.mean()
    if preset == "night":
        assert mean < 60
    elif preset == "overexposed":
        assert (f.left == 255).mean() > 0.1
    else:
        assert 40 < mean < 235
    assert f.left.std() > 5  # not a flat image


def test_unknown_preset_and_bad_config():
    with pytest.raises(ConfigError, match="unknown preset"):
        create_config("sunny-tuesday")
    with pytest.raises(ConfigError):
        create_config("harbour-day", frames=-1)


def test_config_yaml_roundtrip():
    cfg = create_config("fog", frames=7, seed=3)
    text = dump_yaml(cfg)
    assert load_yaml(SimConfig, text) == cfg
    with pytest.raises(ConfigError, match="unknown key"):
        load_yaml(SimConfig, text + "colour: blue\n")
    with pytest.raises(ConfigError, match="expected a number"):
        load_yaml(SimConfig, text.replace("baseline: 0.12", "baseline: wide"))


def test_calm_spans_make_the_water_a_mirror():
    cfg = _small("harbour-day", 4, frames=30)
    cfg = dataclasses.replace(cfg, condition=dataclasses.replace(cfg.condition, calm_spans=((10, 20),)))
    sim = Simulator(cfg)
    assert sim.wave_gain(0) == 1.0 and sim.wave_gain(15) == 0.0 and 0 < sim.wave_gain(8) < 1


def _sgbm_on_water(preset: str) -> tuple[float, float]:
    """Share of water pixels below the horizon where SGBM finds a disparity, and where it is right (1 px)."""
    cfg = create_config(preset, frames=20, seed=3)
    cfg = dataclasses.replace(cfg, lidar=dataclasses.replace(cfg.lidar, enabled=False))
    sim = Simulator(cfg)
    valid_sum = correct_sum = total = 0
    for i in (4, 15):
        f = sim.frame(i)
        sgbm = create_sgbm_config("fusedwss-modd2", f.left.shape[1])
        d = compute_disparity(f.left, f.right, sgbm)
        h, w = f.labels.shape
        u, v = np.meshgrid(np.arange(w), np.arange(h))
        in_range = (f.disparity >= sgbm.min_disparity) & (
            f.disparity < sgbm.min_disparity + sgbm.num_disparities - 1
        )
        water = (f.labels == Label.WATER) & (f.horizon.signed_distance(u, v) > 2) & in_range
        valid = np.isfinite(d) & water
        valid_sum += valid.sum()
        correct_sum += (valid & (np.abs(d - f.disparity) <= 1.0)).sum()
        total += water.sum()
    return valid_sum / total, correct_sum / total


@pytest.mark.slow
def test_sgbm_works_on_textured_water_and_fails_on_calm_mirror():
    valid_tex, correct_tex = _sgbm_on_water("harbour-day")
    _valid_calm, correct_calm = _sgbm_on_water("calm-mirror")
    # textured water: SGBM finds the right disparity on most water pixels below the horizon
    assert valid_tex > 0.8 and correct_tex > 0.7
    # the calm mirror is textureless: SGBM's answers there are wrong (it matches reflections and noise)
    assert correct_calm < 0.2
    assert correct_tex - correct_calm > 0.5
