"""A labelled data source spec, ``LAYOUT:PATH[@WEIGHT][?split=..&aspect=W:H&exclude=..&groups=equal]``:
parsed, its split file read and its aspect restored. Training mixes such sources
(:mod:`waterseg.train.mix`, where the keys are described); ``export onnx --int8`` calibrates on them."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from waterseg.errors import ConfigError, DataError

__all__ = ["DEFAULT_ASPECT", "DataSource", "parse_source", "restore_aspect", "source_weight", "split_ids"]

#: the aspect (W, H) a layout's camera records at, restored when a copy stores it otherwise
DEFAULT_ASPECT: dict[str, tuple[int, int]] = {"mastr1325": (4, 3)}
_KEYS = ("split", "aspect", "exclude", "groups")


@dataclass(frozen=True)
class DataSource:
    """One ``--data`` source (see the module docstring for the spec)."""

    layout: str
    path: str
    weight: float | None = None
    split: str | None = None
    aspect: tuple[int, int] | None = None
    exclude: tuple[str, ...] = ()
    equal_groups: bool = False
    spec: str = ""

    @property
    def name(self) -> str:
        return self.spec or f"{self.layout}:{self.path}"


def source_weight(text: str, spec: str) -> float:
    try:
        w = float(text)
    except ValueError:
        raise ConfigError(
            f"data source {spec!r}: the weight after @ must be a number, got {text!r}"
        ) from None
    if not (w > 0 and np.isfinite(w)):
        raise ConfigError(f"data source {spec!r}: the weight must be positive, got {text!r}")
    return w


def parse_source(spec: str) -> DataSource:
    """``LAYOUT:PATH[@WEIGHT][?KEY=VALUE&...]`` -> :class:`DataSource` (ConfigError naming the spec)."""
    if ":" not in spec:
        raise ConfigError(f"data source {spec!r}: expected LAYOUT:PATH (e.g. oasis:data/oasis@0.5)")
    layout, rest = spec.split(":", 1)
    options: dict[str, str] = {}
    if "?" in rest:
        rest, query = rest.rsplit("?", 1)
        for part in filter(None, query.split("&")):
            key, eq, value = part.partition("=")
            if not eq or key not in _KEYS:
                raise ConfigError(
                    f"data source {spec!r}: unknown option {part!r} (options: {', '.join(_KEYS)})"
                )
            options[key] = value
    weight = None
    m = re.fullmatch(r"(.*)@([^@/\\]*)", rest)
    if m:
        rest, weight = m.group(1), source_weight(m.group(2), spec)
    if not rest:
        raise ConfigError(f"data source {spec!r}: no path")
    aspect = None
    if "aspect" in options:
        try:
            aw, ah = (int(v) for v in options["aspect"].split(":"))
        except ValueError:
            raise ConfigError(f"data source {spec!r}: aspect must be W:H (e.g. 4:3)") from None
        if aw <= 0 or ah <= 0:
            raise ConfigError(f"data source {spec!r}: aspect must be positive")
        aspect = (aw, ah)
    groups = options.get("groups", "")
    if groups not in ("", "equal", "frames"):
        raise ConfigError(f"data source {spec!r}: groups must be equal or frames, got {groups!r}")
    return DataSource(
        layout=layout,
        path=rest,
        weight=weight,
        split=options.get("split") or None,
        aspect=aspect if aspect is not None else DEFAULT_ASPECT.get(layout),
        exclude=tuple(v for v in options.get("exclude", "").split(",") if v),
        equal_groups=groups == "equal",
        spec=spec,
    )


def split_ids(source: DataSource) -> set[str] | None:
    """The frame ids of the source's split file (None: no split asked for)."""
    if source.split is None:
        return None
    root = Path(source.path)
    path = root / "splits" / f"{source.split}.txt"
    if not path.is_file():
        raise DataError(f"no split file {source.split!r} (expected splits/{source.split}.txt)", root)
    ids = {line.strip() for line in path.read_text(encoding="utf-8").splitlines() if line.strip()}
    if not ids:
        raise DataError("the split file lists no frames", path)
    return ids


def restore_aspect(
    image: np.ndarray, labels: np.ndarray, aspect: tuple[int, int] | None
) -> tuple[np.ndarray, np.ndarray]:
    """Image and labels stretched back to ``aspect`` (W:H) when they are stored at another one (keeping
    their height; nothing changes within 1 %)."""
    if aspect is None:
        return image, labels
    h, w = labels.shape
    want = round(h * aspect[0] / aspect[1])
    if abs(want - w) <= 0.01 * w:
        return image, labels
    img = cv2.resize(image, (want, h), interpolation=cv2.INTER_LINEAR if want > w else cv2.INTER_AREA)
    lab = cv2.resize(labels, (want, h), interpolation=cv2.INTER_NEAREST)
    return np.ascontiguousarray(img), np.ascontiguousarray(lab)
