"""Opening a waterseg ONNX export with onnxruntime (the ``onnx`` extra; no torch): one place for the
session options, the errors a user sees for a missing or foreign file, and the metadata check."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from waterseg.errors import DataError, DependencyError

__all__ = ["onnx_metadata", "open_session"]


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
        raise DataError(f"not an ONNX model onnxruntime can run: {type(exc).__name__}: {exc}", p) from None
    meta = onnx_metadata(session)
    if meta.get("waterseg_model") != model:
        what = {"appearance": "an appearance network", "cm": "a camera + LiDAR (CM) network"}.get(
            model, model
        )
        raise DataError(f"not {what} exported by waterseg export onnx", p)
    return session, meta
