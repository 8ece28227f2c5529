"""The learned obstacle / water / sky segmenter at inference (``nn`` extra), and a proposer built on it.

>>> seg = LearnedSegmenter()                       # the weights waterseg ships   # doctest: +SKIP
>>> prob = seg.predict(image)                      # (H, W, 3) float32: OBSTACLE, WATER, SKY
>>> prob = seg.predict(image, horizon=imu_horizon) # with the horizon prior

torch is imported when a segmenter is built, never at import of this module, so the stereo pipeline's
no-torch path stays intact.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from waterseg._shipped import (
    SHIPPED_APPEARANCE_INT8,
    SHIPPED_APPEARANCE_WEIGHTS,
    SHIPPED_INT8_SIZE,
    shipped_appearance_int8,
    shipped_appearance_weights,
    shipped_path,
)
from waterseg.appearance.base import Proposals, Segmenter, check_rgb, crop_rows
from waterseg.appearance.net_io import network_inputs, network_output
from waterseg.classes import argmax_labels
from waterseg.errors import ConfigError, DataError, DependencyError
from waterseg.types import HorizonLine

__all__ = [
    "SHIPPED_APPEARANCE_WEIGHTS",
    "FlipAveraged",
    "LearnedProposer",
    "LearnedProposerConfig",
    "LearnedSegmenter",
    "create_segmenter",
    "default_backend",
    "network_inputs",
    "network_output",
    "probability_regions",
    "shipped_appearance_weights",
]


class LearnedSegmenter:
    """Per-pixel class probabilities from the learned network. ``checkpoint``: a file written by
    ``waterseg train appearance`` (``last.pt``, ``best.pt`` or an ``--export``); None: the shipped weights.
    ``size``: (width, height) the network runs at (default: the checkpoint's recorded inference size, else
    512x384); the output is resized back to the input image. ``optimize`` (CPU only): run a frozen, traced
    copy of the network with batch norm folded into the convolutions and oneDNN layouts (about twice
    eager's speed on 2 cores, probabilities within 1e-4, measured 3e-6); it is built at the first ``predict``, checked
    against the eager network there, and any failure falls back to eager with a warning."""

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        *,
        device: str = "cpu",
        size: tuple[int, int] | None = None,
        threads: int | None = None,
        optimize: bool = True,
    ) -> None:
        try:
            import torch
        except ImportError:
            raise DependencyError("torch", "nn", "The learned appearance network") from None
        from waterseg.config import from_dict
        from waterseg.models.appearance import AppearanceNet, AppearanceNetConfig
        from waterseg.models.checkpoint import load_checkpoint

        if device.startswith("cuda") and not torch.cuda.is_available():
            raise ConfigError(f"--device {device}: no CUDA device is available here (use cpu)")
        path = Path(checkpoint) if checkpoint is not None else shipped_appearance_weights()
        ck = load_checkpoint(path)
        try:
            cfg = from_dict(AppearanceNetConfig, json.loads(ck["model_config"]))
            model = AppearanceNet(cfg)
            model.load_state_dict(
                {k: v.float() if v.is_floating_point() else v for k, v in ck["model"].items()}
            )
        except (KeyError, RuntimeError, ValueError, TypeError) as exc:
            raise DataError(
                f"not an appearance-network checkpoint: {type(exc).__name__}: {exc}", path
            ) from None
        meta = json.loads(ck["meta"]) if isinstance(ck.get("meta"), str) else {}
        if threads:
            torch.set_num_threads(int(threads))
        self.torch = torch
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.config = cfg
        self.meta = meta
        self.path = path
        w, h = size or tuple(meta.get("inference_size", (512, 384)))
        if w % 32 or h % 32:
            raise ConfigError(f"the appearance network runs at multiples of 32, got {w}x{h}")
        self.size = (int(w), int(h))
        #: the traced, frozen network (None: not built yet, False: eager is used)
        self._graph: Any = None if (optimize and self.device.type == "cpu") else False
        self.optimized = False

    @property
    def uses_prior(self) -> bool:
        return bool(self.config.prior)

    def _logits(self, image: Any, prior: Any) -> Any:
        """The network's logits for (1, 3, H, W) images (and (1, 1, H, W) priors)."""
        if self._graph is None:
            self._graph = _optimized_graph(self.model, image, prior)
            self.optimized = self._graph is not False
        if self._graph is not False:
            return self._graph(image, prior) if prior is not None else self._graph(image)
        batch = {"image": image} if prior is None else {"image": image, "prior": prior}
        return self.model(batch)["logits"]

    def predict(self, image: np.ndarray, horizon: HorizonLine | None = None) -> np.ndarray:
        """(H, W, 3) float32 probabilities (OBSTACLE, WATER, SKY) for an (H, W, 3) uint8 RGB image;
        ``horizon`` (in the image's pixels) fills the prior channel when the network has one."""
        x, prior, shape = network_inputs(image, self.size, horizon if self.config.prior else None)
        torch = self.torch
        if self.config.prior and prior is None:  # what the network does without one, fixed for the graph
            prior = np.zeros((1, 1, x.shape[2], x.shape[3]), np.float32)
        image_t = torch.from_numpy(x).to(self.device)
        prior_t = torch.from_numpy(prior).to(self.device) if prior is not None else None
        with torch.inference_mode():
            prob = torch.softmax(self._logits(image_t, prior_t).float(), 1)[0].cpu().numpy()
        return network_output(prob, shape)


def _optimized_graph(model: Any, image: Any, prior: Any) -> Any:
    """The network traced at this input's shape, frozen (batch norm folded into the convolutions) and
    prepared for inference on the CPU (oneDNN); False where torch cannot do it here or the graph's
    probabilities differ from the eager network's by more than 1e-4 on this input."""
    import logging
    import warnings

    import torch

    class Logits(torch.nn.Module):  # positional (image[, prior]) -> logits, for the tracer
        def __init__(self) -> None:
            super().__init__()
            self.net = model

        def forward(self, image: Any, prior: Any = None) -> Any:
            batch = {"image": image} if prior is None else {"image": image, "prior": prior}
            return self.net(batch)["logits"]

    args = (image,) if prior is None else (image, prior)
    try:
        with warnings.catch_warnings(), torch.no_grad():
            # torch.jit is deprecated in favour of torch.compile, which needs a C++ toolchain at run time
            warnings.simplefilter("ignore")
            wrapped = Logits().eval()
            graph = torch.jit.optimize_for_inference(torch.jit.freeze(torch.jit.trace(wrapped, args)))
            fast = torch.softmax(graph(*args).float(), 1)
            slow = torch.softmax(wrapped(*args).float(), 1)
        diff = float((fast - slow).abs().max())
        if not diff <= 1e-4:
            raise RuntimeError(f"the optimised network differs from the eager one by {diff:.2g}")
    except Exception as exc:  # any torch that cannot trace, freeze or run it: eager is always right
        logging.getLogger(__name__).warning(
            "appearance network: eager torch (the optimised graph failed: %s: %s)", type(exc).__name__, exc
        )
        return False
    return graph


def mirror_line(line: HorizonLine, width: int) -> HorizonLine:
    """``line`` in the image mirrored left to right (column u becomes width - 1 - u)."""
    return HorizonLine(-line.a, line.b, line.c + line.a * (width - 1))


class FlipAveraged:
    """Test-time augmentation: the mean of ``segmenter``'s probabilities for the image and for its mirror
    image, mirrored back (the horizon prior mirrored with it). Twice the network's time; on the held-out
    oasis-dev photos +0.002-0.003 water IoU and +0.005 mIoU (docs/benchmarks.md). Every other attribute is
    the wrapped segmenter's."""

    def __init__(self, segmenter: Segmenter) -> None:
        self.segmenter = segmenter
        self.size = segmenter.size

    def __getattr__(self, name: str) -> Any:
        if name == "segmenter":  # not set yet (copy, unpickling): no delegation loop
            raise AttributeError(name)
        return getattr(self.segmenter, name)

    def predict(self, image: np.ndarray, horizon: HorizonLine | None = None) -> np.ndarray:
        img = np.asarray(image)
        w = img.shape[1]
        p = self.segmenter.predict(img, horizon)
        hz = None if horizon is None else mirror_line(horizon, w)
        q = self.segmenter.predict(np.ascontiguousarray(img[:, ::-1]), hz)[:, ::-1]
        return ((p + q) * np.float32(0.5)).astype(np.float32)


class NetworkSettings(Protocol):
    """What a config that runs the appearance network names of it (the mono pipeline's config, the learned
    proposer's): its weights, runtime, device, size and graph options. ``threads`` is optional."""

    @property
    def weights(self) -> str | None: ...
    @property
    def backend(self) -> str: ...
    @property
    def device(self) -> str: ...
    @property
    def size(self) -> tuple[int, int] | None: ...
    @property
    def optimize(self) -> bool: ...
    @property
    def tta(self) -> bool: ...


def segmenter_for(settings: NetworkSettings, *, beside: bool = False, streams: int = 1) -> Segmenter:
    """The appearance network a config names (:func:`create_segmenter` with its fields): the one place the
    mono pipeline, the stereo pipeline and the learned proposer build it."""
    return create_segmenter(
        settings.weights,
        backend=settings.backend,
        device=settings.device,
        size=settings.size,
        threads=getattr(settings, "threads", None),
        optimize=settings.optimize,
        tta=settings.tta,
        beside=beside,
        streams=streams,
    )


def create_segmenter(
    weights: str | Path | None = None,
    *,
    backend: str = "auto",
    device: str = "cpu",
    size: tuple[int, int] | None = None,
    threads: int | None = None,
    optimize: bool = True,
    tta: bool = False,
    beside: bool = False,
    streams: int = 1,
) -> Segmenter:
    """The appearance network on a backend: ``torch`` (a waterseg checkpoint; None: the shipped weights),
    ``onnx`` (a file from ``waterseg export onnx``, run by onnxruntime) or ``openvino`` (an export or IR run
    by OpenVINO; None: the shipped INT8 network); ``auto`` (:func:`waterseg.onnxrt.choose_backend`): the
    file's runtime, and for the shipped network the fastest this install has at equal accuracy (OpenVINO's
    INT8 where openvino is installed and the network runs at its size on the CPU, else torch).
    ``optimize``: torch on the CPU runs the traced, frozen graph (see :class:`LearnedSegmenter`);
    ``tta``: average with the mirror image (:class:`FlipAveraged`, twice the time); ``beside``: the network
    runs beside other multi-threaded work (the stereo step's SGBM): onnxruntime's threads then sleep
    between runs instead of spinning on the other's core; ``streams``: how many images OpenVINO runs at once
    (see :class:`~waterseg.appearance.openvino_runtime.OpenVinoSegmenter`, whose ``parallel`` says how many
    threads may call it at once; the other backends run one image at a time and take no ``streams``)."""
    from waterseg._shared import file_key, shared, worker_threads

    threads = worker_threads(threads)
    if streams != 1 and default_backend(weights, backend, device, size, optimize)[0] != "openvino":
        streams = 1  # only OpenVINO runs several images at once: the others are the same network
    key = ("appearance", file_key(weights), backend, device, None if size is None else tuple(size), threads)
    seg = shared(
        (*key, optimize, beside, streams),
        lambda: _create_segmenter(weights, backend, device, size, threads, optimize, beside, streams),
    )
    return FlipAveraged(seg) if tta else seg


def default_backend(
    weights: str | Path | None = None,
    backend: str = "auto",
    device: str = "cpu",
    size: tuple[int, int] | None = None,
    optimize: bool = True,
) -> tuple[str, str]:
    """(backend, why) the appearance network runs on for these settings (``waterseg info`` says it)."""
    from waterseg.onnxrt import choose_backend, installed

    hint = "waterseg export onnx --model appearance --out appearance.onnx, then --weights appearance.onnx"
    if backend == "auto" and weights is None:
        int8 = shipped_appearance_int8()
        if not installed("openvino"):
            return "torch", "the shipped weights on torch (the openvino extra runs their INT8 network)"
        if int8 is None:
            return "torch", "the shipped weights on torch (their INT8 network is missing from this install)"
        if device != "cpu" or not optimize:
            return "torch", f"the shipped weights on torch (device {device}, optimize {optimize})"
        if size is not None and tuple(size) != SHIPPED_INT8_SIZE:
            w, h = SHIPPED_INT8_SIZE
            return (
                "torch",
                f"the shipped weights on torch (the INT8 network runs at {w}x{h}, not {size[0]}x{size[1]})",
            )
        return "openvino", "the shipped INT8 network on OpenVINO (the fastest here at equal accuracy)"
    kind = choose_backend(backend, weights, hint, openvino=True)
    why = {
        "torch": "a checkpoint on torch",
        "onnx": "an ONNX export on onnxruntime",
        "openvino": "an export on OpenVINO",
    }[kind]
    return kind, why


def _create_segmenter(
    weights: str | Path | None,
    backend: str,
    device: str,
    size: tuple[int, int] | None,
    threads: int | None,
    optimize: bool,
    beside: bool = False,
    streams: int = 1,
) -> Segmenter:
    kind, _ = default_backend(weights, backend, device, size, optimize)
    if kind == "onnx":
        from waterseg.appearance.onnx_runtime import OnnxSegmenter

        return OnnxSegmenter(weights, threads=threads, size=size, spin=not beside)  # type: ignore[arg-type]
    if kind == "openvino":
        from waterseg.appearance.openvino_runtime import OpenVinoSegmenter

        path = weights if weights is not None else shipped_appearance_int8()
        if path is None:
            raise DataError(
                "the shipped INT8 appearance network is missing from this install",
                shipped_path(SHIPPED_APPEARANCE_INT8),
            )
        return OpenVinoSegmenter(path, threads=threads, size=size, streams=streams)
    return LearnedSegmenter(weights, device=device, size=size, threads=threads, optimize=optimize)


@dataclass(frozen=True)
class LearnedProposerConfig:
    """The learned network as a mask proposer: its regions (connected components of each predicted class)
    are the segments. ``weights``: a checkpoint (None: the shipped one); ``min_area``: smaller regions join
    their neighbour; ``size``: (width, height) the network runs at, multiples of 32 (None: the checkpoint's,
    512x384 for the shipped one; 384x288 costs about half); ``optimize``: torch on the CPU runs the traced,
    frozen graph (about twice eager's speed; False: eager torch); ``tta``: average the network's output
    with its output for the mirror image (:class:`FlipAveraged`: twice the time, a little more accurate);
    ``use_prior``: the stereo pipeline fills the network's horizon-prior channel with the last fitted or
    kept plane's horizon (False: never; the network then runs as without a known horizon)."""

    weights: str | None = None
    #: auto, torch, onnx or openvino (:func:`create_segmenter`)
    backend: str = "auto"
    device: str = "cpu"
    #: the network's threads (None: its runtime's choice, every core); the stereo pipeline runs it beside
    #: SGBM, which keeps one core busy
    threads: int | None = None
    min_area: int = 64
    size: tuple[int, int] | None = None
    optimize: bool = True
    tta: bool = False
    use_prior: bool = True

    def __post_init__(self) -> None:
        if self.size is not None and (
            len(self.size) != 2 or any(int(v) % 32 or int(v) < 32 for v in self.size)
        ):
            raise ConfigError(f"learned.size must be (width, height) in multiples of 32, got {self.size}")


class LearnedProposer:
    """Segments = connected regions of the learned network's argmax (below the horizon crop)."""

    name = "learned"

    def __init__(self, config: LearnedProposerConfig | None = None) -> None:
        self.config = config or LearnedProposerConfig()
        self.segmenter: Segmenter = segmenter_for(self.config)
        self.last_prob: np.ndarray | None = None

    def propose(
        self, image: np.ndarray, horizon: HorizonLine | None = None, margin_px: float = 50.0
    ) -> Proposals:
        img = check_rgb(image)
        return self.propose_from(self.segmenter.predict(img, horizon), horizon, margin_px)

    def propose_from(
        self, prob: np.ndarray, horizon: HorizonLine | None = None, margin_px: float = 50.0
    ) -> Proposals:
        """The segments of probabilities the network already gave (the stereo pipeline runs it beside
        SGBM): no second pass."""
        self.last_prob = prob
        return probability_regions(prob, horizon, margin_px, self.config.min_area)


def probability_regions(
    prob: np.ndarray, horizon: HorizonLine | None, margin_px: float, min_area: int
) -> Proposals:
    """Segments = the connected regions (4-connected) of each class of the (H, W, C) probabilities' argmax,
    below the horizon crop; regions under ``min_area`` pixels are left out."""
    h, w = prob.shape[:2]
    cls = argmax_labels(prob)
    top = crop_rows(horizon, (h, w), margin_px)
    labels = np.full((h, w), -1, np.int32)
    nxt = 0
    for c in range(prob.shape[2]):
        n, comp, stats, _ = cv2.connectedComponentsWithStats(
            (cls[top:] == c).astype(np.uint8), connectivity=4
        )
        keep = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= min_area) + 1
        if keep.size:
            lut = np.full(n, -1, np.int32)
            lut[keep] = np.arange(nxt, nxt + keep.size, dtype=np.int32)
            mapped = lut[comp]
            region = labels[top:]
            region[mapped >= 0] = mapped[mapped >= 0]
            nxt += keep.size
    return Proposals((h, w), labels=labels)
