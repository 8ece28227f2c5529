"""Pinhole projection with OpenCV's radial-tangential (and rational) distortion model.

All functions are pure numpy. The distortion coefficients follow OpenCV's order
``k1, k2, p1, p2[, k3[, k4, k5, k6]]``; ``None`` or an empty array means no distortion.
"""

from __future__ import annotations

import numpy as np

from waterseg._checks import check_array

__all__ = ["distort", "project", "undistort", "unproject"]


def _coefficients(distortion: np.ndarray | None) -> np.ndarray:
    if distortion is None:
        return np.zeros(8)
    d = np.asarray(distortion, dtype=np.float64).ravel()
    if d.size not in (0, 4, 5, 8):
        raise ValueError(f"distortion must have 0, 4, 5 or 8 coefficients, got {d.size}")
    out = np.zeros(8)
    out[: d.size] = d
    return out


def distort(xy: np.ndarray, distortion: np.ndarray | None) -> np.ndarray:
    """Apply lens distortion to normalised image coordinates.

    xy: (N, 2) normalised coordinates (x/z, y/z). Returns (N, 2) distorted normalised coordinates.
    """
    xy = check_array(xy, "xy", (None, 2))
    k1, k2, p1, p2, k3, k4, k5, k6 = _coefficients(distortion)
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def undistort(xy_distorted: np.ndarray, distortion: np.ndarray | None, iterations: int = 20) -> np.ndarray:
    """Invert :func:`distort` by Newton's method (numerical 2x2 Jacobian, vectorised).

    xy_distorted: (N, 2) distorted normalised coordinates. Returns (N, 2) undistorted ones.
    Converges to machine precision for the distortions of real lenses within their field of view.
    """
    target = check_array(xy_distorted, "xy_distorted", (None, 2))
    coeffs = _coefficients(distortion)
    if not np.any(coeffs):
        return target.copy()
    xy = target.copy()
    h = 1e-7
    dx_step = np.array([h, 0.0])
    dy_step = np.array([0.0, h])
    for _ in range(iterations):
        f = distort(xy, coeffs) - target
        if np.all(np.abs(f) < 1e-14):
            break
        jx = (distort(xy + dx_step, coeffs) - distort(xy - dx_step, coeffs)) / (2 * h)
        jy = (distort(xy + dy_step, coeffs) - distort(xy - dy_step, coeffs)) / (2 * h)
        a, c = jx[:, 0], jx[:, 1]  # d(xd)/dx, d(yd)/dx
        b, e = jy[:, 0], jy[:, 1]  # d(xd)/dy, d(yd)/dy
        det = a * e - b * c
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        dx = (e * f[:, 0] - b * f[:, 1]) / det
        dy = (-c * f[:, 0] + a * f[:, 1]) / det
        xy -= np.stack([dx, dy], axis=1)
    return xy


def project(points_cam: np.ndarray, K: np.ndarray, distortion: np.ndarray | None = None) -> np.ndarray:
    """Project camera-frame points to pixels.

    points_cam: (N, 3) float, camera frame (OpenCV: x right, y down, z forward), z > 0.
    K: (3, 3) camera matrix. distortion: OpenCV coefficients or None.
    Returns (N, 2) float pixel coordinates (u, v); rows with z <= 0 are NaN.
    Equivalent to cv2.projectPoints with zero rotation and translation.
    """
    points_cam = check_array(points_cam, "points_cam", (None, 3))
    K = check_array(K, "K", (3, 3))
    z = points_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = points_cam[:, :2] / np.where(z > 0, z, np.nan)[:, None]
    if distortion is not None and np.any(_coefficients(distortion)):
        xy = distort(xy, distortion)
    u = K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2]
    v = K[1, 1] * xy[:, 1] + K[1, 2]
    return np.stack([u, v], axis=1)


def unproject(
    uv: np.ndarray, depth: np.ndarray | float, K: np.ndarray, distortion: np.ndarray | None = None
) -> np.ndarray:
    """Back-project pixels with known depth (z) to camera-frame points.

    uv: (N, 2) float pixel coordinates. depth: (N,) or scalar z in metres.
    K: (3, 3) camera matrix. distortion: OpenCV coefficients or None.
    Returns (N, 3) points in the camera frame; the inverse of :func:`project`.
    """
    uv = check_array(uv, "uv", (None, 2))
    K = check_array(K, "K", (3, 3))
    depth_arr = np.broadcast_to(np.asarray(depth, dtype=np.float64), (uv.shape[0],))
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    xy = np.stack([x, y], axis=1)
    if distortion is not None and np.any(_coefficients(distortion)):
        xy = undistort(xy, distortion)
    return np.column_stack([xy * depth_arr[:, None], depth_arr])
