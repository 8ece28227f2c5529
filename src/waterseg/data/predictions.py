"""Write predictions in the layouts the benchmark toolkits read, and read predictions back.

- MODS: ``<root>/<method>/<sequence>/<frame>.png`` colour coded with the toolkit's default INPUT_COLORS
  (obstacle (0, 0, 0), water (255, 0, 0), sky (0, 255, 0); ``seq_first`` swaps method and sequence).
- LaRS: ``<root>/<name>.png`` colour coded with the LaRS palette, or class ids 0 / 1 / 2.
- KITTI road: ``<root>/<cat>_road_<id>.png``, the water probability as 0-255 grey, as the devkit expects.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from waterseg.classes import Label
from waterseg.data.core import MASTR_RGB, decode_rgb
from waterseg.errors import DataError
from waterseg.io import read_image, write_image

__all__ = [
    "GREY_FORMATS",
    "LARS_COLORS",
    "MODS_COLORS",
    "read_prediction",
    "write_kitti_road_prediction",
    "write_lars_prediction",
    "write_mods_prediction",
]

#: RGB colours of obstacle, water, sky
MODS_COLORS = np.array([[0, 0, 0], [255, 0, 0], [0, 255, 0]], np.uint8)
LARS_COLORS = np.array([[247, 195, 37], [41, 167, 224], [90, 75, 164]], np.uint8)
MASTR_COLORS = MASTR_RGB.astype(np.uint8)
PALETTES = {"mods": MODS_COLORS, "lars": LARS_COLORS, "mastr": MASTR_COLORS}


def _colorize(labels: np.ndarray, colors: np.ndarray) -> np.ndarray:
    lab = np.asarray(labels)
    out = np.zeros((*lab.shape, 3), np.uint8)
    for cls in (Label.OBSTACLE, Label.WATER, Label.SKY):
        out[lab == cls] = colors[int(cls)]
    return out


def write_mods_prediction(
    root: str | Path,
    method: str,
    sequence: str,
    frame: str,
    labels: np.ndarray,
    seq_first: bool = False,
    colors: np.ndarray = MODS_COLORS,
) -> Path:
    path = Path(root) / (f"{sequence}/{method}" if seq_first else f"{method}/{sequence}") / f"{frame}.png"
    write_image(path, _colorize(labels, colors))
    return path


def write_lars_prediction(root: str | Path, name: str, labels: np.ndarray, mode: str = "color") -> Path:
    path = Path(root) / f"{name}.png"
    if mode == "color":
        write_image(path, _colorize(labels, LARS_COLORS))
    elif mode == "labels":
        lab = np.asarray(labels, np.uint8).copy()
        lab[lab > 2] = 255
        write_image(path, lab)
    else:
        raise ValueError(f"mode must be 'color' or 'labels', got {mode!r}")
    return path


def write_kitti_road_prediction(root: str | Path, kitti_name: str, water_prob: np.ndarray) -> Path:
    """kitti_name like 'um_road_000000'; water_prob (H, W) in [0, 1] (or uint8 0-255)."""
    p = np.asarray(water_prob)
    img = (
        p
        if p.dtype == np.uint8
        else np.clip(np.rint(np.asarray(p, np.float64) * 255), 0, 255).astype(np.uint8)
    )
    path = Path(root) / f"{kitti_name}.png"
    write_image(path, img)
    return path


#: how a grey prediction file is read: class ids, or a 0-255 water probability (the KITTI-road devkit's
#: reading of every grey PNG, including maps that hold only 0 and 255)
GREY_FORMATS = ("ids", "probability")


def read_prediction(path: Path, grey: str = "ids") -> tuple[np.ndarray, np.ndarray | None]:
    """Labels (H, W) uint8 and, for a probability map, the water probability (H, W) in [0, 1].

    A grey file is read as ``grey`` says, never guessed from its values: ``"ids"`` (0 obstacle, 1 water,
    2 sky, 255 ignore; another value is a DataError) or ``"probability"`` (value / 255; labels water where
    p >= 0.5, obstacle elsewhere). Colour files are decoded with whichever known palette (MODS, LaRS,
    MaSTr) explains all their pixels.
    """
    if grey not in GREY_FORMATS:
        raise ValueError(f"grey must be one of {GREY_FORMATS}, got {grey!r}")
    img = read_image(path)
    if img.ndim == 2:
        if grey == "probability":
            prob = img.astype(np.float64) / (65535.0 if img.dtype == np.uint16 else 255.0)
            return np.where(prob >= 0.5, Label.WATER, Label.OBSTACLE).astype(np.uint8), prob
        bad = set(np.unique(img).tolist()) - {0, 1, 2, 255}
        if bad:
            raise DataError(
                f"grey prediction holds values {sorted(bad)[:5]} that are no class id (0, 1, 2, 255); "
                "for a water-probability map use --mask-format probability",
                path,
            )
        return img.astype(np.uint8), None
    for colors in PALETTES.values():
        lab = decode_rgb(img, colors.astype(np.int32))
        if not np.any(lab == Label.IGNORE):
            return lab, None
    raise DataError("colour prediction matches no known palette (MODS, LaRS, MaSTr)", path)
