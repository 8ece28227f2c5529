"""The one home of prediction files: their names, writing them in the layouts the benchmark toolkits read,
finding them, and reading them back.

``waterseg run`` (through its masks sink), ``waterseg eval`` and the demo all name files through
:func:`prediction_path` / :func:`frame_path`; the ``mask_format`` of a run says which layout:

- ``ids``: ``<root>/<sequence>/<frame>.png`` class ids 0 obstacle / 1 water / 2 sky (``waterseg eval``);
- ``mods``: ``<root>/<method>/<sequence>/<frame>.png`` colour coded with the toolkit's default
  INPUT_COLORS (obstacle (0, 0, 0), water (255, 0, 0), sky (0, 255, 0); ``seq_first`` swaps method and
  sequence);
- ``lars``: ``<root>/<name>.png`` colour coded with the LaRS palette (or class ids 0 / 1 / 2);
- ``kitti`` (road): ``<root>/<cat>_road_<id>.png``, the water probability as 0-255 grey, as the devkit
  expects.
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
    "MASK_FORMATS",
    "MODS_COLORS",
    "colorize",
    "frame_path",
    "prediction_candidates",
    "prediction_path",
    "read_prediction",
    "write_kitti_road_prediction",
    "write_lars_prediction",
    "write_mods_prediction",
    "write_prediction",
]

#: RGB colours of obstacle, water, sky
MODS_COLORS = np.array([[0, 0, 0], [255, 0, 0], [0, 255, 0]], np.uint8)
LARS_COLORS = np.array([[247, 195, 37], [41, 167, 224], [90, 75, 164]], np.uint8)
MASTR_COLORS = MASTR_RGB.astype(np.uint8)
PALETTES = {"mods": MODS_COLORS, "lars": LARS_COLORS, "mastr": MASTR_COLORS}


#: the mask formats a run can write (see the module docstring)
MASK_FORMATS = ("ids", "mods", "lars", "kitti")


def colorize(labels: np.ndarray, colors: np.ndarray) -> np.ndarray:
    """(H, W) class ids -> (H, W, 3) RGB in a benchmark's palette ((3, 3): obstacle, water, sky)."""
    lab = np.asarray(labels)
    out = np.zeros((*lab.shape, 3), np.uint8)
    for cls in (Label.OBSTACLE, Label.WATER, Label.SKY):
        out[lab == cls] = colors[int(cls)]
    return out


def frame_path(root: str | Path, sequence: str, stem: str, ext: str) -> Path:
    """``<root>/<sequence>/<stem><ext>`` (no sequence folder when ``sequence`` is empty): where every
    per-frame file of a run (overlays, bird's-eye views, water probabilities, points) goes."""
    return Path(root) / sequence / f"{stem}{ext}" if sequence else Path(root) / f"{stem}{ext}"


def prediction_path(
    root: str | Path,
    sequence: str,
    stem: str,
    mask_format: str = "ids",
    method: str = "waterseg",
    kitti_name: str | None = None,
) -> Path:
    """Where a frame's mask goes in ``mask_format`` (see the module docstring)."""
    if mask_format == "mods":
        return frame_path(Path(root) / method, sequence, stem, ".png")
    if mask_format == "lars":
        return Path(root) / f"{stem}.png"
    if mask_format == "kitti":
        return Path(root) / f"{kitti_name or 'um_road_' + stem}.png"
    if mask_format == "ids":
        return frame_path(root, sequence, stem, ".png")
    raise ValueError(f"unknown mask format {mask_format!r} ({', '.join(MASK_FORMATS)})")


def write_prediction(
    path: str | Path, labels: np.ndarray, mask_format: str = "ids", water_prob: np.ndarray | None = None
) -> Path:
    """Write one mask as ``mask_format`` wants it: class ids, MODS or LaRS colours, or (kitti) the water
    probability as 0-255 grey (the hard labels' water when no probability is given)."""
    path = Path(path)
    if mask_format == "kitti":  # the KITTI-road devkit reads the water (road) probability as 0-255 grey
        p = water_prob if water_prob is not None else (np.asarray(labels) == Label.WATER).astype(np.float32)
        write_image(path, _probability_png(p))
    elif mask_format == "mods":
        write_image(path, colorize(labels, MODS_COLORS))
    elif mask_format == "lars":
        write_image(path, colorize(labels, LARS_COLORS))
    elif mask_format == "ids":
        write_image(path, np.asarray(labels, np.uint8))
    else:
        raise ValueError(f"unknown mask format {mask_format!r} ({', '.join(MASK_FORMATS)})")
    return path


def _probability_png(p: np.ndarray) -> np.ndarray:
    a = np.asarray(p)
    if a.dtype == np.uint8:
        return a
    return np.clip(np.rint(np.asarray(a, np.float64) * 255), 0, 255).astype(np.uint8)


def prediction_candidates(
    root: str | Path, sequence: str, stem: str, id: str | None = None, kitti_name: str | None = None
) -> list[Path]:
    """Where a prediction of a frame may be, most specific first, for a predictions folder written by any
    tool: the KITTI devkit name, ``<sequence>/<stem>.png``, ``masks/<sequence>/<stem>.png`` (``run mono``
    over a dataset root), ``<stem>.png``, ``<id with / as _>.png``, and MODS's
    ``<method>/<sequence>/<stem>.png`` when one method folder holds the sequence."""
    root = Path(root)
    cands = [] if kitti_name is None else [root / f"{kitti_name}.png"]
    cands += [
        frame_path(root, sequence, stem, ".png"),
        frame_path(root / "masks", sequence, stem, ".png"),
        root / f"{stem}.png",
    ]
    if id is not None:
        cands.append(root / f"{id.replace('/', '_')}.png")
    if root.is_dir():
        methods = [p for p in root.iterdir() if p.is_dir() and (p / sequence).is_dir()]
        if len(methods) == 1:
            cands.append(frame_path(methods[0], sequence, stem, ".png"))
    return cands


def write_mods_prediction(
    root: str | Path,
    method: str,
    sequence: str,
    frame: str,
    labels: np.ndarray,
    seq_first: bool = False,
    colors: np.ndarray = MODS_COLORS,
) -> Path:
    if seq_first:
        path = Path(root) / sequence / method / f"{frame}.png"
    else:
        path = prediction_path(root, sequence, frame, "mods", method)
    write_image(path, colorize(labels, colors))
    return path


def write_lars_prediction(root: str | Path, name: str, labels: np.ndarray, mode: str = "color") -> Path:
    path = prediction_path(root, "", name, "lars")
    if mode == "color":
        write_image(path, colorize(labels, LARS_COLORS))
    elif mode == "labels":
        lab = np.asarray(labels, np.uint8).copy()
        lab[lab > 2] = 255
        write_image(path, lab)
    else:
        raise ValueError(f"mode must be 'color' or 'labels', got {mode!r}")
    return path


def write_kitti_road_prediction(root: str | Path, kitti_name: str, water_prob: np.ndarray) -> Path:
    """kitti_name like 'um_road_000000'; water_prob (H, W) in [0, 1] (or uint8 0-255)."""
    path = Path(root) / f"{kitti_name}.png"
    write_image(path, _probability_png(water_prob))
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
    if img.ndim == 3 and img.dtype != np.uint8:
        raise DataError(f"a colour prediction must be 8-bit RGB, got {img.dtype} values", path)
    if img.ndim == 2 and img.dtype.kind == "f":
        return _float_probability(img, path)
    if img.ndim == 2 and img.dtype not in (np.uint8, np.uint16):
        raise DataError(
            f"a grey prediction must be 8- or 16-bit (class ids or a 0-255 / 0-65535 water probability) or "
            f"float in [0, 1], got {img.dtype} values",
            path,
        )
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


def _float_probability(img: np.ndarray, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A float map (a TIFF, an EXR) is a water probability, read as it is, when every value is in [0, 1]; a
    NaN or a value outside is a DataError (a bad frame: ``--skip-bad`` skips it), never divided by 255."""
    prob = np.asarray(img, np.float64)
    finite = np.isfinite(prob)
    if not finite.all():
        raise DataError(f"float prediction holds {int((~finite).sum())} NaN or infinite values", path)
    lo, hi = float(prob.min()), float(prob.max())
    if lo < 0.0 or hi > 1.0:
        raise DataError(
            f"float prediction holds values in [{lo:g}, {hi:g}]: a float map is read as a water probability, "
            "in [0, 1] (class ids go in an 8-bit PNG)",
            path,
        )
    return np.where(prob >= 0.5, Label.WATER, Label.OBSTACLE).astype(np.uint8), prob
