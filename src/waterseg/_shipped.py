"""Where the weights waterseg ships live inside the installed package (imports neither torch nor the
pipelines, so every layer can find them)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from waterseg.errors import DataError

__all__ = [
    "SHIPPED_APPEARANCE_INT8",
    "SHIPPED_APPEARANCE_WEIGHTS",
    "SHIPPED_INT8_SIZE",
    "shipped_appearance_int8",
    "shipped_appearance_weights",
    "shipped_path",
]

#: the file name of the appearance network waterseg ships in ``waterseg/weights``
SHIPPED_APPEARANCE_WEIGHTS = "appearance-lite0-fpn.pt"
#: the same network quantized to INT8 for OpenVINO (``scripts/build_int8.sh`` makes it from the weights
#: above; a test checks it was made from these very weights) and the size it runs at (width, height)
SHIPPED_APPEARANCE_INT8 = "appearance-lite0-fpn-int8.onnx"
SHIPPED_INT8_SIZE = (512, 384)


def shipped_path(name: str) -> Path:
    """``waterseg/weights/<name>`` of the installed package (it may be missing)."""
    return Path(str(resources.files("waterseg") / "weights" / name))


def shipped_appearance_weights() -> Path:
    """Path of the appearance weights inside the installed package (DataError when missing)."""
    p = shipped_path(SHIPPED_APPEARANCE_WEIGHTS)
    if not p.is_file():
        raise DataError("the shipped appearance weights are missing from this install", p)
    return p


def shipped_appearance_int8() -> Path | None:
    """Path of the shipped INT8 appearance network (None when this install lacks it)."""
    p = shipped_path(SHIPPED_APPEARANCE_INT8)
    return p if p.is_file() else None
