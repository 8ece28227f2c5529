"""Videos of pictures: an H.264 MP4 (imageio-ffmpeg, whose wheel ships an ffmpeg with libx264; OpenCV's
MPEG-4 part 2 without it) or an animated GIF, written atomically. :class:`VideoEncoder` takes the frames
one at a time, as a run makes them (the encoder works beside the run, in its own process for H.264);
:func:`write_video` makes a video of image files."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from waterseg.io import read_image

__all__ = ["VIDEO_FORMATS", "VideoEncoder", "write_video"]

#: what a run's video may be (``none``: no video)
VIDEO_FORMATS = ("mp4", "gif", "none")


class VideoEncoder:
    """Frames appended one by one (``add``: (H, W, 3) or (H, W) uint8 RGB) to ``path`` (``.gif``: an
    animated GIF; else an MP4), through a temporary file beside it that :meth:`close` moves onto ``path``
    and :meth:`abort` removes. The first frame sets the size (at most ``max_width`` wide, even sides, as
    codecs want them); frames of another size are resized to it. Memory stays at one frame."""

    def __init__(self, path: str | Path, fps: float = 10.0, max_width: int = 960) -> None:
        self.path = Path(path)
        self.fps = float(fps)
        self.max_width = int(max_width)
        self.tmp = self.path.with_name(f".{self.path.stem}.tmp{self.path.suffix}")
        self.frames = 0
        self._size: tuple[int, int] | None = None  # (w, h)
        self._add: Any = None  # one frame in, by the backend
        self._end: Any = None  # the backend's close

    def add(self, image: np.ndarray) -> None:
        img = np.asarray(image)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        if self._size is None:
            self._open(img.shape[1], img.shape[0])
        assert self._size is not None
        w, h = self._size
        if img.shape[:2] != (h, w):
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        self._add(np.ascontiguousarray(img))
        self.frames += 1

    def close(self) -> Path:
        """The video finished and moved onto ``path`` (a ValueError without a frame)."""
        if self._end is None:
            raise ValueError("no frames to write")
        try:
            end, self._end = self._end, None
            end()
            os.replace(self.tmp, self.path)
        finally:
            self._remove_tmp()
        return self.path

    def abort(self) -> None:
        """Stop, leaving no file (``path`` as it was)."""
        end, self._end = self._end, None
        if end is not None:
            with contextlib.suppress(Exception):
                end()
        self._remove_tmp()

    def _remove_tmp(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.tmp.unlink()

    def _open(self, w: int, h: int) -> None:
        if w > self.max_width:
            h, w = round(h * self.max_width / w), self.max_width
        w, h = max(2, w - w % 2), max(2, h - h % 2)
        self._size = (w, h)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.suffix.lower() == ".gif":
            import imageio.v2 as iio2

            gif: Any = iio2.get_writer(self.tmp, format="GIF", mode="I", duration=1000 / self.fps, loop=0)
            self._add, self._end = gif.append_data, gif.close
            return
        write_frames = _h264_writer()
        if write_frames is not None:
            # H.264 (yuv420p, moov atom first): what every browser plays, also inside the demo report
            gen = write_frames(
                str(self.tmp),
                (w, h),
                fps=self.fps,
                codec="libx264",
                pix_fmt_in="rgb24",
                pix_fmt_out="yuv420p",
                quality=None,
                bitrate=None,
                macro_block_size=2,
                ffmpeg_log_level="error",
                # ultrafast: a quarter of veryfast's CPU a frame (2 ms at 512x384) for files about 1.5x
                # larger at the same quality target; the run's cores belong to the network
                output_params=["-crf", "23", "-preset", "ultrafast", "-movflags", "+faststart"],
            )
            gen.send(None)
            self._add, self._end = gen.send, gen.close
            return
        # no imageio-ffmpeg: OpenCV's MPEG-4 part 2 (plays in VLC, not in browsers)
        writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter.fourcc(*"mp4v"), self.fps, (w, h))
        if not writer.isOpened():
            raise OSError(f"OpenCV cannot write MP4 here; use a .gif path instead: {self.path}")
        self._add = lambda img: writer.write(np.ascontiguousarray(img[..., ::-1]))
        self._end = writer.release


def _h264_writer() -> Any:
    """imageio-ffmpeg's frame writer (its wheel ships an ffmpeg with libx264), or None without it."""
    try:
        from imageio_ffmpeg import write_frames
    except ImportError:
        return None
    return write_frames


def write_video(
    frames: Sequence[str | Path], path: str | Path, fps: float = 10.0, max_width: int = 960
) -> Path:
    """Write image files as an H.264 MP4 (imageio-ffmpeg; OpenCV's mp4v without it) or, for a .gif path,
    an animated GIF; atomically. Frames of another size are resized to the first frame's size."""
    if not frames:
        raise ValueError("no frames to write")
    video = VideoEncoder(path, fps, max_width)
    try:
        for p in frames:
            video.add(read_image(p))
        return video.close()
    except BaseException:
        video.abort()
        raise
