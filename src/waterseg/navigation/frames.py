"""The water frame: where a planner's positions, free space and grid live.

Origin on the water right below the camera (the camera's foot point), z up along the water plane's
normal, x the camera's viewing direction along the water, y to the left (ROS REP 103). It moves with the
boat: velocities in it are relative to the own ship.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from waterseg.types import Plane

__all__ = ["quaternion_from_matrix", "to_water", "water_frame", "water_frame_transform"]


def _cached(plane: Plane, key: str, make: Callable[[Plane], np.ndarray]) -> np.ndarray:
    """``make(plane)``, read-only, made once per plane (a Plane is frozen) and kept on it."""
    store = getattr(plane, "__dict__", None)
    value = store.get(key) if store is not None else None
    if value is None:
        value = make(plane)
        value.setflags(write=False)
        if store is not None:
            object.__setattr__(plane, key, value)
    return value


def _water_frame(plane: Plane) -> np.ndarray:
    up = np.asarray(plane.normal, np.float64)
    fwd = np.array([0.0, 0.0, 1.0]) - up[2] * up
    if np.linalg.norm(fwd) < 1e-6:  # looking straight down: any forward will do
        fwd = np.array([0.0, -1.0, 0.0]) - up[1] * up
    fwd /= np.linalg.norm(fwd)
    left = np.cross(up, fwd)
    return np.stack([fwd, left, up])


def water_frame(plane: Plane) -> np.ndarray:
    """(3, 3) rotation from the camera's optical frame (x right, y down, z forward) to the water frame
    (x forward along the water, y left, z up = the plane normal): ``X_water = R @ (X_cam - foot)``.
    Read-only (made once per plane)."""
    return _cached(plane, "_water_frame", _water_frame)


def _water_frame_transform(plane: Plane) -> np.ndarray:
    R = water_frame(plane)
    foot = -plane.d * np.asarray(plane.normal, np.float64)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ foot
    return T


def water_frame_transform(plane: Plane) -> np.ndarray:
    """(4, 4) ``T_water_cam``: camera-frame points to the water frame (the foot point is the origin).
    Read-only (made once per plane)."""
    return _cached(plane, "_water_frame_transform", _water_frame_transform)


def to_water(points: np.ndarray, plane: Plane) -> np.ndarray:
    """(..., 3) camera-frame points in the water frame."""
    T = water_frame_transform(plane)
    return np.asarray(np.asarray(points, np.float64) @ T[:3, :3].T + T[:3, 3])


def quaternion_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method), w >= 0."""
    m = np.asarray(R, np.float64)
    tr = float(np.trace(m))
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])
