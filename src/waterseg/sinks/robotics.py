"""Sinks into robotics tools: a ROS 2 bag (MCAP, written with rosbags: no ROS install needed) and a rerun
recording (.rrd).

Both write one file (or, for the bag, a ROS 2 bag folder when the path has no ``.mcap`` suffix) at a path
of the user's choosing, not under the run's folder: next to it a hidden partial file grows while the run
goes, and it replaces the target only when the run ends (or is interrupted: what was written so far is
kept, whole). A target that exists already needs ``--overwrite``. Frames carry their input's timestamps
(:attr:`~waterseg.sources.FrameRef.stamp_ns`: a bag's header stamps, a video's index / fps); inputs without
time (image files) get index x 0.1 s.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from waterseg.classes import ALERT_COLOR, DISPLAY_COLORS, UNSCORED_COLOR, Label
from waterseg.errors import ConfigError, DependencyError, os_error
from waterseg.results import FrameResult
from waterseg.sinks.base import RunContext, Sink, register_sink
from waterseg.sources.base import Frame, FrameRef

__all__ = ["DEFAULT_PERIOD_NS", "RerunSink", "RosBagSink", "frame_stamp_ns"]

#: the time step given to frames whose input carries no time (10 frames/s)
DEFAULT_PERIOD_NS = 100_000_000


def frame_stamp_ns(ref: FrameRef) -> int:
    """The frame's time in ns: the input's own, else index x 0.1 s."""
    return int(ref.stamp_ns) if ref.stamp_ns is not None else int(ref.index) * DEFAULT_PERIOD_NS


def _check_target(path: Path, ctx: RunContext, what: str) -> None:
    """``path`` may be written: new (or ``--overwrite``), in a folder that exists and takes files (a
    read-only or full folder is one line before the first frame, not an error at the end)."""
    if path.exists() and not ctx.overwrite:
        raise ConfigError(f"{what} {path} exists; pass --overwrite to replace it")
    if not path.parent.is_dir():
        raise ConfigError(f"{what} {path}: the folder {path.parent} does not exist")
    probe = path.with_name(f".{path.name}.waterseg-write-test")
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        exc.filename = str(path)
        raise os_error(exc, f"{what}: its folder cannot be written") from None


def _replace(partial: Path, target: Path) -> None:
    """Move a finished file or folder onto ``target`` (removing what was there)."""
    if target.is_dir() and not target.is_symlink():
        shutil.rmtree(target)
    elif target.exists():
        target.unlink()
    os.replace(partial, target)


class _TargetSink(Sink):
    """A sink that writes one file (or bag folder) at a path of the user's choosing, through a hidden
    partial one beside it that replaces the target when the run ends or is interrupted. Subclasses name
    the module they need, open lazily on the first frame and implement ``_close`` (True when something
    was written) and ``_summary``."""

    option: ClassVar[str] = ""  # the command-line option, for messages
    module: ClassVar[tuple[str, str, str, str]] = ("", "", "", "")  # import name, package, extra, feature
    summary_key: ClassVar[str] = ""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._partial = self.path.with_name(f".{self.path.name}.partial")

    def start(self, ctx: RunContext) -> None:
        name, package, extra, feature = self.module
        if importlib.util.find_spec(name) is None:
            raise DependencyError(package, extra, feature)
        _check_target(self.path, ctx, self.option)

    def _close(self) -> bool:
        raise NotImplementedError

    def _summary(self) -> dict[str, Any]:
        raise NotImplementedError

    def finish(self, ctx: RunContext, records: list[dict[str, Any]], summary: dict[str, Any]) -> None:
        if self._close():
            summary[self.summary_key] = self._summary()

    def abort(self, ctx: RunContext) -> None:
        try:
            self._close()
        except Exception:  # the error that ended the run is the one to report; the partial file stays
            return


@register_sink
class RosBagSink(_TargetSink):
    """``--out-bag FILE.mcap``: the run's results as a ROS 2 bag (MCAP storage), with the topics and
    mapping of :mod:`waterseg.ros2.messages` under ``namespace``, stamped with the input's timestamps.
    A path without the ``.mcap`` suffix becomes a ROS 2 bag folder (metadata.yaml + MCAP file)."""

    name = "ros-bag"
    keys = ()
    reads = frozenset({"bev"})  # the OccupancyGrid
    option = "--out-bag"
    module = ("rosbags", "rosbags", "ros", "Writing ROS 2 bags (--out-bag)")
    summary_key = "ros_bag"

    def __init__(
        self,
        path: str | Path,
        namespace: str = "/waterseg",
        frame_id: str = "camera",
        overlay: bool = True,
        store: str = "ros2_humble",
    ) -> None:
        super().__init__(path)
        self.namespace = namespace
        self.frame_id = frame_id
        self.overlay = overlay
        self.store = store
        self._writer: Any = None
        self._conns: dict[str, Any] = {}
        self.messages = 0

    def _open(self) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        from waterseg.ros2.messages import rosbags_factory
        from waterseg.ros2.planner import register_types

        if self._partial.exists():
            shutil.rmtree(self._partial)
        self._ts = get_typestore(Stores(self.store))
        register_types(self._ts)
        self._make = rosbags_factory(self._ts)
        writer = Writer(self._partial, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        self._writer = writer  # only a bag that opened is closed

    def write(
        self, ctx: RunContext, ref: FrameRef, frame: Frame, result: FrameResult, rec: dict[str, Any]
    ) -> None:
        from waterseg.ros2.messages import frame_messages

        if self._writer is None:
            self._open()
        overlay = None
        if self.overlay:
            from waterseg.viz import render_result

            overlay = render_result(frame.image, result)
        stamp = frame_stamp_ns(ref)
        for m in frame_messages(
            self._make, result, stamp, frame_id=self.frame_id, namespace=self.namespace, overlay=overlay
        ):
            conn = self._conns.get(m.topic)
            if conn is None:
                conn = self._writer.add_connection(m.topic, m.msgtype, typestore=self._ts)
                self._conns[m.topic] = conn
            self._writer.write(conn, stamp, self._ts.serialize_cdr(m.msg, m.msgtype))
            self.messages += 1

    def _close(self) -> bool:
        if self._writer is None:
            return False
        self._writer.close()
        self._writer = None
        if self.path.suffix.lower() == ".mcap":
            (mcap,) = sorted(self._partial.glob("*.mcap"))
            _replace(mcap, self.path)
            shutil.rmtree(self._partial)
        else:
            _replace(self._partial, self.path)
        return True

    def _summary(self) -> dict[str, Any]:
        return {"path": str(self.path), "messages": self.messages, "topics": sorted(self._conns)}


@register_sink
class RerunSink(_TargetSink):
    """``--rerun FILE.rrd``: a rerun recording of the run (open it with ``rerun FILE.rrd``). Per frame, on
    the timelines ``frame`` and ``time``:

    - ``camera/image`` (JPEG), ``camera/labels`` (a segmentation image; the class legend is the recording's
      annotation context), ``camera/water_prob``, ``camera/horizon`` (a line), ``camera/obstacles`` (boxes
      labelled with their ranges);
    - ``bev`` (the bird's-eye grid, when the pipeline has a plane);
    - ``world/points``: the stereo / LiDAR points coloured by label (stereo: in the rectified left-camera
      frame, LiDAR: in the LiDAR frame), ``world/plane`` (a 40 m square of the water plane, camera frame),
      ``world/obstacles`` (their water points, camera frame);
    - ``timings/<stage>`` (ms) as scalars, ``status`` as a text log entry (WARN / ERROR when degraded).
    """

    name = "rerun"
    keys = ()
    reads = frozenset({"bev"})
    option = "--rerun"
    module = ("rerun", "rerun-sdk", "rerun", "Writing rerun recordings (--rerun)")
    summary_key = "rerun"

    def __init__(self, path: str | Path, application_id: str = "waterseg", jpeg_quality: int = 85) -> None:
        super().__init__(path)
        self.application_id = application_id
        self.jpeg_quality = jpeg_quality
        self._rec: Any = None
        self.frames = 0

    def _open(self) -> None:
        import rerun as rr

        self._rr = rr
        rec = rr.RecordingStream(self.application_id, make_default=False, make_thread_default=False)
        rec.save(self._partial)
        legend = [
            rr.AnnotationInfo(id=int(k), label=k.name.lower(), color=DISPLAY_COLORS[k])
            for k in (Label.OBSTACLE, Label.WATER, Label.SKY)
        ]
        legend.append(rr.AnnotationInfo(id=int(Label.IGNORE), label="not scored", color=UNSCORED_COLOR))
        rec.log("/", rr.AnnotationContext(legend), static=True)
        rec.log("world", rr.ViewCoordinates.RDF, static=True)  # x right, y down, z forward (camera)
        self._rec = rec

    def write(
        self, ctx: RunContext, ref: FrameRef, frame: Frame, result: FrameResult, rec: dict[str, Any]
    ) -> None:
        import cv2

        if self._rec is None:
            self._open()
        rr, r = self._rr, self._rec
        r.set_time("frame", sequence=int(ref.index))
        r.set_time("time", timestamp=np.datetime64(frame_stamp_ns(ref), "ns"))
        img = np.ascontiguousarray(frame.image)
        ok, jpg = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if ok:
            r.log("camera/image", rr.EncodedImage(contents=jpg.tobytes(), media_type="image/jpeg"))
        r.log("camera/labels", rr.SegmentationImage(np.asarray(result.labels, np.uint8)))
        r.log("camera/water_prob", rr.Image(np.asarray(result.water_prob, np.float32), color_model="L"))
        w = result.labels.shape[1]
        if result.horizon is not None:
            hz = result.horizon
            ends = [[0.0, -(hz.c) / hz.b], [float(w - 1), -(hz.a * (w - 1) + hz.c) / hz.b]]
            r.log("camera/horizon", rr.LineStrips2D([ends], colors=[ALERT_COLOR], radii=1.5))
        else:
            r.log("camera/horizon", rr.Clear(recursive=False))
        if result.obstacles:
            boxes = np.array([o.box for o in result.obstacles], np.float32)
            boxes[:, 2:] += 1  # inclusive pixel boxes -> corners
            labels = [
                f"#{o.id}" + (f" {o.distance_m:.1f} m" if o.distance_m is not None else "")
                for o in result.obstacles
            ]
            r.log(
                "camera/obstacles",
                rr.Boxes2D(array=boxes, array_format=rr.Box2DFormat.XYXY, labels=labels, class_ids=0),
            )
            pos = [o.position for o in result.obstacles if o.position is not None]
            if pos:
                r.log("world/obstacles", rr.Points3D(np.array(pos), radii=0.5, class_ids=0))
        else:
            r.log("camera/obstacles", rr.Clear(recursive=False))
        if result.bev is not None:
            from waterseg.viz import render_bev

            r.log("bev", rr.Image(render_bev(result.bev, free_space=result.free_space, tracks=result.tracks)))
        if result.cloud is not None and len(result.cloud):
            cls = result.cloud_labels if result.cloud_labels is not None else None
            r.log("world/points", rr.Points3D(result.cloud, class_ids=cls, radii=0.05))
        if result.plane is not None:
            r.log("world/plane", _plane_mesh(rr, result.plane))
        for stage, sec in result.timings.items():
            r.log(f"timings/{stage}", rr.Scalars(sec * 1000.0))
        level = (
            "INFO" if result.ok else ("ERROR" if result.status in ("failed", "camera_degraded") else "WARN")
        )
        text = f"{ref.id}: {result.status}" + (f" ({result.error})" if result.error else "")
        r.log("status", rr.TextLog(text, level=level))
        self.frames += 1

    def _close(self) -> bool:
        if self._rec is None:
            return False
        self._rec.flush()
        self._rec.disconnect()
        self._rec = None
        _replace(self._partial, self.path)
        return True

    def _summary(self) -> dict[str, Any]:
        return {"path": str(self.path), "frames": self.frames}


def _plane_mesh(rr: Any, plane: Any, half: float = 20.0) -> Any:
    """A translucent square of the water plane around the camera's foot point (camera frame)."""
    from waterseg.ros2.messages import water_frame

    R = water_frame(plane)
    foot = -plane.d * np.asarray(plane.normal)
    fwd, left = R[0], R[1]
    corners = [
        foot + fwd * a + left * b for a, b in ((0, -half), (2 * half, -half), (2 * half, half), (0, half))
    ]
    return rr.Mesh3D(
        vertex_positions=np.array(corners, np.float32),
        triangle_indices=np.array([[0, 1, 2], [0, 2, 3]], np.uint32),
        vertex_colors=np.tile(np.array([[*DISPLAY_COLORS[Label.WATER], 90]], np.uint8), (4, 1)),
    )
