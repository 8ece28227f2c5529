"""Obstacles measured, not only seen: each region's range, position and size from the best evidence a
pipeline has, its confidence, whether it is in the danger zone, and whether it is static.

Evidence, best first: the region's own 3D points (stereo: its disparity; camera + LiDAR: the LiDAR points
that project into it), a robust statistic of them (the median of their positions in the water frame);
else the point where the region meets the water, on the water plane (mono: the plane from the horizon and
the camera's height). Ranges are horizontal, from the camera's foot point on the water. Dense points may
come with a refiner (``Evidence.refine``: stereo matches each region's disparity as a whole), which also
gives points to a region that has too few of its own.

With 3D points, one connected region is split where the range jumps between neighbouring pixels (a boat
moored in front of a quay), so that what floats is kept apart from the shore behind it. A region is static
(shore, quay, pier: it bounds the free space but is not tracked) when it is wider than
``static_width_m`` (or than ``tall_static_width_m`` where it goes on above the horizon: the land behind a
quay), touches the image's bottom row, or runs out of the image's side against the sky.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np

from waterseg.fusion.outputs import Obstacle
from waterseg.geometry.transforms import finite_rows
from waterseg.navigation.config import NavigationConfig
from waterseg.navigation.frames import water_frame_transform
from waterseg.types import Plane

__all__ = ["Evidence", "RegionRefiner", "measure_obstacles", "split_by_depth"]

EVIDENCE_POINTS_STEREO = "disparity"
EVIDENCE_POINTS_LIDAR = "lidar"
EVIDENCE_CONTACT = "contact"
#: at most this many of an obstacle's points are used (an even sample): enough for its statistics
MAX_POINTS = 2000
#: the region's points are its evidence when they cover this share of its pixels (stereo), and when their
#: range is not more than this many times its water contact's (else they are of what lies behind it: a boat
#: whose own disparity is missing in front of a quay that has one)
MIN_COVERAGE = 0.25
MAX_BEHIND = 1.25
#: nor when they are nearer than its contact by this factor: what meets the water that far out is not that
#: near (stereo's false matches on a far hull's fragment read it a few metres out)
MAX_NEARER = 3.0
#: points more than this far (m) under the water plane are reflections' (calm water mirrors a hull): left
#: out; a region with fewer than MIN_ABOVE points above it is measured from its contact
BELOW_WATER_M = 0.3
MIN_ABOVE = 8
#: where at least this share of a region's points lie under the water, the region holds the reflection of
#: what floats (a calm mirror): its lowest pixel is the reflection's, not the water contact, and its points
#: are the evidence even when they lie further than MAX_BEHIND times that "contact"
MIRRORED_SHARE = 0.2


class RegionRefiner(Protocol):
    """Refines one region's 3D points against the images they came from (stereo: its disparity matched to
    a fraction of a pixel, :class:`waterseg.stereo.region_disparity.RegionDisparity`). A refiner may also
    have ``refine_many(items)``: :meth:`__call__` of every (region, origin, points) at once, which the
    navigator then uses."""

    def __call__(self, region: np.ndarray, origin: tuple[int, int], points: np.ndarray) -> np.ndarray | None:
        """``region`` (h, w) bool: the region's pixels in a crop whose top-left pixel is ``origin`` (x, y)
        in the labels' frame; ``points`` (N, 3): its points (camera frame). The refined points (the same
        rays), or None: keep them."""
        ...

    def points_of(self, region: np.ndarray, origin: tuple[int, int], depth: float) -> np.ndarray | None:
        """Points (N, 3) of a region that has too few of its own (SGBM's blind band at the image's left
        edge, a hull too plain to match pixel by pixel), matched as a whole about ``depth`` (m, camera
        frame: its water contact's), or None."""
        ...


@dataclass(frozen=True)
class Evidence:
    """The 3D evidence of a frame, camera frame (the frame of K): ``points`` (H, W, 3) one point a pixel
    (NaN: none; stereo), or ``uv`` (N, 2) pixels of ``xyz`` (N, 3) points (LiDAR). ``kind`` names it.
    ``refine``: refines a region's points (dense points only); ``row0``: the labels' row these points'
    first row is (a band of the frame, :meth:`band`); ``focal_baseline``: f x B (px m) of the stereo pair
    the points were triangulated from (their range's uncertainty; None: not from disparity)."""

    kind: str
    points: np.ndarray | None = None
    uv: np.ndarray | None = None
    xyz: np.ndarray | None = None
    refine: RegionRefiner | None = None
    row0: int = 0
    focal_baseline: float | None = None

    def in_regions(self, components: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(region id (N,), point (N, 3)) of the ``uv`` / ``xyz`` points (finite) whose pixel lies in a region
        of ``components`` (H, W) int (0: none), in their order."""
        if self.uv is None or self.xyz is None:
            return np.zeros(0, np.int32), np.zeros((0, 3))
        h, w = components.shape
        u = np.rint(self.uv[:, 0]).astype(np.intp)
        v = np.rint(self.uv[:, 1]).astype(np.intp)
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h) & finite_rows(self.xyz)
        ids = components[v[ok], u[ok]]
        return ids[ids > 0], self.xyz[ok][ids > 0]

    def band(self, r0: int, r1: int) -> Evidence:
        """The evidence of rows ``r0:r1`` only, its pixels counted from row ``r0``."""
        if self.points is not None:
            return dataclasses.replace(self, points=self.points[r0:r1], row0=self.row0 + r0)
        if self.uv is not None:
            return dataclasses.replace(self, uv=self.uv - np.array([0.0, r0]), row0=self.row0 + r0)
        return self


#: pixels apart that a range jump is looked for over (SGBM spreads a depth edge over a few pixels)
EDGE_SPAN = 3


def depth_ranges(mask: np.ndarray, points: np.ndarray, plane: Plane) -> np.ndarray:
    """(H, W) float32: the horizontal range of each pixel of ``mask`` that has a point (0 elsewhere), what
    :func:`split_by_depth` and :func:`rejoin_fragments` both read."""
    sel = mask & np.isfinite(points[..., 2])
    out = np.zeros(mask.shape, np.float32)
    T = water_frame_transform(plane)
    xy = points[sel].astype(np.float64) @ T[:2, :3].T + T[:2, 3]
    out[sel] = np.hypot(xy[:, 0], xy[:, 1])
    return out


def split_by_depth(
    mask: np.ndarray,
    points: np.ndarray | None,
    plane: Plane,
    edge: float,
    ranges: np.ndarray | None = None,
    sparse: bool = False,
) -> np.ndarray:
    """``mask`` (H, W) bool less the pixels on the far side of a range jump of more than ``edge`` (a share
    of the nearer range) to a pixel ``EDGE_SPAN`` away: what separates a boat from the quay behind it. The
    ranges are median-filtered (5 x 5) first, so that stereo noise does not cut a hull. Only the rows the
    mask spans are looked at. ``ranges``: :func:`depth_ranges` of these, where made already. ``sparse``:
    the ranges are sparse points' cells (:func:`waterseg.navigation.sparse_ranges.sparse_ranges`: one
    range a cell, no noise between neighbours), compared as they are between neighbouring pixels."""
    rows = np.flatnonzero(mask.any(axis=1))
    if not rows.size:
        return mask
    r0, r1 = max(0, int(rows[0]) - 2), min(mask.shape[0], int(rows[-1]) + 3)
    if ranges is None:
        assert points is not None
        ranges = depth_ranges(mask, points, plane)
    band = np.ascontiguousarray(ranges[r0:r1])
    rng = band if sparse else np.asarray(cv2.medianBlur(band, 5))
    cut = np.zeros(rng.shape, bool)
    d = 1 if sparse else EDGE_SPAN
    # a jump between two measured pixels (0: none) beyond edge x the nearer range: the far one is cut
    for axis in (1, 0):
        a = rng[:, :-d] if axis else rng[:-d, :]
        b = rng[:, d:] if axis else rng[d:, :]
        far_a = (a - b > edge * b) & (b > 0)
        far_b = (b - a > edge * a) & (a > 0)
        if axis:
            cut[:, :-d] |= far_a
            cut[:, d:] |= far_b
        else:
            cut[:-d, :] |= far_a
            cut[d:, :] |= far_b
    out = mask.copy()
    out[r0:r1] &= ~cut
    return out


def rejoin_fragments(
    mask: np.ndarray,
    split: np.ndarray,
    points: np.ndarray,
    plane: Plane,
    focal_baseline: float,
    edge_px: float,
    ranges: np.ndarray | None = None,
) -> np.ndarray:
    """``split`` (:func:`split_by_depth` of ``mask``) with the cut pixels put back between neighbouring
    fragments of one region whose disparities (fB over each one's median range) differ by ``edge_px`` or
    less: pixel by pixel a far hull's disparity noise (0.3 px) makes range jumps of a fifth at 36 m and cuts
    it into fragments at one range, where a boat and the quay behind it stay apart (at 20 m before 30 m
    they differ by 0.9 px on a 0.12 m baseline). ``ranges``: :func:`depth_ranges` of ``mask``, where made
    already."""
    cut = mask & ~split
    if not cut.any():
        return split
    n, lab = cv2.connectedComponents(split.astype(np.uint8), connectivity=4)
    if n < 3:
        return split
    lab = np.asarray(lab, np.int32)
    if ranges is None:
        ranges = depth_ranges(mask, points, plane)
    sel = (lab > 0) & (ranges > 0)
    ids = lab[sel]
    rng = ranges[sel]
    order = stable_order(ids, n)
    ids, rng = ids[order], rng[order]
    bounds = np.searchsorted(ids, np.arange(n + 1))
    disp = np.full(n, np.nan)
    for k in range(1, n):
        if bounds[k + 1] > bounds[k]:
            disp[k] = focal_baseline / max(_quantile(rng[bounds[k] : bounds[k + 1]], 0.5), 1e-6)
    # neighbours: fragments within EDGE_SPAN pixels of one another (the cut between them), of one region:
    # the largest and the smallest label about each pixel (labels as uint16 where they fit: faster filters)
    kernel = np.ones((2 * EDGE_SPAN + 1, 2 * EDGE_SPAN + 1), np.uint8)
    lo, hi = _label_range(lab, kernel, n)
    _, region = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    # the region of the mask each fragment is a piece of (a fragment without ranges has no disparity and
    # joins nothing: its pixels with ranges are enough)
    parent = np.zeros(n, np.int32)
    parent[ids] = np.asarray(region, np.int32)[sel][order]
    pair = (lo < n) & (hi > lo)
    root = np.arange(n)

    def find(i: int) -> int:
        while root[i] != i:
            root[i] = root[root[i]]
            i = int(root[i])
        return i

    for key in np.unique(lo[pair].astype(np.int64) * n + hi[pair].astype(np.int64)).tolist():
        a, b = divmod(key, n)
        if abs(disp[a] - disp[b]) <= edge_px and parent[a] == parent[b]:
            root[find(a)] = find(b)
    # a cut pixel goes back where only one group of fragments lies about it: looked at only about the cuts
    vs, us = np.flatnonzero(cut.any(axis=1)), np.flatnonzero(cut.any(axis=0))
    h, w = lab.shape
    y0, y1 = max(0, int(vs[0]) - EDGE_SPAN), min(h, int(vs[-1]) + EDGE_SPAN + 1)
    x0, x1 = max(0, int(us[0]) - EDGE_SPAN), min(w, int(us[-1]) + EDGE_SPAN + 1)
    g = np.array([find(i) for i in range(n)], np.int32)[lab[y0:y1, x0:x1]]  # 0 (no fragment) stays 0
    glo, ghi = _label_range(g, kernel, n)
    out = split.copy()
    out[y0:y1, x0:x1] |= cut[y0:y1, x0:x1] & (glo < n) & (ghi == glo)
    return out


def _label_range(lab: np.ndarray, kernel: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(smallest, largest) label > 0 of ``lab`` (int, labels below ``n``) within ``kernel`` about each
    pixel; the smallest is ``n`` where none lies there (the largest is then 0). uint16 where the labels
    fit (faster filters), else float32 (exact below 2**24)."""
    dtype = np.uint16 if n < np.iinfo(np.uint16).max else np.float32
    lab = lab.astype(dtype)
    hi = cv2.dilate(lab, kernel)
    lo = cv2.erode(np.where(lab > 0, lab, dtype(n)), kernel)
    return lo, hi


def stable_order(ids: np.ndarray, n: int) -> np.ndarray:
    """np.argsort(ids, kind="stable") of labels below ``n``: as uint16 where they fit (numpy's radix sort,
    a tenth of the time; the same order)."""
    return np.argsort(ids.astype(np.uint16) if n <= np.iinfo(np.uint16).max + 1 else ids, kind="stable")


def measure_obstacles(
    obstacles: list[Obstacle],
    components: np.ndarray,
    *,
    plane: Plane | None,
    K: np.ndarray | None,
    config: NavigationConfig,
    evidence: Evidence | None = None,
    water_prob: np.ndarray | None = None,
    sky: np.ndarray | None = None,
    pixel_map: tuple[np.ndarray, np.ndarray] | None = None,
    above: np.ndarray | None = None,
    bottom: bool = True,
) -> list[Obstacle]:
    """``obstacles`` (ids = their labels in ``components``, (H, W) int32) with range, position, size,
    evidence, confidence, danger and static filled in. Without a plane and K they keep no range. ``above``:
    the obstacle pixels left out above the horizon; ``bottom``: whether the last row is the image's."""
    if not obstacles:
        return []
    h, w = components.shape
    n = int(components.max()) + 1
    nz = np.flatnonzero(components)  # the regions' pixels (flat), what the statistics below read
    pts_of = _points_by_region(components, n, evidence, config.min_points, nz) if plane is not None else {}
    conf = None
    if water_prob is not None:
        lab = components.reshape(-1)[nz]
        sums = np.bincount(lab, weights=1.0 - water_prob.reshape(-1)[nz], minlength=n)
        conf = sums / np.maximum(np.bincount(lab, minlength=n), 1)
    sky_touch = None
    if sky is not None and sky.any():
        near_sky = cv2.dilate(sky.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        sky_touch = np.bincount(components[near_sky], minlength=n) > 0
    tall = None
    if above is not None and above.any():  # regions that go on above the horizon (into the far shore)
        over = np.zeros(components.shape, bool)
        over[1:] = above[:-1]
        tall = np.bincount(components[over], minlength=n) > 0
    T = water_frame_transform(plane) if plane is not None else None
    refined = None
    if evidence is not None and evidence.refine is not None and plane is not None:
        refined = _refined(obstacles, pts_of, components, evidence, plane, K, T, pixel_map)
    out = []
    for o in obstacles:
        x0, _y0, x1, y1 = o.box
        pts = refined[o.id] if refined is not None else pts_of.get(o.id)
        m = _measured(o, pts, plane, K, T, evidence, pixel_map, config)
        side = x0 == 0 or x1 == w - 1
        static = (bottom and y1 == h - 1) or (side and sky_touch is not None and bool(sky_touch[o.id]))
        width = m["size_m"][0] if m.get("size_m") is not None else 0.0
        if width > config.static_width_m or (
            tall is not None and tall[o.id] and width > config.tall_static_width_m
        ):
            static = True
        rng = m.get("distance_m")
        out.append(
            dataclasses.replace(
                o,
                **m,
                confidence=None if conf is None else round(float(conf[o.id]), 4),
                danger=rng is not None and rng <= config.danger_range_m,
                static=static,
            )
        )
    return out


def _refined(
    obstacles: list[Obstacle],
    pts_of: dict[int, np.ndarray],
    components: np.ndarray,
    evidence: Evidence,
    plane: Plane,
    K: np.ndarray | None,
    T: np.ndarray | None,
    pixel_map: tuple[np.ndarray, np.ndarray] | None,
) -> dict[int, np.ndarray | None]:
    """Each obstacle's points (by id) refined by the evidence's refiner (the region's crop, one pixel wider
    each side; all of them in one pass where it has ``refine_many``); a region without points of its own
    gets them from the refiner, matched about its water contact's depth."""
    assert evidence.refine is not None
    h, w = components.shape
    out: dict[int, np.ndarray | None] = {}
    items: list[tuple[np.ndarray, tuple[int, int], np.ndarray]] = []
    ids: list[int] = []
    for o in obstacles:
        x0, y0, x1, y1 = o.box
        x0, y0, x1, y1 = max(0, x0 - 1), max(0, y0 - 1), min(w - 1, x1 + 1), min(h - 1, y1 + 1)
        region = components[y0 : y1 + 1, x0 : x1 + 1] == o.id
        origin = (x0, y0 + evidence.row0)
        pts = pts_of.get(o.id)
        if pts is not None:
            items.append((region, origin, pts))
            ids.append(o.id)
            continue
        out[o.id] = None
        if o.contact is None or K is None or T is None:
            continue
        contact = _on_contact(o, plane, K, T, pixel_map)
        if contact is not None:
            out[o.id] = evidence.refine.points_of(region, origin, float(contact["position"][2]))
    many = getattr(evidence.refine, "refine_many", None)
    done = many(items) if many is not None else [evidence.refine(*item) for item in items]
    for k, item, refined in zip(ids, items, done, strict=True):
        out[k] = item[2] if refined is None else refined
    return out


def _points_by_region(
    components: np.ndarray,
    n: int,
    evidence: Evidence | None,
    min_points: int,
    nz: np.ndarray | None = None,
) -> dict[int, np.ndarray]:
    """Region id -> its evidence points (camera frame; at most MAX_POINTS, an even sample), for the regions
    with enough of them (stereo: covering MIN_COVERAGE of the region). ``nz``: the flat indices of the
    regions' pixels, where found already."""
    pts_of: dict[int, np.ndarray] = {}
    if evidence is None:
        return pts_of
    area = None
    if evidence.points is not None:
        if nz is None:
            nz = np.flatnonzero(components)
        ids = components.reshape(-1)[nz]
        area = np.bincount(ids, minlength=n)
        pts = evidence.points.reshape(-1, 3)[nz]
        sel = finite_rows(pts)
        ids, pts = ids[sel], pts[sel]
    else:
        ids, pts = evidence.in_regions(components)
    counts = np.bincount(ids, minlength=n)
    for k in range(1, n):
        count = int(counts[k])
        if count < min_points or (area is not None and count < MIN_COVERAGE * area[k]):
            continue
        step = max(1, count // MAX_POINTS)
        pts_of[k] = pts[ids == k][::step]  # in the pixels' (points') order
    return pts_of


def _measured(
    o: Obstacle,
    pts: np.ndarray | None,
    plane: Plane | None,
    K: np.ndarray | None,
    T: np.ndarray | None,
    evidence: Evidence | None,
    pixel_map: tuple[np.ndarray, np.ndarray] | None = None,
    config: NavigationConfig | None = None,
) -> dict[str, Any]:
    """distance_m, range_sigma_m, position (camera frame), water_xy, size_m and evidence of one obstacle."""
    if plane is None or K is None or T is None:
        return {"evidence": None}
    cfg = config or NavigationConfig()
    contact = _on_contact(o, plane, K, T, pixel_map, cfg.contact_sigma_px)
    if pts is not None and evidence is not None:
        wp = pts @ T[:3, :3].T + T[:3, 3]
        above = wp[:, 2] > -BELOW_WATER_M  # a point under the water is a reflection's, not the hull's
        n_above = np.count_nonzero(above)
        if n_above < min(MIN_ABOVE, len(wp)):
            return contact or {"distance_m": None, "position": None, "evidence": None}
        mirrored = n_above <= (1.0 - MIRRORED_SHARE) * len(wp)
        wp, pts = wp[above], pts[above]
        r = _quantile(np.hypot(wp[:, 0], wp[:, 1]), 0.5)
        dense = evidence.points is not None
        if dense and not mirrored and o.contact is not None and contact is not None:
            rc = float(contact["distance_m"])
            if r > MAX_BEHIND * rc or r * MAX_NEARER < rc:
                return contact
        x, y = _quantiles(wp[:, :2], 0.5)
        bearing = np.arctan2(y, x)
        lateral = np.sort(-wp[:, 0] * np.sin(bearing) + wp[:, 1] * np.cos(bearing))
        lo, hi = _quantile(lateral, 0.05, True), _quantile(lateral, 0.95, True)
        height = max(0.0, _quantile(wp[:, 2], 0.95))
        cam = _quantiles(pts, 0.5)
        if evidence.focal_baseline is not None:  # depth z = fB / d: dz = z^2 dd / fB, the range alike
            sigma = r * max(cam[2], 1e-6) * cfg.disparity_sigma_px / evidence.focal_baseline
        elif evidence.kind == EVIDENCE_POINTS_LIDAR:
            sigma = cfg.lidar_sigma_m
        else:
            sigma = None
        return {
            "distance_m": r,
            "range_sigma_m": sigma,
            "position": (float(cam[0]), float(cam[1]), float(cam[2])),
            "water_xy": (x, y),
            "size_m": (float(hi - lo), height),
            "evidence": evidence.kind,
        }
    return contact or {"distance_m": None, "position": None, "evidence": None}


def _quantiles(a: np.ndarray, q: float) -> list[float]:
    """:func:`_quantile` of each column of ``a`` (N, C), in one partial sort."""
    k = int(round(q * (a.shape[0] - 1)))
    return [float(v) for v in np.partition(a, k, axis=0)[k]]


def _quantile(a: np.ndarray, q: float, is_sorted: bool = False) -> float:
    """The nearest-rank ``q`` quantile of ``a`` (one partial sort: several times np.percentile's speed)."""
    k = int(round(q * (a.size - 1)))
    return float(a[k] if is_sorted else np.partition(a, k)[k])


def _on_contact(
    o: Obstacle,
    plane: Plane,
    K: np.ndarray,
    T: np.ndarray,
    pixel_map: tuple[np.ndarray, np.ndarray] | None,
    sigma_px: float = 1.5,
) -> dict[str, Any] | None:
    """The measurement from the region's water contact (its box's bottom centre without one) on the plane;
    its range's uncertainty is what ``sigma_px`` rows nearer would change it by (the row's range grows
    as 1 / the rows below the horizon: the far side is the steeper, the near side's change is the
    first-order one)."""
    from waterseg.fusion.outputs import obstacle_position

    x0, y0, x1, y1 = o.box
    u, v = o.contact if o.contact is not None else ((x0 + x1) / 2, float(y1))
    if pixel_map is not None:  # the contact's place in the frame of K
        ui, vi = int(round(u)), int(round(v))
        u, v = float(pixel_map[0][vi, ui]), float(pixel_map[1][vi, ui])
    pos, r = obstacle_position(u, v, plane, K)
    if pos is None or r is None:
        return None
    _, near = obstacle_position(u, v + sigma_px, plane, K)
    sigma = (r - near) * r / max(near, 1e-6) if near is not None else None  # d(1/r) -> dr: r^2 d(1/r)
    wp = T[:3, :3] @ np.asarray(pos) + T[:3, 3]
    f = float(K[0, 0])
    depth = max(float(pos[2]), 1e-6)
    return {
        "distance_m": r,
        "range_sigma_m": None if sigma is None else float(abs(sigma)),
        "position": pos,
        "water_xy": (float(wp[0]), float(wp[1])),
        "size_m": ((x1 - x0 + 1) * depth / f, (y1 - y0 + 1) * depth / float(K[1, 1])),
        "evidence": EVIDENCE_CONTACT,
    }
