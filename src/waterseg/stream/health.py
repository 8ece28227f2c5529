"""Camera health: frames no pipeline should trust (all black, all white, flat, or frozen)."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["FrozenDetector", "camera_health"]


def camera_health(
    image: np.ndarray, dark: float = 8.0, bright: float = 247.0, flat: float = 2.0
) -> str | None:
    """Why an image cannot be trusted ("black", "white", "flat") or None."""
    small = cv2.resize(image, (64, 48), interpolation=cv2.INTER_AREA).astype(np.float32)
    m, s = float(small.mean()), float(small.std())
    if m < dark and s < 4 * flat:
        return "black"
    if m > bright and s < 4 * flat:
        return "white"
    if s < flat:
        return "flat"
    return None


class FrozenDetector:
    """Counts consecutive frames whose thumbnail does not change at all (a real sensor always has noise);
    ``update(image)`` returns True once ``frames`` identical frames have followed each other."""

    def __init__(self, frames: int = 3) -> None:
        self.frames = frames
        self.reset()

    def reset(self) -> None:
        self._thumb: np.ndarray | None = None
        self._same = 0

    def update(self, image: np.ndarray) -> bool:
        thumb = cv2.resize(image, (32, 24), interpolation=cv2.INTER_AREA).astype(np.float32)
        same = (
            self._thumb is not None
            and thumb.shape == self._thumb.shape
            and float(np.abs(thumb - self._thumb).mean()) < 0.05
        )
        self._same = self._same + 1 if same else 0
        self._thumb = thumb
        return self._same >= self.frames
