"""The appearance network on OpenVINO (the ``openvino`` extra; no torch): an export from ``waterseg export
onnx`` (fp32, or ``--int8``, whose graph NNCF quantized for this runtime), or an OpenVINO IR (.xml), with
the same ``predict(image, horizon=None)`` as the torch and onnxruntime backends.

The compiled model is cached on disk (OpenVINO's ``CACHE_DIR``: ``$WATERSEG_CACHE_DIR/openvino``, else
``$XDG_CACHE_HOME/waterseg/openvino``, else ``~/.cache/waterseg/openvino``; ``WATERSEG_CACHE_DIR=off``
turns it off), so a process after the first skips the compilation: one photo's first frame waits for
neither tracing nor compiling. Precision: OpenVINO's default for the CPU (bf16 where the CPU has AMX or
AVX-512 BF16, else f32; an INT8 graph runs its quantized layers in int8 either way); ``precision="f32"``
forces f32.
"""

from __future__ import annotations

import os
import queue
from pathlib import Path
from typing import Any

import numpy as np

from waterseg.appearance.net_io import network_feed, network_output
from waterseg.errors import ConfigError, DataError, DependencyError
from waterseg.onnxrt import metadata_size
from waterseg.types import HorizonLine

__all__ = ["OpenVinoSegmenter", "cache_dir", "cpu_precisions", "import_openvino", "openvino_metadata"]


def cache_dir() -> Path | None:
    """Where compiled OpenVINO models are cached (None: ``WATERSEG_CACHE_DIR=off``)."""
    env = os.environ.get("WATERSEG_CACHE_DIR")
    if env and env.lower() in ("off", "none", "0"):
        return None
    if env:
        return Path(env).expanduser() / "openvino"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "waterseg" / "openvino"


def import_openvino() -> Any:
    """The ``openvino`` module, imported with its usage telemetry off (``OPENVINO_TELEMETRY_OPTOUT=1``
    unless the environment says otherwise): a tool on a boat sends nothing anywhere, and OpenVINO's
    telemetry would otherwise start a sender thread in every run. A DependencyError without the extra."""
    os.environ.setdefault("OPENVINO_TELEMETRY_OPTOUT", "1")
    try:
        import openvino as ov
    except ImportError:
        raise DependencyError("openvino", "openvino", "The openvino backend") from None
    return ov


def _core() -> Any:
    return import_openvino().Core()


def cpu_precisions() -> list[str]:
    """The CPU's precisions as OpenVINO reports them (FP32, BF16, INT8, ...); [] without openvino."""
    try:
        return [str(v) for v in _core().get_property("CPU", "OPTIMIZATION_CAPABILITIES")]
    except DependencyError:
        return []


def openvino_metadata(model: Any) -> dict[str, str]:
    """The ONNX file's metadata (``waterseg export onnx`` writes it), as OpenVINO keeps it in the
    model's ``framework`` runtime info."""
    if not model.has_rt_info(["framework"]):
        return {}
    framework = model.get_rt_info()["framework"]  # an OVAny or, in some versions, a dict already
    keys = list(framework.astype(dict) if hasattr(framework, "astype") else framework)
    return {k: str(model.get_rt_info(["framework", k]).astype(str)) for k in keys}


class OpenVinoSegmenter:
    """``predict(image, horizon=None) -> (H, W, 3)`` probabilities from an exported appearance network on
    OpenVINO's CPU plugin. ``threads``: its inference threads (None: OpenVINO's choice); ``precision``:
    None (the CPU's default) or "f32"; ``streams``: how many images it runs at once (OpenVINO's streams,
    the threads shared among them, one inference request each). One stream runs an image on every thread
    (the lowest latency); two run two images side by side, each on half the threads: on 2 cores 1.4x the
    images a second for 0.7x the CPU time an image, each image taking longer. The probabilities are the
    same. ``predict`` may be called from up to ``parallel`` (= ``streams``) threads at once; more wait."""

    def __init__(
        self,
        path: str | Path,
        *,
        threads: int | None = None,
        size: tuple[int, int] | None = None,
        precision: str | None = None,
        streams: int = 1,
    ) -> None:
        if int(streams) < 1:
            raise ConfigError(f"OpenVINO streams must be at least 1, got {streams}")
        self.path = Path(path)
        if not self.path.is_file():
            raise DataError("appearance network not found", self.path)
        core = _core()
        cache = cache_dir()
        if cache is not None:
            try:
                cache.mkdir(parents=True, exist_ok=True)
                core.set_property({"CACHE_DIR": str(cache)})
            except OSError:  # a read-only home: compile every time
                cache = None
        self.cache = cache
        try:
            model = core.read_model(str(self.path))
        except Exception as exc:  # OpenVINO raises its own exception types for a bad file
            raise DataError(f"not a model OpenVINO can read: {openvino_reason(exc)}", self.path) from None
        self.meta = openvino_metadata(model)
        if self.meta.get("waterseg_model") != "appearance":
            raise DataError("not an appearance network exported by waterseg export onnx", self.path)
        w, h = metadata_size(self.meta, self.path)
        if size is not None and tuple(size) != (w, h):
            raise ConfigError(
                f"{self.path} was exported for {w}x{h}; export it again with --size {size[0]}x{size[1]}"
            )
        if precision not in (None, "f32"):
            raise ConfigError(f"OpenVINO precision must be the CPU's default or f32, got {precision!r}")
        config: dict[str, Any] = {"PERFORMANCE_HINT": "LATENCY"}
        if streams > 1:
            config = {"PERFORMANCE_HINT": "THROUGHPUT", "NUM_STREAMS": int(streams)}
        if threads:
            config["INFERENCE_NUM_THREADS"] = int(threads)
        if precision == "f32":
            config["INFERENCE_PRECISION_HINT"] = "f32"
        self.compiled = core.compile_model(model, "CPU", config)
        self.parallel = int(streams)
        self._requests: queue.SimpleQueue[Any] = queue.SimpleQueue()  # the idle ones
        for _ in range(self.parallel):
            self._requests.put(self.compiled.create_infer_request())
        self.size = (w, h)
        self.inputs = [i.get_any_name() for i in self.compiled.inputs]
        self.uses_prior = "prior" in self.inputs
        self.precision = str(self.compiled.get_property("INFERENCE_PRECISION_HINT"))
        self._output = self.compiled.outputs[0]

    def predict(self, image: np.ndarray, horizon: HorizonLine | None = None) -> np.ndarray:
        feed, shape = network_feed(image, self.size, horizon, self.uses_prior)
        request = self._requests.get()  # a request runs one image at a time
        try:  # read out before the request (whose output buffer the next image reuses) is handed back
            return network_output(request.infer(feed)[self._output][0], shape)
        finally:
            self._requests.put(request)


def openvino_reason(exc: BaseException) -> str:
    """OpenVINO's reason for an error, in one line: its message without the "Exception from
    src/...cpp:NN:" lines of its C++ call stack (which come first and say nothing to a user)."""
    import re

    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    reasons = [line for line in lines if not re.match(r"^Exception from \S+:\d+:?$", line)]
    text = " ".join(reasons) or type(exc).__name__
    text = re.sub(r"\s*Available frontends:.*$", "", text)
    return text[:300]
