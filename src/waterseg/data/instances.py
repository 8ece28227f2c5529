"""The obstacle instances a dataset has (LaRS' panoptic annotations, the simulator's instance maps), as the
reader hands them to the LaRS metric: which pixels are dynamic obstacles (boats, buoys, swimmers), one id
each, and which are static ones (shore, piers)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from waterseg.errors import DataError
from waterseg.io import read_image

__all__ = ["LARS_DYNAMIC_CATEGORIES", "lars_dynamic_segments", "load_instances", "sim_in_water"]

#: LaRS' panoptic class of static obstacles (shore, piers), in a panoptic mask's red channel
LARS_STATIC_OBSTACLE = 1
#: LaRS' categories that are dynamic obstacles (boat, buoy, swimmer, animal, float, other, ...), the
#: semantic track's detection targets
LARS_DYNAMIC_CATEGORIES = (11, 12, 13, 14, 15, 16, 17, 19)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"cannot read the JSON file ({exc})", path) from None


def lars_dynamic_segments(path: Path) -> dict[str, tuple[int, ...]] | None:
    """Image stem -> the ids of its dynamic-obstacle segments, from LaRS' COCO-style panoptic annotations
    (None without the file)."""
    if not path.is_file():
        return None
    data = _read_json(path)
    try:
        names = {img["id"]: Path(str(img["file_name"])).stem for img in data["images"]}
        out: dict[str, tuple[int, ...]] = {}
        for ann in data["annotations"]:
            stem = names.get(ann["image_id"], Path(str(ann.get("file_name", ""))).stem)
            out[stem] = tuple(
                int(s["id"]) for s in ann["segments_info"] if int(s["category_id"]) in LARS_DYNAMIC_CATEGORIES
            )
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"malformed panoptic annotations ({exc!r})", path) from None
    return out


def sim_in_water(path: Path) -> tuple[int, ...] | None:
    """The ids of the simulator's instances that float on the water (boats, buoys, debris), or None."""
    if not path.is_file():
        return None
    data = _read_json(path)
    try:
        return tuple(sorted(int(v["id"]) for v in data.values() if v.get("in_water")))
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise DataError(f"malformed instance list ({exc!r})", path) from None


def load_instances(inst: dict[str, Any] | None, shape: tuple[int, int]) -> dict[str, Any]:
    """A record's obstacle instances (its ``meta["instances"]``) as :class:`Sample` fields: LaRS' panoptic mask (segment id R + 256 G
    + 65536 B, static obstacles where R is 1) with its annotated dynamic segments, or the simulator's
    instance map (uint16) with its in-water instances; {} where the dataset has none."""
    if not inst:
        return {}
    path = Path(inst["mask"])
    img = read_image(path)
    if img.shape[:2] != shape:
        raise DataError(
            f"instance mask is {img.shape[1]}x{img.shape[0]}, the image {shape[1]}x{shape[0]}", path
        )
    if inst["kind"] == "panoptic":
        if img.ndim != 3:
            raise DataError("expected an RGB panoptic mask", path)
        rgb = img.astype(np.int64)
        ids = rgb[..., 0] + 256 * rgb[..., 1] + 65536 * rgb[..., 2]
        static = img[..., 0] == LARS_STATIC_OBSTACLE
        return {
            "instance_ids": ids,
            "dynamic_ids": tuple(int(i) for i in inst["dynamic"]),
            "static_obstacles": static,
            "instances_source": "panoptic",
        }
    if img.ndim != 2:
        raise DataError("expected a single-channel instance map", path)
    return {
        "instance_ids": img.astype(np.int64),
        "dynamic_ids": tuple(int(i) for i in inst["dynamic"]),
        "instances_source": str(inst["kind"]),
    }
