"""Rigid transforms as (4, 4) homogeneous matrices ``T_dst_src`` (maps src-frame points to dst)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from waterseg._checks import check_array

__all__ = [
    "apply_transform",
    "finite_rows",
    "invert_transform",
    "is_rotation",
    "make_transform",
    "rotation_from_euler",
]


def finite_rows(points: np.ndarray) -> np.ndarray:
    """(N,) bool: the rows of ``points`` (N, C) with every value finite. np.isfinite(points).all(axis=1)
    column by column: a reduction over a short last axis is many times slower (12k points: 8 against
    160 microseconds)."""
    points = np.asarray(points)
    if points.ndim != 2:
        raise ValueError(f"finite_rows needs an (N, C) array, got shape {points.shape}")
    if points.shape[1] == 0:
        return np.ones(points.shape[0], bool)
    ok = np.isfinite(points[:, 0])
    for c in range(1, points.shape[1]):
        ok &= np.isfinite(points[:, c])
    return ok


def make_transform(R: npt.ArrayLike, t: npt.ArrayLike) -> np.ndarray:
    """(4, 4) transform from rotation R (3, 3) and translation t (3,)."""
    T = np.eye(4)
    T[:3, :3] = check_array(R, "R", (3, 3))
    T[:3, 3] = check_array(np.asarray(t, dtype=np.float64).ravel(), "t", (3,))
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (4, 4) without a general matrix inverse."""
    T = check_array(T, "T", (4, 4))
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def apply_transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Transform points (N, 3) in the src frame by T (4, 4) to the dst frame; returns (N, 3)."""
    T = check_array(T, "T", (4, 4))
    points = check_array(points, "points", (None, 3))
    return points @ T[:3, :3].T + T[:3, 3]


def is_rotation(R: np.ndarray, tol: float = 1e-4) -> bool:
    """True when R (3, 3) is orthonormal with determinant +1 within ``tol``."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        return False
    return bool(np.abs(R.T @ R - np.eye(3)).max() <= tol and abs(np.linalg.det(R) - 1.0) <= 10 * tol)


def rotation_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll), angles in radians (right-handed, active rotations)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx
