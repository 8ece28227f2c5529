"""The appearance network exported to ONNX (``waterseg export onnx``), run by onnxruntime: the same
``predict(image, horizon=None)`` as :class:`waterseg.appearance.LearnedSegmenter`, no torch needed (the
``onnx`` extra). The file's metadata says its input size, classes and whether it takes the prior."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from waterseg.appearance.net_io import network_feed, network_output
from waterseg.errors import ConfigError
from waterseg.onnxrt import metadata_size, onnx_metadata, open_session
from waterseg.types import HorizonLine

__all__ = ["OnnxSegmenter", "onnx_metadata"]


class OnnxSegmenter:
    """``predict(image, horizon=None) -> (H, W, 3)`` probabilities from an exported appearance network.
    ``spin=False``: the session's threads sleep between runs (see :func:`waterseg.onnxrt.open_session`)."""

    def __init__(
        self,
        path: str | Path,
        *,
        threads: int | None = None,
        size: tuple[int, int] | None = None,
        spin: bool = True,
    ) -> None:
        self.path = Path(path)
        self.session, self.meta = open_session(self.path, "appearance", threads, spin)
        w, h = metadata_size(self.meta, self.path)
        if size is not None and tuple(size) != (w, h):
            raise ConfigError(
                f"{self.path} was exported for {w}x{h}; export it again with --size {size[0]}x{size[1]}"
            )
        self.size = (w, h)
        self.inputs = [i.name for i in self.session.get_inputs()]
        self.uses_prior = "prior" in self.inputs

    def predict(self, image: np.ndarray, horizon: HorizonLine | None = None) -> np.ndarray:
        feed, shape = network_feed(image, self.size, horizon, self.uses_prior)
        (prob,) = self.session.run(["probabilities"], feed)
        return network_output(prob[0], shape)
