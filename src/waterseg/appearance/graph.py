"""The offline proposer: graph-based (Felzenszwalb) or SLIC superpixels with colour region merging.

Needs no weights and works on real photos. The image below the horizon minus a margin is resized to
``max_width`` columns, segmented, adjacent regions whose mean CIELAB colours are within
``merge_threshold`` are merged (Kruskal order, running area-weighted means, so chains of small steps do
not merge a whole image), and the segment map is scaled back to full resolution.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from waterseg.appearance.base import Proposals, check_rgb, crop_rows
from waterseg.errors import ConfigError
from waterseg.types import HorizonLine

__all__ = ["GraphProposer", "GraphProposerConfig", "merge_regions"]


@dataclass(frozen=True)
class GraphProposerConfig:
    method: Literal["felzenszwalb", "slic"] = "felzenszwalb"
    max_width: int = 256  # working resolution (columns); the segments are scaled back up
    scale: float = 200.0  # Felzenszwalb: larger = larger segments
    sigma: float = 0.8  # Felzenszwalb pre-smoothing
    min_size: int = 40  # Felzenszwalb: smallest segment at the working resolution (pixels)
    slic_segments: int = 300
    slic_compactness: float = 10.0
    merge_threshold: float = 10.0  # CIELAB distance below which adjacent regions merge (0 = no merging)
    blur: int = 0  # odd kernel of a median blur before segmenting (0 = off); helps on noisy night frames

    def __post_init__(self) -> None:
        if self.max_width < 16:
            raise ConfigError("graph proposer: max_width must be at least 16")
        if self.method not in ("felzenszwalb", "slic"):
            raise ConfigError(f"graph proposer: unknown method {self.method!r} (felzenszwalb or slic)")
        if self.blur and self.blur % 2 == 0:
            raise ConfigError("graph proposer: blur must be 0 or odd")


def merge_regions(labels: np.ndarray, lab_image: np.ndarray, threshold: float) -> np.ndarray:
    """Merge adjacent regions of ``labels`` (H, W) int (0..N-1) whose mean colours in ``lab_image``
    (H, W, 3) float are within ``threshold``; returns compact ids 0..M-1."""
    n = int(labels.max()) + 1
    if threshold <= 0 or n < 2:
        return labels
    flat = labels.ravel().astype(np.intp)  # bincount casts other ints on every call
    area = np.bincount(flat, minlength=n).astype(np.float64)
    sums = np.stack([np.bincount(flat, lab_image[..., c].ravel(), minlength=n) for c in range(3)], axis=1)
    means = sums / np.maximum(area, 1)[:, None]
    pairs = _adjacent_pairs(labels, n)
    if pairs.size == 0:
        return labels
    dist = np.linalg.norm(means[pairs[:, 0]] - means[pairs[:, 1]], axis=1)
    order = np.argsort(dist, kind="stable")
    order = order[dist[order] < threshold]
    parent = np.arange(n)

    def find(i: int) -> int:
        root = i
        while parent[root] != root:
            root = parent[root]
        while parent[i] != root:
            parent[i], i = root, parent[i]
        return root

    for e in order:
        a, b = find(int(pairs[e, 0])), find(int(pairs[e, 1]))
        if a == b:
            continue
        if np.linalg.norm(means[a] - means[b]) >= threshold:  # the merged regions drifted apart
            continue
        if area[a] < area[b]:
            a, b = b, a
        parent[b] = a
        means[a] = (means[a] * area[a] + means[b] * area[b]) / (area[a] + area[b])
        area[a] += area[b]
    roots = np.array([find(i) for i in range(n)])
    _, compact = np.unique(roots, return_inverse=True)
    return compact.astype(np.int32)[labels]


def _adjacent_pairs(labels: np.ndarray, n: int) -> np.ndarray:
    """(P, 2) the pairs (a < b) of regions that touch (4-neighbours), in lexicographic order: each pair one
    key a n + b, the keys present found by a count (n^2 bins) or a sort (many regions)."""
    keys = []
    for a, b in ((labels[:, :-1], labels[:, 1:]), (labels[:-1], labels[1:])):
        differ = a != b
        lo, hi = np.minimum(a[differ], b[differ]), np.maximum(a[differ], b[differ])
        keys.append(lo.astype(np.int64) * n + hi)
    key = np.concatenate(keys)
    if n * n <= 4 * key.size + 4096:
        key = np.flatnonzero(np.bincount(key, minlength=n * n))
    else:
        key = np.unique(key)
    return np.stack([key // n, key % n], axis=1)


class GraphProposer:
    """Offline segment-everything stand-in: ``propose(image, horizon)`` -> :class:`Proposals`."""

    name = "graph"

    def __init__(self, config: GraphProposerConfig | None = None) -> None:
        self.config = config or GraphProposerConfig()

    def propose(
        self, image: np.ndarray, horizon: HorizonLine | None = None, margin_px: float = 50.0
    ) -> Proposals:
        from skimage.segmentation import felzenszwalb, slic

        cfg = self.config
        img = check_rgb(image)
        h, w = img.shape[:2]
        t0 = time.perf_counter()
        top = crop_rows(horizon, (h, w), margin_px)
        crop = img[top:]
        scale = min(1.0, cfg.max_width / w)
        cw, ch = max(round(w * scale), 1), max(round(crop.shape[0] * scale), 1)
        small = cv2.resize(crop, (cw, ch), interpolation=cv2.INTER_AREA) if scale < 1 else crop
        if cfg.blur:
            small = cv2.medianBlur(small, cfg.blur)
        t1 = time.perf_counter()
        if cfg.method == "felzenszwalb":
            seg = felzenszwalb(small, scale=cfg.scale, sigma=cfg.sigma, min_size=cfg.min_size)
        else:
            seg = slic(small, n_segments=cfg.slic_segments, compactness=cfg.slic_compactness, start_label=0)
        t2 = time.perf_counter()
        lab = cv2.cvtColor(small, cv2.COLOR_RGB2LAB).astype(np.float32)
        lab[..., 0] *= 100.0 / 255.0  # OpenCV's 8-bit Lab: L in 0..255, a, b offset by 128
        lab[..., 1:] -= 128.0
        seg = merge_regions(seg.astype(np.int32), lab, cfg.merge_threshold)
        t3 = time.perf_counter()
        labels = np.full((h, w), -1, np.int32)
        if scale < 1:
            labels[top:] = cv2.resize(seg, (w, h - top), interpolation=cv2.INTER_NEAREST)
        else:
            labels[top:] = seg
        t4 = time.perf_counter()
        timings = {"resize": t1 - t0, "segment": t2 - t1, "merge": t3 - t2, "upsample": t4 - t3}
        return Proposals((h, w), labels=labels, timings=timings)
