"""Results into robotics tools: ``--out-bag`` (a ROS 2 MCAP bag read back with rosbags), ``--rerun`` (a
recording read back with rerun's own reader), and the ROS 2 node's callback logic replayed from a bag."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import realdata_path
from waterseg.classes import Label
from waterseg.cli.main import main
from waterseg.io import read_image
from waterseg.results import FrameResult
from waterseg.ros2.messages import (
    TOPIC_TYPES,
    diagnostic_level,
    frame_messages,
    quaternion_from_matrix,
    water_frame,
)
from waterseg.ros2.node import NodeCore, NodeOptions, build_segmenter, rclpy_value
from waterseg.types import Attitude, HorizonLine, Plane

pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags) is not installed")
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from waterseg.ros2.messages import rosbags_factory
from waterseg.ros2.planner import register_types

TS = get_typestore(Stores.ROS2_HUMBLE)
register_types(TS)  # vision_msgs and waterseg_msgs, as the bag writer adds them


def _read_bag(path: Path) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(bag time, deserialised message)] of a bag file or folder."""
    out: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([path]) as r:
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append((t, r.deserialize(raw, conn.msgtype)))
        types = {c.topic: c.msgtype for c in r.connections}
    from waterseg.ros2.planner import PLANNER_TOPIC_TYPES, TF_TOPIC, TF_TYPE

    for topic, msgtype in types.items():
        if topic == TF_TOPIC:
            assert msgtype == TF_TYPE
            continue
        name = topic.removeprefix("/waterseg/")
        assert (TOPIC_TYPES | PLANNER_TOPIC_TYPES)[name] == msgtype
    return out


def _image(msg) -> np.ndarray:
    dt = {"mono8": np.uint8, "32FC1": np.dtype("<f4")}[msg.encoding]
    return np.frombuffer(bytes(msg.data), np.uint8).view(dt).reshape(msg.height, msg.width)


def _rrd_rows(path: Path) -> dict[str, int]:
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def _mono_bag(path: Path, images: list[np.ndarray], t0: int = 5_000_000_000) -> list[int]:
    """A ROS 2 MCAP bag of RGB images on /camera/image_raw, 10 Hz from ``t0``; returns the stamps."""
    Image, Header, Time = (
        TS.types[t] for t in ("sensor_msgs/msg/Image", "std_msgs/msg/Header", "builtin_interfaces/msg/Time")
    )
    stamps = []
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=TS)
        for i, img in enumerate(images):
            t = t0 + i * 100_000_000
            h, wd = img.shape[:2]
            msg = Image(
                header=Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="bow_camera"),
                height=h,
                width=wd,
                encoding="rgb8",
                is_bigendian=0,
                step=wd * 3,
                data=np.ascontiguousarray(img).reshape(-1),
            )
            w.write(conn, t, TS.serialize_cdr(msg, "sensor_msgs/msg/Image"))
            stamps.append(t)
    return stamps


# -- the pure conversion ----------------------------------------------------------------------------------
def test_water_frame_and_pose_of_a_level_camera():
    R = water_frame(Plane.horizontal(1.7))
    # the optical axis points along the water (x), the image's down is the water's down (-z)
    np.testing.assert_allclose(R @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, -1, 0], atol=1e-12)  # image right = water's -y (REP 103)
    from scipy.spatial.transform import Rotation

    for rot in (
        R,
        Rotation.from_euler("xyz", [10, -20, 75], degrees=True).as_matrix(),
        np.diag([1.0, -1, -1]),
    ):
        q = quaternion_from_matrix(rot)
        np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), rot, atol=1e-9)


def test_a_tilted_plane_gives_the_camera_pose():
    tilt = np.radians(
        5.0
    )  # camera pitched 5 deg down: the water's normal tilts towards -z in the camera frame
    n = np.array([0.0, -np.cos(tilt), -np.sin(tilt)])
    plane = Plane(n, 2.0)
    R = water_frame(plane)
    np.testing.assert_allclose(R @ n, [0, 0, 1], atol=1e-12)  # z up along the normal
    fwd = R @ [0, 0, 1]  # the optical axis in the water frame: 5 deg below the horizontal
    assert fwd[2] == pytest.approx(-np.sin(tilt), abs=1e-9) and fwd[1] == pytest.approx(0, abs=1e-12)


def test_frame_messages_carry_everything_and_serialise():
    make = rosbags_factory(TS)
    labels = np.full((6, 8), Label.WATER, np.uint8)
    labels[:2] = Label.SKY
    labels[3, 2:4] = Label.OBSTACLE
    prob = np.linspace(0, 1, 48, dtype=np.float32).reshape(6, 8)
    from waterseg.fusion import Obstacle

    plane = Plane.horizontal(1.5)
    res = FrameResult(
        labels,
        prob,
        plane=plane,
        horizon=HorizonLine(0.0, 1.0, -2.5),
        attitude=Attitude.from_degrees(1.0, -2.0, 1.5),
        status="previous_plane_kept",
        stages={"rwps": "previous_plane_kept"},
        obstacles=[Obstacle(1, (2, 3, 3, 3), 2, (2.5, 3.0), 12.0, None, (0.5, 1.5, 12.0))],
        timings={"total": 0.05},
        id="f1",
    )
    msgs = {
        m.topic: m
        for m in frame_messages(
            make, res, 3_000_000_123, frame_id="cam", overlay=np.zeros((6, 8, 3), np.uint8)
        )
    }
    # the planner's: the TF (the frame has a plane); no free space, grid, cloud or tracks in this result
    assert set(msgs) == {f"/waterseg/{t}" for t in TOPIC_TYPES} | {"/tf"}
    for m in msgs.values():  # every message serialises as its type
        assert TS.deserialize_cdr(TS.serialize_cdr(m.msg, m.msgtype), m.msgtype) is not None
    lab = msgs["/waterseg/labels"].msg
    assert lab.header.stamp.sec == 3 and lab.header.stamp.nanosec == 123 and lab.header.frame_id == "cam"
    np.testing.assert_array_equal(_image(lab), labels)
    np.testing.assert_array_equal(_image(msgs["/waterseg/water_prob"].msg), prob)
    hz = msgs["/waterseg/horizon"].msg.vector
    assert (hz.x, hz.y, hz.z) == (0.0, 1.0, -2.5)
    att = msgs["/waterseg/attitude"].msg.vector
    assert att.x == pytest.approx(np.radians(1.0)) and att.y == pytest.approx(np.radians(-2.0)) and att.z == 0
    pose = msgs["/waterseg/camera_pose"].msg
    assert pose.header.frame_id == "water" and pose.pose.position.z == pytest.approx(1.5)
    markers = msgs["/waterseg/obstacles"].msg.markers
    assert markers[0].action == 3  # DELETEALL first: the obstacles of earlier frames vanish
    cyl, text = markers[1], markers[2]
    # the obstacle 12 m ahead and 0.5 m right of a level camera: x = 12 forward, y = -0.5 (left is +y)
    assert cyl.pose.position.x == pytest.approx(12.0) and cyl.pose.position.y == pytest.approx(-0.5)
    assert text.text == "#1 12.0 m"
    st = msgs["/waterseg/status"].msg.status[0]
    assert st.level == 1 and st.message == "previous_plane_kept"  # degraded: WARN
    assert {(v.key, v.value) for v in st.values} >= {
        ("stage.rwps", "previous_plane_kept"),
        ("ms.total", "50.00"),
    }
    assert [diagnostic_level(s) for s in ("ok", "initialising", "nominal_plane_used", "failed")] == [
        0,
        0,
        1,
        2,
    ]
    # a frame without a plane or horizon (mono): labels, water probability, markers (DELETEALL) and status
    bare = frame_messages(make, FrameResult(labels, prob), 0)
    assert {m.topic.rsplit("/", 1)[1] for m in bare} == {"labels", "water_prob", "obstacles", "status"}


def test_rclpy_values():
    data = np.arange(5, dtype=np.uint8)
    v = rclpy_value(data, "sequence<uint8>")
    assert v.typecode == "B" and list(v) == [0, 1, 2, 3, 4]
    assert rclpy_value(2, "octet") == b"\x02"  # DiagnosticStatus.level is a byte in rclpy
    k = rclpy_value(np.eye(3).reshape(-1), "double[9]")
    assert isinstance(k, np.ndarray) and k.dtype == np.float64
    assert rclpy_value(np.float32(1.5), "float") == 1.5 and isinstance(
        rclpy_value(np.float32(1.5), "float"), float
    )
    assert rclpy_value("x", "string") == "x"


# -- the run sinks ----------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.realdata
def test_run_mono_writes_bag_and_rerun_from_a_real_sequence(tmp_path):
    pytest.importorskip("torch", reason="run mono needs the nn extra")
    pytest.importorskip("rerun", reason="the 'rerun' extra (rerun-sdk) is not installed")
    seq = realdata_path("wasr-t-sequence")
    images = [read_image(seq / f"{i:05d}.jpg") for i in range(3)]
    bag_in = tmp_path / "in"
    stamps = _mono_bag(bag_in, images)
    out, bag, rrd = tmp_path / "out", tmp_path / "res.mcap", tmp_path / "res.rrd"
    args = ["run", "mono", "--input", str(bag_in), "--out", str(out), "--video", "none"]
    assert main([*args, "--out-bag", str(bag), "--rerun", str(rrd)]) == 0
    assert bag.is_file() and rrd.is_file() and not list(tmp_path.glob(".*partial*"))
    got = _read_bag(bag)
    assert set(got) == {
        f"/waterseg/{t}" for t in ("labels", "water_prob", "overlay/compressed", "obstacles", "status")
    }
    assert all([t for t, _ in msgs] == stamps for msgs in got.values())  # the input's own timestamps
    log = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    for (t, lab), (_, prob), rec in zip(
        got["/waterseg/labels"], got["/waterseg/water_prob"], log, strict=True
    ):
        assert (
            lab.header.frame_id == "camera" and lab.header.stamp.sec * 10**9 + lab.header.stamp.nanosec == t
        )
        np.testing.assert_array_equal(_image(lab), read_image(out / rec["mask"]))
        np.testing.assert_allclose(_image(prob), read_image(out / rec["water_prob"]) / 255.0, atol=0.51 / 255)
    assert [m.status[0].level for _, m in got["/waterseg/status"]] == [0, 0, 0]
    rows = _rrd_rows(rrd)
    for entity in (
        "camera/image",
        "camera/labels",
        "camera/water_prob",
        "camera/obstacles",
        "status",
        "timings/total",
    ):
        assert rows.get(f"/{entity}") == 3, (entity, rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ros_bag"]["messages"] == 15 and summary["rerun"]["frames"] == 3
    # an output that exists is never replaced without --overwrite (one line, usage error)
    assert main([*args, "--overwrite", "--out-bag", str(bag)]) == 0
    assert main([*args, "--overwrite", "--rerun", str(rrd), "--max-frames", "1"]) == 0
    assert _rrd_rows(rrd)["/camera/labels"] == 1


def test_out_bag_refuses_to_replace_a_file(tmp_path, capsys):
    pytest.importorskip("torch", reason="run mono needs the nn extra")
    from waterseg.io import write_image

    bag = tmp_path / "res.mcap"
    bag.write_bytes(b"a user's file")
    write_image(tmp_path / "photo.png", np.full((64, 96, 3), 120, np.uint8))
    rc = main(
        [
            "run",
            "mono",
            "--input",
            str(tmp_path / "photo.png"),
            "--out",
            str(tmp_path / "o"),
            "--out-bag",
            str(bag),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "exists; pass --overwrite" in err and "Traceback" not in err
    assert len([line for line in err.splitlines() if "error" in line]) == 1
    assert bag.read_bytes() == b"a user's file"


@pytest.mark.slow
def test_run_stereo_bag_folder_and_rerun_have_the_plane(tmp_path):
    pytest.importorskip("rerun", reason="the 'rerun' extra (rerun-sdk) is not installed")
    from tests.test_runner import _simulate

    src = tmp_path / "harbour"
    cfg = _simulate(src, n=3)
    out, bag, rrd = tmp_path / "out", tmp_path / "res_bag", tmp_path / "res.rrd"
    h = str(cfg.camera.height_above_water)
    args = ["run", "stereo", "--input", str(src), "--out", str(out), "--video", "none", "--camera-height", h]
    assert main([*args, "--out-bag", str(bag), "--rerun", str(rrd)]) == 0
    assert (bag / "metadata.yaml").is_file()  # no .mcap suffix: a ROS 2 bag folder
    got = _read_bag(bag)
    log = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    assert [t for t, _ in got["/waterseg/labels"]] == [
        0,
        100_000_000,
        200_000_000,
    ]  # image files: index x 0.1 s
    for (_, pose), (_, hz), (_, att), (_, mk), rec in zip(
        got["/waterseg/camera_pose"],
        got["/waterseg/horizon"],
        got["/waterseg/attitude"],
        got["/waterseg/obstacles"],
        log,
        strict=True,
    ):
        assert pose.pose.position.z == pytest.approx(rec["attitude"]["height"], abs=1e-4)
        assert (hz.vector.x, hz.vector.y, hz.vector.z) == pytest.approx(
            tuple(rec["horizon"][k] for k in "abc")
        )
        assert np.degrees(att.vector.x) == pytest.approx(rec["attitude"]["roll_deg"], abs=1e-4)
        n_pos = sum(o["position"] is not None for o in rec["obstacles"])
        assert mk.markers[0].action == 3 and len(mk.markers) == 1 + 2 * n_pos
    rows = _rrd_rows(rrd)
    for entity in (
        "world/points",
        "world/plane",
        "bev",
        "camera/horizon",
        "camera/labels",
        "timings/disparity",
    ):
        assert rows.get(f"/{entity}") == 3, (entity, rows)


def test_an_interrupted_run_keeps_a_whole_bag(tmp_path):
    from waterseg.run import run_sequence
    from waterseg.run_config import RunOptions
    from waterseg.sinks import create_sink
    from waterseg.sources import Frame, FrameRef

    img = np.zeros((8, 8, 3), np.uint8)

    def frames():
        for i in range(5):
            yield FrameRef(f"{i}", "", f"{i}", i, lambda: Frame(img), stamp_ns=1000 + i)

    class Interrupted:
        def reset(self) -> None:
            pass

        def close(self) -> None:
            pass

        def step(self, frame):
            if frame.id == "3":
                raise KeyboardInterrupt
            return FrameResult(np.ones((8, 8), np.uint8), np.ones((8, 8), np.float32), id=frame.id)

    bag = tmp_path / "part.mcap"
    with pytest.raises(KeyboardInterrupt):
        run_sequence(
            frames(),
            lambda c: Interrupted(),
            tmp_path / "o",
            None,
            "toy",
            tmp_path / "toy-input",  # apart from the output folder
            RunOptions(input=str(tmp_path / "toy-input"), video="none", overlays=False),
            sinks=[create_sink("ros-bag", path=bag, overlay=False)],
        )
    got = _read_bag(bag)
    assert [t for t, _ in got["/waterseg/labels"]] == [1000, 1001, 1002]  # the frames before the interrupt
    assert not list(tmp_path.glob(".*partial*"))


# -- the node -------------------------------------------------------------------------------------------
def _replay(path: Path, core: NodeCore, roles: dict[str, str]):
    out = []
    with AnyReader([path]) as r:
        for conn, t, raw in r.messages():
            if conn.topic in roles:
                out += core.on_message(roles[conn.topic], r.deserialize(raw, conn.msgtype), conn.msgtype, t)
    return out


@pytest.mark.slow
@pytest.mark.realdata
def test_the_node_replays_a_real_bag_as_run_mono_would(tmp_path):
    pytest.importorskip("torch", reason="the mono pipeline needs the nn extra")
    from waterseg.mono import MonoWaterSegmenter

    seq = realdata_path("wasr-t-sequence")
    images = [read_image(seq / f"{i:05d}.jpg") for i in (10, 11, 12)]
    bag = tmp_path / "in"
    stamps = _mono_bag(bag, images)
    core = NodeCore("mono", build_segmenter("mono"), rosbags_factory(TS))
    msgs = _replay(bag, core, {"/camera/image_raw": "image"})
    assert core.frames == 3 and core.dropped == 0
    labels = [m for m in msgs if m.topic == "/waterseg/labels"]
    direct = MonoWaterSegmenter()
    for m, img, t in zip(labels, images, stamps, strict=True):
        assert m.msg.header.frame_id == "bow_camera"  # the input's frame id
        assert m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec == t
        np.testing.assert_array_equal(_image(m.msg), direct.segment(img).labels)
    assert {m.topic for m in msgs} == {
        "/waterseg/labels",
        "/waterseg/water_prob",
        "/waterseg/obstacles",
        "/waterseg/status",
    }
    # what the node publishes serialises as its type: written to a bag and read back whole
    out = tmp_path / "published"
    frame_of = iter(np.repeat(stamps, len(msgs) // len(stamps)))  # each frame's messages in order
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for m in msgs:
            if m.topic not in conns:
                conns[m.topic] = w.add_connection(m.topic, m.msgtype, typestore=TS)
            w.write(conns[m.topic], int(next(frame_of)), TS.serialize_cdr(m.msg, m.msgtype))
    back = _read_bag(out)
    assert [t for t, _ in back["/waterseg/labels"]] == stamps
    for (_, a), m in zip(back["/waterseg/labels"], labels, strict=True):
        np.testing.assert_array_equal(_image(a), _image(m.msg))


@pytest.mark.slow
def test_the_stereo_node_pairs_left_and_right_and_drops_lonely_frames(tmp_path):
    from tests.test_runner import _simulate
    from waterseg.sources.stereo import load_stereo_calibration
    from waterseg.stereo.pipeline import StereoWaterSegmenter, create_pipeline_config

    src = tmp_path / "harbour"
    cfg = _simulate(src, n=4)
    calib = src / "calibration" / "stereo.yaml"
    pipe = create_pipeline_config("waterseg", rwps={"nominal_height": cfg.camera.height_above_water})
    core = NodeCore(
        "stereo",
        build_segmenter("stereo", pipe, calib),
        rosbags_factory(TS),
        NodeOptions(tolerance_ns=5_000_000),
    )
    Image, Header, Time = (
        TS.types[t] for t in ("sensor_msgs/msg/Image", "std_msgs/msg/Header", "builtin_interfaces/msg/Time")
    )

    def msg(img, t):
        h, w = img.shape[:2]
        hdr = Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="left")
        return Image(
            header=hdr, height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3, data=img.reshape(-1)
        )

    lefts = [read_image(src / "left" / f"{i:06d}.png") for i in range(4)]
    rights = [read_image(src / "right" / f"{i:06d}.png") for i in range(4)]
    out = []
    for i in range(4):
        t = 10**9 + i * 10**8
        out += core.on_message("left", msg(lefts[i], t), "sensor_msgs/msg/Image")
        if i != 1:  # frame 1's right image is lost: that frame is dropped, the others go through
            out += core.on_message("right", msg(rights[i], t + 2_000_000), "sensor_msgs/msg/Image")
    bad = msg(lefts[0], 3 * 10**9)
    bad.encoding = "yuv422"  # a message that does not decode is dropped, the node goes on
    out += core.on_message("left", bad, "sensor_msgs/msg/Image")
    assert core.frames == 3 and core.dropped == 2
    direct = StereoWaterSegmenter(load_stereo_calibration(calib), pipe)
    labels = [m.msg for m in out if m.topic == "/waterseg/labels"]
    for m, i in zip(labels, (0, 2, 3), strict=True):
        np.testing.assert_array_equal(_image(m), direct.segment(lefts[i], rights[i]).labels)
    assert sum(m.topic == "/waterseg/camera_pose" for m in out) == 3
    # without --calib the pipeline comes from the CameraInfo pair (built once, not per frame)
    cal = load_stereo_calibration(calib)
    Info, Roi = TS.types["sensor_msgs/msg/CameraInfo"], TS.types["sensor_msgs/msg/RegionOfInterest"]
    K = np.asarray(cal.rectified.K, float)

    def info(tx):
        P = np.column_stack([K, [tx, 0.0, 0.0]])
        return Info(
            header=Header(stamp=Time(sec=0, nanosec=0), frame_id="cam"),
            height=lefts[0].shape[0],
            width=lefts[0].shape[1],
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=K.reshape(-1),
            r=np.eye(3).reshape(-1),
            p=P.reshape(-1),
            binning_x=0,
            binning_y=0,
            roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )

    from_info = NodeCore("stereo", build_segmenter("stereo", pipe), rosbags_factory(TS))
    got, built = [], []
    for i in range(4):
        t = 10**9 + i * 10**8
        for role, tx in (("left_info", 0.0), ("right_info", -K[0, 0] * cal.baseline)):
            from_info.on_message(role, info(tx), "sensor_msgs/msg/CameraInfo")
        got += from_info.on_message("left", msg(lefts[i], t), "sensor_msgs/msg/Image")
        got += from_info.on_message("right", msg(rights[i], t), "sensor_msgs/msg/Image")
        built.append(from_info._calib)
    assert from_info.frames == 4 and all(b is built[0] for b in built)
    direct = StereoWaterSegmenter(load_stereo_calibration(calib), pipe)
    for m, i in zip([m.msg for m in got if m.topic == "/waterseg/labels"], range(4), strict=True):
        np.testing.assert_array_equal(_image(m), direct.segment(lefts[i], rights[i]).labels)
