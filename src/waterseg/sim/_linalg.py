"""3-vector helpers that avoid BLAS: (N, 3) @ (3, 3) goes to a multi-threaded GEMM whose threads
fight the simulator's own render threads; three fused multiply-adds per output column are faster."""

from __future__ import annotations

import numpy as np

__all__ = ["dot3", "rotate"]


def rotate(points: np.ndarray, M: np.ndarray) -> np.ndarray:
    """points (..., 3) @ M.T for a (3, 3) M, in the dtype of ``points``."""
    M = np.asarray(M, dtype=points.dtype)
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    out = np.empty(points.shape, dtype=points.dtype)
    for i in range(3):
        out[..., i] = x * M[i, 0] + y * M[i, 1] + z * M[i, 2]
    return out


def dot3(points: np.ndarray, v: np.ndarray) -> np.ndarray:
    """points (..., 3) . v (3,)."""
    v = np.asarray(v, dtype=points.dtype)
    return points[..., 0] * v[0] + points[..., 1] * v[1] + points[..., 2] * v[2]
