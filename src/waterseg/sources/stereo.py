"""Stereo sources: MODD2 (MODS-style), the simulator's layout, left/ + right/ folders, ROS bags."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from waterseg.errors import ConfigError, DataError
from waterseg.io import read_image
from waterseg.sources.base import IMAGE_FILE, Frame, FrameRef, SourceOptions, is_bag, register_source
from waterseg.types import StereoCalibration

__all__ = ["dataset_frames", "load_stereo_calibration"]

#: calibration files looked for beside left/ and right/
CALIBRATION_NAMES = ("calibration.yaml", "calib.yaml", "calib.txt", "calibration.txt")


def load_stereo_calibration(path: Path) -> StereoCalibration:
    """A stereo calibration file; a file that cannot be read is a DataError naming it."""
    from waterseg.calibration import load_stereo
    from waterseg.errors import CalibrationError

    try:
        return load_stereo(path)
    except CalibrationError:
        raise
    except (OSError, ValueError) as exc:
        raise DataError(f"cannot read calibration: {exc}", path) from None


def dataset_frames(ds: Any, to_frame: Callable[[Any], Frame]) -> Iterator[FrameRef]:
    """One FrameRef per record of a :class:`waterseg.data.Dataset`; ``to_frame(sample)`` makes the Frame."""
    total = len(ds.records)
    for rec in ds.records:
        stem = Path(rec.image).stem if rec.image is not None else rec.id

        def load(rec: Any = rec) -> Frame:
            return to_frame(ds.load(rec))

        yield FrameRef(rec.id, rec.sequence, stem, rec.index, load, rec.meta.get("kitti_name"), total)


def _stereo_dataset(name: str, root: Path, options: SourceOptions) -> Iterator[FrameRef]:
    from waterseg.data import open_dataset

    calib = options.calibration

    def to_frame(sample: Any) -> Frame:
        if sample.right is None:
            raise DataError(
                f"frame {sample.id} has no right image", sample.record.image if sample.record else None
            )
        cal = calib if calib is not None else sample.calibration
        return Frame(
            sample.image, right=sample.right, calibration=cal if isinstance(cal, StereoCalibration) else None
        )

    return dataset_frames(open_dataset(name, root), to_frame)


@register_source(
    "stereo", "modd2", detect=lambda p: (p / "video_data").is_dir(), describe="video_data/ (MODD2)"
)
def modd2_frames(root: Path, options: SourceOptions) -> Iterator[FrameRef]:
    """MODD2 / MODS-style: video_data/<seq>/frames/NNNNNNNN{L,R}.jpg + calibration.yaml per sequence."""
    return _stereo_dataset("modd2", root, options)


@register_source(
    "stereo",
    "sim",
    detect=lambda p: (p / "meta").is_dir() and (p / "left").is_dir(),
    describe="the simulator's layout (meta/, left/, right/)",
)
def sim_frames(root: Path, options: SourceOptions) -> Iterator[FrameRef]:
    """The simulator's own layout: left/, right/, meta/, calibration/stereo.yaml."""
    return _stereo_dataset("sim", root, options)


@register_source(
    "stereo",
    "stereo-folder",
    detect=lambda p: (p / "left").is_dir() and (p / "right").is_dir(),
    describe="left/ and right/ folders",
)
def folder_frames(root: Path, options: SourceOptions) -> Iterator[FrameRef]:
    """left/ and right/ folders of images paired by sorted order, with the calibration given or found
    beside them (calibration.yaml, calib.yaml, calib.txt, calibration.txt)."""
    for side in ("left", "right"):
        if not (root / side).is_dir():
            raise DataError(f"no {side}/ folder (a stereo-folder input holds left/ and right/)", root)
    lefts = sorted(p for p in (root / "left").iterdir() if IMAGE_FILE.match(p.name))
    rights = sorted(p for p in (root / "right").iterdir() if IMAGE_FILE.match(p.name))
    if not lefts:
        raise DataError("no images in left/", root)
    if len(lefts) != len(rights):
        raise DataError(f"{len(lefts)} left but {len(rights)} right images", root)
    calib = options.calibration
    if calib is None:
        for name in CALIBRATION_NAMES:
            if (root / name).is_file():
                calib = load_stereo_calibration(root / name)
                break
    if calib is None:
        raise ConfigError(f"{root}: no calibration found beside left/ and right/; pass --calib FILE")
    return _pairs(lefts, rights, calib)


def _pairs(lefts: list[Path], rights: list[Path], calib: StereoCalibration) -> Iterator[FrameRef]:
    for i, (lp, rp) in enumerate(zip(lefts, rights, strict=True)):

        def load(lp: Path = lp, rp: Path = rp) -> Frame:
            return Frame(read_image(lp), right=read_image(rp), calibration=calib)

        yield FrameRef(lp.stem, "", lp.stem, i, load, total=len(lefts))


def image_topics(path: Path) -> tuple[list[str], dict[str, str]]:
    """The image topics of a bag and all its topics with their types."""
    from waterseg.data.rosbag import bag_topics

    found = bag_topics(path)
    return [t for t, ty in found.items() if ty.endswith(("/Image", "/CompressedImage"))], found


@register_source("stereo", "bag", detect=is_bag, describe="a ROS bag")
def bag_frames(path: Path, options: SourceOptions) -> Iterator[FrameRef]:
    """A ROS 1 bag, ROS 2 folder or MCAP file; the left / right topics given or guessed ("left", "right"
    in the name), and the CameraInfo topics guessed the same way when no calibration is given."""
    from waterseg.data.rosbag import read_bag

    calib, topics = options.calibration, options.topics
    images, found = image_topics(path)
    infos = [t for t, ty in found.items() if ty.endswith("/CameraInfo")]

    def guess(side: str, pool: list[str]) -> str | None:
        hits = [t for t in pool if side in t.lower()]
        return hits[0] if len(hits) == 1 else None

    left = topics.get("left") or guess("left", images)
    right = topics.get("right") or guess("right", images)
    if left is None or right is None:
        raise ConfigError(
            f"{path}: cannot tell the left / right image topics among {images}; pass --left-topic/--right-topic"
        )
    li = topics.get("left_info") or (guess("left", infos) if calib is None else None)
    ri = topics.get("right_info") or (guess("right", infos) if calib is None else None)

    def frames() -> Iterator[FrameRef]:
        for i, frame in enumerate(read_bag(path, left, right, left_info=li, right_info=ri)):
            stem = f"{i:06d}"

            def load(frame: Any = frame) -> Frame:
                if frame.left is None:
                    raise DataError(frame.errors.get("left", "the left image could not be decoded"), path)
                if frame.right is None:
                    why = frame.errors.get("right", "no right image within the tolerance")
                    raise DataError(f"bag frame at {frame.timestamp_ns} ns: {why}", path)
                return Frame(
                    frame.left,
                    right=frame.right,
                    calibration=calib if calib is not None else frame.stereo_calibration,
                )

            yield FrameRef(stem, path.stem, stem, i, load, stamp_ns=frame.timestamp_ns)

    return frames()
