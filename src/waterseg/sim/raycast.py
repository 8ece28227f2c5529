"""Vectorised ray casting against the scene's primitives, the water plane and the hills.

Rays come in 2D grids (camera pixels, or LiDAR beams x azimuths) with one common origin. Each
primitive is tested only against the rays of the grid block its bounding box can reach (screen-space
culling), which keeps a 640x480 frame to a few milliseconds per object.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from waterseg.sim._linalg import dot3
from waterseg.sim.scene import BOX, CYLINDER, SPHERE, Primitives, Scene

__all__ = ["Hits", "cast_grid", "intersect"]

HILLS_ID = -2  # primitive index used for hill hits
WATER_ID = -3


@dataclass
class Hits:
    """Per-ray results: t (ray parameter; inf: no hit), prim (index, HILLS_ID, WATER_ID or -1), normal (world)."""

    t: np.ndarray
    prim: np.ndarray
    normal: np.ndarray


def _box(
    o: np.ndarray, d: np.ndarray, center: np.ndarray, half: np.ndarray, yaw: float, t_lo: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    c, s = math.cos(yaw), math.sin(yaw)
    ox, oy, oz = (float(v) for v in (o - center))
    hx, hy, hz = (float(v) for v in half)
    lox, loy = c * ox + s * oy, -s * ox + c * oy
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    ldx, ldy = c * dx + s * dy, -s * dx + c * dy
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = [1.0 / ldx, 1.0 / ldy, 1.0 / dz]
        t1 = [(-hx - lox) * inv[0], (-hy - loy) * inv[1], (-hz - oz) * inv[2]]
        t2 = [(hx - lox) * inv[0], (hy - loy) * inv[1], (hz - oz) * inv[2]]
    tn = [np.fmin(a, b) for a, b in zip(t1, t2, strict=True)]
    tf = [np.fmax(a, b) for a, b in zip(t1, t2, strict=True)]
    t_near = np.fmax(np.fmax(tn[0], tn[1]), tn[2])
    t_far = np.fmin(np.fmin(tf[0], tf[1]), tf[2])
    hit = (t_far >= t_near) & (t_near > t_lo)
    t = np.where(hit, t_near, np.inf)
    axis = np.where(tn[0] >= tn[1], np.where(tn[0] >= tn[2], 0, 2), np.where(tn[1] >= tn[2], 1, 2))
    ld = [ldx, ldy, dz]
    n_local = np.zeros((*t.shape, 3), dtype=d.dtype)
    for a in range(3):
        n_local[..., a] = np.where(axis == a, -np.sign(ld[a]), 0.0)
    normal = np.empty_like(n_local)
    normal[..., 0] = c * n_local[..., 0] - s * n_local[..., 1]
    normal[..., 1] = s * n_local[..., 0] + c * n_local[..., 1]
    normal[..., 2] = n_local[..., 2]
    return t, normal


def _cylinder(
    o: np.ndarray, d: np.ndarray, center: np.ndarray, radius: float, half_h: float, t_lo: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    ox, oy, oz = (float(v) for v in (o - center))
    radius, half_h = float(radius), float(half_h)
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    a = dx * dx + dy * dy
    b = 2 * (ox * dx + oy * dy)
    cc = ox * ox + oy * oy - radius * radius
    disc = b * b - 4 * a * cc
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0))
        t_side = (-b - sq) / (2 * a)
        z_side = oz + t_side * dz
        side_ok = (disc >= 0) & (a > 0) & (t_side > t_lo) & (np.abs(z_side) <= half_h)
        t_side = np.where(side_ok, t_side, np.inf)
        t_top = (half_h - oz) / dz
        t_bot = (-half_h - oz) / dz
        t_cap = np.where(oz > half_h, t_top, t_bot)
    xc, yc = ox + t_cap * dx, oy + t_cap * dy
    cap_ok = (xc * xc + yc * yc <= radius * radius) & (t_cap > t_lo) & np.isfinite(t_cap)
    t_cap = np.where(cap_ok, t_cap, np.inf)
    use_cap = t_cap < t_side
    t = np.where(use_cap, t_cap, t_side)
    normal = np.zeros((*t.shape, 3), dtype=d.dtype)
    with np.errstate(invalid="ignore"):
        normal[..., 0] = np.where(use_cap, 0.0, (ox + t * dx) / radius)
        normal[..., 1] = np.where(use_cap, 0.0, (oy + t * dy) / radius)
    normal[..., 2] = np.where(use_cap, np.where(oz > half_h, 1.0, -1.0), 0.0)
    return t, normal


def _sphere(
    o: np.ndarray, d: np.ndarray, center: np.ndarray, radius: float, t_lo: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    oc = (o - center).astype(d.dtype)
    a = np.einsum("...i,...i->...", d, d)
    b = 2 * dot3(d, oc)
    cc = float(oc @ oc) - float(radius) ** 2
    disc = b * b - 4 * a * cc
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    ok = (disc >= 0) & (t > t_lo)
    t = np.where(ok, t, np.inf)
    with np.errstate(invalid="ignore"):
        normal = (oc + np.where(ok, t, 0.0)[..., None] * d) / float(radius)
    return t, normal


def intersect(
    prims: Primitives, i: int, o: np.ndarray, d: np.ndarray, t_lo: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """t (...) and world normals (..., 3) of rays o + t d against primitive ``i`` (inf: miss)."""
    shape = prims.shape[i]
    if shape == BOX:
        return _box(o, d, prims.center[i], prims.size[i], float(prims.yaw[i]), t_lo)
    if shape == CYLINDER:
        return _cylinder(o, d, prims.center[i], float(prims.size[i, 0]), float(prims.size[i, 2]), t_lo)
    if shape == SPHERE:
        return _sphere(o, d, prims.center[i], float(prims.size[i, 0]), t_lo)
    raise ValueError(f"unknown primitive shape {shape}")


Blocks = Callable[[np.ndarray], list[tuple[slice, slice]]]


def cast_grid(
    scene_prims: Primitives,
    scene: Scene,
    origin: np.ndarray,
    dirs: np.ndarray,
    blocks: Blocks,
    t_lo: np.ndarray | None = None,
    water: bool = True,
) -> Hits:
    """Cast a grid of rays (R, C, 3) from ``origin`` (3,).

    ``blocks(corners)`` maps a primitive's bounding-box corners (8, 3) to the grid blocks it can reach.
    ``t_lo`` (R, C): hits must lie beyond it (reflection rays start at the water). ``water``: the plane
    z = 0 is a surface (rays from above only).
    """
    R, C = dirs.shape[:2]
    dt = dirs.dtype
    t_best = np.full((R, C), np.inf, dtype=dt)
    prim = np.full((R, C), -1, dtype=np.int32)
    normal = np.zeros((R, C, 3), dtype=dt)
    lo = np.zeros((R, C), dtype=dt) if t_lo is None else t_lo
    corners = scene_prims.bounds() if len(scene_prims) else np.zeros((0, 8, 3))
    for i in range(len(scene_prims)):
        for rs, cs in blocks(corners[i]):
            d = dirs[rs, cs]
            t, n = intersect(scene_prims, i, origin, d, lo[rs, cs])
            tb = t_best[rs, cs]
            better = t < tb
            if not better.any():
                continue
            tb[better] = t[better]
            prim[rs, cs][better] = i
            normal[rs, cs][better] = n[better]
    if scene.hills is not None:
        _hills(scene, origin, dirs, lo, t_best, prim, normal)
    if water and origin[2] > 0:
        dz = dirs[..., 2]
        with np.errstate(divide="ignore"):
            tw = np.where(dz < 0, -float(origin[2]) / dz, np.inf).astype(dt)
        w = (tw < t_best) & (tw > lo)
        t_best[w] = tw[w]
        prim[w] = WATER_ID
        normal[w] = (0.0, 0.0, 1.0)
    return Hits(t_best, prim, normal)


def _hills(
    scene: Scene,
    origin: np.ndarray,
    dirs: np.ndarray,
    lo: np.ndarray,
    t_best: np.ndarray,
    prim: np.ndarray,
    normal: np.ndarray,
) -> None:
    hills = scene.hills
    assert hills is not None
    hi = 1.2 * (hills.max_height + abs(float(origin[2]))) / hills.distance
    # rows that can reach the hills (a cheap test on the z components first)
    coarse = dirs[:, ::4]
    ez = coarse[..., 2] / np.sqrt(np.einsum("...i,...i->...", coarse, coarse))
    rows = np.flatnonzero(((ez > -0.02) & (ez < hi * 1.05 + 0.01)).any(axis=1))
    if rows.size == 0:
        return
    r0, r1 = max(int(rows.min()) - 3, 0), min(int(rows.max()) + 4, dirs.shape[0])
    sub = dirs[r0:r1]
    dz = sub[..., 2]
    dxy = np.hypot(sub[..., 0], sub[..., 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        elev = dz / dxy
    cand_sub = (elev > -0.01) & (elev < hi) & (dxy > 0)
    if not cand_sub.any():
        return
    cand = np.zeros(dirs.shape[:2], bool)
    cand[r0:r1] = cand_sub
    d = dirs[cand]
    ox, oy, oz = float(origin[0]), float(origin[1]), float(origin[2])
    d = d.astype(np.float64)
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (ox * d[:, 0] + oy * d[:, 1])
    c = ox * ox + oy * oy - hills.distance**2
    t = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)
    x, y, z = ox + t * d[:, 0], oy + t * d[:, 1], oz + t * d[:, 2]
    az = np.arctan2(y, x)
    h = hills.height(az)
    ok = (z >= 0) & (z < h) & (t > lo[cand]) & (t < t_best[cand])
    idx = np.flatnonzero(cand)[ok]
    t_best.flat[idx] = t[ok]
    prim.flat[idx] = HILLS_ID
    n = np.column_stack([-x[ok], -y[ok], np.full(ok.sum(), 0.3 * hills.distance)])
    normal.reshape(-1, 3)[idx] = n / np.linalg.norm(n, axis=1, keepdims=True)
