"""The built-in sinks: masks in each benchmark's layout, overlays, water probabilities, bird's-eye views,
per-point probabilities, the pipeline's variant masks, and the video made of the overlays."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from waterseg.classes import Label
from waterseg.data.predictions import MASK_FORMATS, frame_path, prediction_path, write_prediction
from waterseg.errors import ConfigError, DataError
from waterseg.io import atomic_write_bytes, atomic_write_text, write_image
from waterseg.results import FrameResult
from waterseg.sinks.base import RunContext, Sink, register_sink
from waterseg.sources.base import Frame, FrameRef

__all__ = [
    "BevSink",
    "MaskSink",
    "OverlaySink",
    "PointsSink",
    "VariantsSink",
    "VideoSink",
    "WaterProbSink",
    "mask_path",
]


def mask_path(ctx: RunContext, sequence: str, stem: str, kitti_name: str | None = None) -> Path:
    """Where the run's mask of a frame goes (``data.predictions`` names it)."""
    return prediction_path(ctx.out / ctx.mask_dir, sequence, stem, ctx.mask_format, ctx.method, kitti_name)


@register_sink
class MaskSink(Sink):
    """The segmentation in the run's mask format (always written: resume and eval read it)."""

    name = "masks"
    keys = ("mask",)
    essential = True

    def start(self, ctx: RunContext) -> None:
        if ctx.mask_format not in MASK_FORMATS:
            raise ConfigError(f"unknown mask format {ctx.mask_format!r} ({', '.join(MASK_FORMATS)})")

    def write(
        self, ctx: RunContext, ref: FrameRef, frame: Frame, result: FrameResult, rec: dict[str, Any]
    ) -> None:
        path = mask_path(ctx, ref.sequence, ref.stem, ref.kitti_name)
        write_prediction(path, result.labels, ctx.mask_format, result.water_prob)
        rec["mask"] = str(path.relative_to(ctx.out))
        rec["mask_format"] = ctx.mask_format


@register_sink
class OverlaySink(Sink):
    """``overlays/<seq>/<frame>.jpg``: the image with the segmentation, horizon, obstacles, legend."""

    name = "overlays"
    keys = ("overlay",)

    def __init__(self, jpeg_quality: int = 90, max_pixels: int = 4_000_000) -> None:
        self.jpeg_quality = jpeg_quality
        self.max_pixels = max_pixels  # larger frames are drawn smaller (a picture, in bounded memory)

    def write(
        self, ctx: RunContext, ref: FrameRef, frame: Frame, result: FrameResult, rec: dict[str, Any]
    ) -> None:
        import cv2

        from waterseg.viz import render_result

        image = frame.image
        h, w = image.shape[:2]
        if h * w > self.max_pixels:
            k = (self.max_pixels / (h * w)) ** 0.5
            size = (max(1, round(w * k)), max(1, round(h * k)))
            image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
            result = result.resized((size[1], size[0]))
        p = frame_path(ctx.out / "overlays", ref.sequence, ref.stem, ".jpg")
        write_image(p, render_result(image, result), jpeg_quality=self.jpeg_quality)
        rec["overlay"] = str(p.relative_to(ctx.out))


@register_sink
class WaterProbSink(Sink):
    """``water_prob/<seq>/<frame>.png``: the water probability as 0-255 grey."""

    name = "water_prob"
    keys = ("water_prob",)

    def write(
        self, ctx: RunContext, ref: FrameRef, frame: Frame, result: FrameResult, rec: dict[str, Any]
    ) -> None:
        p = frame_path(ctx.out / "water_prob", ref.sequence, ref.stem, ".png")
        write_image(p, np.clip(np.rint(result.water_prob * 255), 0, 255).astype(np.uint8))
        rec["water_prob"] = str(p.relative_to(ctx.out))


@register_sink
class BevSink(Sink):
    """``bev/<seq>/<frame>.png``: the bird's-eye view, for pipelines with a water plane."""

    name = "bev"
    keys = ("bev",)
    reads = frozenset({"bev"})

    def write(
        self, ctx: RunContext, ref: FrameRef, frame: Frame, result: FrameResult, rec: dict[str, Any]
    ) -> None:
        if result.bev is None:
            return
        from waterseg.viz import render_bev

        p = frame_path(ctx.out / "bev", ref.sequence, ref.stem, ".png")
        write_image(p, render_bev(result.bev, free_space=result.free_space, tracks=result.tracks))
        rec["bev"] = str(p.relative_to(ctx.out))


@register_sink
class PointsSink(Sink):
    """``points/<seq>/<frame>.bin``: the network's own per-point water probability (float32 little endian,
    NaN where not scored), which ``waterseg eval`` prefers to the pixels' for the 3D metrics."""

    name = "points"
    keys = ("points_file",)

    def write(
        self, ctx: RunContext, ref: FrameRef, frame: Frame, result: FrameResult, rec: dict[str, Any]
    ) -> None:
        if result.point_water_prob is None:
            return
        p = frame_path(ctx.out / "points", ref.sequence, ref.stem, ".bin")
        atomic_write_bytes(p, np.asarray(result.point_water_prob, "<f4").tobytes())
        rec["points_file"] = str(p.relative_to(ctx.out))


@register_sink
class VariantsSink(Sink):
    """``variants/<name>/<seq>/<frame>.png``: class ids of the pipeline's variant water masks (the stereo
    pipeline's RWPS-alone and point-prompt masks), the pipeline's own non-water labels elsewhere."""

    name = "variants"
    keys = ("variants",)

    def write(
        self, ctx: RunContext, ref: FrameRef, frame: Frame, result: FrameResult, rec: dict[str, Any]
    ) -> None:
        if not result.variants:
            return
        paths = {}
        for name, mask in result.variants.items():
            lab = result.labels.copy()
            lab[lab == Label.WATER] = Label.OBSTACLE
            lab[mask] = Label.WATER
            p = write_prediction(frame_path(ctx.out / "variants" / name, ref.sequence, ref.stem, ".png"), lab)
            paths[name] = str(p.relative_to(ctx.out))
        rec["variants"] = paths


@register_sink
class FreeSpaceSink(Sink):
    """``free_space.jsonl``: one line a frame that has free space (its ``id``, ``sequence``, ``index`` and
    the free space of :meth:`~waterseg.navigation.FreeSpace.as_dict`: the first bearing, the step, the
    ranges and how each bearing ends), written whole at the run's end from the frame log (so a resumed run
    has every frame's). No frame with a water plane: no file."""

    name = "free_space"
    keys = ()

    def finish(self, ctx: RunContext, records: list[dict[str, Any]], summary: dict[str, Any]) -> None:
        import json

        lines = [
            json.dumps(
                {"id": r.get("id"), "sequence": r.get("sequence"), "index": r.get("index"), **r["free_space"]}
            )
            for r in records
            if isinstance(r.get("free_space"), dict)
        ]
        if not lines:
            return
        path = ctx.claim(ctx.out / "free_space.jsonl")
        atomic_write_text(path, "\n".join(lines) + "\n")
        summary["free_space"] = path.name


@register_sink
class VideoSink(Sink):
    """``video.mp4`` (or ``.gif``) of the run's overlays, in frame order. Each overlay goes to the encoder
    as soon as it is written (the encoder works beside the run, and the video is done when the last frame
    is); a run that keeps frames from before (``--resume``), or whose overlays the encoder did not all get
    in order, has its video made from the overlay files at the end instead. The same video either way."""

    name = "video"
    keys = ()

    def __init__(self, format: str = "mp4") -> None:
        from waterseg.viz.video import VIDEO_FORMATS

        if format not in VIDEO_FORMATS:
            raise ConfigError(f"unknown video format {format!r} ({', '.join(VIDEO_FORMATS)})")
        self.format = format
        self._encoder: Any = None
        self._streamed: list[str] = []  # the overlays the encoder has, in order
        self._broken = False  # the encoder failed on a frame: the video is made from the files

    def start(self, ctx: RunContext) -> None:
        self._encoder, self._streamed, self._broken = None, [], False

    def write(
        self, ctx: RunContext, ref: FrameRef, frame: Frame, result: FrameResult, rec: dict[str, Any]
    ) -> None:
        overlay = rec.get("overlay")
        if self.format == "none" or not overlay or self._broken:
            return
        from waterseg.io import read_image
        from waterseg.viz import VideoEncoder

        try:
            if self._encoder is None:  # the run's file from now on (its manifest says so)
                self._encoder = VideoEncoder(ctx.claim(ctx.out / f"video.{self.format}"))
            self._encoder.add(read_image(ctx.out / str(overlay)))  # the picture as its file has it
            self._streamed.append(str(overlay))
        except (OSError, ValueError, DataError):
            self._broken = True  # the end makes the video from the files, and says why if it fails too
            self._drop()

    def finish(self, ctx: RunContext, records: list[dict[str, Any]], summary: dict[str, Any]) -> None:
        from waterseg.viz import write_video

        names = [str(r["overlay"]) for r in records if r.get("overlay")]
        present = [n for n in names if (ctx.out / n).is_file()]
        if len(present) < len(names):
            summary["overlays_missing"] = len(names) - len(present)
        if self.format == "none" or not present:
            self._drop()
            return
        path = ctx.claim(ctx.out / f"video.{self.format}")
        try:
            if self._encoder is not None and self._streamed == present:
                encoder, self._encoder = self._encoder, None
                encoder.close()
            else:
                self._drop()
                write_video([ctx.out / n for n in present], path)
            summary["video"] = path.name
        except (OSError, ValueError, DataError) as exc:
            summary["video_error"] = str(exc)
        finally:
            self._drop()

    def abort(self, ctx: RunContext) -> None:
        self._drop()

    def _drop(self) -> None:
        encoder, self._encoder = self._encoder, None
        if encoder is not None:
            encoder.abort()
