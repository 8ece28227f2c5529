"""One contract, every pipeline alike: each registered pipeline (and the toy of toy_pipeline.py) is built
from its spec's default preset and checked for output shapes and ids, determinism, reset, a degraded
frame and close. A pipeline registered without a sample here fails, so none goes unchecked."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import numpy as np
import pytest

from waterseg.classes import Label
from waterseg.pipelines import PIPELINES, Pipeline, register_pipeline, unregister_pipeline
from waterseg.results import FAILED_STATUSES
from waterseg.types import Frame

from . import toy_pipeline


@functools.cache
def _sim(lidar: bool, n: int = 3):
    from waterseg.sim import create_config, generate

    cfg = create_config("harbour-day", frames=n, seed=5)
    cfg = dataclasses.replace(
        cfg,
        lidar=dataclasses.replace(cfg.lidar, enabled=lidar),
        camera=dataclasses.replace(cfg.camera, width=320, height=240),
    )
    return tuple(generate(cfg))


def _stereo():
    frames = _sim(False)
    return frames[0].calibration, [Frame(f.left, right=f.right, id=f"s{i}") for i, f in enumerate(frames)]


def _lidar():
    frames = _sim(True)
    return frames[0].lidar_calibration, [
        Frame(f.left, points=f.points, id=f"l{i}") for i, f in enumerate(frames)
    ]


def _camera_only():
    return None, [Frame(f.left, id=f"m{i}") for i, f in enumerate(_sim(False))]


#: pipeline -> () -> (calibration, frames): a new pipeline adds its sample here
SAMPLES: dict[str, Callable[[], tuple[object, list[Frame]]]] = {
    "stereo": _stereo,
    "lidar": _lidar,
    "mono": _camera_only,
    "toy": _camera_only,
}


@pytest.fixture(params=[*PIPELINES, "toy"])
def case(request):
    name = request.param
    if name == "toy":
        register_pipeline(toy_pipeline.SPEC)
        request.addfinalizer(lambda: unregister_pipeline("toy"))
    spec = PIPELINES[name]
    if spec.extra:  # "nn", or alternatives "nn|openvino": any one of them runs it
        import importlib.util

        modules = {"nn": "torch", "openvino": "openvino"}
        if not any(importlib.util.find_spec(modules.get(e, e)) for e in spec.extra.split("|")):
            pytest.skip(f"the {name} pipeline needs the {spec.extra.replace('|', ' or ')} extra")
    assert name in SAMPLES, f"pipeline {name!r} has no sample in tests/pipelines/test_contract.py"
    calibration, frames = SAMPLES[name]()
    config = spec.resolve_config()
    return spec, config, calibration, frames


def _run(seg: Pipeline, frames: list[Frame]):
    return [seg.step(dataclasses.replace(f)) for f in frames]


def test_outputs_have_the_frames_shape_and_id(case):
    spec, config, calibration, frames = case
    seg = spec.build(config, calibration)
    assert isinstance(seg, Pipeline)
    for f, r in zip(frames, _run(seg, frames), strict=True):
        h, w = f.image.shape[:2]
        assert r.id == f.id and r.status not in FAILED_STATUSES, r.error
        assert r.labels.shape == (h, w) and r.labels.dtype == np.uint8
        assert set(np.unique(r.labels)) <= {int(Label.OBSTACLE), int(Label.WATER), int(Label.SKY)}
        assert r.water_prob.shape == (h, w) and r.water_prob.dtype == np.float32
        assert float(r.water_prob.min()) >= 0.0 and float(r.water_prob.max()) <= 1.0
    seg.close()


def test_deterministic_and_reset_starts_over(case):
    spec, config, calibration, frames = case
    a, b = spec.build(config, calibration), spec.build(config, calibration)
    first = _run(a, frames)
    for x, y in zip(first, _run(b, frames), strict=True):  # two pipelines, the same answers
        np.testing.assert_array_equal(x.labels, y.labels)
    a.reset()
    for x, y in zip(first, _run(a, frames), strict=True):  # after reset, as from new
        np.testing.assert_array_equal(x.labels, y.labels)
        np.testing.assert_allclose(x.water_prob, y.water_prob, atol=1e-6)
    a.close()
    b.close()


def test_a_dead_camera_frame_is_degraded_not_an_error(case):
    spec, config, calibration, frames = case
    seg = spec.build(config, calibration)
    _run(seg, frames[:1])
    black = dataclasses.replace(frames[1], image=np.zeros_like(frames[1].image), id="black")
    if black.right is not None:
        black.right = np.zeros_like(black.right)
    r = seg.step(black)
    assert r.status == "camera_degraded" and r.stages["camera"] == "black" and r.id == "black"
    assert not r.water.any() and float(r.water_prob.max()) == 0.0  # no confident water
    ok = seg.step(dataclasses.replace(frames[2]))  # and the next good frame is processed
    assert ok.status not in FAILED_STATUSES and ok.labels.shape == frames[2].image.shape[:2]
    seg.close()


def test_close_releases_and_a_closed_pipeline_steps_again(case):
    spec, config, calibration, frames = case
    seg = spec.build(config, calibration)
    before = _run(seg, frames[:1])[0]
    seg.close()
    seg.close()  # twice is harmless
    seg.reset()
    again = seg.step(dataclasses.replace(frames[0]))
    np.testing.assert_array_equal(before.labels, again.labels)
    seg.close()


def test_a_frame_the_pipeline_cannot_use_raises_a_value_error(case):
    spec, config, calibration, frames = case
    seg = spec.build(config, calibration)
    with pytest.raises(ValueError):
        seg.step(dataclasses.replace(frames[0], image=frames[0].image[..., :2]))  # not RGB
    seg.close()
