"""waterseg's results as ROS 2 messages: pure functions, shared by the bag writer and the ROS 2 node.

A message is built by a ``make(msgtype, **fields)`` callable, so the same conversion serves rosbags'
typestore (the bag writer, :func:`rosbags_factory`) and rclpy's generated classes (the node's thin glue):
the functions here only decide *what* goes into each message, never import a ROS library.

The topics (under a namespace, ``/waterseg`` by default), their types and the mapping:

============================  ========================================  ==========================================
topic                         type                                      content
============================  ========================================  ==========================================
``labels``                    sensor_msgs/msg/Image (mono8)             class ids: 0 obstacle, 1 water, 2 sky
``water_prob``                sensor_msgs/msg/Image (32FC1)             water probability, 0..1
``overlay/compressed``        sensor_msgs/msg/CompressedImage (jpeg)    the overlay picture (for viewers)
``horizon``                   geometry_msgs/msg/Vector3Stamped          (x, y, z) = (a, b, c) of the image line
                                                                        a u + b v + c = 0 in the label image's
                                                                        pixels, a^2 + b^2 = 1, b > 0
``attitude``                  geometry_msgs/msg/Vector3Stamped          x = roll, y = pitch (rad, waterseg's
                                                                        :class:`~waterseg.types.Attitude`: roll
                                                                        > 0 right side down, pitch > 0 looking
                                                                        up), z = 0 (yaw is not observed)
``camera_pose``               geometry_msgs/msg/PoseStamped             the camera (optical frame) in the water
                                                                        frame: position (0, 0, camera height),
                                                                        orientation from the water plane
``obstacles``                 visualization_msgs/msg/MarkerArray        DELETEALL, then per obstacle on the
                                                                        water a cylinder and its range as text,
                                                                        in the water frame
``status``                    diagnostic_msgs/msg/DiagnosticArray       level OK / WARN / ERROR from the frame's
                                                                        status; stages, timings as key-values
============================  ========================================  ==========================================

The image messages and the horizon carry the camera's ``frame_id``; the pose and the markers the water
frame (``water_frame_id``): origin on the water right below the camera, z up along the plane normal, x the
camera's viewing direction along the water, y to the left (REP 103). ``horizon``, ``attitude``,
``camera_pose`` and the markers are published only when the pipeline has a water plane (stereo) or a
horizon; a frame without one still gets labels, water probability and status.

The planner's topics (free space as a LaserScan, the bird's-eye grid, the obstacle cloud, the tracks and
the water -> camera TF) are in :mod:`waterseg.ros2.planner`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from waterseg.classes import Label
from waterseg.navigation.frames import quaternion_from_matrix, water_frame
from waterseg.results import OK_STATUSES, FrameResult

__all__ = [
    "DEFAULT_NAMESPACE",
    "TOPIC_TYPES",
    "MakeMsg",
    "OutMessage",
    "diagnostic_level",
    "frame_messages",
    "quaternion_from_matrix",
    "rosbags_factory",
    "water_frame",
]

MakeMsg = Callable[..., Any]
DEFAULT_NAMESPACE = "/waterseg"

#: topic (relative to the namespace) -> message type
TOPIC_TYPES: dict[str, str] = {
    "labels": "sensor_msgs/msg/Image",
    "water_prob": "sensor_msgs/msg/Image",
    "overlay/compressed": "sensor_msgs/msg/CompressedImage",
    "horizon": "geometry_msgs/msg/Vector3Stamped",
    "attitude": "geometry_msgs/msg/Vector3Stamped",
    "camera_pose": "geometry_msgs/msg/PoseStamped",
    "obstacles": "visualization_msgs/msg/MarkerArray",
    "status": "diagnostic_msgs/msg/DiagnosticArray",
}

# diagnostic_msgs/DiagnosticStatus levels
OK, WARN, ERROR = 0, 1, 2
_ERROR_STATUSES = ("failed", "unreadable", "camera_degraded")
# visualization_msgs/Marker types and actions
CYLINDER, TEXT_VIEW_FACING, ADD, DELETEALL = 3, 9, 0, 3
OBSTACLE_HEIGHT_M = 1.5  # drawn height of an obstacle's cylinder


@dataclass(frozen=True)
class OutMessage:
    """One message to publish: the full topic name, its type, the message built by ``make``."""

    topic: str
    msgtype: str
    msg: Any


def diagnostic_level(status: str) -> int:
    """OK for a good frame, ERROR for one without an answer (failed, unreadable, dead camera), WARN else."""
    if status in OK_STATUSES:
        return OK
    return ERROR if status in _ERROR_STATUSES else WARN


def _header(make: MakeMsg, stamp_ns: int, frame_id: str) -> Any:
    stamp = make(
        "builtin_interfaces/msg/Time",
        sec=int(stamp_ns // 1_000_000_000),
        nanosec=int(stamp_ns % 1_000_000_000),
    )
    return make("std_msgs/msg/Header", stamp=stamp, frame_id=frame_id)


def _image(make: MakeMsg, header: Any, arr: np.ndarray, encoding: str) -> Any:
    a = np.ascontiguousarray(arr)
    h, w = a.shape[:2]
    return make(
        "sensor_msgs/msg/Image",
        header=header,
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=int(a.strides[0]),
        data=a.view(np.uint8).reshape(-1),
    )


def _vector3(make: MakeMsg, x: float, y: float, z: float) -> Any:
    return make("geometry_msgs/msg/Vector3", x=float(x), y=float(y), z=float(z))


def _pose(make: MakeMsg, position: tuple[float, float, float], q: tuple[float, float, float, float]) -> Any:
    return make(
        "geometry_msgs/msg/Pose",
        position=make("geometry_msgs/msg/Point", x=position[0], y=position[1], z=position[2]),
        orientation=make("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def _marker(make: MakeMsg, header: Any, ns: str, id: int, type: int, action: int, **fields: Any) -> Any:
    return make(
        "visualization_msgs/msg/Marker", header=header, ns=ns, id=id, type=type, action=action, **fields
    )


def _color(make: MakeMsg, r: float, g: float, b: float, a: float) -> Any:
    return make("std_msgs/msg/ColorRGBA", r=r, g=g, b=b, a=a)


def obstacle_markers(make: MakeMsg, result: FrameResult, header: Any) -> Any:
    """DELETEALL (so obstacles of earlier frames vanish), then a cylinder and a range label per obstacle
    that has a 3D position on the water."""
    markers = [_marker(make, header, "waterseg/obstacles", 0, CYLINDER, DELETEALL)]
    if result.plane is not None:
        R = water_frame(result.plane)
        foot = -result.plane.d * np.asarray(result.plane.normal)
        for o in result.obstacles:
            if o.position is None:
                continue
            x, y, _z = R @ (np.asarray(o.position) - foot)
            rng = o.distance_m if o.distance_m is not None else math.hypot(x, y)
            width = 1.0
            cyl = _pose(make, (float(x), float(y), OBSTACLE_HEIGHT_M / 2), (0.0, 0.0, 0.0, 1.0))
            markers.append(
                _marker(
                    make,
                    header,
                    "waterseg/obstacles",
                    o.id,
                    CYLINDER,
                    ADD,
                    pose=cyl,
                    scale=_vector3(make, width, width, OBSTACLE_HEIGHT_M),
                    color=_color(make, 1.0, 0.35, 0.1, 0.8),
                    frame_locked=False,
                )
            )
            label = _pose(make, (float(x), float(y), OBSTACLE_HEIGHT_M + 0.5), (0.0, 0.0, 0.0, 1.0))
            markers.append(
                _marker(
                    make,
                    header,
                    "waterseg/obstacle_ranges",
                    o.id,
                    TEXT_VIEW_FACING,
                    ADD,
                    pose=label,
                    scale=_vector3(make, 0.0, 0.0, 0.6),
                    color=_color(make, 1.0, 1.0, 1.0, 1.0),
                    text=f"#{o.id} {rng:.1f} m",
                )
            )
    return make("visualization_msgs/msg/MarkerArray", markers=markers)


def status_message(make: MakeMsg, result: FrameResult, header: Any, name: str) -> Any:
    """One DiagnosticStatus: level from the status, message = status (and error), values = the stages,
    the stage timings (ms), the water fraction and the obstacle count."""
    kv = "diagnostic_msgs/msg/KeyValue"
    values = [make(kv, key="status", value=result.status)]
    values += [make(kv, key=f"stage.{k}", value=str(v)) for k, v in result.stages.items()]
    values += [make(kv, key=f"ms.{k}", value=f"{v * 1000:.2f}") for k, v in result.timings.items()]
    values.append(make(kv, key="water_fraction", value=f"{float(np.mean(result.labels == Label.WATER)):.4f}"))
    values.append(make(kv, key="obstacles", value=str(len(result.obstacles))))
    message = result.status + (f": {result.error}" if result.error else "")
    st = make(
        "diagnostic_msgs/msg/DiagnosticStatus",
        level=diagnostic_level(result.status),
        name=name,
        message=message,
        hardware_id=result.id,
        values=values,
    )
    return make("diagnostic_msgs/msg/DiagnosticArray", header=header, status=[st])


def frame_messages(
    make: MakeMsg,
    result: FrameResult,
    stamp_ns: int,
    *,
    frame_id: str = "camera",
    water_frame_id: str = "water",
    namespace: str = DEFAULT_NAMESPACE,
    overlay: np.ndarray | None = None,
    jpeg_quality: int = 80,
    name: str = "waterseg",
    planner: bool = True,
) -> list[OutMessage]:
    """Every message of one frame (see the module's table, and :mod:`waterseg.ros2.planner`'s for the
    planner's: free space, grid, obstacle cloud, tracks, TF; ``planner=False`` leaves them out).
    ``overlay``: an RGB picture to publish as ``overlay/compressed`` (None: not published)."""
    ns = namespace.rstrip("/")
    cam = _header(make, stamp_ns, frame_id)
    water = _header(make, stamp_ns, water_frame_id)
    out: list[tuple[str, Any]] = [
        ("labels", _image(make, cam, np.asarray(result.labels, np.uint8), "mono8")),
        ("water_prob", _image(make, cam, np.asarray(result.water_prob, "<f4"), "32FC1")),
    ]
    if overlay is not None:
        import cv2

        ok, buf = cv2.imencode(
            ".jpg", np.ascontiguousarray(overlay[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]
        )
        if ok:
            out.append(
                (
                    "overlay/compressed",
                    make("sensor_msgs/msg/CompressedImage", header=cam, format="jpeg", data=buf.reshape(-1)),
                )
            )
    if result.horizon is not None:
        h = result.horizon
        out.append(
            (
                "horizon",
                make("geometry_msgs/msg/Vector3Stamped", header=cam, vector=_vector3(make, h.a, h.b, h.c)),
            )
        )
    if result.attitude is not None:
        a = result.attitude
        out.append(
            (
                "attitude",
                make(
                    "geometry_msgs/msg/Vector3Stamped",
                    header=cam,
                    vector=_vector3(make, a.roll, a.pitch, 0.0),
                ),
            )
        )
    if result.plane is not None:
        q = quaternion_from_matrix(water_frame(result.plane))
        pose = _pose(make, (0.0, 0.0, float(result.plane.height)), q)
        out.append(("camera_pose", make("geometry_msgs/msg/PoseStamped", header=water, pose=pose)))
    out.append(("obstacles", obstacle_markers(make, result, water)))
    out.append(("status", status_message(make, result, cam, name)))
    msgs = [OutMessage(f"{ns}/{t}", TOPIC_TYPES[t], m) for t, m in out]
    if planner:
        from waterseg.ros2.planner import planner_messages

        for t, kind, m in planner_messages(make, result, water, frame_id):
            msgs.append(OutMessage(t if t.startswith("/") else f"{ns}/{t}", kind, m))
    return msgs


def rosbags_factory(typestore: Any) -> MakeMsg:
    """``make`` for rosbags' typestore: the fields not given get their type's default (0, "", False, an
    empty sequence, a default sub-message), as rclpy's classes do."""
    from rosbags.typesys.store import Nodetype  # type: ignore[import-not-found,unused-ignore]

    numeric = {
        "bool": np.bool_,
        "byte": np.uint8,
        "char": np.uint8,
        "int8": np.int8,
        "uint8": np.uint8,
        "int16": np.int16,
        "uint16": np.uint16,
        "int32": np.int32,
        "uint32": np.uint32,
        "int64": np.int64,
        "uint64": np.uint64,
        "float32": np.float32,
        "float64": np.float64,
    }

    def base_default(name: str) -> Any:
        if name == "string":
            return ""
        if name == "bool":
            return False
        return 0.0 if name.startswith("float") else 0

    def default(desc: Any) -> Any:
        kind, rest = desc
        if kind == Nodetype.BASE:
            return base_default(rest[0])
        if kind == Nodetype.NAME:
            return make(rest)
        sub, n = rest
        if sub[0] == Nodetype.BASE and sub[1][0] in numeric:
            return np.zeros(n if kind == Nodetype.ARRAY else 0, numeric[sub[1][0]])
        return [default(sub) for _ in range(n)] if kind == Nodetype.ARRAY else []

    def make(msgtype: str, **fields: Any) -> Any:
        if msgtype not in typestore.types:
            from waterseg.ros2.planner import MissingMessageType

            raise MissingMessageType(
                f"{msgtype} is not in the typestore (ros2.planner.register_types adds it)"
            )
        cls = typestore.types[msgtype]
        for fname, desc in typestore.fielddefs[msgtype][1]:
            if fname not in fields:
                fields[fname] = default(desc)
        return cls(**fields)

    return make
