"""Opening a waterseg ONNX export with onnxruntime (the ``onnx`` extra; no torch): one place for the
session options, the errors a user sees for a missing or foreign file, and the metadata check."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from waterseg.errors import ConfigError, DataError, DependencyError

__all__ = [
    "BACKENDS",
    "REQUIRED_METADATA",
    "choose_backend",
    "metadata_size",
    "onnx_metadata",
    "open_session",
]

#: the backends a network runs on: torch (a waterseg checkpoint), onnx (an export, on onnxruntime), or auto
BACKENDS = ("auto", "torch", "onnx")


def choose_backend(backend: str, path: str | Path | None, export_hint: str) -> str:
    """ "torch" or "onnx" for a network file: ``auto`` picks by the suffix (.onnx: onnxruntime); a named
    backend must fit the file. ``export_hint``: how to make the ONNX file (``waterseg export onnx ...``),
    said when the onnx backend is asked for another file. The one backend rule of every network."""
    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r} ({', '.join(BACKENDS)})")
    is_onnx = path is not None and str(path).lower().endswith(".onnx")
    if backend == "onnx" and not is_onnx:
        raise ConfigError(f"the onnx backend runs an exported network: {export_hint}")
    if backend == "torch" and is_onnx:
        raise ConfigError(f"{path} is an ONNX file: use --backend onnx (or auto)")
    return "onnx" if is_onnx else "torch"


#: the metadata each exported model must carry (``waterseg export onnx`` writes it)
REQUIRED_METADATA: dict[str, tuple[str, ...]] = {
    "appearance": ("input_size",),
    "cm": ("input_size", "num_points"),
}


def onnx_metadata(session: Any) -> dict[str, str]:
    """The file's metadata (``waterseg export onnx`` records model, sizes, normalisation, version)."""
    return dict(session.get_modelmeta().custom_metadata_map)


def open_session(path: str | Path, model: str, threads: int | None = None) -> tuple[Any, dict[str, str]]:
    """(session, metadata) of an exported ``model`` ("appearance" or "cm") on the CPU provider."""
    try:
        import onnxruntime as ort
    except ImportError:
        raise DependencyError("onnxruntime", "onnx", "The onnx backend") from None
    p = Path(path)
    if not p.is_file():
        raise DataError("ONNX model not found", p)
    opts = ort.SessionOptions()
    if threads:
        opts.intra_op_num_threads = int(threads)
    try:
        session = ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types for a bad file
        first = str(exc).strip().splitlines()[0][:300] if str(exc).strip() else ""
        raise DataError(f"not an ONNX model onnxruntime can run: {type(exc).__name__}: {first}", p) from None
    meta = onnx_metadata(session)
    if meta.get("waterseg_model") != model:
        what = {"appearance": "an appearance network", "cm": "a camera + LiDAR (CM) network"}.get(
            model, model
        )
        raise DataError(f"not {what} exported by waterseg export onnx", p)
    missing = [k for k in REQUIRED_METADATA.get(model, ()) if not meta.get(k)]
    if missing:
        raise DataError(
            f"the file's metadata lacks {', '.join(missing)} (export it again with waterseg export onnx)", p
        )
    metadata_size(meta, p)
    if "num_points" in meta and (not meta["num_points"].isdigit() or int(meta["num_points"]) < 1):
        raise DataError(f"metadata num_points must be a positive integer, got {meta['num_points']!r}", p)
    return session, meta


def metadata_size(meta: dict[str, str], path: Path) -> tuple[int, int]:
    """The (width, height) of the metadata's ``input_size`` ("WxH"); DataError naming the file when it is
    malformed."""
    text = meta.get("input_size", "")
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise DataError(f"metadata input_size must be WIDTHxHEIGHT, got {text!r}", path) from None
    if not (0 < w <= 8192 and 0 < h <= 8192):
        raise DataError(f"metadata input_size {w}x{h} is not a network input size", path)
    return w, h
