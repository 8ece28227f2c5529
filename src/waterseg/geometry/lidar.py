"""LiDAR <-> image: projection, 2D->3D gather and 3D->2D scatter (CM paper, equations 1 and 2).

Equation 1 (2D->3D): each LiDAR point takes the image value at floor(u), floor(v) of its projection.
Equation 2 (3D->2D): each pixel takes the value of the nearest point projected into it; pixels
without a point get a fill value, optionally densified by dilation from nearby points.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from waterseg._checks import as_image_size, check_array
from waterseg.geometry.camera import project
from waterseg.geometry.transforms import apply_transform, finite_rows
from waterseg.types import LidarCameraCalibration

__all__ = ["LidarProjection", "gather", "project_lidar", "scatter", "scatter_index"]


class LidarProjection(NamedTuple):
    """pixels: (N, 2) int64 floor(u), floor(v); valid: (N,) bool; depth: (N,) float64 metres."""

    pixels: np.ndarray
    valid: np.ndarray
    depth: np.ndarray


def project_lidar(
    points_lidar: np.ndarray, calib: LidarCameraCalibration, image_size: tuple[int, int] | None = None
) -> LidarProjection:
    """Project LiDAR points into the image.

    points_lidar: (N, 3+) float, LiDAR frame (extra columns such as intensity are ignored).
    image_size: (width, height); defaults to ``calib.image_size``.
    Returns pixels (N, 2) int64 = floor of the projected (u, v) (0 for invalid rows), valid (N,) =
    in front of the camera and inside the image, and depth (N,) = the point's depth along the
    optical axis (the homogeneous coordinate of P X).
    """
    pts = np.asarray(points_lidar)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points_lidar must have shape (N, 3+), got {pts.shape}")
    size = image_size if image_size is not None else calib.image_size
    if size is None:
        raise ValueError("image_size is needed: pass it or set LidarCameraCalibration.image_size")
    w, h = as_image_size(size)
    xyz = pts[:, :3].astype(np.float64)
    cam = apply_transform(calib.T_cam_lidar, xyz)
    if calib.distortion.size:
        depth = cam[:, 2]
        uv = project(cam, calib.K, calib.distortion)
    else:
        P = calib.P
        hom = cam @ P[:, :3].T + P[:, 3]
        depth = hom[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = hom[:, :2] / np.where(depth > 0, depth, np.nan)[:, None]
    finite = finite_rows(uv) & (depth > 0)
    uv_safe = np.where(finite[:, None], uv, -1.0)
    pix = np.floor(uv_safe).astype(np.int64)
    valid = finite & (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)
    pix[~valid] = 0
    return LidarProjection(pix, valid, depth)


def _check_pixels(pixels: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pixels = check_array(pixels, "pixels", (None, 2), np.int64)
    valid = check_array(valid, "valid", (pixels.shape[0],), bool)
    return pixels, valid


def gather(feature_map: np.ndarray, pixels: np.ndarray, valid: np.ndarray, fill: float = 0.0) -> np.ndarray:
    """2D -> 3D: the value of ``feature_map`` at each point's pixel (CM paper, equation 1).

    feature_map: (H, W) or (H, W, C). pixels: (N, 2) int (u, v). valid: (N,) bool.
    Returns (N,) or (N, C) with ``fill`` for invalid points (dtype of the map, or float if fill is NaN).
    """
    fmap = np.asarray(feature_map)
    if fmap.ndim not in (2, 3):
        raise ValueError(f"feature_map must be (H, W) or (H, W, C), got {fmap.shape}")
    pixels, valid = _check_pixels(pixels, valid)
    h, w = fmap.shape[:2]
    inside = (pixels[:, 0] >= 0) & (pixels[:, 0] < w) & (pixels[:, 1] >= 0) & (pixels[:, 1] < h)
    if np.any(valid & ~inside):
        raise ValueError("a valid pixel lies outside feature_map")
    dtype = np.result_type(fmap.dtype, np.float64) if np.isnan(fill) else fmap.dtype
    out = np.full((pixels.shape[0], *fmap.shape[2:]), fill, dtype=dtype)
    out[valid] = fmap[pixels[valid, 1], pixels[valid, 0]]
    return out


def scatter_index(
    pixels: np.ndarray,
    valid: np.ndarray,
    depth: np.ndarray,
    image_size: tuple[int, int],
    dilation: int = 0,
) -> np.ndarray:
    """The index of the point that wins each pixel, or -1.

    The nearest (smallest depth) valid point projected into a pixel wins; ties go to the lower
    index. With ``dilation`` = r > 0, empty pixels take the nearest-depth point among the points
    within a (2r+1) x (2r+1) window (pixels hit by a point keep it; equal depths: the first
    offset in row-major window order wins). Returns (H, W) int64.
    """
    pixels, valid = _check_pixels(pixels, valid)
    depth = check_array(depth, "depth", (pixels.shape[0],))
    w, h = as_image_size(image_size)
    if dilation < 0:
        raise ValueError(f"dilation must be >= 0, got {dilation}")
    idx = np.flatnonzero(valid)
    lin = pixels[idx, 1] * w + pixels[idx, 0]
    if np.any((lin < 0) | (lin >= w * h)):
        raise ValueError("a valid pixel lies outside the image")
    order = np.lexsort((idx, depth[idx], lin))  # by pixel, then depth, then index
    lin_sorted = lin[order]
    first = np.ones(lin_sorted.size, dtype=bool)
    first[1:] = lin_sorted[1:] != lin_sorted[:-1]
    flat = np.full(h * w, -1, dtype=np.int64)
    flat[lin_sorted[first]] = idx[order][first]
    index = flat.reshape(h, w)
    if dilation == 0:
        return index
    zmap = np.full((h, w), np.inf)
    hit = index >= 0
    zmap[hit] = depth[index[hit]]
    best_z = zmap.copy()
    best_i = index.copy()
    pad = dilation
    zp = np.pad(zmap, pad, constant_values=np.inf)
    ip = np.pad(index, pad, constant_values=-1)
    for dy in range(-pad, pad + 1):
        for dx in range(-pad, pad + 1):
            if dy == 0 and dx == 0:
                continue
            zs = zp[pad + dy : pad + dy + h, pad + dx : pad + dx + w]
            is_ = ip[pad + dy : pad + dy + h, pad + dx : pad + dx + w]
            better = ~hit & (zs < best_z)
            best_z = np.where(better, zs, best_z)
            best_i = np.where(better, is_, best_i)
    return best_i


def scatter(
    values: np.ndarray,
    pixels: np.ndarray,
    valid: np.ndarray,
    depth: np.ndarray,
    image_size: tuple[int, int],
    dilation: int = 0,
    fill: float = 0.0,
) -> np.ndarray:
    """3D -> 2D: per-point values drawn into the image, nearest point per pixel (CM paper, equation 2).

    values: (N,) or (N, C). pixels: (N, 2) int (u, v). valid: (N,) bool. depth: (N,) float.
    image_size: (width, height). dilation: radius in pixels used to densify (see :func:`scatter_index`).
    Returns (H, W) or (H, W, C) with ``fill`` where no point lands.
    """
    vals = np.asarray(values)
    if vals.ndim not in (1, 2) or vals.shape[0] != np.asarray(pixels).shape[0]:
        raise ValueError(f"values must be (N,) or (N, C) with N = len(pixels), got {vals.shape}")
    index = scatter_index(pixels, valid, depth, image_size, dilation)
    dtype = np.result_type(vals.dtype, np.float64) if np.isnan(fill) else vals.dtype
    out = np.full(index.shape + vals.shape[1:], fill, dtype=dtype)
    hit = index >= 0
    out[hit] = vals[index[hit]]
    return out
