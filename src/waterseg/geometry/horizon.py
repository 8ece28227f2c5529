"""Horizon line and attitude from the water plane (the geometry behind NHLE).

The horizon is the vanishing line of the water plane: the image of all directions v with n . v = 0,
``l = K^-T n`` in homogeneous pixel coordinates (for fx = fy and no skew this is the FusedWSS
paper's ``a u + b v + k = 0``). Roll and pitch come from the plane normal, height from d.
"""

from __future__ import annotations

import math

import numpy as np

from waterseg._checks import check_array
from waterseg.types import Attitude, HorizonLine, Plane

__all__ = [
    "attitude_from_plane",
    "below_horizon",
    "horizon_distance_map",
    "horizon_from_plane",
    "plane_from_attitude",
    "plane_from_horizon",
]


def horizon_distance_map(horizon: HorizonLine, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) float64: each pixel centre's signed distance to ``horizon`` in pixels (positive below).

    waterseg's one pixel convention: pixel (u, v) (column u, row v) has its centre at the image point
    (u, v), as OpenCV's and every camera matrix K here have it (the simulator casts pixel (u, v)'s ray
    through K^-1 (u, v, 1)); the image's corners lie at (-0.5, -0.5) and (W - 0.5, H - 0.5)."""
    h, w = shape
    u = np.arange(w, dtype=np.float64)[None, :]
    v = np.arange(h, dtype=np.float64)[:, None]
    return np.asarray(horizon.signed_distance(u, v))


def below_horizon(horizon: HorizonLine | None, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool, read-only: the pixels whose centre lies strictly below ``horizon`` (every pixel without one).
    The one definition of "the region below the horizon" that every pipeline, fusion rule and metric
    uses (pixel centres: :func:`horizon_distance_map`)."""
    if horizon is None:
        return np.ones(shape, bool)
    key = (horizon.a, horizon.b, horizon.c, int(shape[0]), int(shape[1]))
    hit = _BELOW.get(key)
    # a frame asks for its horizon's region several times: computed once, handed out read-only
    if hit is None:
        hit = horizon_distance_map(horizon, shape) > 0
        hit.flags.writeable = False
        if len(_BELOW) >= _BELOW_SIZE:
            _BELOW.pop(next(iter(_BELOW)), None)
        _BELOW[key] = hit
    return hit


#: the last few regions :func:`below_horizon` computed (a dict is safe to share between threads here:
#: each entry is a pure function of its key)
_BELOW: dict[tuple[float, float, float, int, int], np.ndarray] = {}
_BELOW_SIZE = 8


def horizon_from_plane(plane: Plane, K: np.ndarray) -> HorizonLine:
    """The vanishing line of ``plane`` (camera frame) in the image of camera matrix K (3, 3)."""
    K = check_array(K, "K", (3, 3), finite=True)
    line = np.linalg.solve(K.T, plane.normal)  # K^-T n
    return HorizonLine(float(line[0]), float(line[1]), float(line[2]))


def attitude_from_plane(plane: Plane) -> Attitude:
    """Roll, pitch and height of the camera relative to the water plane (camera frame).

    With the up normal n in camera coordinates (x right, y down, z forward):
    pitch = asin(n_z) (positive nose up), roll = atan2(-n_x, -n_y) (positive right side down),
    height = d.
    """
    n = plane.normal
    pitch = math.asin(max(-1.0, min(1.0, float(n[2]))))
    roll = math.atan2(-float(n[0]), -float(n[1]))
    return Attitude(roll=roll, pitch=pitch, height=float(plane.d))


def plane_from_attitude(attitude: Attitude) -> Plane:
    """The water plane seen by a camera with ``attitude`` (inverse of :func:`attitude_from_plane`)."""
    r, p = attitude.roll, attitude.pitch
    n = np.array([-math.cos(p) * math.sin(r), -math.cos(p) * math.cos(r), math.sin(p)])
    return Plane(n / np.linalg.norm(n), float(attitude.height))


def plane_from_horizon(line: HorizonLine, K: np.ndarray, height: float) -> Plane:
    """The water plane whose vanishing line is ``line`` in the image of K, ``height`` metres below the
    camera (inverse of :func:`horizon_from_plane`: n is K^T l, turned to point up)."""
    K = check_array(K, "K", (3, 3), finite=True)
    n = K.T @ np.array([line.a, line.b, line.c])
    n = n / np.linalg.norm(n)
    if n[1] > 0:  # up is -y in the camera frame; HorizonLine's sign convention (b > 0) gives the other one
        n = -n
    return Plane(n, float(height))
