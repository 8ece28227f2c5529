"""What a USV consumes from the fused masks: connected obstacles, the water edge, a bird's-eye view."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from waterseg.types import Plane

__all__ = [
    "Obstacle",
    "connected_obstacles",
    "ground_point",
    "ground_range",
    "obstacle_components",
    "obstacle_position",
    "water_edge",
]


@dataclass(frozen=True)
class Obstacle:
    """A connected obstacle region below the horizon. box = (x0, y0, x1, y1) inclusive pixels."""

    id: int
    box: tuple[int, int, int, int]
    area: int
    centroid: tuple[float, float]
    #: the horizontal range (m) from the camera's foot point on the water, from the best evidence (below)
    distance_m: float | None = None
    contact: tuple[float, float] | None = None  # (u, v) lowest pixel of the region that sits on water
    #: the obstacle's position (x, y, z) m in the (rectified left) camera frame: the median of its own 3D
    #: points where it has them (``evidence``), else the water point under its contact (or box bottom)
    position: tuple[float, float, float] | None = None
    #: (x forward, y left) m in the water frame (origin under the camera), from the same evidence
    water_xy: tuple[float, float] | None = None
    #: (width across the line of sight, height above the water) m, where known
    size_m: tuple[float, float] | None = None
    #: what measured distance_m and position: "disparity" (stereo points), "lidar" (LiDAR points),
    #: "contact" (the water contact on the water plane), None (not measured)
    evidence: str | None = None
    #: the mean obstacle-or-sky probability (1 - water probability) over the region
    confidence: float | None = None
    danger: bool = False  # distance_m within the danger range (MODS: 15 m)
    #: a shore, quay or pier (bounds the free space, not tracked) rather than an obstacle on the water
    static: bool = False
    #: one standard deviation (m) of distance_m, from its evidence: a disparity's error grows with the
    #: square of the range, a water contact's with the range over the height above the water
    range_sigma_m: float | None = None

    def as_dict(self) -> dict[str, object]:
        return {
            "id": self.id,
            "box": list(self.box),
            "area": self.area,
            "centroid": [round(self.centroid[0], 2), round(self.centroid[1], 2)],
            "distance_m": None if self.distance_m is None else round(self.distance_m, 3),
            "range_sigma_m": None if self.range_sigma_m is None else round(self.range_sigma_m, 3),
            "contact": None
            if self.contact is None
            else [round(self.contact[0], 2), round(self.contact[1], 2)],
            "position": None if self.position is None else [round(float(c), 3) for c in self.position],
            "water_xy": None if self.water_xy is None else [round(float(c), 3) for c in self.water_xy],
            "size_m": None if self.size_m is None else [round(float(c), 3) for c in self.size_m],
            "evidence": self.evidence,
            "confidence": self.confidence,
            "danger": self.danger,
            "static": self.static,
        }


def ground_point(u: np.ndarray, v: np.ndarray, plane: Plane, K: np.ndarray) -> np.ndarray:
    """(..., 3) camera-frame points where the rays of pixels (u, v) meet the water plane; NaN for pixels
    at or above the horizon."""
    uv1 = np.stack([np.asarray(u, float), np.asarray(v, float), np.ones(np.shape(u))], axis=-1)
    rays = uv1 @ np.linalg.inv(K).T
    denom = rays @ np.asarray(plane.normal)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(denom < -1e-9, -plane.d / denom, np.nan)
    return np.asarray(rays * t[..., None])


def ground_range(u: np.ndarray, v: np.ndarray, plane: Plane, K: np.ndarray) -> np.ndarray:
    """Horizontal distance (m) from the camera's foot point to where the rays of pixels (u, v) meet the
    water plane; NaN for pixels at or above the horizon."""
    pts = ground_point(u, v, plane, K)
    foot = -plane.d * np.asarray(plane.normal)
    diff = pts - foot
    return np.asarray(np.linalg.norm(diff, axis=-1))


def obstacle_position(
    u: float, v: float, plane: Plane, K: np.ndarray
) -> tuple[tuple[float, float, float] | None, float | None]:
    """(water point, its ground range) of pixel (u, v), both None at or above the horizon."""
    Km = np.asarray(K, np.float64)
    if Km[1, 0] == 0 and Km[2, 0] == 0 and Km[2, 1] == 0 and Km[2, 2] == 1:  # a pinhole's K: no inverse
        y = (float(v) - Km[1, 2]) / Km[1, 1]
        ray = np.array([(float(u) - Km[0, 2] - Km[0, 1] * y) / Km[0, 0], y, 1.0])
    else:
        ray = np.linalg.solve(Km, np.array([float(u), float(v), 1.0]))
    n = np.asarray(plane.normal, np.float64)
    denom = float(ray @ n)
    if not denom < -1e-9:
        return None, None
    p = ray * (-plane.d / denom)
    if not np.all(np.isfinite(p)):
        return None, None
    r = float(np.linalg.norm(p + plane.d * n))
    return (float(p[0]), float(p[1]), float(p[2])), r


def connected_obstacles(
    obstacle: np.ndarray,
    min_area: int = 30,
    plane: Plane | None = None,
    K: np.ndarray | None = None,
    water: np.ndarray | None = None,
) -> list[Obstacle]:
    """8-connected regions of ``obstacle`` (H, W) bool with at least ``min_area`` pixels, largest first.
    With ``water`` (H, W) bool, each region's contact point is its lowest pixel with water right below it
    (the median column of that row), None where it touches no water."""
    return obstacle_components(obstacle, min_area, plane, K, water)[0]


def obstacle_components(
    obstacle: np.ndarray,
    min_area: int = 30,
    plane: Plane | None = None,
    K: np.ndarray | None = None,
    water: np.ndarray | None = None,
    connectivity: int = 8,
) -> tuple[list[Obstacle], np.ndarray]:
    """:func:`connected_obstacles` and its regions: (H, W) int32, each pixel the id of its obstacle (0:
    none)."""
    n, _lab, stats, cents = cv2.connectedComponentsWithStats(
        obstacle.astype(np.uint8), connectivity=connectivity
    )
    contact: dict[int, tuple[float, float]] = {}
    if water is not None and n > 1:
        on_water = np.zeros(obstacle.shape, bool)
        on_water[:-1] = water[1:]
        vs, us = np.nonzero(on_water & (_lab > 0))
        ks = _lab[vs, us]
        if ks.size:
            order = np.lexsort((us, -vs, ks))  # per region: lowest row first, then left to right
            ks, vs, us = ks[order], vs[order], us[order]
            starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
            # each region's lowest row is the run of (region, row) its first pixel starts: the median
            # column of that run (the mean of its two middle ones where it is even, as np.median)
            runs = np.flatnonzero(np.r_[True, (ks[1:] != ks[:-1]) | (vs[1:] != vs[:-1])])
            ends = np.r_[runs, ks.size][np.searchsorted(runs, starts, side="right")]
            length = ends - starts
            median = (us[starts + (length - 1) // 2] + us[starts + length // 2]) / 2.0
            for k, c, row in zip(ks[starts].tolist(), median.tolist(), vs[starts].tolist(), strict=True):
                contact[k] = (c, float(row))
    out = []
    keep = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= min_area]
    keep.sort(key=lambda k: -int(stats[k, cv2.CC_STAT_AREA]))
    lut = np.zeros(max(n, 1), np.int32)
    lut[np.asarray(keep, np.intp)] = np.arange(1, len(keep) + 1, dtype=np.int32)
    for i, k in enumerate(keep):
        x, y, w, h, a = (int(s) for s in stats[k])
        dist = pos = None
        if plane is not None and K is not None:
            pos, dist = obstacle_position(x + w / 2, y + h - 1.0, plane, K)
        out.append(
            Obstacle(
                i + 1,
                (x, y, x + w - 1, y + h - 1),
                a,
                (float(cents[k][0]), float(cents[k][1])),
                dist,
                contact=contact.get(k),
                position=pos,
            )
        )
    return out, np.take(lut, np.asarray(_lab, np.int32))


def water_edge(water: np.ndarray) -> np.ndarray:
    """(W,) int: per column, the top row of the water region connected to the bottom row (-1: none)."""
    w = water.shape[1]
    n, comp = cv2.connectedComponents(water.astype(np.uint8), connectivity=4)
    lab = np.asarray(comp, np.int32)
    bottom = np.unique(lab[-1])
    bottom = bottom[bottom > 0]
    if bottom.size == 0:
        return np.full(w, -1, np.int32)
    lut = np.zeros(n, bool)
    lut[bottom] = True
    region = lut[lab]
    has = region.any(axis=0)
    top = np.argmax(region, axis=0).astype(np.int32)
    top[~has] = -1
    return top
