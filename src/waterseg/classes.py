"""The label set shared by every pipeline, reader, writer and metric."""

from __future__ import annotations

from enum import IntEnum

import cv2
import numpy as np

__all__ = [
    "ALERT_COLOR",
    "DISPLAY_COLORS",
    "LABEL_COLORS",
    "UNSCORED_COLOR",
    "Label",
    "argmax_labels",
    "colorize_labels",
]


class Label(IntEnum):
    """Per-pixel / per-point semantic labels (uint8 in label maps)."""

    OBSTACLE = 0
    WATER = 1
    SKY = 2
    IGNORE = 255


#: RGB display colours (MaSTr1325 colour coding for the three classes).
LABEL_COLORS: dict[Label, tuple[int, int, int]] = {
    Label.OBSTACLE: (255, 0, 0),
    Label.WATER: (255, 127, 0),
    Label.SKY: (255, 255, 0),
    Label.IGNORE: (0, 0, 0),
}
#: RGB of what must catch the eye: the horizon line, a degraded camera's warning
ALERT_COLOR: tuple[int, int, int] = (255, 60, 60)
#: RGB of pixels no metric scores (IGNORE) where they are shown apart from black
UNSCORED_COLOR: tuple[int, int, int] = (128, 128, 128)


#: The one display palette (overlays, bird's-eye views, legends, report, video): LaRS's colours, which
#: stay apart on real photos (obstacle yellow, water blue, sky purple).
DISPLAY_COLORS: dict[Label, tuple[int, int, int]] = {
    Label.OBSTACLE: (247, 195, 37),
    Label.WATER: (41, 167, 224),
    Label.SKY: (90, 75, 164),
    Label.IGNORE: (0, 0, 0),
}


def colorize_labels(
    labels: np.ndarray, palette: dict[Label, tuple[int, int, int]] | None = None
) -> np.ndarray:
    """Map an (H, W) uint8 label map to an (H, W, 3) uint8 RGB image (``palette``: default the MaSTr1325
    coding of LABEL_COLORS); unknown values become black."""
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise ValueError(f"labels must be (H, W), got shape {labels.shape}")
    lut = np.zeros((256, 1, 3), dtype=np.uint8)
    for label, color in (palette or LABEL_COLORS).items():
        lut[int(label), 0] = color
    ids = np.ascontiguousarray(labels, dtype=np.uint8)
    # OpenCV's per-channel table lookup on the ids in three channels: the gather lut[ids], several times
    # faster
    return cv2.LUT(cv2.merge([ids, ids, ids]), lut)


def argmax_labels(prob: np.ndarray) -> np.ndarray:
    """``prob.argmax(axis=-1).astype(uint8)`` for (..., C) class scores: the most likely class of each pixel,
    the first one on a tie. For three classes (obstacle, water, sky) it is two strict comparisons instead of
    numpy's argmax over the short last axis: the same labels, on an (H, W, 3) float32 map by OpenCV's
    per-pixel operations about six times faster (for finite scores: argmax would pick a NaN, this never)."""
    p = np.asarray(prob)
    if p.ndim < 2 or p.shape[-1] != 3:
        return p.argmax(axis=-1).astype(np.uint8)
    if p.ndim == 3 and p.dtype == np.float32:
        p0, p1, p2 = cv2.split(p)
        one = cv2.compare(p1, p0, cv2.CMP_GT)  # 255 where class 1 beats class 0 (a tie keeps class 0)
        two = cv2.compare(p2, cv2.max(p0, p1), cv2.CMP_GT)  # 255 where class 2 beats both
        ones, twos = np.full_like(one, 1), np.full_like(two, 2)
        return np.asarray(
            cv2.bitwise_or(cv2.bitwise_and(one, ones, mask=cv2.bitwise_not(two)), cv2.bitwise_and(two, twos)),
            np.uint8,
        )
    q0, q1, q2 = p[..., 0], p[..., 1], p[..., 2]
    second = q1 > q0
    labels = second.astype(np.uint8)
    np.putmask(labels, q2 > np.maximum(q0, q1), 2)
    return labels
