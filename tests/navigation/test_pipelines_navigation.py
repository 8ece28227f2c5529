"""Each pipeline's planner outputs on simulated frames: the plane they are measured on, free space, measured
obstacles, tracks (stereo's are in tests/ros2/test_planner_topics.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from waterseg.types import Frame

torch = pytest.importorskip("torch")


@pytest.fixture(scope="module")
def frames():
    from waterseg.sim import Simulator, create_config

    cfg = create_config("harbour-day", frames=4, seed=11)
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=320, height=240))
    sim = Simulator(cfg)
    return cfg, [sim.frame(i) for i in range(4)]


def test_mono_with_its_height_and_field_of_view_measures_on_the_water(frames):
    from waterseg.mono import MonoPipelineConfig, MonoWaterSegmenter

    cfg, fr = frames
    mono = MonoWaterSegmenter(
        MonoPipelineConfig(camera_height_m=cfg.camera.height_above_water, hfov_deg=cfg.camera.hfov_deg)
    )
    results = [mono.step(Frame(f.left, horizon=f.horizon)) for f in fr]
    for r, f in zip(results, fr, strict=True):
        assert r.plane is not None and r.plane.d == pytest.approx(cfg.camera.height_above_water)
        assert r.plane.angle_to(f.plane) < 0.01  # the IMU horizon's plane is the true one
        assert r.free_space is not None and r.free_space.bearings_deg.size > 30
        assert r.bev is not None and (r.bev.cells == 1).any()  # the grid on its plane: water in it
        measured = [o for o in r.obstacles if o.distance_m is not None]
        assert measured and {o.evidence for o in measured} == {"contact"}
        assert "free_space" in r.log_record() and "tracks" in r.log_record()
    assert results[0].tracks == []  # a sequence's first frame has no confirmed track
    assert all(r.tracks is not None and all(t.hits >= 2 for t in r.tracks) for r in results)
    # without the camera's height: no plane, no ranges, no free space; obstacles as before
    plain = MonoWaterSegmenter(MonoPipelineConfig()).step(Frame(fr[0].left, horizon=fr[0].horizon))
    assert plain.plane is None and plain.free_space is None and plain.bev is None
    assert all(o.distance_m is None for o in plain.obstacles)


def test_lidar_fits_its_water_plane_and_measures_from_its_points(frames):
    from waterseg.lidar.pipeline import LidarCameraWaterSegmenter, LidarPipelineConfig

    _cfg, fr = frames
    seg = LidarCameraWaterSegmenter.from_config(LidarPipelineConfig(), fr[0].lidar_calibration)
    results = [seg.step(Frame(f.left, points=f.points)) for f in fr]
    for r, f in zip(results, fr, strict=True):
        assert r.plane is not None and abs(r.plane.d - f.plane.d) < 0.2  # fitted to its water points
        assert r.free_space is not None and r.bev is not None
        assert r.obstacle_points is not None and r.obstacle_points.shape[1] == 3
    evidence = {o.evidence for r in results for o in r.obstacles}
    assert "lidar" in evidence


def test_a_pipeline_told_no_one_reads_the_grid_leaves_it_out_and_the_rest_alike(frames):
    """``select_outputs(frozenset())`` (a run with no --bev, bag or rerun output) leaves the bird's-eye grid
    None in mono's and LiDAR's results; the labels, obstacles and free space are the same."""
    from waterseg.lidar.pipeline import LidarCameraWaterSegmenter, LidarPipelineConfig
    from waterseg.mono import MonoPipelineConfig, MonoWaterSegmenter

    cfg, fr = frames
    mono = MonoPipelineConfig(camera_height_m=cfg.camera.height_above_water, hfov_deg=cfg.camera.hfov_deg)
    makers = {
        "mono": (lambda: MonoWaterSegmenter(mono), lambda f: Frame(f.left, horizon=f.horizon)),
        "lidar": (
            lambda: LidarCameraWaterSegmenter.from_config(LidarPipelineConfig(), fr[0].lidar_calibration),
            lambda f: Frame(f.left, points=f.points),
        ),
    }
    for name, (make, frame) in makers.items():
        full, lean = make(), make()
        lean.select_outputs(frozenset())
        for f in fr[:2]:
            a, b = full.step(frame(f)), lean.step(frame(f))
            assert a.bev is not None and b.bev is None, name
            assert np.array_equal(a.labels, b.labels) and [o.box for o in a.obstacles] == [
                o.box for o in b.obstacles
            ], name
            assert np.array_equal(a.free_space.ranges_m, b.free_space.ranges_m, equal_nan=True), name
        lean.select_outputs(frozenset({"bev"}))
        assert lean.step(frame(fr[2])).bev is not None, name
