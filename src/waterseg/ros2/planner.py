"""The messages a planner reads: free space, the bird's-eye grid, the obstacle cloud, the tracks, the TF.

=============================  ============================================  =====================================
topic                          type                                          content
=============================  ============================================  =====================================
``free_space``                 sensor_msgs/msg/LaserScan                     per bearing (angle_min..angle_max,
                                                                             counter-clockwise from the water
                                                                             frame's x) the free range along the
                                                                             water (m): +inf free to range_max,
                                                                             NaN not seen; intensities 1 where an
                                                                             obstacle ends it, 0 where the end of
                                                                             the visible water does
``grid``                       nav_msgs/msg/OccupancyGrid                    the bird's-eye grid: obstacle 100,
                                                                             water 0, unknown -1; x forward,
                                                                             y left, origin at its near right
                                                                             corner
``obstacle_points``            sensor_msgs/msg/PointCloud2                   the obstacles' points (x, y, z
                                                                             float32), for a costmap's obstacle
                                                                             layer
``tracks``                     vision_msgs/msg/Detection3DArray              one Detection3D a confirmed track:
                                                                             id = track id, bbox centre on the
                                                                             water, size (depth, width, height),
                                                                             results[0]: class "obstacle", score
                                                                             = hits / (hits + missed); the
                                                                             pose's covariance: x and y the
                                                                             track's, z 0 (on the water),
                                                                             rotation unknown (1e6)
``tracks/state``               waterseg_msgs/msg/ObstacleTrackArray          the tracks with their velocity (m/s,
                                                                             relative to the own ship), range,
                                                                             bearing, closing speed and the
                                                                             covariances of position and
                                                                             velocity
``/tf``                        tf2_msgs/msg/TFMessage                        water frame -> camera frame
=============================  ============================================  =====================================

All of them are in the water frame (``water_frame_id``), and published only where the frame has a water
plane. vision_msgs and waterseg_msgs are not in rosbags' typestores: :func:`register_types` adds their
definitions (vision_msgs 4.x, as ROS 2 Humble ships it; waterseg_msgs as :data:`WATERSEG_MSGS` says), so a
bag holds them with their definitions and a ROS 2 install with those packages reads them.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from waterseg.classes import Label
from waterseg.navigation.frames import quaternion_from_matrix, water_frame_transform
from waterseg.results import FrameResult

__all__ = ["PLANNER_TOPIC_TYPES", "VISION_MSGS", "WATERSEG_MSGS", "planner_messages", "register_types"]

PLANNER_TOPIC_TYPES: dict[str, str] = {
    "free_space": "sensor_msgs/msg/LaserScan",
    "grid": "nav_msgs/msg/OccupancyGrid",
    "obstacle_points": "sensor_msgs/msg/PointCloud2",
    "tracks": "vision_msgs/msg/Detection3DArray",
    "tracks/state": "waterseg_msgs/msg/ObstacleTrackArray",
}
TF_TOPIC = "/tf"
TF_TYPE = "tf2_msgs/msg/TFMessage"

#: vision_msgs (4.x: ROS 2 Humble and later), the messages ``tracks`` uses
VISION_MSGS: dict[str, str] = {
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/Detection3D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox3D bbox\nstring id\n"
    ),
    "vision_msgs/msg/Detection3DArray": "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n",
}
#: waterseg's own track message (docs/ros2.md; the .msg files for a ROS 2 package are these texts)
WATERSEG_MSGS: dict[str, str] = {
    "waterseg_msgs/msg/ObstacleTrack": (
        "# one tracked obstacle in the water frame (x forward, y left, z up; origin under the camera)\n"
        "uint32 id\n"
        "geometry_msgs/Point position  # m, on the water (z = 0)\n"
        "geometry_msgs/Vector3 velocity  # m/s, relative to the own ship\n"
        "geometry_msgs/Vector3 size  # m: x along the line of sight (0: unknown), y width, z height\n"
        "float32 range  # m, horizontal, from the camera's foot point\n"
        "float32 bearing  # rad, counter-clockwise from x\n"
        "float32 closing_speed  # m/s towards the own ship\n"
        "uint32 hits  # frames it was seen in\n"
        "uint32 missed  # frames in a row it was not seen in (> 0: coasting on its prediction)\n"
        "float64[4] position_covariance  # m^2, row-major over (x, y): the tracker's uncertainty\n"
        "float64[4] velocity_covariance  # (m/s)^2, row-major over (x, y)\n"
    ),
    "waterseg_msgs/msg/ObstacleTrackArray": (
        "std_msgs/Header header\nwaterseg_msgs/ObstacleTrack[] tracks\n"
    ),
}
OCCUPIED, FREE, UNKNOWN = 100, 0, -1
#: a track pose's variance of what is not estimated (its orientation: rad^2), as large as "unknown" reads
UNKNOWN_VARIANCE = 1e6


class MissingMessageType(LookupError):
    """A message type the ROS 2 install does not have (vision_msgs or waterseg_msgs not built): its topic is
    left out."""


FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32


def register_types(typestore: Any) -> None:
    """Add vision_msgs' and waterseg_msgs' definitions to a rosbags typestore (once)."""
    from rosbags.typesys import get_types_from_msg  # type: ignore[import-not-found,unused-ignore]

    for name, text in (VISION_MSGS | WATERSEG_MSGS).items():
        if name not in typestore.types:
            typestore.register(get_types_from_msg(text, name))


def _point(make: Any, x: float, y: float, z: float) -> Any:
    return make("geometry_msgs/msg/Point", x=float(x), y=float(y), z=float(z))


def _vec(make: Any, x: float, y: float, z: float) -> Any:
    return make("geometry_msgs/msg/Vector3", x=float(x), y=float(y), z=float(z))


def _quat(make: Any, q: tuple[float, float, float, float]) -> Any:
    return make("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3])


def laser_scan(make: Any, result: FrameResult, header: Any) -> Any | None:
    fs = result.free_space
    if fs is None or not fs.bearings_deg.size:
        return None
    from waterseg.navigation.free_space import END_OBSTACLE

    return make(
        "sensor_msgs/msg/LaserScan",
        header=header,
        angle_min=math.radians(float(fs.bearings_deg[0])),
        angle_max=math.radians(float(fs.bearings_deg[-1])),
        angle_increment=math.radians(fs.step_deg),
        range_min=float(fs.min_range_m),
        range_max=float(fs.max_range_m),
        ranges=np.asarray(fs.ranges_m, np.float32),
        intensities=(fs.ends == END_OBSTACLE).astype(np.float32),
    )


def occupancy_grid(make: Any, result: FrameResult, header: Any) -> Any | None:
    bev = result.bev
    if bev is None:
        return None
    lut = np.full(256, UNKNOWN, np.int8)
    lut[Label.OBSTACLE], lut[Label.WATER] = OCCUPIED, FREE
    # the BEV's row 0 is its far edge and its column 0 its left side; the grid's cell (0, 0) is the near
    # right corner, x (the grid's width) forward and y (its height) to the left
    cells = lut[np.asarray(bev.cells)[::-1, ::-1].T]
    height, width = cells.shape
    origin = make(
        "geometry_msgs/msg/Pose",
        position=_point(make, 0.0, -bev.lateral_m, 0.0),
        orientation=_quat(make, (0.0, 0.0, 0.0, 1.0)),
    )
    info = make(
        "nav_msgs/msg/MapMetaData",
        map_load_time=header.stamp,
        resolution=float(bev.resolution_m),
        width=width,
        height=height,
        origin=origin,
    )
    return make(
        "nav_msgs/msg/OccupancyGrid", header=header, info=info, data=np.ascontiguousarray(cells).reshape(-1)
    )


def point_cloud(make: Any, result: FrameResult, header: Any) -> Any | None:
    pts = result.obstacle_points
    if pts is None:
        return None
    a = np.ascontiguousarray(np.asarray(pts, "<f4").reshape(-1, 3))
    fields = [
        make("sensor_msgs/msg/PointField", name=n, offset=4 * i, datatype=FLOAT32, count=1)
        for i, n in enumerate("xyz")
    ]
    return make(
        "sensor_msgs/msg/PointCloud2",
        header=header,
        height=1,
        width=a.shape[0],
        fields=fields,
        is_bigendian=False,
        point_step=12,
        row_step=12 * a.shape[0],
        data=a.view(np.uint8).reshape(-1),
        is_dense=True,
    )


def _track_box(make: Any, t: Any) -> Any:
    width, height = t.size_m if t.size_m is not None else (0.0, 0.0)
    yaw = math.atan2(t.position[1], t.position[0])  # the box faces the camera
    q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    centre = make(
        "geometry_msgs/msg/Pose",
        position=_point(make, t.position[0], t.position[1], height / 2),
        orientation=_quat(make, q),
    )
    return make("vision_msgs/msg/BoundingBox3D", center=centre, size=_vec(make, 0.0, width, height))


def _cov4(cov: tuple[float, float, float] | None) -> np.ndarray:
    """Row-major 2 x 2 of (xx, xy, yy) (zeros where None)."""
    xx, xy, yy = cov if cov is not None else (0.0, 0.0, 0.0)
    return np.array([xx, xy, xy, yy], np.float64)


def pose_covariance(t: Any) -> np.ndarray:
    """(36,) row-major covariance of a track's pose over (x, y, z, rot x, rot y, rot z): x and y the
    tracker's, z 0 (the position lies on the water plane), the orientation not estimated
    (:data:`UNKNOWN_VARIANCE`)."""
    c = np.zeros((6, 6))
    c[:2, :2] = _cov4(t.position_cov).reshape(2, 2)
    c[3, 3] = c[4, 4] = c[5, 5] = UNKNOWN_VARIANCE
    return c.reshape(-1)


def detections(make: Any, result: FrameResult, header: Any) -> Any | None:
    if result.tracks is None or result.plane is None:
        return None
    out = []
    for t in result.tracks:
        hyp = make(
            "vision_msgs/msg/ObjectHypothesis", class_id="obstacle", score=t.hits / max(1, t.hits + t.missed)
        )
        pose = make(
            "geometry_msgs/msg/PoseWithCovariance",
            pose=make(
                "geometry_msgs/msg/Pose",
                position=_point(make, t.position[0], t.position[1], 0.0),
                orientation=_quat(make, (0.0, 0.0, 0.0, 1.0)),
            ),
            covariance=pose_covariance(t),
        )
        res = make("vision_msgs/msg/ObjectHypothesisWithPose", hypothesis=hyp, pose=pose)
        out.append(
            make(
                "vision_msgs/msg/Detection3D",
                header=header,
                results=[res],
                bbox=_track_box(make, t),
                id=str(t.id),
            )
        )
    return make("vision_msgs/msg/Detection3DArray", header=header, detections=out)


def track_states(make: Any, result: FrameResult, header: Any) -> Any | None:
    if result.tracks is None or result.plane is None:
        return None
    out = []
    for t in result.tracks:
        width, height = t.size_m if t.size_m is not None else (0.0, 0.0)
        out.append(
            make(
                "waterseg_msgs/msg/ObstacleTrack",
                id=t.id,
                position=_point(make, t.position[0], t.position[1], 0.0),
                velocity=_vec(make, t.velocity[0], t.velocity[1], 0.0),
                size=_vec(make, 0.0, width, height),
                range=t.range_m,
                bearing=math.radians(t.bearing_deg),
                closing_speed=t.closing_speed,
                hits=t.hits,
                missed=t.missed,
                position_covariance=_cov4(t.position_cov),
                velocity_covariance=_cov4(t.velocity_cov),
            )
        )
    return make("waterseg_msgs/msg/ObstacleTrackArray", header=header, tracks=out)


def tf_message(make: Any, result: FrameResult, header: Any, frame_id: str) -> Any | None:
    """water -> camera: the camera's optical frame in the water frame."""
    if result.plane is None:
        return None
    # TF's parent -> child transform maps child-frame points into the parent: T_water_cam
    T = water_frame_transform(result.plane)
    pose_R, pose_t = T[:3, :3], T[:3, 3]
    tf = make(
        "geometry_msgs/msg/TransformStamped",
        header=header,
        child_frame_id=frame_id,
        transform=make(
            "geometry_msgs/msg/Transform",
            translation=_vec(make, *pose_t),
            rotation=_quat(make, quaternion_from_matrix(pose_R)),
        ),
    )
    return make(TF_TYPE, transforms=[tf])


def planner_messages(
    make: Any, result: FrameResult, water_header: Any, frame_id: str
) -> list[tuple[str, str, Any]]:
    """(topic relative to the namespace, or absolute, type, message) of every planner message the frame has."""
    out: list[tuple[str, str, Any]] = []
    for topic, build in (
        ("free_space", laser_scan),
        ("grid", occupancy_grid),
        ("obstacle_points", point_cloud),
        ("tracks", detections),
        ("tracks/state", track_states),
    ):
        try:
            msg = build(make, result, water_header)
        except MissingMessageType:
            continue
        if msg is not None:
            out.append((topic, PLANNER_TOPIC_TYPES[topic], msg))
    tf = tf_message(make, result, water_header, frame_id)
    if tf is not None:
        out.append((TF_TOPIC, TF_TYPE, tf))
    return out
