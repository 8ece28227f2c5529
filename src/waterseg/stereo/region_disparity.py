"""An obstacle's disparity refined as a whole: its pixels matched against the right image at shifts a
twentieth of a pixel apart, the best by the mean absolute difference.

SGBM's sub-pixel disparity locks to whole pixels on weakly textured surfaces (a hull, a buoy): at 41 m a
0.12 m baseline with f = 457 px gives 1.35 px, and SGBM says 1.00 (the range 37 % long). One shift for the
region's pixels (and the ring just outside, where its silhouette's edge is) averages that out: on the
simulator's unseen seeds the median range error within 50 m falls from 6.9-8.9 % to 4.4-5.2 %
(docs/benchmarks.md). The region's points are moved along their rays by the ratio of the two disparities,
so the spread SGBM measured inside the region is kept. A region without points of its own is matched about
its water contact's depth (:meth:`RegionDisparity.points_of`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from waterseg.errors import ConfigError

__all__ = ["RegionDisparity", "RegionDisparityConfig"]


@dataclass(frozen=True)
class RegionDisparityConfig:
    """enabled: refine each obstacle's disparity (the planner outputs' ranges); span_px: shifts this far
    either side of SGBM's median disparity of the region are tried (a lock is at most half a pixel off; a
    whole pixel let a few far regions jump to twice their range); step_px: apart by this much; ring_px:
    the region grown by this many pixels (its silhouette's edge carries most of its texture); max_pixels:
    at most this many of its pixels are matched (an even sample)."""

    enabled: bool = True
    span_px: float = 0.6
    step_px: float = 0.05
    ring_px: int = 1
    max_pixels: int = 1000

    def __post_init__(self) -> None:
        if not (0 < self.step_px < self.span_px <= 8):  # NaN fails too
            raise ConfigError("refine_ranges: 0 < step_px < span_px <= 8 is required")
        if self.ring_px < 0 or self.max_pixels < 16:
            raise ConfigError("refine_ranges: ring_px >= 0 and max_pixels >= 16 are required")


class RegionDisparity:
    """A :class:`waterseg.navigation.measure.RegionRefiner` for one rectified pair. ``focal_baseline``:
    f x baseline (px m: disparity = focal_baseline / depth); ``pixel_map``: for each pixel of the labels' frame
    its place in the rectified one (labels mapped back to the raw image), None: the same frame; ``K``: the
    rectified camera's (the rays of a region measured without points of its own, :meth:`points_of`);
    ``min_disparity``: the matcher's smallest disparity. A refined disparity below it is refused (SGBM's
    points are kept): SGBM searched no further, so a region at its floor may hold what lies beyond it (a
    boat merged with the shore behind it matched at the shore's half pixel, its range doubled)."""

    def __init__(
        self,
        left: np.ndarray,
        right: np.ndarray,
        focal_baseline: float,
        config: RegionDisparityConfig,
        pixel_map: tuple[np.ndarray, np.ndarray] | None = None,
        K: np.ndarray | None = None,
        min_disparity: float = 0.0,
    ) -> None:
        self._images = (left, right)
        self.min_disparity = float(min_disparity)
        self.K = None if K is None else np.asarray(K, np.float64)
        self.focal_baseline = float(focal_baseline)
        self.config = config
        self.pixel_map = pixel_map

    def _grey_rows(self, which: int, v0: int, v1: int) -> np.ndarray:
        """Rows v0..v1-1 of image ``which`` (0 left, 1 right) in uint8 grey (what cv2.COLOR_RGB2GRAY gives
        the whole image; a region's few rows are all it needs)."""
        img = self._images[which][v0:v1]
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img

    def __call__(self, region: np.ndarray, origin: tuple[int, int], points: np.ndarray) -> np.ndarray | None:
        return self.refine_many([(region, origin, points)])[0]

    def refine_many(
        self, items: list[tuple[np.ndarray, tuple[int, int], np.ndarray]]
    ) -> list[np.ndarray | None]:
        """:meth:`__call__` of every (region, origin, points) of ``items``, their matches in one pass (the
        same values: each region's costs are its own pixels' mean, as one region's)."""
        out: list[np.ndarray | None] = [None] * len(items)
        todo: list[tuple[int, np.ndarray, float, np.ndarray, np.ndarray]] = []
        for i, (region, origin, points) in enumerate(items):
            z = points[:, 2]
            good = np.isfinite(z) & (z > 0)
            if not good.any():
                continue
            d0 = float(_median(self.focal_baseline / z[good]))
            vs, us = self._pixels(region, origin)
            if vs.size >= 16:
                todo.append((i, good, d0, vs, us))
        bests = self.match_many([(vs, us, d0) for _, _, d0, vs, us in todo])
        for (i, good, d0, _, _), best in zip(todo, bests, strict=True):
            if best is not None:
                pts = items[i][2].copy()
                pts[good] *= d0 / best
                out[i] = pts
        return out

    def points_of(self, region: np.ndarray, origin: tuple[int, int], depth: float) -> np.ndarray | None:
        if not (np.isfinite(depth) and depth > 0) or self.K is None:
            return None
        vs, us = self._pixels(region, origin)
        if vs.size < 16:
            return None
        best = self.match(vs, us, self.focal_baseline / depth)
        if best is None:
            return None
        vs, us = self._pixels(region, origin, grow=False)
        rays = np.stack([us, vs, np.ones(us.size)], axis=-1) @ np.linalg.inv(self.K).T
        return rays * (self.focal_baseline / best)

    def _pixels(
        self, region: np.ndarray, origin: tuple[int, int], grow: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """The region's pixels (``grow``: grown by ``ring_px``) in the rectified frame, at most
        ``max_pixels`` of them."""
        cfg = self.config
        r = cfg.ring_px if grow else 0
        if r:
            region = cv2.dilate(region.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
        vs, us = np.nonzero(region)
        if vs.size > cfg.max_pixels:
            pick = np.linspace(0, vs.size - 1, cfg.max_pixels).astype(np.intp)
            vs, us = vs[pick], us[pick]
        vs, us = vs + origin[1], us + origin[0]
        if self.pixel_map is not None:  # the labels' pixels in the rectified frame (nearest)
            mx, my = self.pixel_map
            us, vs = np.rint(mx[vs, us]).astype(np.intp), np.rint(my[vs, us]).astype(np.intp)
        h, w = self._images[0].shape[:2]
        ok = (vs >= 0) & (vs < h) & (us >= 0) & (us < w)
        return vs[ok], us[ok]

    def match(self, vs: np.ndarray, us: np.ndarray, d0: float) -> float | None:
        """The disparity in ``d0 +- span_px`` at which the left pixels (vs, us) best match the right image
        (the mean absolute difference, the right image interpolated linearly along the row; a parabola
        through the best shift and its neighbours), or None: the best at the span's end or not positive."""
        return self.match_many([(vs, us, d0)])[0]

    def match_many(self, regions: list[tuple[np.ndarray, np.ndarray, float]]) -> list[float | None]:
        """:meth:`match` of each (vs, us, d0) of ``regions``: the images' pixels at the whole shifts gathered
        for all of them at once, then each region's shifts interpolated and its costs over its own
        pixels (the same values as one region's alone)."""
        if not regions:
            return []
        cfg = self.config
        w = self._images[1].shape[1]
        sizes = np.array([vs.size for vs, _, _ in regions])
        vs = np.concatenate([r[0] for r in regions])
        us = np.concatenate([r[1] for r in regions])
        of = np.repeat(np.arange(len(regions)), sizes)  # each pixel's region
        offsets = np.arange(-cfg.span_px, cfg.span_px + cfg.step_px / 2, cfg.step_px)
        shifts = np.array([d0 for _, _, d0 in regions])[:, None] + offsets  # (R, S), as match's
        floor = np.floor(shifts)
        lo = floor[:, 0].astype(np.intp)
        whole = int((floor[:, -1].astype(np.intp) + 1 - lo).max()) + 1  # whole shifts a region spans
        # right[v, u - m] for every whole shift m each pixel's region lies between (NaN: off the image)
        cols = us[None, :] - (lo[of][None, :] + np.arange(whole)[:, None])
        inside = (cols >= 0) & (cols < w)
        v0 = int(vs.min())
        rows = vs - v0
        right = self._grey_rows(1, v0, int(vs.max()) + 1)
        stack = np.where(inside, right[rows[None, :], np.clip(cols, 0, w - 1)].astype(np.float32), np.nan)
        lv = self._grey_rows(0, v0, int(vs.max()) + 1)[rows, us].astype(np.float32)
        m = floor.astype(np.intp) - lo[:, None]  # (R, S): each shift's whole shift below, per region
        frac = shifts - floor
        out: list[float | None] = []
        ends = np.cumsum(sizes)
        for r, (a, b) in enumerate(zip(ends - sizes, ends, strict=True)):
            f = frac[r][:, None]
            rv = stack[m[r], a:b] * (1.0 - f) + stack[m[r] + 1, a:b] * f  # right[v, u - s], linear in s
            out.append(self._best(rv, lv[a:b], shifts[r]))
        return out

    def _best(self, rv: np.ndarray, lv: np.ndarray, shifts: np.ndarray) -> float | None:
        """The disparity of one region's least cost (:meth:`match`): ``rv`` (S, N) its right pixels at
        each shift (NaN off the image), ``lv`` (N,) its left ones."""
        cfg = self.config
        valid = np.isfinite(rv).all(axis=0)
        count = np.count_nonzero(valid)
        if count < 16:
            return None
        if count < valid.size:  # pixels whose shifts leave the image
            rv, lv = rv[:, valid], lv[valid]
        cost = np.abs(rv - lv).mean(axis=1)
        k = int(np.argmin(cost))
        if k == 0 or k == len(cost) - 1:
            return None
        curve = cost[k - 1] - 2 * cost[k] + cost[k + 1]
        offset = 0.5 * (cost[k - 1] - cost[k + 1]) / curve if curve > 0 else 0.0
        best = float(shifts[k] + offset * cfg.step_px)
        return best if best > max(cfg.step_px, self.min_disparity) else None


def _median(a: np.ndarray) -> np.floating:
    """np.median of a 1-D array without NaN, the same value (the mean of the two middle ones, in its
    dtype, where the size is even) at a partial sort's cost."""
    k = a.size // 2
    if a.size % 2:
        return np.partition(a, k)[k]
    part = np.partition(a, (k - 1, k))
    return (part[k - 1] + part[k]) / 2
