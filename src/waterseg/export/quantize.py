"""``waterseg export onnx --model appearance --int8``: static post-training INT8 quantization of the
exported appearance network, calibrated on real photos.

Two quantizers, one per runtime:

- ``nncf`` (the ``openvino`` extra; the default where it is installed): NNCF's post-training quantization
  with fast bias correction, for OpenVINO (the file's metadata says ``runtime: openvino``, and ``auto``
  runs it there). onnxruntime runs this graph too, but slowly.
- ``onnxruntime`` (the ``onnx`` extra): onnxruntime's static QDQ quantizer, per-channel int8 weights,
  uint8 activations, MinMax calibration, convolutions only; for onnxruntime.

Either way the layers the network's accuracy is most sensitive to stay in fp32 (:data:`FP32_LAYERS`: the
stem, which sees the raw image and the horizon prior, the first inverted-residual block and the
segmentation head): measured on oasis-dev and MaSTr1325 val, quantizing them costs 0.5-1.5 % of the
labels, the rest about 0.3 %. The calibration frames are real photos (``--calibration``: a folder of
images, an image, or a labelled dataset ``LAYOUT:PATH[?split=..&exclude=..]``); for a network with the
horizon prior, every other frame of a labelled dataset carries its labels' horizon, the rest none, as
the pipelines feed it. The file's metadata records the quantizer, the calibration set and method, the
fp32 layers and the label agreement with the fp32 network on the calibration frames.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import re
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from waterseg.errors import ConfigError, DataError, DependencyError
from waterseg.types import HorizonLine

__all__ = [
    "FP32_LAYERS",
    "QUANTIZERS",
    "CalibrationSet",
    "calibration_set",
    "default_quantizer",
    "export_appearance_int8",
    "fp32_layers",
    "quantize_appearance",
]

QUANTIZERS = ("nncf", "onnxruntime")

#: name patterns of the convolutions kept in fp32 (the stem, the first block, the segmentation head)
FP32_LAYERS = (r"conv_stem", r"/blocks\.0/", r"segmentation_head")

_IMAGE = re.compile(r".*\.(png|jpe?g|bmp|tiff?|webp)$", re.IGNORECASE)


@dataclass
class CalibrationSet:
    """The network inputs of the calibration frames, what they are, and their ids."""

    feeds: list[dict[str, np.ndarray]]
    description: str
    ids: list[str] = field(default_factory=list)

    @property
    def digest(self) -> str:
        """sha256 of the frame ids, in order (the set's name in the metadata)."""
        return hashlib.sha256("\n".join(self.ids).encode()).hexdigest()[:16]


def _image_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise DataError("calibration photos not found", path)
    files = sorted(p for p in path.rglob("*") if p.is_file() and _IMAGE.match(p.name))
    if not files:
        raise DataError("the folder holds no images to calibrate on", path)
    return files


def _candidates(spec: str) -> list[tuple[str, Any]]:
    """(id, loader) of every frame of one ``--calibration`` spec; a loader gives (image, horizon)."""
    from waterseg.io import read_image

    path = Path(spec)
    if path.exists() or ":" not in spec or re.match(r"^[A-Za-z]:[\\/]", spec):
        return [(str(p), lambda p=p: (read_image(p), None)) for p in _image_files(path)]
    from waterseg.data import open_dataset
    from waterseg.data.spec import parse_source, restore_aspect, split_ids
    from waterseg.geometry.labels import horizon_from_labels

    source = parse_source(spec)
    ds = open_dataset(source.layout, Path(source.path))
    keep, excluded = split_ids(source), set(source.exclude)
    out: list[tuple[str, Any]] = []
    for rec in ds.records:
        if (keep is not None and rec.id not in keep) or rec.id in excluded:
            continue

        def load(rec: Any = rec) -> tuple[np.ndarray, HorizonLine | None]:
            s = ds.load(rec)
            if s.labels is None:
                return s.image, None
            image, labels = s.image, s.labels
            if image.shape[:2] != labels.shape:
                import cv2

                image = cv2.resize(image, labels.shape[::-1], interpolation=cv2.INTER_AREA)
            image, labels = restore_aspect(image, labels, source.aspect)
            return image, horizon_from_labels(labels)

        out.append((f"{source.layout}:{rec.id}", load))
    if not out:
        raise DataError(f"no frames left in {spec} (split / exclude)", source.path)
    return out


def _public(spec: str) -> str:
    """A spec as the metadata records it: the folder's name, not where it lies on this machine."""
    path = Path(spec)
    if path.exists() or ":" not in spec:
        return path.name
    layout, rest = spec.split(":", 1)
    where, sep, query = rest.partition("?")
    return f"{layout}:{Path(where).name}{sep}{query}"


def _all_candidates(specs: Sequence[str], frames: int) -> list[tuple[str, Any]]:
    if not specs:
        raise ConfigError(
            "--int8 needs calibration photos: --calibration FOLDER (photos from your camera), or a "
            "labelled dataset LAYOUT:PATH[?split=train]"
        )
    if frames < 1:
        raise ConfigError(f"--calibration-frames must be at least 1, got {frames}")
    return [c for spec in specs for c in _candidates(spec)]


def calibration_set(
    specs: Sequence[str], size: tuple[int, int], uses_prior: bool, frames: int = 64
) -> CalibrationSet:
    """``frames`` evenly spaced frames of ``specs`` as network inputs at ``size`` (width, height)."""
    from waterseg.appearance.net_io import network_inputs

    cands = _all_candidates(specs, frames)
    pick = np.unique(np.linspace(0, len(cands) - 1, min(frames, len(cands))).round().astype(int))
    feeds, ids, with_prior = [], [], 0
    w, h = size
    for j, i in enumerate(pick):
        fid, load = cands[i]
        image, horizon = load()
        use = uses_prior and horizon is not None and j % 2 == 0
        x, prior, _ = network_inputs(image, size, horizon if use else None)
        feed = {"image": x}
        if uses_prior:
            with_prior += prior is not None
            feed["prior"] = prior if prior is not None else np.zeros((1, 1, h, w), np.float32)
        feeds.append(feed)
        ids.append(fid)
    what = ", ".join(_public(spec) for spec in specs)
    desc = f"{len(feeds)} frames, evenly spaced over {len(cands)} of {what}"
    if uses_prior:
        desc += f"; {with_prior} with their labels' horizon prior, the rest none"
    return CalibrationSet(feeds, desc, ids)


def default_quantizer() -> str:
    """nncf where it (and OpenVINO) is installed, else onnxruntime's quantizer."""
    from waterseg.onnxrt import installed

    if installed("nncf") and installed("openvino"):
        return "nncf"
    return "onnxruntime"


def fp32_layers(proto: Any) -> list[str]:
    """The names of the convolutions :data:`FP32_LAYERS` keeps in fp32."""
    convs = [n.name for n in proto.graph.node if n.op_type == "Conv"]
    keep = [c for c in convs if any(re.search(p, c) for p in FP32_LAYERS)]
    if not keep and convs:  # a network named otherwise: at least its first and last convolution
        keep = [convs[0], convs[-1]]
    return keep


def _labels(run: Any, feeds: list[dict[str, np.ndarray]]) -> list[np.ndarray]:
    return [np.asarray(run(f)).argmax(1) for f in feeds]


def _agreement(fp32: Path, int8: Path, runtime: str, feeds: list[dict[str, np.ndarray]]) -> float:
    """Share of the calibration frames' labels the INT8 network gives as the fp32 one does."""
    runs = []
    for path, rt in ((fp32, "onnxruntime"), (int8, runtime)):
        if rt == "openvino":
            from waterseg.appearance.openvino_runtime import import_openvino

            compiled = import_openvino().Core().compile_model(str(path), "CPU")
            runs.append(lambda f, c=compiled: c(f)[c.outputs[0]])
        else:
            import onnxruntime as ort

            sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
            runs.append(lambda f, s=sess: s.run(["probabilities"], f)[0])
    a, b = (_labels(r, feeds) for r in runs)
    return float(np.mean([np.mean(x == y) for x, y in zip(a, b, strict=True)]))


def quantize_appearance(
    fp32: str | Path, out: str | Path, calibration: CalibrationSet, quantizer: str | None = None
) -> Path:
    """The INT8 network of the fp32 export ``fp32``, written to ``out`` (atomically) with its metadata."""
    import onnx

    from waterseg.export.onnx import _write

    quantizer = quantizer or default_quantizer()
    if quantizer not in QUANTIZERS:
        raise ConfigError(f"unknown quantizer {quantizer!r} ({', '.join(QUANTIZERS)})")
    fp32 = Path(fp32)
    proto = onnx.load(str(fp32))
    meta = {p.key: p.value for p in proto.metadata_props}
    keep = fp32_layers(proto)
    if quantizer == "nncf":
        q = _nncf(proto, calibration, keep)
        runtime, method = "openvino", "NNCF post-training quantization (min-max, fast bias correction)"
    else:
        q = _onnxruntime(fp32, calibration, keep)
        runtime, method = (
            "onnxruntime",
            "onnxruntime static QDQ, per-channel int8 weights, uint8 activations, MinMax",
        )
    del q.metadata_props[:]
    with tempfile.TemporaryDirectory() as tmp:
        probe = Path(tmp) / "int8.onnx"
        onnx.save(q, str(probe))
        agree = _agreement(fp32, probe, runtime, calibration.feeds)
    meta |= {
        "precision": "int8",
        "runtime": runtime,
        "quantizer": quantizer,
        "quantization": method,
        "calibration": calibration.description,
        "calibration_ids": ",".join(Path(i).name if ":" not in i else i for i in calibration.ids),
        "calibration_ids_sha256": calibration.digest,
        "fp32_layers": ",".join(keep),
        "calibration_agreement": f"{agree:.5f}",
    }
    return _write(q, meta, out)


@contextlib.contextmanager
def _quiet(name: str) -> Iterator[None]:
    """The logger ``name`` at ERROR for the block (the quantizers log every layer), restored after."""
    log = logging.getLogger(name)
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        yield
    finally:
        log.setLevel(level)


def export_appearance_int8(
    out: str | Path,
    calibration: Sequence[str],
    weights: str | Path | None = None,
    size: tuple[int, int] | None = None,
    frames: int = 64,
    quantizer: str | None = None,
) -> Path:
    """Export the appearance network (``weights``; None: the shipped one) and quantize it to INT8 on
    ``frames`` frames of the ``calibration`` specs; returns ``out``."""
    from waterseg.export.onnx import export_appearance_onnx

    quantizer = quantizer or default_quantizer()
    if quantizer not in QUANTIZERS:
        raise ConfigError(f"unknown quantizer {quantizer!r} ({', '.join(QUANTIZERS)})")
    _all_candidates(calibration, frames)  # a missing folder or an empty split fails before the export
    with tempfile.TemporaryDirectory() as tmp:
        fp32 = export_appearance_onnx(Path(tmp) / "fp32.onnx", weights, size)
        import onnx

        proto = onnx.load(str(fp32))
        meta = {p.key: p.value for p in proto.metadata_props}
        w, h = (int(v) for v in meta["input_size"].split("x"))
        uses_prior = any(i.name == "prior" for i in proto.graph.input)
        cal = calibration_set(calibration, (w, h), uses_prior, frames)
        return quantize_appearance(fp32, out, cal, quantizer)


def _nncf(proto: Any, calibration: CalibrationSet, keep: list[str]) -> Any:
    os.environ.setdefault("OPENVINO_TELEMETRY_OPTOUT", "1")  # NNCF reports through OpenVINO's telemetry
    try:
        import nncf
    except ImportError:
        raise DependencyError(
            "nncf", "openvino", "INT8 quantization for OpenVINO (--quantizer nncf)"
        ) from None
    with _quiet("nncf"):
        return nncf.quantize(
            proto,
            nncf.Dataset(calibration.feeds),
            subset_size=len(calibration.feeds),
            ignored_scope=nncf.IgnoredScope(names=keep) if keep else None,
        )


def _onnxruntime(fp32: Path, calibration: CalibrationSet, keep: list[str]) -> Any:
    try:
        import onnx
        from onnxruntime.quantization import (
            CalibrationDataReader,
            CalibrationMethod,
            QuantFormat,
            QuantType,
            quantize_static,
        )
        from onnxruntime.quantization.shape_inference import quant_pre_process
    except ImportError:
        raise DependencyError("onnxruntime", "onnx", "INT8 quantization for onnxruntime") from None

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.it = iter(calibration.feeds)

        def get_next(self) -> dict[str, np.ndarray] | None:
            return next(self.it, None)

    with _quiet(""), tempfile.TemporaryDirectory() as tmp:  # "": its per-weight warnings on the root logger
        pre, out = Path(tmp) / "pre.onnx", Path(tmp) / "int8.onnx"
        quant_pre_process(str(fp32), str(pre))
        quantize_static(
            str(pre),
            str(out),
            Reader(),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.MinMax,
            op_types_to_quantize=["Conv"],
            nodes_to_exclude=keep,
        )
        return onnx.load(str(out))
