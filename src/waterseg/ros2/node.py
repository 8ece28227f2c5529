"""The ROS 2 node: ``python -m waterseg.ros2 --pipeline stereo|lidar|mono ...``.

:class:`NodeCore` is everything the node does that is not rclpy: it takes each received message with its
sensor role (:data:`waterseg.roles.ROLES`: ``image`` / ``left``, ``right``, ``left_info``, ``right_info``,
``points``, ...), decodes it by the role's message kind (the same decoders as the bag reader), pairs the
image with its partner (the right image, the point cloud: the role's Frame field) by header stamp within a
tolerance, runs the pipeline's ``step`` and returns the messages to publish (the bag writer's
conversion, :func:`waterseg.ros2.messages.frame_messages`). Tests replay a bag through it without rclpy.
:func:`main` is the thin rclpy glue: subscriptions that call :meth:`NodeCore.on_message`, publishers per
output topic, and :func:`rclpy_factory`, which builds rclpy's message classes from the same fields.
"""

from __future__ import annotations

import argparse
import array
import sys
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from waterseg.errors import ConfigError, WatersegError
from waterseg.pipelines import Pipeline, get_pipeline
from waterseg.results import FrameResult
from waterseg.roles import ROLES
from waterseg.ros2.messages import DEFAULT_NAMESPACE, MakeMsg, OutMessage, frame_messages
from waterseg.types import Frame

__all__ = [
    "NodeCore",
    "NodeOptions",
    "build_segmenter",
    "default_topics",
    "main",
    "rclpy_factory",
    "rclpy_value",
]


def _roles() -> dict[str, tuple[str, ...]]:
    """The roles each registered pipeline subscribes to (its spec's ``inputs``)."""
    from waterseg.pipelines import PIPELINES

    return {name: spec.inputs for name, spec in PIPELINES.items()}


def default_topics() -> dict[str, str]:
    """The node's default topic of every sensor role (the role table's)."""
    return {name: role.topic for name, role in ROLES.items()}


@dataclass(frozen=True)
class NodeOptions:
    """namespace: of the output topics; tolerance_ns: how far apart an image and its partner may be;
    overlay: also publish ``overlay/compressed``; max_pending: images kept waiting for a partner."""

    namespace: str = DEFAULT_NAMESPACE
    tolerance_ns: int = 20_000_000
    overlay: bool = False
    max_pending: int = 4


Factory = Callable[[Any], Pipeline]  # calibration (or None) -> pipeline


class NodeCore:
    """The node's callback logic for one pipeline kind (no rclpy). ``factory(calibration)`` builds the
    pipeline (again when a stereo calibration from CameraInfo changes); ``make`` builds messages."""

    def __init__(
        self, kind: str, factory: Factory, make: MakeMsg, options: NodeOptions | None = None
    ) -> None:
        self.spec = get_pipeline(kind)
        self.kind = kind
        self.roles = self.spec.inputs
        self.partner = self.spec.partner
        self.factory = factory
        self.make = make
        self.options = options or NodeOptions()
        self._seg: Pipeline | None = None
        self._seg_calib: Any = None
        self._pending: deque[tuple[int, np.ndarray, str]] = deque()
        self._partners: deque[tuple[int, np.ndarray]] = deque()
        self._infos: dict[str, Any] = {}
        self._calib: Any = None
        self.frames = 0
        self.dropped = 0
        self.failed = 0
        self.last_result: FrameResult | None = None

    # -- input -----------------------------------------------------------------------------------------
    def on_message(self, role: str, msg: Any, msgtype: str, receive_ns: int = 0) -> list[OutMessage]:
        """One received message; returns the messages to publish (empty until a frame is complete). A
        message that does not decode is dropped (counted), never raised: the node keeps running."""
        from waterseg.data.rosbag import camera_info, decode_image, decode_pointcloud2, message_stamp_ns

        if role not in self.roles:
            raise ConfigError(f"the {self.kind} pipeline has no input {role!r} ({', '.join(self.roles)})")
        stamp = message_stamp_ns(msg, receive_ns)
        kind = ROLES[role].message
        try:
            if kind == "camera_info":
                info = camera_info(msg)
                if self._infos.get(role) != info:  # CameraInfo repeats every frame: rebuild only on a change
                    self._infos[role] = info
                    self._calib = None
                return []
            value = decode_pointcloud2(msg) if kind == "points" else decode_image(msg, msgtype)
            if role == self.partner:
                self._partners.append((stamp, value))
            elif role == self.spec.master:
                frame_id = str(getattr(getattr(msg, "header", None), "frame_id", "") or "camera")
                self._pending.append((stamp, value, frame_id))
                while len(self._pending) > self.options.max_pending:
                    self._pending.popleft()
                    self.dropped += 1
        except (ValueError, KeyError, AttributeError, TypeError):
            self.dropped += 1
            return []
        return self._drain()

    def _drain(self) -> list[OutMessage]:
        out: list[OutMessage] = []
        tol = self.options.tolerance_ns
        while self._pending:
            t, image, frame_id = self._pending[0]
            partner = None
            if self.partner is not None:
                while self._partners and self._partners[0][0] < t - tol:
                    self._partners.popleft()
                near = [p for p in self._partners if abs(p[0] - t) <= tol]
                if near:
                    partner = min(near, key=lambda p: abs(p[0] - t))[1]
                elif self._partners and self._partners[-1][0] > t + tol:
                    self._pending.popleft()  # its partner never came
                    self.dropped += 1
                    continue
                else:
                    break  # wait for the partner
            self._pending.popleft()
            out += self._process(t, image, partner, frame_id)
        return out

    # -- processing ------------------------------------------------------------------------------------
    def _calibration(self) -> Any:
        """The calibration of the last CameraInfo messages (built once per change; the pipelines whose spec
        builds one from CameraInfo), or None."""
        info_roles = {r for r in self.roles if ROLES[r].message == "camera_info"}
        build = self.spec.calibration_from_camera_info
        if build is None or not info_roles or not info_roles <= set(self._infos):
            return None
        if self._calib is None:
            self._calib = build(self._infos)
        return self._calib

    def _process(self, stamp: int, image: np.ndarray, partner: Any, frame_id: str) -> list[OutMessage]:
        id = f"{stamp}"
        calib = self._calibration()
        try:
            if self._seg is None or (calib is not None and calib != self._seg_calib):
                self._seg = self.factory(calib)
                self._seg_calib = calib
            result = self._step(image, partner, id)
        except ConfigError:
            raise  # a set-up error (no calibration, a bad weights file) stops the node with its message
        except (WatersegError, ValueError) as exc:
            result = FrameResult.failed(
                image.shape[:2], "failed", f"{type(exc).__name__}: {exc}", self.frames, id
            )
            self.failed += 1
        result.index = self.frames
        self.frames += 1
        self.last_result = result
        overlay = None
        if self.options.overlay:
            from waterseg.viz import render_result

            overlay = render_result(image, result)
        return frame_messages(
            self.make, result, stamp, frame_id=frame_id, namespace=self.options.namespace, overlay=overlay
        )

    def _step(self, image: np.ndarray, partner: Any, id: str) -> FrameResult:
        assert self._seg is not None
        frame = Frame(image, id=id)
        if self.partner is not None:
            field = ROLES[self.partner].field
            assert field is not None  # a partner is an image or a cloud (the spec checks it)
            setattr(frame, field, partner)
        return self._seg.step(frame)


def build_segmenter(kind: str, config: Any = None, calib: str | Path | None = None) -> Factory:
    """The pipeline factory of a node: ``config`` is the pipeline's config object (None: its default
    preset); ``calib`` a calibration file (instead of the CameraInfo topics, or where the pipeline has
    none). A pipeline that needs a calibration and has neither is a set-up error at its first frame."""
    spec = get_pipeline(kind)
    cfg = config if config is not None else spec.resolve_config()
    fixed: Any = None
    if calib is not None:
        if spec.load_calibration is None:
            raise ConfigError(f"the {kind} pipeline takes no calibration file (--calib)")
        fixed = spec.load_calibration(Path(calib))
    elif spec.calibration_required and spec.calibration_from_camera_info is None:
        raise ConfigError(f"the {kind} node needs --calib FILE (its calibration)")
    if not spec.calibration_required:  # one pipeline, built now: a bad weights file stops the node at once
        seg = spec.build(cfg, fixed)
        return lambda _cal: seg

    def make(cal: Any) -> Pipeline:
        use = fixed if fixed is not None else cal
        if use is None:
            raise ConfigError(f"no {kind} calibration: publish its CameraInfo topics or pass --calib FILE")
        return spec.build(cfg, use)

    return make


# -- rclpy glue ----------------------------------------------------------------------------------------
_ARRAY_CODES = {
    "uint8": "B",
    "octet": "B",
    "int8": "b",
    "float32": "f",
    "float64": "d",
    "int32": "i",
    "uint32": "I",
}


def rclpy_value(value: Any, typename: str) -> Any:
    """A field value as rclpy's generated setters want it: ``octet`` -> bytes of one; numeric sequences
    and arrays -> ``array.array`` (numpy arrays are not accepted as sequences of int); the rest as is."""
    if typename == "octet" and isinstance(value, int | np.integer):
        return bytes([int(value)])
    base = typename.split("<", 1)[1].rstrip(">").split(",")[0] if typename.startswith("sequence<") else ""
    if not base and "[" in typename:
        base = typename.split("[", 1)[0]
    if base in _ARRAY_CODES and isinstance(value, np.ndarray):
        code = _ARRAY_CODES[base]
        if base.startswith("float") and "[" in typename:  # fixed-size float arrays take numpy arrays
            return np.asarray(value, {"f": np.float32, "d": np.float64}[code])
        return array.array(
            code,
            np.asarray(value)
            .astype(
                {
                    "B": np.uint8,
                    "b": np.int8,
                    "f": np.float32,
                    "d": np.float64,
                    "i": np.int32,
                    "I": np.uint32,
                }[code]
            )
            .tobytes(),
        )
    if isinstance(value, np.generic):
        return value.item()
    return value


def rclpy_factory() -> MakeMsg:  # pragma: no cover - needs rclpy (a ROS 2 install)
    """``make`` for rclpy: the message class from its type name, each field through :func:`rclpy_value`."""
    from rosidl_runtime_py.utilities import get_message

    from waterseg.ros2.planner import MissingMessageType

    def make(msgtype: str, **fields: Any) -> Any:
        try:
            cls = get_message(msgtype)
        except (AttributeError, ModuleNotFoundError, ValueError) as exc:
            raise MissingMessageType(msgtype) from exc
        types = cls.get_fields_and_field_types()
        msg = cls()
        for k, v in fields.items():
            setattr(msg, k, rclpy_value(v, types.get(k, "")))
        return msg

    return make


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m waterseg.ros2",
        description="waterseg as a ROS 2 node: subscribes to the camera (and stereo / LiDAR) topics, publishes "
        "labels, water probability, horizon, attitude, camera pose, obstacles and status under --namespace.",
    )
    p.add_argument("--pipeline", choices=tuple(_roles()), required=True)
    p.add_argument("--preset", help="a preset of the pipeline (as `waterseg run`)")
    p.add_argument("--config", type=Path, help="a YAML config of the pipeline")
    p.add_argument("--set", dest="sets", action="append", default=[], help="KEY=VALUE config override")
    p.add_argument(
        "--calib", type=Path, help="calibration file (stereo: instead of CameraInfo; lidar: required)"
    )
    for name in dict.fromkeys(r for inputs in _roles().values() for r in inputs):
        role = ROLES[name]
        p.add_argument(
            *role.flags, dest=role.dest, default=role.topic, help=f"{role.help} (default {role.topic})"
        )
    p.add_argument("--namespace", default=DEFAULT_NAMESPACE)
    p.add_argument("--tolerance-ms", type=float, default=20.0, help="image / partner pairing tolerance")
    p.add_argument("--overlay", action="store_true", help="also publish overlay/compressed")
    return p.parse_args(argv)


def node_config(kind: str, preset: str | None, config: Path | None, sets: Sequence[str]) -> Any:
    """The pipeline config from a preset, a YAML file and KEY=VALUE overrides, as `waterseg run` builds it."""
    from waterseg.config import parse_sets

    return get_pipeline(kind).resolve_config(preset, config, parse_sets(list(sets)))


def main(argv: Sequence[str] | None = None) -> int:  # pragma: no cover - needs rclpy (a ROS 2 install)
    """Run the node until shut down; a set-up error is one line on stderr and exit status 2."""
    args = _parse(argv)
    try:
        import rclpy
        from rclpy.node import Node
        from rclpy.qos import qos_profile_sensor_data
        from rosidl_runtime_py.utilities import get_message
    except ImportError:
        print(
            "error: the ROS 2 node needs rclpy: source your ROS 2 installation (e.g. "
            "/opt/ros/humble/setup.bash) in the environment where waterseg is installed",
            file=sys.stderr,
        )
        return 5
    try:
        cfg = node_config(args.pipeline, args.preset, args.config, args.sets)
        factory = build_segmenter(args.pipeline, cfg, args.calib)
    except WatersegError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    options = NodeOptions(args.namespace, int(args.tolerance_ms * 1e6), args.overlay)
    core = NodeCore(args.pipeline, factory, rclpy_factory(), options)
    rclpy.init()
    node = Node("waterseg")
    publishers: dict[str, Any] = {}

    def publish(messages: list[OutMessage]) -> None:
        for m in messages:
            pub = publishers.get(m.topic)
            if pub is None:
                pub = publishers[m.topic] = node.create_publisher(get_message(m.msgtype), m.topic, 10)
            pub.publish(m.msg)

    def subscribe(role: str) -> None:
        topic = getattr(args, ROLES[role].dest)
        msgtype = ROLES[role].msgtype_for(topic)

        def callback(msg: Any) -> None:
            try:
                publish(core.on_message(role, msg, msgtype, node.get_clock().now().nanoseconds))
            except ConfigError as exc:
                node.get_logger().fatal(str(exc))
                rclpy.shutdown()

        node.create_subscription(get_message(msgtype), topic, callback, qos_profile_sensor_data)
        node.get_logger().info(f"{role}: {topic} ({msgtype})")

    for role in core.roles:
        subscribe(role)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.get_logger().info(f"{core.frames} frames, {core.dropped} dropped, {core.failed} failed")
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
