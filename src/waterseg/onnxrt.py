"""Opening a waterseg ONNX export with onnxruntime (the ``onnx`` extra; no torch): one place for the
session options, the errors a user sees for a missing or foreign file, and the metadata check."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from waterseg.errors import ConfigError, DataError, DependencyError

__all__ = [
    "APPEARANCE_BACKENDS",
    "BACKENDS",
    "REQUIRED_METADATA",
    "choose_backend",
    "installed",
    "metadata_size",
    "onnx_file_runtime",
    "onnx_metadata",
    "open_session",
]

#: the backends the CM network runs on: torch (a waterseg checkpoint), onnx (an export, on onnxruntime), or
#: auto (by the file)
BACKENDS = ("auto", "torch", "onnx")
#: the appearance network's: those and openvino (an export or an OpenVINO IR, on OpenVINO)
APPEARANCE_BACKENDS = (*BACKENDS, "openvino")

#: suffixes of the files a runtime reads: ONNX exports, OpenVINO IR
_EXPORT_SUFFIXES = (".onnx", ".xml")


def installed(module: str) -> bool:
    """Whether ``module`` can be imported here (found without importing it)."""
    import importlib.util

    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a finder that refuses it, or a half-installed package
        return False


def onnx_file_runtime(path: str | Path) -> str | None:
    """The runtime an export's metadata names (``runtime``: openvino for an NNCF INT8 graph,
    onnxruntime for onnxruntime's), None when it names none or cannot be read without a runtime."""
    try:
        import onnx
    except ImportError:
        return None
    try:
        proto = onnx.load(str(path), load_external_data=False)
    except Exception:  # a broken file: the runtime that opens it says what is wrong
        return None
    return {p.key: p.value for p in proto.metadata_props}.get("runtime")


def choose_backend(backend: str, path: str | Path | None, export_hint: str, openvino: bool = False) -> str:
    """ "torch", "onnx" or (with ``openvino``: the appearance network) "openvino" for a network file.
    A named backend must fit the file. ``auto``: a checkpoint on torch; an export on onnxruntime, unless
    its metadata says it was quantized for OpenVINO and openvino is installed; an OpenVINO IR (.xml) on
    OpenVINO; no file (the shipped network) on OpenVINO where it is installed (its INT8 graph: the fastest
    at equal accuracy), else torch. ``export_hint``: how to make the ONNX file (``waterseg export onnx
    ...``), said when the onnx backend is asked for another file. The one backend rule of every network."""
    choices = APPEARANCE_BACKENDS if openvino else BACKENDS
    if backend not in choices:
        raise ConfigError(f"unknown backend {backend!r} ({', '.join(choices)})")
    suffix = Path(str(path)).suffix.lower() if path is not None else ""
    is_export = suffix in _EXPORT_SUFFIXES
    if suffix == ".xml" and not openvino:
        raise ConfigError(f"{path} is an OpenVINO IR: this network runs on torch or onnxruntime (an .onnx)")
    if suffix == ".xml" and backend in ("onnx", "torch"):
        raise ConfigError(f"{path} is an OpenVINO IR: use --backend openvino (or auto)")
    if backend == "onnx" and not is_export:
        raise ConfigError(f"the onnx backend runs an exported network: {export_hint}")
    if backend == "torch" and is_export:
        raise ConfigError(f"{path} is an ONNX file: use --backend onnx (or auto)")
    if backend == "openvino" and path is not None and not is_export:
        raise ConfigError(f"the openvino backend runs an exported network: {export_hint}")
    if backend != "auto":
        return backend
    if path is None:
        return "openvino" if openvino and installed("openvino") else "torch"
    if not is_export:
        return "torch"
    if suffix == ".xml":
        return "openvino"
    if openvino and installed("openvino") and onnx_file_runtime(path) == "openvino":
        return "openvino"
    return "onnx"


#: the metadata each exported model must carry (``waterseg export onnx`` writes it)
REQUIRED_METADATA: dict[str, tuple[str, ...]] = {
    "appearance": ("input_size",),
    "cm": ("input_size", "num_points"),
}


def onnx_metadata(session: Any) -> dict[str, str]:
    """The file's metadata (``waterseg export onnx`` records model, sizes, normalisation, version)."""
    return dict(session.get_modelmeta().custom_metadata_map)


def open_session(
    path: str | Path, model: str, threads: int | None = None, spin: bool = True
) -> tuple[Any, dict[str, str]]:
    """(session, metadata) of an exported ``model`` ("appearance" or "cm") on the CPU provider.
    ``spin=False``: its threads sleep as soon as a run ends instead of spinning for the next one, for a
    session whose runs alternate with other multi-threaded work (the CM network's point indices: 21 ->
    14 ms a frame beside it; a network that runs back to back is faster spinning)."""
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
    if not spin:
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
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
