"""The planner's topics (free space, grid, obstacle cloud, tracks, TF) written to a bag and read back, each
value checked against the frame's result."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tests.ros2.test_outputs import _read_bag
from waterseg.classes import Label
from waterseg.cli.main import main
from waterseg.navigation import water_frame_transform
from waterseg.navigation.free_space import END_OBSTACLE

pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags) is not installed")
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from waterseg.ros2.messages import frame_messages, rosbags_factory
from waterseg.ros2.planner import register_types


@pytest.fixture(scope="module")
def stereo_results():
    """Three simulated harbour frames through the stereo pipeline (tracks need a sequence)."""
    import dataclasses

    from waterseg.sim import Simulator, create_config
    from waterseg.stereo.pipeline import StereoWaterSegmenter, create_pipeline_config
    from waterseg.types import Frame

    cfg = create_config("harbour-day", frames=3, seed=7)
    cfg = dataclasses.replace(
        cfg,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(cfg.camera, width=320, height=240),
    )
    sim = Simulator(cfg)
    first = sim.frame(0)
    seg = StereoWaterSegmenter(
        first.calibration, create_pipeline_config("waterseg", rwps={"nominal_height": 1.4})
    )
    out = []
    for i in range(3):
        f = sim.frame(i)
        out.append(seg.step(Frame(f.left, f.right)))
    seg.close()
    return out


def _bag_of(path, results):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    register_types(ts)
    make = rosbags_factory(ts)
    conns = {}
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for i, r in enumerate(results):
            stamp = 1_000_000_000 + i * 100_000_000
            for m in frame_messages(make, r, stamp, frame_id="cam", water_frame_id="water"):
                if m.topic not in conns:
                    conns[m.topic] = w.add_connection(m.topic, m.msgtype, typestore=ts)
                w.write(conns[m.topic], stamp, ts.serialize_cdr(m.msg, m.msgtype))


def test_every_planner_topic_reads_back_as_the_result(tmp_path, stereo_results):
    bag = tmp_path / "bag"
    _bag_of(bag, stereo_results)
    got = _read_bag(bag)
    for topic in ("free_space", "grid", "obstacle_points", "tracks", "tracks/state"):
        assert len(got[f"/waterseg/{topic}"]) == 3, topic
    assert len(got["/tf"]) == 3
    for i, r in enumerate(stereo_results):
        scan = got["/waterseg/free_space"][i][1]
        fs = r.free_space
        assert scan.header.frame_id == "water"
        assert math.degrees(scan.angle_min) == pytest.approx(fs.bearings_deg[0], abs=1e-4)
        assert math.degrees(scan.angle_increment) == pytest.approx(1.0, abs=1e-6)
        assert len(scan.ranges) == fs.ranges_m.size
        np.testing.assert_array_equal(np.asarray(scan.ranges), fs.ranges_m)
        np.testing.assert_array_equal(np.asarray(scan.intensities) == 1.0, fs.ends == END_OBSTACLE)
        assert scan.range_max == pytest.approx(fs.max_range_m)

        grid = got["/waterseg/grid"][i][1]
        cells = np.asarray(grid.data, np.int8).reshape(grid.info.height, grid.info.width)
        bev = r.bev.cells
        # grid (j, i): i forward from the near edge, j to the left from the right edge
        assert (grid.info.width, grid.info.height) == (bev.shape[0], bev.shape[1])
        assert grid.info.resolution == pytest.approx(r.bev.resolution_m)
        assert grid.info.origin.position.y == pytest.approx(-r.bev.lateral_m)
        for j, ii in ((0, 0), (cells.shape[0] - 1, cells.shape[1] - 1), (cells.shape[0] // 2, 10)):
            want = {Label.OBSTACLE: 100, Label.WATER: 0}.get(int(bev[-1 - ii, -1 - j]), -1)
            assert cells[j, ii] == want
        assert set(np.unique(cells)) <= {-1, 0, 100}
        assert np.count_nonzero(cells == 0) == np.count_nonzero(bev == Label.WATER)

        cloud = got["/waterseg/obstacle_points"][i][1]
        pts = np.frombuffer(bytes(cloud.data), "<f4").reshape(-1, 3)
        np.testing.assert_array_equal(pts, r.obstacle_points)
        assert cloud.width == pts.shape[0] > 0 and [f.name for f in cloud.fields] == ["x", "y", "z"]

        dets = got["/waterseg/tracks"][i][1].detections
        states = got["/waterseg/tracks/state"][i][1].tracks
        assert [d.id for d in dets] == [str(t.id) for t in r.tracks]
        assert [s.id for s in states] == [t.id for t in r.tracks]
        for d, s, t in zip(dets, states, r.tracks, strict=True):
            assert (d.bbox.center.position.x, d.bbox.center.position.y) == pytest.approx(t.position)
            assert (s.velocity.x, s.velocity.y) == pytest.approx(t.velocity)
            assert s.range == pytest.approx(t.range_m, rel=1e-6)
            assert s.hits == t.hits and s.missed == t.missed
            assert d.results[0].hypothesis.class_id == "obstacle"
            cov = np.asarray(d.results[0].pose.covariance).reshape(6, 6)
            xx, xy, yy = t.position_cov
            np.testing.assert_allclose(cov[:2, :2], [[xx, xy], [xy, yy]])
            assert xx > 0 and yy > 0 and xy * xy < xx * yy  # a proper covariance
            assert cov[2, 2] == 0 and np.all(np.diag(cov)[3:] == 1e6)
            np.testing.assert_allclose(np.asarray(s.position_covariance), [xx, xy, xy, yy])
            vx, vxy, vy = t.velocity_cov
            np.testing.assert_allclose(np.asarray(s.velocity_covariance), [vx, vxy, vxy, vy])

        (tf,) = got["/tf"][i][1].transforms
        assert (tf.header.frame_id, tf.child_frame_id) == ("water", "cam")
        T = water_frame_transform(r.plane)
        assert (tf.transform.translation.x, tf.transform.translation.y, tf.transform.translation.z) == (
            pytest.approx(tuple(T[:3, 3]), abs=1e-9)
        )
        assert tf.transform.translation.z == pytest.approx(r.plane.height)
    assert stereo_results[0].tracks == []  # a track is reported once seen twice
    assert len(stereo_results[2].tracks) >= 1


def test_run_stereo_bag_has_the_planner_topics(tmp_path):
    from tests.test_runner import _simulate

    src = tmp_path / "harbour"
    cfg = _simulate(src, n=3)
    out, bag = tmp_path / "out", tmp_path / "res.mcap"
    h = str(cfg.camera.height_above_water)
    args = ["run", "stereo", "--input", str(src), "--out", str(out), "--video", "none", "--camera-height", h]
    assert main([*args, "--out-bag", str(bag)]) == 0
    got = _read_bag(bag)
    log = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    for (_, scan), (_, states), rec in zip(
        got["/waterseg/free_space"], got["/waterseg/tracks/state"], log, strict=True
    ):
        fs = rec["free_space"]
        want = [math.nan if r is None else (math.inf if r == "inf" else r) for r in fs["ranges_m"]]
        np.testing.assert_allclose(np.asarray(scan.ranges, float), want, atol=1e-3)
        assert [s.id for s in states.tracks] == [t["id"] for t in rec["tracks"]]
    # the free-space sink: one line a frame, the log's free space with the frame's id
    lines = [json.loads(line) for line in (out / "free_space.jsonl").read_text().splitlines()]
    assert [ln["id"] for ln in lines] == [r["id"] for r in log]
    for ln, rec in zip(lines, log, strict=True):
        assert {k: ln[k] for k in rec["free_space"]} == rec["free_space"]
