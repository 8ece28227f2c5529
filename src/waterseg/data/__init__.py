"""Dataset readers: one parser per layout -> one common index (FrameRecord) -> one reader (Dataset).

>>> from waterseg.data import open_dataset
>>> ds = open_dataset("mastr1325", "/data/MaSTr1325")          # doctest: +SKIP
>>> for sample in ds.iter(skip_bad=True):                       # doctest: +SKIP
...     sample.image, sample.labels

Names: mastr1325, oasis, lars, mods, modd2, kitti-road, kitti-object, kitti-raw, sim, folder.

Layer: building blocks. It imports from its own layer and the ones below (core); never from above
(tests/test_architecture.py's LAYERS).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from waterseg.data.core import LABEL_DECODERS, Dataset, FrameRecord, Sample, decode_labels, decode_rgb
from waterseg.data.layouts import PARSERS
from waterseg.errors import DataError

__all__ = [
    "DATASETS",
    "LABEL_DECODERS",
    "Dataset",
    "FrameRecord",
    "Sample",
    "decode_labels",
    "decode_rgb",
    "open_dataset",
]

DATASETS = tuple(PARSERS)


def open_dataset(name: str, root: str | Path, **options: Any) -> Dataset:
    """Index the dataset ``name`` at ``root`` (options go to its parser, e.g. split="val")."""
    parser = PARSERS.lookup(name)
    root = Path(root)
    if not root.exists():
        raise DataError("dataset root not found", root)
    return Dataset(name, root, parser(root, **options))
