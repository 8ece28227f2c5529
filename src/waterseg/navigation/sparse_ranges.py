"""A range for every pixel of a region from sparse 3D points (LiDAR), so that a LiDAR region holding
something near in front of something far (floating debris before a boat 20 m behind it) splits as a stereo
one does (:func:`waterseg.navigation.measure.split_by_depth`).

A region's points are one group, or several where their ranges fall apart: between two of its ranges in
order that are more than ``gap`` of the nearer one apart, with at least ``min_points`` points on each side.
Each point then stands for its group (the group's median range), and each pixel of the region takes the group of
the point nearest to it in the image. A hull seen at an angle, or a beam that grazes its edge and hits the
shore behind it, spreads a region's ranges without forming a second group, and does not split it."""

from __future__ import annotations

import cv2
import numpy as np

from waterseg.navigation.frames import to_water
from waterseg.types import Plane

__all__ = ["sparse_ranges"]


def sparse_ranges(
    mask: np.ndarray, uv: np.ndarray, xyz: np.ndarray, plane: Plane, gap: float, min_points: int
) -> np.ndarray | None:
    """(H, W) float32: for each pixel of a region of ``mask`` (8-connected) that splits, the median
    horizontal range (water frame) of the group of the region's point nearest to it in the image (``xyz``
    (N, 3) camera frame, ``uv`` (N, 2) their pixels); 0 in every other region and off the mask. None where
    no region splits (nothing for a split to cut)."""
    h, w = mask.shape
    u = np.rint(uv[:, 0]).astype(np.intp)
    v = np.rint(uv[:, 1]).astype(np.intp)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h) & np.isfinite(xyz).all(axis=1)
    u, v, xyz = u[inside], v[inside], xyz[inside]
    on = mask[v, u]
    if np.count_nonzero(on) < 2 * min_points:
        return None
    u, v, xyz = u[on], v[on], xyz[on]
    xy = to_water(xyz, plane)[:, :2]
    rng = np.hypot(xy[:, 0], xy[:, 1])
    _, region = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    region = np.asarray(region, np.int32)
    of = region[v, u]
    value, split = _grouped(of, rng, gap, min_points)
    if not split:
        return None
    out = np.zeros((h, w), np.float32)
    for k in split:
        # the region's pixels each take its point nearest to them (a distance transform over its box whose
        # zeros are its points' pixels, labelled in raster order; the last point on a pixel wins)
        vs, us = np.nonzero(region == k)
        y0, y1, x0, x1 = int(vs.min()), int(vs.max()) + 1, int(us.min()), int(us.max()) + 1
        mine = of == k
        pu, pv = u[mine] - x0, v[mine] - y0
        seeds = np.ones((y1 - y0, x1 - x0), np.uint8)
        seeds[pv, pu] = 0
        _, nearest = cv2.distanceTransformWithLabels(seeds, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
        at = np.zeros(seeds.size, np.float32)
        at[pv * seeds.shape[1] + pu] = value[mine]
        by_label = np.concatenate([[0.0], at[np.flatnonzero(seeds.reshape(-1) == 0)]]).astype(np.float32)
        box = out[y0:y1, x0:x1]
        inside = region[y0:y1, x0:x1] == k
        box[inside] = by_label[np.asarray(nearest, np.int64)[inside]]
    return out


def _grouped(of: np.ndarray, rng: np.ndarray, gap: float, min_points: int) -> tuple[np.ndarray, list[int]]:
    """(each point's group's median range, the regions that split) (``of``: each point's region)."""
    value = np.zeros(rng.size, np.float32)
    split: list[int] = []
    order = np.lexsort((rng, of))
    of_s, rng_s = of[order], rng[order]
    starts = np.flatnonzero(np.r_[True, of_s[1:] != of_s[:-1]])
    ends = np.r_[starts[1:], of_s.size]
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
        r = rng_s[a:b]
        cuts = _cuts(r, gap, min_points)
        if cuts:
            split.append(int(of_s[a]))
        for lo, hi in zip([0, *cuts], [*cuts, r.size], strict=True):
            value[order[a + lo : a + hi]] = np.median(r[lo:hi])
    return value, split


def _cuts(r: np.ndarray, gap: float, min_points: int) -> list[int]:
    """Where the ascending ranges ``r`` fall apart into groups: the first index of each group after the first,
    at every step of more than ``gap`` of the nearer range that leaves at least ``min_points`` on either
    side of it (a debris, the boat behind it and the shore behind both: three groups)."""
    if r.size < 2 * min_points:
        return []
    steps = np.flatnonzero(r[1:] > (1.0 + gap) * np.maximum(r[:-1], 1e-6)) + 1
    cuts: list[int] = []
    for i in steps.tolist():
        if i - (cuts[-1] if cuts else 0) >= min_points and r.size - i >= min_points:
            cuts.append(i)
    return cuts
