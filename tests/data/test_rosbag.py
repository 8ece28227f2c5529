"""ROS 1 and ROS 2 (sqlite3, MCAP) bags written with rosbags itself, read back and synchronised."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from waterseg import DataError

rosbags = pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags) is not installed")

from rosbags.typesys import Stores, get_typestore  # noqa: E402

from waterseg.data.rosbag import bag_topics, read_bag  # noqa: E402

H, W = 24, 32
K = [200.0, 0.0, 16.0, 0.0, 200.0, 12.0, 0.0, 0.0, 1.0]


def _header(ts, t_ns, frame_id):
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    stamp = Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9)
    if "seq" in Header.__dataclass_fields__:  # ROS 1
        return Header(seq=0, stamp=stamp, frame_id=frame_id)
    return Header(stamp=stamp, frame_id=frame_id)


def _image_msg(ts, t_ns, img, encoding, frame_id):
    Image = ts.types["sensor_msgs/msg/Image"]
    data = img[..., ::-1] if encoding == "bgr8" else img
    return Image(
        header=_header(ts, t_ns, frame_id),
        height=H,
        width=W,
        encoding=encoding,
        is_bigendian=0,
        step=W * 3,
        data=np.ascontiguousarray(data).reshape(-1),
    )


def _compressed_msg(ts, t_ns, img):
    Msg = ts.types["sensor_msgs/msg/CompressedImage"]
    _ok, enc = cv2.imencode(".png", img[..., ::-1])
    return Msg(header=_header(ts, t_ns, "right"), format="png", data=enc.reshape(-1))


def _info_msg(ts, tx):
    Info = ts.types["sensor_msgs/msg/CameraInfo"]
    Roi = ts.types["sensor_msgs/msg/RegionOfInterest"]
    P = [200.0, 0.0, 16.0, tx, 0.0, 200.0, 12.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    mats = {"d": np.zeros(5), "k": np.array(K), "r": np.eye(3).reshape(-1), "p": np.array(P)}
    if "D" in Info.__dataclass_fields__:  # ROS 1 spells them D, K, R, P
        mats = {k.upper(): v for k, v in mats.items()}
    return Info(
        header=_header(ts, 0, "cam"),
        height=H,
        width=W,
        distortion_model="plumb_bob",
        binning_x=0,
        binning_y=0,
        roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        **mats,
    )


def _cloud_msg(ts, t_ns, pts):
    PC2 = ts.types["sensor_msgs/msg/PointCloud2"]
    Field = ts.types["sensor_msgs/msg/PointField"]
    fields = [
        Field(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(("x", "y", "z", "intensity"))
    ]
    data = np.ascontiguousarray(pts, dtype="<f4")
    return PC2(
        header=_header(ts, t_ns, "lidar"),
        height=1,
        width=len(pts),
        fields=fields,
        is_bigendian=False,
        point_step=16,
        row_step=16 * len(pts),
        data=data.view(np.uint8).reshape(-1),
        is_dense=True,
    )


def _frames():
    rng = np.random.default_rng(0)
    out = []
    for i in range(5):
        t = 1_000_000_000 + i * 100_000_000  # 10 Hz
        left = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
        right = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
        pts = rng.normal(size=(50 + i, 4)).astype(np.float32)
        out.append((t, left, right, pts))
    return out


def _write(path, kind):
    frames = _frames()
    if kind == "ros1":
        from rosbags.rosbag1 import Writer

        ts = get_typestore(Stores.ROS1_NOETIC)
        writer = Writer(path)
        serialize = ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        ts = get_typestore(Stores.ROS2_HUMBLE)
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
        serialize = ts.serialize_cdr
    with writer:
        c_left = writer.add_connection("/left/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        c_right = writer.add_connection(
            "/right/image_raw/compressed", "sensor_msgs/msg/CompressedImage", typestore=ts
        )
        c_li = writer.add_connection("/left/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        c_ri = writer.add_connection("/right/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        c_pts = writer.add_connection("/lidar/points", "sensor_msgs/msg/PointCloud2", typestore=ts)

        def put(conn, t, msg, msgtype):
            writer.write(conn, t, serialize(msg, msgtype))

        put(c_li, 900_000_000, _info_msg(ts, 0.0), "sensor_msgs/msg/CameraInfo")
        put(c_ri, 900_000_000, _info_msg(ts, -200.0 * 0.12), "sensor_msgs/msg/CameraInfo")
        for i, (t, left, right, pts) in enumerate(frames):
            put(
                c_left,
                t,
                _image_msg(ts, t, left, "bgr8" if i % 2 else "rgb8", "left"),
                "sensor_msgs/msg/Image",
            )
            if i != 3:  # the right image of frame 3 was dropped
                put(
                    c_right,
                    t + 3_000_000,
                    _compressed_msg(ts, t + 3_000_000, right),
                    "sensor_msgs/msg/CompressedImage",
                )
            put(c_pts, t + 8_000_000, _cloud_msg(ts, t - 8_000_000, pts), "sensor_msgs/msg/PointCloud2")
    return frames


@pytest.mark.parametrize("kind", ["sqlite3", "mcap", "ros1"])
def test_bag_roundtrip_and_sync(tmp_path, kind):
    path = tmp_path / ("bag.bag" if kind == "ros1" else "bag")
    frames = _write(path, kind)
    topics = bag_topics(path)
    assert set(topics) == {
        "/left/image_raw",
        "/right/image_raw/compressed",
        "/left/camera_info",
        "/right/camera_info",
        "/lidar/points",
    }
    out = list(
        read_bag(
            path,
            left="/left/image_raw",
            right="/right/image_raw/compressed",
            points="/lidar/points",
            left_info="/left/camera_info",
            right_info="/right/camera_info",
            tolerance_ns=20_000_000,
        )
    )
    assert len(out) == 5
    for got, (t, left, _right, pts) in zip(out, frames, strict=True):
        assert got.timestamp_ns == t
        assert np.array_equal(got.left, left)  # rgb8 and bgr8 both come out as RGB
        assert np.array_equal(got.points, pts) and got.offsets_ns["points"] == -8_000_000
    assert out[3].right is None  # the dropped right image degrades that frame only
    assert all(np.array_equal(o.right, f[2]) for o, f in zip(out, frames, strict=True) if o.right is not None)
    calib = out[0].stereo_calibration
    assert calib is not None and calib.baseline == pytest.approx(0.12)


def test_tolerance_excludes_far_partners(tmp_path):
    path = tmp_path / "bag"
    _write(path, "sqlite3")
    out = list(
        read_bag(path, left="/left/image_raw", right="/right/image_raw/compressed", tolerance_ns=1_000_000)
    )
    assert all(o.right is None for o in out)  # right images are 3 ms off


def test_bag_errors(tmp_path):
    with pytest.raises(DataError, match="bag not found"):
        list(read_bag(tmp_path / "missing.bag", left="/x"))
    path = tmp_path / "bag"
    _write(path, "sqlite3")
    with pytest.raises(DataError, match="not in the bag"):
        list(read_bag(path, left="/camera/left"))
