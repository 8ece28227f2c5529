"""Free space by bearing: how far the boat can go along the water on each bearing before an obstacle or
the end of the water it sees.

For each bearing of the camera's field of view (in the water frame, counter-clockwise from its x axis,
as a LaserScan's angles run), points along the water at geometrically spaced ranges are projected into the
labels; the free range is where the first of them is not water, refined by bisection to a small fraction
of the step. The ray starts at the first range the camera sees (its bottom row): what lies nearer is
outside the view. Where a bearing ends at an obstacle that LiDAR points measured, the range is theirs
(:func:`measured_free_space`): the labels' boundary is only as right as its pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from waterseg.classes import Label
from waterseg.navigation.frames import water_frame
from waterseg.types import Plane

__all__ = [
    "END_EDGE",
    "END_MAX",
    "END_NONE",
    "END_OBSTACLE",
    "FreeSpace",
    "field_of_view",
    "free_space",
    "measured_free_space",
]

#: what ends the free space of a bearing: not seen, an obstacle, the end of the visible water (the sky,
#: the image's side or top), nothing up to ``max_range_m`` (the range is then +inf)
END_NONE, END_OBSTACLE, END_EDGE, END_MAX = 0, 1, 2, 3
_END_NAMES = "-oem"
#: relative step between the ranges sampled along a bearing (before bisection)
RANGE_STEP = 0.03
BISECTIONS = 6


@dataclass(frozen=True, eq=False)
class FreeSpace:
    """bearings_deg (B,) ascending (right to left; 0 = straight ahead along the water); ranges_m (B,)
    float32 (+inf: free to ``max_range_m``, NaN: not seen); ends (B,) uint8 (END_*); pixels (B, 2) float32:
    where each bearing's free space ends in the labels it was read from (NaN where it does not end in
    view), for drawing."""

    bearings_deg: np.ndarray
    ranges_m: np.ndarray
    ends: np.ndarray
    step_deg: float
    min_range_m: float
    max_range_m: float
    pixels: np.ndarray | None = None

    def as_dict(self) -> dict[str, Any]:
        """The JSON form: the first bearing and the step, the ranges (null: not seen, "inf": free) and the
        ends as one letter a bearing (- not seen, o obstacle, e edge of the water, m max range)."""
        return {
            "start_deg": round(float(self.bearings_deg[0]), 4) if self.bearings_deg.size else 0.0,
            "step_deg": self.step_deg,
            "max_range_m": self.max_range_m,
            "ranges_m": [
                None if math.isnan(r) else ("inf" if math.isinf(r) else round(float(r), 3))
                for r in self.ranges_m
            ],
            "ends": "".join(_END_NAMES[int(e)] for e in self.ends),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FreeSpace:
        ranges = np.array(
            [np.nan if r is None else (np.inf if r == "inf" else float(r)) for r in d["ranges_m"]], np.float32
        )
        step = float(d["step_deg"])
        bearings = float(d["start_deg"]) + step * np.arange(ranges.size)
        ends = np.array([_END_NAMES.index(c) for c in d["ends"]], np.uint8)
        return cls(bearings, ranges, ends, step, float(d.get("min_range_m", 0.0)), float(d["max_range_m"]))

    def range_at(self, bearing_deg: float) -> float:
        """The free range of the bearing nearest ``bearing_deg`` (NaN outside the field of view)."""
        if not self.bearings_deg.size:
            return math.nan
        i = int(round((bearing_deg - float(self.bearings_deg[0])) / self.step_deg))
        return float(self.ranges_m[i]) if 0 <= i < self.ranges_m.size else math.nan


def field_of_view(plane: Plane, K: np.ndarray, shape: tuple[int, int]) -> tuple[float, float]:
    """(right, left) bearings in degrees that the image's two sides see along the water (the narrower of
    its bottom row and its centre row)."""
    h, w = shape
    Kinv = np.linalg.inv(np.asarray(K, np.float64))
    R = water_frame(plane)
    rows = np.array([h - 1.0, float(K[1, 2])])
    rays = np.stack(
        [np.stack([np.zeros(2), rows, np.ones(2)], -1), np.stack([np.full(2, w - 1.0), rows, np.ones(2)], -1)]
    )  # (2 sides, 2 rows, 3)
    d = rays @ Kinv.T @ R.T
    bearing = np.degrees(np.arctan2(d[..., 1], d[..., 0]))
    return float(bearing[1].max()), float(bearing[0].min())


def _look(
    labels: np.ndarray,
    origin: np.ndarray,
    dirs: np.ndarray,
    r: np.ndarray,
    uv: list[np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(inside the image, its label) of the water points ``origin + r * dirs`` (image coordinates before the
    division) at ranges r (B, N) or (B,) along bearings dirs (B, 3); ``uv``: gets their pixels appended."""
    h, w = labels.shape
    # each image coordinate on its own (the same sums as the (..., 3) points, without them)
    d = [dirs[:, k] if r.ndim == 1 else dirs[:, k, None] for k in range(3)]
    z = origin[2] + r * d[2]
    ok = z > 1e-9
    z[~ok] = 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.rint((origin[0] + r * d[0]) / z)
        v = np.rint((origin[1] + r * d[1]) / z)
    inside = ok & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    if uv is not None:
        uv.append(np.stack([np.where(inside, u, np.nan), np.where(inside, v, np.nan)], -1))
    flat = np.where(inside, v * w + u, 0).astype(np.intp)
    return inside, np.ascontiguousarray(labels).reshape(-1).take(flat)


def free_space(
    labels: np.ndarray,
    plane: Plane,
    K: np.ndarray,
    *,
    step_deg: float = 1.0,
    min_range_m: float = 0.5,
    max_range_m: float = 200.0,
) -> FreeSpace:
    """The free range on every ``step_deg`` bearing of the view of ``labels`` (H, W) Label, on ``plane``
    (the camera frame of K)."""
    h, w = labels.shape
    right, left = field_of_view(plane, K, (h, w))
    first = math.ceil(right / step_deg)
    last = math.floor(left / step_deg)
    bearings = np.arange(first, last + 1, dtype=np.float64) * step_deg
    n = int(math.ceil(math.log(max_range_m / min_range_m) / math.log1p(RANGE_STEP))) + 1
    ranges = min_range_m * (1.0 + RANGE_STEP) ** np.arange(n)
    R = water_frame(plane)
    foot = -plane.d * np.asarray(plane.normal, np.float64)
    P = np.asarray(K, np.float64) @ R.T  # water-frame offsets to image coordinates (before the division)
    origin = np.asarray(K, np.float64) @ foot
    th = np.radians(bearings)
    dirs = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], -1) @ P.T  # (B, 3)

    inside, lab = _look(labels, origin, dirs, np.broadcast_to(ranges, (bearings.size, n)))
    is_water = inside & (lab == Label.WATER)
    seen = inside.any(axis=1)
    k0 = np.argmax(inside, axis=1)
    after = np.arange(n)[None, :] >= k0[:, None]
    stop = after & ~is_water
    has_stop = stop.any(axis=1)
    k = np.argmax(stop, axis=1)
    out = np.full(bearings.size, np.inf, np.float64)
    ends = np.full(bearings.size, END_MAX, np.uint8)
    rows = np.flatnonzero(seen & has_stop)
    kk = k[rows]
    hi = ranges[kk]
    lo = np.where(kk > k0[rows], ranges[np.maximum(kk - 1, 0)], hi)
    for _ in range(BISECTIONS):  # the first non-water point lies in (lo, hi]
        mid = np.sqrt(lo * hi)
        ins, lb = _look(labels, origin, dirs[rows], mid)
        ok = ins & (lb == Label.WATER) & (kk > k0[rows])
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    where: list[np.ndarray] = []
    ins, lb = _look(labels, origin, dirs[rows], hi, where)
    pixels = np.full((bearings.size, 2), np.nan, np.float32)
    pixels[rows] = where[0]
    out[rows] = np.where(kk > k0[rows], np.sqrt(lo * hi), hi)
    ends[rows] = np.where(ins & (lb == Label.OBSTACLE), END_OBSTACLE, END_EDGE)
    out[~seen] = np.nan
    ends[~seen] = END_NONE
    return FreeSpace(
        bearings,
        out.astype(np.float32),
        ends,
        float(step_deg),
        float(min_range_m),
        float(max_range_m),
        pixels,
    )


def measured_free_space(
    fs: FreeSpace,
    components: np.ndarray,
    comp_of_points: np.ndarray,
    points_water: np.ndarray,
    *,
    min_points: int = 2,
    bounds: tuple[float, float] = (0.5, 2.0),
    plane: Plane | None = None,
    K: np.ndarray | None = None,
) -> FreeSpace:
    """``fs`` with each bearing that ends at an obstacle ranged by that obstacle's own 3D points on the
    bearing, where it has them. The labels' end (their first obstacle pixel on the water plane) is off by
    as many pixels as the labels' boundary is (a calm mirror's reflection labelled with the boat puts it
    rows lower, metres nearer); LiDAR's points are not.

    components: (H, W) int the obstacle regions of the labels ``fs`` was read from (0: none);
    comp_of_points (N,) int: the region each point falls in (0: none); points_water (N, 3): those points
    in the water frame. A bearing takes the nearest horizontal range of its end region's points that lie
    within half a bearing step of it (at least ``min_points`` of them), kept only within ``bounds`` times
    the labels' range (beyond it the region is not what the points hit). With the labels' ``plane`` and
    ``K``, a re-ranged bearing's pixel (what the overlay draws) moves to where its new range lies on the
    water."""
    if fs.pixels is None or not len(points_water):
        return fs
    hit = np.flatnonzero((fs.ends == END_OBSTACLE) & np.isfinite(fs.ranges_m))
    if not hit.size or not fs.bearings_deg.size:
        return fs
    h, w = components.shape
    u = np.clip(np.rint(fs.pixels[hit, 0]).astype(np.intp), 0, w - 1)
    v = np.clip(np.rint(fs.pixels[hit, 1]).astype(np.intp), 0, h - 1)
    comp = np.asarray(components)[v, u].astype(np.int64)
    pts = np.asarray(points_water, np.float64)
    pc = np.asarray(comp_of_points, np.int64)
    n = fs.bearings_deg.size
    j = np.rint(
        (np.degrees(np.arctan2(pts[:, 1], pts[:, 0])) - float(fs.bearings_deg[0])) / fs.step_deg
    ).astype(np.int64)
    ok = (pc > 0) & (j >= 0) & (j < n)
    if not ok.any():
        return fs
    # the nearest range and the count of each (region, bearing)'s points
    keys, inv = np.unique(pc[ok] * n + j[ok], return_inverse=True)
    nearest = np.full(keys.size, np.inf)
    np.minimum.at(nearest, inv, np.hypot(pts[ok, 0], pts[ok, 1]))
    count = np.bincount(inv, minlength=keys.size)
    want = comp * n + hit
    at = np.clip(np.searchsorted(keys, want), 0, keys.size - 1)
    found = (comp > 0) & (keys[at] == want) & (count[at] >= min_points)
    label = fs.ranges_m[hit].astype(np.float64)
    r = nearest[at]
    use = found & (r >= bounds[0] * label) & (r <= bounds[1] * label)
    if not use.any():
        return fs
    ranges = fs.ranges_m.copy()
    ranges[hit[use]] = r[use]
    pixels = fs.pixels
    if plane is not None and K is not None:
        pixels = fs.pixels.copy()
        j = hit[use]
        th = np.radians(fs.bearings_deg[j])
        on_water = np.stack([r[use] * np.cos(th), r[use] * np.sin(th), np.zeros(j.size)], -1)
        # X_water = R (X_cam - foot): X_cam = R^T X_water + foot
        cam = on_water @ water_frame(plane) - plane.d * np.asarray(plane.normal, np.float64)
        proj = cam @ np.asarray(K, np.float64).T
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = proj[:, :2] / proj[:, 2:3]
        uv[proj[:, 2] <= 1e-9] = np.nan
        pixels[j] = uv.astype(np.float32)
    return FreeSpace(
        fs.bearings_deg,
        ranges.astype(np.float32),
        fs.ends,
        fs.step_deg,
        fs.min_range_m,
        fs.max_range_m,
        pixels,
    )
