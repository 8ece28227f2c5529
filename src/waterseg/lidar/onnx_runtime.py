"""A CM network exported to ONNX (``waterseg export onnx --model cm-unet``), run by onnxruntime, with the
point branch's indices from numpy (:mod:`waterseg.lidar.neighbourhoods`): no torch needed (the ``onnx``
extra). ``run lidar --backend onnx`` / ``--checkpoint FILE.onnx`` uses it through the same
:class:`~waterseg.lidar.LidarCameraWaterSegmenter` as torch."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from waterseg.errors import ConfigError
from waterseg.lidar.neighbourhoods import cm_neighbourhoods
from waterseg.onnxrt import metadata_size, open_session

__all__ = ["OnnxCMNetwork"]


class OnnxCMNetwork:
    """``infer(frame) -> (2D water probability at the network size, per sampled point or None)``, as
    :class:`~waterseg.lidar.pipeline.TorchCMNetwork`."""

    normalise = False  # the graph normalises the image itself

    def __init__(
        self,
        path: str | Path,
        *,
        size: tuple[int, int] | None = None,
        num_points: int | None = None,
        threads: int | None = None,
    ) -> None:
        self.path = Path(path)
        # the point indices (pykdtree's and fpsample's threads) run between the session's runs
        self.session, self.meta = open_session(self.path, "cm", threads, spin=False)
        w, h = metadata_size(self.meta, self.path)
        n = int(self.meta["num_points"])
        if size is not None and tuple(size) != (w, h):
            raise ConfigError(
                f"{self.path} was exported for {w}x{h}; export it again with --size {size[0]}x{size[1]}"
            )
        if num_points is not None and int(num_points) != n:
            raise ConfigError(
                f"{self.path} was exported for {n} points; export it again with --num-points {num_points}"
            )
        self.size = (w, h)
        self.num_points = n
        self.arch = self.meta.get("architecture", "cm")
        self.levels = [tuple(v) for v in json.loads(self.meta.get("levels", "[]"))]
        self.image_stride = int(self.meta.get("image_stride", "1"))
        self.dilation = int(self.meta.get("dilation", "0"))
        self.fps_candidates = int(self.meta.get("fps_candidates", "2048"))
        index_inputs = self.meta.get("index_inputs", "")
        self.index_inputs = index_inputs.split(",") if index_inputs else []
        self.inputs = {i.name for i in self.session.get_inputs()}
        self.outputs = [o.name for o in self.session.get_outputs()]

    def indices(self, frame: dict[str, np.ndarray], compiled: bool = True) -> list[np.ndarray]:
        """The graph's index inputs for one prepared frame (:func:`cm_neighbourhoods` with this file's
        levels, stride, dilation and FPS candidates)."""
        return cm_neighbourhoods(
            frame["points"],
            frame["pixels"],
            frame["valid"],
            self.size,
            self.levels,
            self.image_stride,
            self.dilation,
            self.fps_candidates,
            compiled=compiled,
        )

    def infer(
        self, frame: dict[str, np.ndarray], timings: dict[str, float]
    ) -> tuple[np.ndarray, np.ndarray | None]:
        feed = {"image": frame["image"][None]}
        if self.index_inputs:
            t = time.perf_counter()
            nb = self.indices(frame)
            feed |= {
                "points": frame["points"][None],
                "pixels": frame["pixels"][None],
                "valid": frame["valid"][None],
            }
            feed |= dict(zip(self.index_inputs, nb, strict=True))
            timings["neighbourhoods"] = time.perf_counter() - t
        t = time.perf_counter()
        out = self.session.run(self.outputs, {k: v for k, v in feed.items() if k in self.inputs})
        timings["network"] = time.perf_counter() - t
        prob = np.asarray(out[0][0, 1], np.float32)
        point_prob = np.asarray(out[1][0, :, 1], np.float32) if len(out) > 1 else None
        return prob, point_prob
