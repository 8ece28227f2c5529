"""Class-agnostic mask proposals: the common container and the proposer protocol."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from waterseg.types import HorizonLine

__all__ = ["MaskProposer", "Proposals", "Segmenter", "check_rgb", "crop_rows"]


@dataclass
class Proposals:
    """Segments of one (H, W) image at full resolution, in one of two forms:

    - ``labels``: (H, W) int32 segment id per pixel, -1 where no segment covers the pixel (segments do
      not overlap; the offline graph proposer), or
    - ``masks``: (N, H, W) bool, possibly overlapping (FastSAM), with optional ``scores`` (N,).
    """

    shape: tuple[int, int]
    labels: np.ndarray | None = None
    masks: np.ndarray | None = None
    scores: np.ndarray | None = None
    count: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    _areas: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)
    _shifted: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)
    _ids8: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if (self.labels is None) == (self.masks is None):
            raise ValueError("Proposals need exactly one of labels (H, W) or masks (N, H, W)")
        if self.labels is not None:
            if self.labels.shape != self.shape:
                raise ValueError(f"labels must have shape {self.shape}, got {self.labels.shape}")
            self.labels = self.labels.astype(np.int32, copy=False)
            self.count = int(self.labels.max()) + 1 if self.labels.size else 0
        else:
            assert self.masks is not None
            if self.masks.ndim != 3 or self.masks.shape[1:] != self.shape:
                raise ValueError(
                    f"masks must have shape (N, {self.shape[0]}, {self.shape[1]}), got {self.masks.shape}"
                )
            self.masks = self.masks.astype(bool, copy=False)
            self.count = int(self.masks.shape[0])

    @classmethod
    def empty(cls, shape: tuple[int, int]) -> Proposals:
        return cls(shape, labels=np.full(shape, -1, np.int32))

    def __len__(self) -> int:
        return self.count

    def areas(self) -> np.ndarray:
        """(N,) pixels per segment (computed once: a proposal's segments do not change)."""
        if self._areas is None:
            self._areas = self.overlaps(None)
            self._areas.flags.writeable = False
        return self._areas

    def flat_ids(self) -> np.ndarray:
        """(H * W,) intp: the labels plus one, flat (0 = no pixel of a segment), computed once: the keys of
        per-segment counts and sums with no -1 to filter out (intp: numpy's bincount casts any other
        integer type on every call)."""
        if self.labels is None:
            raise ValueError("flat_ids needs proposals given as a label map (labels), not as masks")
        if self._shifted is None:
            self._shifted = self.labels.ravel().astype(np.intp) + 1
        return self._shifted

    def overlaps(self, mask: np.ndarray | None) -> np.ndarray:
        """(N,) pixels of ``mask`` (H, W) bool inside each segment (all pixels when mask is None)."""
        if self.labels is not None:
            ids = self.flat_ids()
            n = self.count
            if mask is None:
                return np.bincount(ids, minlength=n + 1)[1:].astype(np.int64)
            # one pass over (segment, inside) keys instead of gathering the masked pixels
            keys = ids * 2 + np.asarray(mask, bool).ravel()
            return np.bincount(keys, minlength=2 * (n + 1))[3::2].astype(np.int64)
        assert self.masks is not None
        if mask is None:
            return self.masks.reshape(self.count, -1).sum(axis=1).astype(np.int64)
        return np.count_nonzero(self.masks & mask[None], axis=(1, 2)).astype(np.int64)

    def overlaps_of(self, mask: np.ndarray, part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) pixels of ``mask`` and (N,) pixels of ``mask & part`` inside each segment ((H, W) bool
        each): :meth:`overlaps` of the two, with a label map in one pass over (segment, mask, part) keys."""
        m = np.asarray(mask, bool)
        inner = m & np.asarray(part, bool)
        if self.labels is None:
            return self.overlaps(m), self.overlaps(inner)
        keys = self.flat_ids() * 4
        keys += m.ravel().view(np.uint8) * np.uint8(2) + inner.ravel().view(np.uint8)
        counts = np.bincount(keys, minlength=4 * (self.count + 1))[4:].reshape(self.count, 4)
        return (counts[:, 2] + counts[:, 3]).astype(np.int64), counts[:, 3].astype(np.int64)

    def union(self, selected: np.ndarray) -> np.ndarray:
        """(H, W) bool union of the segments where ``selected`` (N,) bool is true."""
        selected = np.asarray(selected, bool)
        if self.labels is not None:
            if self.count < 255:  # a 256-entry table: OpenCV's lookup, several times numpy's gather
                if self._ids8 is None:
                    self._ids8 = self.flat_ids().astype(np.uint8)
                lut = np.zeros(256, np.uint8)
                lut[1 : self.count + 1] = selected
                return cv2.LUT(self._ids8, lut).reshape(self.shape).view(bool)
            lut = np.zeros(self.count + 1, bool)
            lut[1:] = selected
            return np.take(lut, self.flat_ids()).reshape(self.shape)
        assert self.masks is not None
        if not selected.any():
            return np.zeros(self.shape, bool)
        return np.asarray(np.any(self.masks[selected], axis=0))

    def containing(self, u: int, v: int) -> np.ndarray:
        """(N,) bool: the segments that contain pixel (u, v)."""
        h, w = self.shape
        out = np.zeros(self.count, bool)
        if not (0 <= u < w and 0 <= v < h):
            return out
        if self.labels is not None:
            k = int(self.labels[v, u])
            if k >= 0:
                out[k] = True
            return out
        assert self.masks is not None
        return self.masks[:, v, u].copy()

    def touching_bottom(self) -> np.ndarray:
        """(N,) bool: segments with a pixel in the bottom row."""
        out = np.zeros(self.count, bool)
        if self.labels is not None:
            row = self.labels[-1]
            out[np.unique(row[row >= 0])] = True
            return out
        assert self.masks is not None
        return np.asarray(self.masks[:, -1, :].any(axis=1))

    def label_map(self) -> np.ndarray:
        """(H, W) int32 segment ids for display; overlapping masks are painted largest first."""
        if self.labels is not None:
            return self.labels
        out = np.full(self.shape, -1, np.int32)
        assert self.masks is not None
        for k in np.argsort(-self.areas(), kind="stable"):
            out[self.masks[k]] = k
        return out


def crop_rows(horizon: HorizonLine | None, shape: tuple[int, int], margin_px: float) -> int:
    """First image row of the region below ``horizon`` minus ``margin_px`` (FusedWSS crops 50 px above the
    horizon); 0 without a horizon. The crop is a full-width band, so a rolled horizon is covered."""
    if horizon is None:
        return 0
    h, w = shape
    vs = np.asarray(horizon.v_at(np.array([0.0, w - 1.0])), float)
    if not np.isfinite(vs).all():
        return 0
    top = math.floor(float(vs.min()) - margin_px)
    return int(min(max(top, 0), h - 1))


def check_rgb(image: np.ndarray, name: str = "image") -> np.ndarray:
    """``image`` as an array, checked to be (H, W, 3) uint8 RGB."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"{name} must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
    return img


@runtime_checkable
class MaskProposer(Protocol):
    """Anything that turns an (H, W, 3) uint8 RGB image into class-agnostic segments."""

    name: str

    def propose(
        self, image: np.ndarray, horizon: HorizonLine | None = None, margin_px: float = 50.0
    ) -> Proposals: ...


@runtime_checkable
class Segmenter(Protocol):
    """The learned obstacle / water / sky network on any backend (torch, onnxruntime, flip-averaged): what
    the mono pipeline, the agree rule and the learned proposer call. ``size``: the (width, height) it runs
    at; ``predict``: an (H, W, 3) uint8 RGB image (and a horizon prior, or None) -> (H, W, 3) float32
    probabilities of obstacle, water, sky at the image's own size."""

    size: tuple[int, int]

    def predict(self, image: np.ndarray, horizon: HorizonLine | None = None) -> np.ndarray: ...
