"""A spinning multi-beam LiDAR: beams x azimuth steps, cast against the scene.

Water returns almost nothing: a water hit comes back with a small probability that grows near the
shore (the near-shore reflections of the CM paper) and at steep incidence; such returns are
labelled WATER. Points are in the LiDAR frame (x forward, y left, z up), with intensity in [0, 1].
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from waterseg.classes import Label
from waterseg.sim._linalg import rotate
from waterseg.sim.config import ConditionConfig, LidarConfig
from waterseg.sim.raycast import HILLS_ID, WATER_ID, cast_grid
from waterseg.sim.scene import MATERIAL_NAMES, MATERIALS, Primitives, Scene

__all__ = ["LidarScan", "lidar_directions", "scan_lidar"]

_REFLECTIVITY = np.array([MATERIALS[n].reflectivity for n in MATERIAL_NAMES])


@dataclass
class LidarScan:
    points: np.ndarray  # (N, 4) float32 x, y, z, intensity (LiDAR frame)
    labels: np.ndarray  # (N,) uint8 Label
    instances: np.ndarray  # (N,) int32 (0: water)


def lidar_directions(cfg: LidarConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit directions (B, A, 3) in the LiDAR frame, beam elevations (B,) and azimuths (A,) in radians."""
    el = np.radians(np.linspace(cfg.vfov_deg[0], cfg.vfov_deg[1], cfg.beams))
    n_az = round(360.0 / cfg.azimuth_step_deg)
    az = -np.pi + np.arange(n_az) * (2 * np.pi / n_az)
    ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
    d = np.stack(
        [ce * np.cos(az)[None, :], ce * np.sin(az)[None, :], np.broadcast_to(se, (el.size, az.size))], -1
    )
    return d, el, az


def _blocks(
    R_lw: np.ndarray, origin: np.ndarray, el: np.ndarray, az: np.ndarray
) -> Callable[[np.ndarray], list[tuple[slice, slice]]]:
    B, A = el.size, az.size
    el_step = (el[-1] - el[0]) / max(B - 1, 1) if B > 1 else 1.0
    az_step = 2 * np.pi / A

    def blocks(corners: np.ndarray) -> list[tuple[slice, slice]]:
        p = (corners - origin) @ R_lw.T
        centre = p.mean(axis=0)
        radius = np.linalg.norm(p - centre, axis=1).max()
        dist = np.linalg.norm(centre)
        if dist <= radius * 1.05:
            return [(slice(0, B), slice(0, A))]
        pe = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
        b0 = max(math.floor((pe.min() - el[0]) / el_step) - 1, 0) if B > 1 else 0
        b1 = min(math.ceil((pe.max() - el[0]) / el_step) + 2, B) if B > 1 else 1
        if b0 >= b1:
            return []
        ac = math.atan2(centre[1], centre[0])
        rel = np.angle(np.exp(1j * (np.arctan2(p[:, 1], p[:, 0]) - ac)))
        if rel.max() - rel.min() > np.pi:
            return [(slice(b0, b1), slice(0, A))]
        j0 = math.floor((ac + rel.min() + np.pi) / az_step) - 1
        j1 = math.ceil((ac + rel.max() + np.pi) / az_step) + 2
        out = []
        for lo, hi in ((j0, j1), (j0 - A, j1 - A), (j0 + A, j1 + A)):
            lo_c, hi_c = max(lo, 0), min(hi, A)
            if lo_c < hi_c:
                out.append((slice(b0, b1), slice(lo_c, hi_c)))
        return out

    return blocks


def scan_lidar(
    scene: Scene,
    prims: Primitives,
    cfg: LidarConfig,
    cond: ConditionConfig,
    R_wl: np.ndarray,
    origin: np.ndarray,
    rng: np.random.Generator,
) -> LidarScan:
    """One full revolution, taken at one instant, from a LiDAR at ``origin`` with orientation R_wl."""
    d_l, el, az = lidar_directions(cfg)
    d_w = rotate(d_l, R_wl)
    hits = cast_grid(prims, scene, origin, d_w, _blocks(R_wl.T, origin, el, az))
    t = hits.t.ravel()
    prim = hits.prim.ravel()
    d = d_w.reshape(-1, 3)
    n = hits.normal.reshape(-1, 3)
    cos_inc = np.abs(np.einsum("ij,ij->i", d, n))
    keep = np.isfinite(t) & (t >= cfg.min_range) & (t <= cfg.max_range) & (prim != HILLS_ID)
    water = prim == WATER_ID
    u = rng.random(t.size)
    p_water = np.full(t.size, cfg.water_return_prob)
    if water.any():
        X = origin[:2] + t[water, None] * d[water, :2]
        shore = scene.distance_to_shore(X)
        p_water[water] += cfg.near_shore_return_prob * np.exp(-shore / cfg.near_shore_decay)
        p_water[water] += cfg.steep_return_prob * cos_inc[water] ** 8
    keep &= ~water | (u < np.clip(p_water, 0.0, 1.0))
    if cond.fog_visibility > 0:
        keep &= rng.random(t.size) < np.exp(-1.5 * t / cond.fog_visibility)
    if cond.rain > 0:
        keep &= rng.random(t.size) > 0.15 * cond.rain
    idx = np.flatnonzero(keep)
    rng_noise = rng.normal(0.0, cfg.range_noise, idx.size)
    r = t[idx] + rng_noise
    pts_l = d_l.reshape(-1, 3)[idx] * r[:, None]
    mat = np.where(prim[idx] >= 0, prims.material[np.maximum(prim[idx], 0)] if len(prims) else 0, -1)
    refl = np.where(mat >= 0, _REFLECTIVITY[np.maximum(mat, 0)], 0.05)
    inten = refl * (0.3 + 0.7 * cos_inc[idx]) + rng.normal(0.0, cfg.intensity_noise, idx.size)
    inten = np.clip(inten, 0.0, 1.0)
    labels = np.where(water[idx], int(Label.WATER), int(Label.OBSTACLE)).astype(np.uint8)
    inst = np.where(prim[idx] >= 0, prims.object_id[np.maximum(prim[idx], 0)] if len(prims) else 0, 0)
    points = np.column_stack([pts_l, inten]).astype(np.float32)
    return LidarScan(points, labels, inst.astype(np.int32))
