"""Single-camera sources: an image file, a folder of images (recursive), a video file, a ROS bag."""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from waterseg.errors import ConfigError, DataError
from waterseg.geometry.labels import fit_horizon_line
from waterseg.io import read_image
from waterseg.sources.base import IMAGE_FILE, Frame, FrameRef, SourceOptions, is_bag, register_source
from waterseg.sources.stereo import image_topics
from waterseg.types import HorizonLine

__all__ = ["LABEL_DIR", "VIDEO_SUFFIXES", "imu_horizon_from_mask", "imu_horizon_lookup"]

#: folders of a dataset root that hold labels or IMU masks, not camera images (skipped by a folder input)
LABEL_DIR = re.compile(
    r"(^|.*/)(masks?|labels?|imus?|semantic_masks|panoptic_masks|annotations|[^/]*_masks?|ground_?truth)(/.*)?$",
    re.IGNORECASE,
)
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")


def imu_horizon_from_mask(path: str | Path) -> HorizonLine | None:
    """The horizon of an IMU mask (1 or 255 below the horizon, 0 above; WaSR's ``imus/*.png``): a line
    fitted to the edge above the first below-horizon pixel of each column."""
    m = read_image(path, grey=True) > 0
    _h, w = m.shape
    has = m.any(axis=0)
    cols = np.flatnonzero(has)
    rows = np.argmax(m[:, cols], axis=0).astype(float)
    keep = rows > 0  # a column below the horizon from the top row on says nothing
    # the horizon is the edge above each column's first below-horizon pixel (pixel centres: row - 0.5)
    return fit_horizon_line(cols[keep], rows[keep] - 0.5, w, min_points=max(10, w // 20))


def imu_horizon_lookup(imu: Path | None) -> Callable[[str], HorizonLine | None]:
    """stem -> the horizon of ``imu/<stem>.png`` (WaSR's IMU masks: non-zero below the horizon), if any."""
    if imu is None:
        return lambda stem: None
    if not imu.is_dir():
        raise DataError("IMU mask folder not found", imu)

    def get(stem: str) -> HorizonLine | None:
        for ext in (".png", ".jpg", ".bmp"):
            p = imu / f"{stem}{ext}"
            if p.is_file():
                return imu_horizon_from_mask(p)
        return None

    return get


def _no_horizon(stem: str) -> HorizonLine | None:
    return None


def _is_image(p: Path) -> bool:
    return p.is_file() and bool(IMAGE_FILE.match(p.name))


@register_source("mono", "image", detect=_is_image, describe="an image file", count=lambda p: 1)
def image_frames(path: Path, options: SourceOptions) -> Iterator[FrameRef]:
    """One image file: its mask goes to ``masks/<stem>.png``."""
    horizon_of = options.horizon_of or _no_horizon

    def one() -> Iterator[FrameRef]:
        def load() -> Frame:
            return Frame(read_image(path), horizon=horizon_of(path.stem))

        yield FrameRef(path.stem, "", path.stem, 0, load, total=1)

    return one()


def _folder_images(root: Path) -> list[Path]:
    """Every entry named like an image (a file; a link to nothing and a folder so named are frames too,
    which fail as unreadable and are listed among the run's failed frames, never dropped silently)."""
    return sorted(
        p
        for p in root.rglob("*")
        if IMAGE_FILE.match(p.name)
        and (p.is_file() or p.is_symlink() or p.is_dir())
        and not LABEL_DIR.match(p.relative_to(root).parent.as_posix())
    )


@register_source(
    "mono",
    "folder",
    detect=lambda p: p.is_dir() and not is_bag(p),
    describe="a folder of images",
    count=lambda p: len(_folder_images(p)),
)
def folder_frames(root: Path, options: SourceOptions) -> Iterator[FrameRef]:
    """A folder of images, recursive (a sub-folder is a sequence; label / mask folders are skipped); a
    frame's id and output path are its path relative to the folder."""
    if not root.is_dir():
        raise DataError("not a folder", root)
    files = _folder_images(root)
    if not files:
        raise DataError("no images found (png, jpg, bmp, tif) in the folder or below it", root)
    horizon_of = options.horizon_of or _no_horizon

    def many() -> Iterator[FrameRef]:
        for i, f in enumerate(files):
            rel = f.relative_to(root)
            seq = rel.parent.as_posix() if rel.parent != Path(".") else ""

            def load(f: Path = f) -> Frame:
                return Frame(read_image(f), horizon=horizon_of(f.stem))

            yield FrameRef(rel.with_suffix("").as_posix(), seq, f.stem, i, load, total=len(files))

    return many()


def _video_count(path: Path) -> int | None:
    import cv2

    cap = cv2.VideoCapture(str(path))
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0) if cap.isOpened() else 0
    cap.release()
    return count or None


@register_source(
    "mono",
    "video",
    detect=lambda p: p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES,
    describe="a video file",
    count=_video_count,
)
def video_frames(path: Path, options: SourceOptions) -> Iterator[FrameRef]:
    """A video file decoded by OpenCV; frames are named by their 6-digit index. Frames the container
    promised but that do not decode end the video with one frame logged unreadable."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise DataError("cannot open video (corrupt or unsupported codec)", path)
    expected = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    ok, first = cap.read()
    if not ok or first is None:
        cap.release()
        raise DataError("cannot decode any frame of the video (corrupt or unsupported codec)", path)
    return _iter_video(cap, first, expected, path)


def _iter_video(cap: Any, first: np.ndarray, expected: int, path: Path) -> Iterator[FrameRef]:
    import cv2

    i = 0
    frame: np.ndarray | None = first
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    try:
        while frame is not None:
            rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
            stem = f"{i:06d}"

            def load(rgb: np.ndarray = rgb) -> Frame:
                return Frame(rgb)

            stamp = round(i * 1e9 / fps) if fps > 0 else None
            yield FrameRef(stem, "", stem, i, load, total=expected or None, stamp_ns=stamp)
            i += 1
            ok, frame = cap.read()
            if not ok:
                frame = None
        if expected and i < expected - 1:  # the container promised more: the rest did not decode
            stem = f"{i:06d}"

            def broken() -> Frame:
                raise DataError(f"frame {i} of {expected} (and those after it) could not be decoded", path)

            yield FrameRef(stem, "", stem, i, broken)
    finally:
        cap.release()


@register_source("mono", "bag", detect=is_bag, describe="a ROS bag")
def bag_mono_frames(path: Path, options: SourceOptions) -> Iterator[FrameRef]:
    """A ROS bag's image topic: the topic of the pipeline's camera role (``options.camera``), or the bag's
    only image topic."""
    from waterseg.data.rosbag import read_bag
    from waterseg.roles import get_role

    images, _ = image_topics(path)
    topic = options.topics.get(options.camera)
    if topic is None:
        if len(images) != 1:
            raise ConfigError(
                f"{path}: the bag has image topics {images}; pass {' or '.join(get_role(options.camera).flags)}"
            )
        topic = images[0]

    def frames() -> Iterator[FrameRef]:
        for i, frame in enumerate(read_bag(path, topic)):
            stem = f"{i:06d}"

            def load(frame: Any = frame) -> Frame:
                if frame.left is None:
                    why = frame.errors.get(
                        "left", f"bag frame at {frame.timestamp_ns} ns could not be decoded"
                    )
                    raise DataError(why, path)
                return Frame(frame.left)

            yield FrameRef(stem, "", stem, i, load, stamp_ns=frame.timestamp_ns)

    return frames()
