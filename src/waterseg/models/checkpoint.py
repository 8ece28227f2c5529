"""Checkpoints: plain tensors and containers only, written atomically, read with ``weights_only=True``.

Inference code (pipelines, export) loads weights from here; it never imports training code. A CM network
from a checkpoint: :func:`waterseg.models.cm.load_model`.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path
from typing import Any

import torch

from waterseg.errors import DataError
from waterseg.io import atomic_write_bytes

__all__ = ["load_checkpoint", "save_checkpoint"]


def save_checkpoint(obj: dict[str, Any], path: str | Path) -> None:
    """``obj`` (tensors, numbers, strings, lists, dicts) to ``path``, atomically."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(Path(path), buf.getvalue())


def load_error(exc: BaseException) -> str:
    """One line for why ``torch.load(weights_only=True)`` refused a file (torch's own message is a
    paragraph): the global the pickle would have called, or the first line of the error."""
    import re

    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
    m = re.search(r"Unsupported global: GLOBAL ([\w.]+)", text)
    if m:
        return f"refused: its pickle calls {m.group(1)}, which a file of plain tensors never holds (it could run code)"
    m = re.search(r"WeightsUnpickler error: ([^\n]+)", text)
    if m:  # torch's reason, without its advice to load the file with weights_only=False
        reason = re.split(r"\. (?:Please|Check|To )|\s+Please ", m.group(1))[0].strip().rstrip(".")
        return f"refused: {reason[:160]} (a file of plain tensors never needs more; it could run code)"
    if "weights only load failed" in text.lower() or "weights_only" in text:
        return "refused: it is not a file of plain tensors (loading it could run code)"
    first = next((line.strip() for line in text.splitlines() if line.strip()), type(exc).__name__)
    return f"{type(exc).__name__}: {first[:200]}"


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """A checkpoint as saved by waterseg; never unpickles anything beyond plain tensors and containers."""
    p = Path(path)
    if not p.is_file():
        raise DataError("checkpoint not found", p)
    try:
        with warnings.catch_warnings():  # torch's notes on a stranger's pickle protocol: noise for a user
            warnings.simplefilter("ignore")
            obj = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise DataError(f"not a waterseg checkpoint: {load_error(exc)}", p) from None
    if not isinstance(obj, dict):
        raise DataError(f"not a waterseg checkpoint: a {type(obj).__name__}, not a dict", p)
    return dict(obj)
