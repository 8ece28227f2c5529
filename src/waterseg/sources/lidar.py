"""Camera + LiDAR sources: KITTI object (and the simulator's kitti layout), KITTI raw drives, ROS bags."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from waterseg.errors import ConfigError, DataError
from waterseg.sources.base import Frame, FrameRef, SourceOptions, is_bag, register_source
from waterseg.sources.stereo import dataset_frames, image_topics

__all__: list[str] = []


def _lidar_dataset(name: str, root: Path, options: SourceOptions) -> Iterator[FrameRef]:
    from waterseg.data import open_dataset

    cal = options.calibration

    def to_frame(sample: Any) -> Frame:
        if sample.points is None:
            raise DataError(
                f"frame {sample.id} has no LiDAR scan", sample.record.image if sample.record else None
            )
        size = (sample.image.shape[1], sample.image.shape[0])
        c = cal.with_image_size(size) if cal else sample.lidar_calibration
        return Frame(sample.image, points=sample.points, calibration=c)

    return dataset_frames(open_dataset(name, root), to_frame)


@register_source(
    "lidar",
    "kitti-object",
    detect=lambda p: p.is_dir() and ((p / "image_2").is_dir() or (p / "training" / "image_2").is_dir()),
    describe="KITTI object (image_2/, velodyne/, calib/)",
)
def kitti_object_frames(root: Path, options: SourceOptions) -> Iterator[FrameRef]:
    """KITTI object (or tracking) layout, and the simulator's kitti layout."""
    return _lidar_dataset("kitti-object", root, options)


@register_source(
    "lidar",
    "kitti-raw",
    detect=lambda p: (p / "image_02").is_dir() and (p / "velodyne_points").is_dir(),
    describe="a KITTI raw drive (image_02/, velodyne_points/)",
)
def kitti_raw_frames(root: Path, options: SourceOptions) -> Iterator[FrameRef]:
    """A KITTI raw drive folder with its calibration files beside or above it."""
    return _lidar_dataset("kitti-raw", root, options)


@register_source("lidar", "bag", detect=is_bag, describe="a ROS bag")
def bag_lidar_frames(path: Path, options: SourceOptions) -> Iterator[FrameRef]:
    """A bag with an image and a PointCloud2 topic (given, or the bag's only one); needs the calibration."""
    from waterseg.data.rosbag import read_bag

    calib, topics = options.calibration, options.topics
    if calib is None:
        raise ConfigError(f"{path}: a bag needs --calib (the LiDAR-to-camera calibration)")
    images, found = image_topics(path)
    clouds = [t for t, ty in found.items() if ty.endswith("/PointCloud2")]
    image = topics.get("image") or (images[0] if len(images) == 1 else None)
    cloud = topics.get("points") or (clouds[0] if len(clouds) == 1 else None)
    if image is None or cloud is None:
        raise ConfigError(f"{path}: pass --image-topic and --points-topic (images {images}, clouds {clouds})")

    def frames() -> Iterator[FrameRef]:
        for i, frame in enumerate(read_bag(path, image, points=cloud)):
            stem = f"{i:06d}"

            def load(frame: Any = frame) -> Frame:
                if frame.left is None:
                    raise DataError(frame.errors.get("left", "the image could not be decoded"), path)
                if frame.points is None:
                    why = frame.errors.get("points", "no point cloud within the tolerance")
                    raise DataError(f"bag frame at {frame.timestamp_ns} ns: {why}", path)
                c = calib.with_image_size((frame.left.shape[1], frame.left.shape[0]))
                return Frame(frame.left, points=frame.points, calibration=c)

            yield FrameRef(stem, path.stem, stem, i, load, stamp_ns=frame.timestamp_ns)

    return frames()
