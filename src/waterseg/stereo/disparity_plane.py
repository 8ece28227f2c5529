"""The water plane refined in disparity space: for rectified stereo a 3D plane is exactly a plane in
(u, v, disparity), so a trimmed least-squares fit there weighs every pixel by its own disparity noise."""

from __future__ import annotations

import math

import numpy as np

from waterseg.types import Plane

__all__ = ["median_plane", "refine_in_disparity"]


def refine_in_disparity(
    uvd: np.ndarray, K: np.ndarray, focal_baseline: float, rounds: int = 3
) -> Plane | None:
    """Least-squares plane d = a u + b v + c through (u, v, disparity) samples (M, 3), trimmed at 3 MAD,
    returned as the 3D plane in the rectified camera frame (normal up, d = height).

    For rectified stereo a 3D plane is exactly a plane in (u, v, d): substituting u = f X / Z + cx,
    v = f Y / Z + cy, d = f B / Z gives (a f) X + (b f) Y + (a cx + b cy + c) Z - f B = 0.
    """
    if uvd.shape[0] < 10:
        return None
    if uvd.shape[0] > 20000:  # 2e4 samples pin a 3-parameter plane down far below the stereo noise
        uvd = uvd[:: uvd.shape[0] // 20000]
    u, v, y = (np.ascontiguousarray(uvd[:, i]) for i in range(3))
    keep = np.isfinite(y)
    coef = None
    for _ in range(rounds):
        coef = _fit_uvd(u, v, y, keep)
        if coef is None:
            return None
        r = np.abs(y - (coef[0] * u + coef[1] * v + coef[2]))  # NaN where y is: never kept
        mad = float(np.median(r[keep])) * 1.4826
        new = r <= 3.0 * max(mad, 1e-3)
        if np.array_equal(new, keep):
            break
        keep = new
    if coef is None:
        return None
    a, b, c = coef
    f = float(K[0, 0])
    cx, cy = float(K[0, 2]), float(K[1, 2])
    n = np.array([a * f, b * f * (K[0, 0] / K[1, 1]), a * cx + b * cy + c])
    norm = float(np.linalg.norm(n))
    if not math.isfinite(norm) or norm == 0:
        return None
    # n . X - f B = 0  ->  flip so the camera (origin) is on the positive side
    return Plane(-n / norm, focal_baseline / norm)


def _fit_uvd(
    u: np.ndarray, v: np.ndarray, y: np.ndarray, keep: np.ndarray
) -> tuple[float, float, float] | None:
    """Least squares y = a u + b v + c over the kept samples (at least 10), from their centred moments:
    the normal equations of a 3-parameter fit, well conditioned once centred (pixel coordinates span
    hundreds), a few vector passes instead of an SVD of the (M, 3) design matrix."""
    m = int(np.count_nonzero(keep))
    if m < 10:
        return None
    if m < y.size:
        u, v, y = u[keep], v[keep], y[keep]
    mu, mv, my = float(u.mean()), float(v.mean()), float(y.mean())
    du, dv, dy = u - mu, v - mv, y - my
    # sums of products, not BLAS dot products: OpenBLAS runs a dot of over 10^4 values on a second thread,
    # which then spins on the core the network and SGBM share (the step took 1.5x as long)
    suu, suv, svv = float(np.sum(du * du)), float(np.sum(du * dv)), float(np.sum(dv * dv))
    suy, svy = float(np.sum(du * dy)), float(np.sum(dv * dy))
    det = suu * svv - suv * suv
    if not det > 1e-12 * max(suu * svv, 1e-300):  # the samples on one line: no plane
        return None
    a = (svv * suy - suv * svy) / det
    b = (suu * svy - suv * suy) / det
    return a, b, my - a * mu - b * mv


def median_plane(planes: list[Plane]) -> Plane:
    """The plane of the median normal (renormalised) and the median offset."""
    normals = np.array([p.normal for p in planes])
    n = np.median(normals, axis=0)
    return Plane(n / np.linalg.norm(n), float(np.median([p.d for p in planes])))
