"""Stereo images, CameraInfo and PointCloud2 from ROS 1 and ROS 2 bags (sqlite3 and MCAP), via rosbags.

One facade (rosbags' AnyReader) over every bag format. The left image stream is the master: each left
image is paired with the right image and the point cloud nearest in time within ``tolerance_ns``
(header stamps; the bag's receive time when a stamp is zero). Frames without a partner inside the
tolerance still come out, with that partner missing, so a dropped message degrades one frame only.
Needs the ``ros`` extra.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from waterseg.calibration.ros import RosCameraInfo, stereo_from_ros
from waterseg.errors import ConfigError, DataError, DependencyError
from waterseg.geometry.transforms import finite_rows
from waterseg.roles import ROLES
from waterseg.types import StereoCalibration

__all__ = [
    "BagFrame",
    "bag_topics",
    "camera_info",
    "decode_image",
    "decode_pointcloud2",
    "message_stamp_ns",
    "read_bag",
]

IMAGE_TYPES = {"sensor_msgs/msg/Image", "sensor_msgs/Image"}
COMPRESSED_TYPES = {"sensor_msgs/msg/CompressedImage", "sensor_msgs/CompressedImage"}
INFO_TYPES = {"sensor_msgs/msg/CameraInfo", "sensor_msgs/CameraInfo"}
CLOUD_TYPES = {"sensor_msgs/msg/PointCloud2", "sensor_msgs/PointCloud2"}


def _anyreader() -> Any:
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:
        raise DependencyError("rosbags", "ros", "Reading ROS bags") from None
    return AnyReader


@dataclass
class BagFrame:
    """One synchronised frame. Images (H, W, 3) uint8 RGB; points (N, 4) float32 x, y, z, intensity."""

    timestamp_ns: int
    left: np.ndarray | None  # None: the image message could not be decoded (``errors["left"]`` says why)
    right: np.ndarray | None = None
    points: np.ndarray | None = None
    left_info: RosCameraInfo | None = None
    right_info: RosCameraInfo | None = None
    offsets_ns: dict[str, int] = field(default_factory=dict)
    #: role -> why that role's message of this frame could not be decoded
    errors: dict[str, str] = field(default_factory=dict)

    @property
    def stereo_calibration(self) -> StereoCalibration | None:
        if self.left_info is None or self.right_info is None:
            return None
        return stereo_from_ros(self.left_info, self.right_info)


def bag_topics(path: str | Path) -> dict[str, str]:
    """Topic -> message type of a bag (ROS 1 file, or ROS 2 folder / file)."""
    AnyReader = _anyreader()
    reader = _open(AnyReader, Path(path))
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def _open(AnyReader: Any, path: Path) -> Any:
    if not path.exists():
        raise DataError("bag not found", path)
    try:
        reader = AnyReader([path])
        reader.open()
    except Exception as exc:  # rosbags raises several reader errors; name the file and the cause
        raise DataError(f"cannot open bag: {exc}", path) from None
    return reader


_ENCODINGS = {
    "rgb8": (3, False),
    "bgr8": (3, True),
    "rgba8": (4, False),
    "bgra8": (4, True),
    "mono8": (1, False),
    "8UC1": (1, False),
    "8UC3": (3, True),
}


def decode_image(msg: Any, msgtype: str) -> np.ndarray:
    """sensor_msgs Image (rgb8, bgr8, rgba8, bgra8, mono8, mono16) or CompressedImage -> (H, W, 3) RGB uint8
    (mono16 scaled by the frame's own range, :func:`waterseg.io.as_rgb8`)."""
    import cv2

    if msgtype in COMPRESSED_TYPES:
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"cannot decode CompressedImage ({msg.format})")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    h, w, enc = int(msg.height), int(msg.width), str(msg.encoding)
    data = np.frombuffer(bytes(msg.data), np.uint8)
    if enc in ("mono16", "16UC1"):
        arr = data.view(">u2" if msg.is_bigendian else "<u2").reshape(h, int(msg.step) // 2)[:, :w]
        from waterseg.io import as_rgb8

        return as_rgb8(arr)  # scaled by the frame's own range, as every 16-bit camera image
    if enc not in _ENCODINGS:
        raise ValueError(f"unsupported image encoding {enc!r}")
    ch, bgr = _ENCODINGS[enc]
    arr = data.reshape(h, int(msg.step))[:, : w * ch].reshape(h, w, ch)
    if ch == 1:
        return np.repeat(arr, 3, axis=2)
    rgb = arr[..., :3][..., ::-1] if bgr else arr[..., :3]
    return np.ascontiguousarray(rgb)


_PF_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def decode_pointcloud2(msg: Any) -> np.ndarray:
    """PointCloud2 -> (N, 4) float32 x, y, z, intensity (0 when the cloud has no intensity); NaN points dropped."""
    fields = {f.name: f for f in msg.fields}
    for name in ("x", "y", "z"):
        if name not in fields:
            raise ValueError(f"PointCloud2 without field {name!r}")
    endian = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for name in ("x", "y", "z", "intensity"):
        f = fields.get(name) or (fields.get("reflectivity") if name == "intensity" else None)
        if f is None:
            continue
        names.append(name)
        formats.append(endian + _PF_TYPES[int(f.datatype)])
        offsets.append(int(f.offset))
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(msg.point_step)})
    n = int(msg.width) * int(msg.height)
    rec = np.frombuffer(bytes(msg.data), dtype=dt, count=n)
    out = np.zeros((n, 4), np.float32)
    for i, name in enumerate(("x", "y", "z", "intensity")):
        if name in names:
            out[:, i] = rec[name]
    return out[finite_rows(out[:, :3])]


def camera_info(msg: Any) -> RosCameraInfo:
    """A CameraInfo message (ROS 1 or 2, rosbags or rclpy) as :class:`RosCameraInfo`."""

    def field(name: str) -> np.ndarray:  # ROS 2 spells them d, k, r, p; ROS 1 D, K, R, P
        value = getattr(msg, name, None)
        return np.asarray(value if value is not None else getattr(msg, name.upper()), dtype=np.float64)

    d = field("d")
    return RosCameraInfo(
        image_size=(int(msg.width), int(msg.height)),
        K=field("k").reshape(3, 3),
        D=d if d.size in (0, 4, 5, 8) else np.zeros(0),
        R=field("r").reshape(3, 3),
        P=field("p").reshape(3, 4),
        distortion_model=str(msg.distortion_model),
    )


def message_stamp_ns(msg: Any, fallback: int) -> int:
    """The header stamp of a message in ns (``fallback`` when it has none or it is zero)."""
    header = getattr(msg, "header", None)
    if header is None:
        return fallback
    st = header.stamp
    ns = int(getattr(st, "sec", 0)) * 1_000_000_000 + int(getattr(st, "nanosec", getattr(st, "nsec", 0)))
    return ns or fallback


def _check_topics(path: Path, topics: dict[str, Any], wanted: dict[str, str | None]) -> None:
    """Every wanted topic is in the bag (a DataError listing them otherwise) and holds the message type its
    role takes (the role table's; a ConfigError naming the topics that do otherwise)."""
    for role, topic in wanted.items():
        if topic is not None and topic not in topics:
            raise DataError(f"topic {topic!r} ({role}) not in the bag; it has {sorted(topics)}", path)
    for role, topic in wanted.items():
        if topic is None:
            continue
        msgtype = str(topics[topic].msgtype)
        row = ROLES[role]
        if not row.accepts(msgtype):
            fitting = sorted(t for t, c in topics.items() if row.accepts(str(c.msgtype)))
            kinds = " or ".join("/" + t.rsplit("/", 1)[-1] for t in row.msgtypes)
            raise ConfigError(
                f"{path}: topic {topic!r} ({role}) holds {msgtype} messages, not {kinds}; "
                f"topics that do: {fitting or 'none'}"
            )


class _Pairing:
    """The master images waiting for their partners (the right image, the cloud), each partner's messages
    by stamp, and the last good CameraInfo of each camera: a frame is emitted once every partner has a
    message past its stamp plus the tolerance (or at the end of the bag)."""

    def __init__(self, partners: list[str], tolerance_ns: int) -> None:
        self.tolerance_ns = tolerance_ns
        self.pending: deque[tuple[int, np.ndarray | None, str | None]] = deque()
        self.buffers: dict[str, deque[tuple[int, Any]]] = {r: deque() for r in partners}
        self.latest = dict.fromkeys(partners, -1)
        self.infos: dict[str, RosCameraInfo] = {}

    def add(self, role: str, t: int, value: Any, error: str | None) -> None:
        """A decoded message of ``role`` at ``t`` (``error``: why it could not be decoded)."""
        if role == "left":
            self.pending.append((t, None if error is not None else value, error))
        else:
            self.buffers[role].append((t, error if error is not None else value))
            self.latest[role] = max(self.latest[role], t)

    def emit(self, flush: bool) -> Iterator[BagFrame]:
        tol = self.tolerance_ns
        while self.pending:
            t, img, error = self.pending[0]
            if not flush and any(last <= t + tol for last in self.latest.values()):
                return
            self.pending.popleft()
            infos = self.infos
            frame = BagFrame(t, img, left_info=infos.get("left_info"), right_info=infos.get("right_info"))
            if error is not None:
                frame.errors["left"] = error
            for role, buf in self.buffers.items():
                while buf and buf[0][0] < t - tol:
                    buf.popleft()
                if buf:
                    j = int(np.argmin([abs(s - t) for s, _ in buf]))
                    s, value = buf[j]
                    if abs(s - t) <= tol:
                        if isinstance(value, str):  # that message could not be decoded
                            frame.errors[role] = value
                        else:
                            setattr(frame, role, value)
                        frame.offsets_ns[role] = s - t
            yield frame


def read_bag(
    path: str | Path,
    left: str,
    right: str | None = None,
    points: str | None = None,
    left_info: str | None = None,
    right_info: str | None = None,
    tolerance_ns: int = 20_000_000,
) -> Iterator[BagFrame]:
    """Synchronised frames from a bag. Topic names are the bag's (see :func:`bag_topics`).

    A message that cannot be decoded stays in the sequence as what it is: a left image gives a frame whose
    ``left`` is None, a right image or cloud is missing from its frame, and ``errors`` says why (frames
    are never renumbered). An unknown topic raises DataError listing the topics present; a topic of the
    wrong message type (an IMU topic as the image) a ConfigError naming its type.
    """
    AnyReader = _anyreader()
    path = Path(path)
    reader = _open(AnyReader, path)
    try:
        topics = {c.topic: c for c in reader.connections}
        wanted = {
            "left": left,
            "right": right,
            "points": points,
            "left_info": left_info,
            "right_info": right_info,
        }
        _check_topics(path, topics, wanted)
        role_of = {t: r for r, t in wanted.items() if t is not None}
        pairing = _Pairing([r for r in ("right", "points") if wanted[r] is not None], tolerance_ns)
        for conn, bag_t, raw in reader.messages(connections=[topics[t] for t in role_of]):
            role = role_of[conn.topic]
            kind = ROLES[role].message
            t = int(bag_t)
            value: Any = None
            error: str | None = None
            try:
                msg = reader.deserialize(raw, conn.msgtype)
                t = message_stamp_ns(msg, int(bag_t))
                if kind == "camera_info":
                    pairing.infos[role] = camera_info(msg)
                    continue
                value = decode_pointcloud2(msg) if kind == "points" else decode_image(msg, conn.msgtype)
            except Exception as exc:  # a corrupt message: that frame's failure, the bag goes on
                if kind == "camera_info":
                    continue  # the last good CameraInfo stays in force
                error = f"the {conn.topic} message at {bag_t} ns could not be decoded ({type(exc).__name__}: {exc})"
            pairing.add(role, t, value, error)
            yield from pairing.emit(flush=False)
        yield from pairing.emit(flush=True)
    finally:
        reader.close()
