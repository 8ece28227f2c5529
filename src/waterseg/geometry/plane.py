"""Planes in 3D (pure numpy)."""

from __future__ import annotations

import numpy as np

from waterseg.types import Plane

__all__ = ["point_plane_distance"]


def point_plane_distance(points: np.ndarray, plane: Plane) -> np.ndarray:
    """Signed distance of points to the plane: ``normal . X + d``.

    points: (..., 3) float in the plane's frame. Returns (...) float; positive on the side the
    normal points to (for the water plane: above the water, where the camera is).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim < 1 or pts.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., 3), got {pts.shape}")
    return pts @ plane.normal + plane.d
