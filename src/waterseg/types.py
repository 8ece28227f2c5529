"""Frozen value types shared by every part of waterseg.

Conventions (see docs/architecture.md):

* camera frame OpenCV: x right, y down, z forward; pixel (u, v) = (column, row);
* image sizes are ``(width, height)`` everywhere;
* angles in radians, lengths in metres;
* a plane is ``normal . X + d = 0`` with a unit normal oriented so that ``d`` is the camera's
  height above the water (the normal points from the water towards the camera, i.e. "up").

Array fields are stored as read-only float64 copies; equality compares the values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple

import cv2
import numpy as np

from waterseg._checks import (
    FOCAL_RANGE_PX,
    MAX_DISTORTION,
    as_image_size,
    check_array,
    frozen_array,
)

__all__ = [
    "ArrayValue",
    "Attitude",
    "CameraIntrinsics",
    "Frame",
    "HorizonLine",
    "LidarCameraCalibration",
    "Plane",
    "StereoCalibration",
    "StereoRectification",
    "stereo_rectify",
]

_ROTATION_TOL = 1e-4
#: a stereo camera's baseline, metres: from a phone's (a few mm) to a ship's widest rig
BASELINE_RANGE_M = (1e-3, 100.0)
#: the farthest a LiDAR sits from the camera it is calibrated to (one vehicle), metres
MAX_LIDAR_OFFSET_M = 1000.0


def _values_equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(np.asarray(a), np.asarray(b)))
    return bool(a == b)


class ArrayValue:
    """Mixin: dataclass equality by value for fields that may hold arrays."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(
            _values_equal(getattr(self, f.name), getattr(other, f.name))
            for f in fields(self)  # type: ignore[arg-type]
            if f.compare
        )

    __hash__ = None  # type: ignore[assignment]


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


def _check_rotation(R: np.ndarray, name: str) -> None:
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > _ROTATION_TOL or np.linalg.det(R) <= 0:
        raise ValueError(
            f"{name} is not a rotation matrix (|R^T R - I| = {err:.2e}, det = {np.linalg.det(R):.4f})"
        )


def _distortion(value: object, name: str = "distortion") -> np.ndarray:
    arr = np.zeros(0) if value is None else np.asarray(value, dtype=np.float64).ravel()
    if arr.size not in (0, 4, 5, 8):
        raise ValueError(
            f"{name} must have 0, 4, 5 or 8 coefficients (OpenCV order k1 k2 p1 p2 [k3 [k4 k5 k6]]), got {arr.size}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    if arr.size and not np.any(arr):
        arr = np.zeros(0)
    arr = arr.copy()
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class CameraIntrinsics(ArrayValue):
    """A pinhole camera with OpenCV radial-tangential distortion.

    K: (3, 3) camera matrix. distortion: (0|4|5|8,) OpenCV coefficients (empty = none).
    image_size: (width, height) in pixels.
    """

    K: np.ndarray
    image_size: tuple[int, int]
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        K = frozen_array(self.K, "K", (3, 3))
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0.0, 0.0, 1.0]):
            raise ValueError(f"K must have positive focal lengths and last row (0, 0, 1), got\n{K}")
        lo, hi = FOCAL_RANGE_PX
        if not (lo <= K[0, 0] <= hi and lo <= K[1, 1] <= hi):
            raise ValueError(
                f"K's focal lengths must lie within {lo:g} to {hi:g} px, got {K[0, 0]:g}, {K[1, 1]:g}"
            )
        _set(self, "K", K)
        _set(self, "image_size", as_image_size(self.image_size))
        _set(self, "distortion", _distortion(self.distortion))
        if self.distortion.size and float(np.abs(self.distortion).max()) > MAX_DISTORTION:
            raise ValueError(f"distortion coefficients must lie within +-{MAX_DISTORTION:g}")

    @classmethod
    def from_focal(
        cls, fx: float, fy: float | None, cx: float, cy: float, image_size: tuple[int, int]
    ) -> CameraIntrinsics:
        fy = fx if fy is None else fy
        return cls(K=np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), image_size=image_size)

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def width(self) -> int:
        return self.image_size[0]

    @property
    def height(self) -> int:
        return self.image_size[1]

    @property
    def has_distortion(self) -> bool:
        return self.distortion.size > 0

    def resized(self, image_size: tuple[int, int]) -> CameraIntrinsics:
        """The same camera for images resized to ``image_size`` (pixel-centre convention)."""
        w, h = as_image_size(image_size)
        sx, sy = w / self.width, h / self.height
        S = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
        return CameraIntrinsics(K=S @ self.K, image_size=(w, h), distortion=self.distortion)


class StereoRectification(NamedTuple):
    """Output of cv2.stereoRectify: R1, R2 (3, 3), P1, P2 (3, 4), Q (4, 4)."""

    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray


def stereo_rectify(
    left: CameraIntrinsics, right: CameraIntrinsics, R: np.ndarray, T: np.ndarray, alpha: float = 0.0
) -> StereoRectification:
    """Rectifying rotations and projections of a calibrated pair (cv2.stereoRectify, zero disparity at infinity).

    R (3, 3), T (3,): left-to-right extrinsics (X_r = R X_l + T), metres.
    """
    R = check_array(R, "R", (3, 3), finite=True)
    T = check_array(np.asarray(T, dtype=np.float64).reshape(3), "T", (3,), finite=True)
    d1 = left.distortion if left.has_distortion else np.zeros(5)
    d2 = right.distortion if right.has_distortion else np.zeros(5)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        left.K,
        d1,
        right.K,
        d2,
        left.image_size,
        R,
        T.reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY,
        alpha=alpha,
    )
    return StereoRectification(R1, R2, P1, P2, Q)


@dataclass(frozen=True, eq=False)
class StereoCalibration(ArrayValue):
    """A calibrated stereo pair in OpenCV's convention.

    ``R`` (3, 3) and ``T`` (3,) map left-camera points to the right camera: X_r = R X_l + T, in
    metres (a rig with the right camera 0.12 m to the right has T = (-0.12, 0, 0)).
    The rectification (R1, R2: (3, 3); P1, P2: (3, 4); Q: (4, 4), as from cv2.stereoRectify with
    alpha=0) is computed when not given.
    """

    left: CameraIntrinsics
    right: CameraIntrinsics
    R: np.ndarray
    T: np.ndarray
    R1: np.ndarray | None = None
    R2: np.ndarray | None = None
    P1: np.ndarray | None = None
    P2: np.ndarray | None = None
    Q: np.ndarray | None = None

    def __post_init__(self) -> None:
        R = frozen_array(self.R, "R", (3, 3))
        _check_rotation(R, "R")
        T = frozen_array(np.asarray(self.T, dtype=np.float64).ravel(), "T", (3,))
        baseline = float(np.linalg.norm(T))
        if not BASELINE_RANGE_M[0] <= baseline <= BASELINE_RANGE_M[1]:
            raise ValueError(
                f"T is a baseline of {baseline:.6g} m; a stereo camera's is between {BASELINE_RANGE_M[0] * 1e3:g} "
                f"mm and {BASELINE_RANGE_M[1]:g} m (a calibration in other units, or not this camera's?)"
            )
        _set(self, "R", R)
        _set(self, "T", T)
        given = [self.R1, self.R2, self.P1, self.P2, self.Q]
        if any(v is None for v in given):
            rect = stereo_rectify(self.left, self.right, R, T)
            given = [rect.R1, rect.R2, rect.P1, rect.P2, rect.Q]
        for name, value, shape in zip(
            ("R1", "R2", "P1", "P2", "Q"), given, ((3, 3), (3, 3), (3, 4), (3, 4), (4, 4)), strict=True
        ):
            _set(self, name, frozen_array(value, name, shape))

    @classmethod
    def from_rectified(cls, K: np.ndarray, baseline: float, image_size: tuple[int, int]) -> StereoCalibration:
        """An ideal, already rectified pair: identical cameras, right camera ``baseline`` m to the right."""
        cam = CameraIntrinsics(K=K, image_size=image_size)
        return cls(left=cam, right=cam, R=np.eye(3), T=np.array([-float(baseline), 0.0, 0.0]))

    @property
    def baseline(self) -> float:
        """Distance between the optical centres in metres."""
        return float(np.linalg.norm(self.T))

    @property
    def image_size(self) -> tuple[int, int]:
        return self.left.image_size

    @property
    def rectified(self) -> CameraIntrinsics:
        """Intrinsics of the rectified left camera (no distortion); made once (the calibration is frozen)."""
        cached = self.__dict__.get("_rectified")
        if cached is None:
            assert self.P1 is not None
            cached = CameraIntrinsics(K=self.P1[:, :3], image_size=self.left.image_size)
            _set(self, "_rectified", cached)
        return cached

    @property
    def is_rectified(self) -> bool:
        """True when the raw images are already rectified (identity rectification, no distortion)."""
        assert self.R1 is not None and self.P1 is not None
        return bool(
            not self.left.has_distortion
            and not self.right.has_distortion
            and np.allclose(self.R1, np.eye(3), atol=1e-9)
            and np.allclose(self.P1[:, :3], self.left.K, atol=1e-6)
        )


@dataclass(frozen=True, eq=False)
class LidarCameraCalibration(ArrayValue):
    """Projection of LiDAR points into one camera.

    P: (3, 4) projection matrix of the (rectified) camera, e.g. KITTI's P2.
    T_cam_lidar: (4, 4) rigid transform from LiDAR to the camera frame in which P applies,
    including any rectifying rotation (KITTI: R0_rect @ Tr_velo_to_cam).
    distortion: OpenCV coefficients applied before K when P has no translation column (empty = none).
    image_size: (width, height), or None when the image decides (KITTI frames vary in size).
    """

    P: np.ndarray
    T_cam_lidar: np.ndarray
    image_size: tuple[int, int] | None = None
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        P = frozen_array(self.P, "P", (3, 4))
        T = frozen_array(self.T_cam_lidar, "T_cam_lidar", (4, 4))
        if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError("T_cam_lidar must have last row (0, 0, 0, 1)")
        _check_rotation(T[:3, :3], "T_cam_lidar rotation")
        offset = float(np.linalg.norm(T[:3, 3]))
        if offset > MAX_LIDAR_OFFSET_M:
            raise ValueError(
                f"T_cam_lidar puts the LiDAR {offset:.6g} m from the camera; on one vehicle it is at most "
                f"{MAX_LIDAR_OFFSET_M:g} m (a calibration in other units, or not this rig's?)"
            )
        dist = _distortion(self.distortion)
        if dist.size and np.any(P[:, 3]):
            raise ValueError("distortion can only be used with a projection P = K [I | 0]")
        _set(self, "P", P)
        _set(self, "T_cam_lidar", T)
        _set(self, "distortion", dist)
        if self.image_size is not None:
            _set(self, "image_size", as_image_size(self.image_size))

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic part of P."""
        return self.P[:, :3]

    def with_image_size(self, image_size: tuple[int, int]) -> LidarCameraCalibration:
        return LidarCameraCalibration(self.P, self.T_cam_lidar, image_size, self.distortion)


@dataclass(frozen=True, eq=False)
class Plane(ArrayValue):
    """The plane ``normal . X + d = 0`` with a unit normal.

    For the water plane in the camera frame, the normal points up (from the water to the
    camera) and ``d`` > 0 is the camera's height above the water.
    """

    normal: np.ndarray
    d: float

    def __post_init__(self) -> None:
        n = frozen_array(np.asarray(self.normal, dtype=np.float64).ravel(), "normal", (3,))
        norm = float(np.linalg.norm(n))
        if abs(norm - 1.0) > 1e-6:
            raise ValueError(f"normal must be a unit vector (|n| = {norm}); use Plane.from_coefficients")
        if not math.isfinite(float(self.d)):
            raise ValueError("d must be finite")
        _set(self, "normal", n)
        _set(self, "d", float(self.d))

    @classmethod
    def from_coefficients(cls, a: float, b: float, c: float, d: float, orient: bool = True) -> Plane:
        """Plane from a*x + b*y + c*z + d = 0, normalised; ``orient`` flips it so that d >= 0."""
        n = np.array([a, b, c], dtype=np.float64)
        norm = float(np.linalg.norm(n))
        if not math.isfinite(norm) or norm == 0.0:
            raise ValueError("plane coefficients (a, b, c) must be finite and not all zero")
        n, d = n / norm, float(d) / norm
        if orient and d < 0:
            n, d = -n, -d
        return cls(n, d)

    @classmethod
    def horizontal(cls, height: float) -> Plane:
        """The water plane seen by a level camera ``height`` m above it (y down: n = (0, -1, 0))."""
        return cls(np.array([0.0, -1.0, 0.0]), float(height))

    @property
    def coefficients(self) -> np.ndarray:
        """(4,) array (a, b, c, d)."""
        return np.append(self.normal, self.d)

    @property
    def height(self) -> float:
        """Distance of the frame's origin from the plane (the camera height for the water plane)."""
        return abs(self.d)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance ``normal . X + d`` of points (..., 3) in the plane's frame; positive on the side
        the normal points to (for the water plane: above the water, where the camera is)."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim < 1 or pts.shape[-1] != 3:
            raise ValueError(f"points must have shape (..., 3), got {pts.shape}")
        return pts @ self.normal + self.d

    def angle_to(self, other: Plane) -> float:
        """Angle in radians between the two normals (orientation-independent), in [0, pi/2]."""
        c = abs(float(np.dot(self.normal, other.normal)))
        return float(np.arccos(min(1.0, c)))

    def transformed(self, T_dst_src: np.ndarray) -> Plane:
        """The same plane expressed in another frame; ``T_dst_src`` (4, 4) maps src points to dst."""
        T = np.asarray(T_dst_src, dtype=np.float64)
        R, t = T[:3, :3], T[:3, 3]
        n = R @ self.normal
        return Plane.from_coefficients(
            float(n[0]), float(n[1]), float(n[2]), self.d - float(n @ t), orient=False
        )


@dataclass(frozen=True)
class HorizonLine:
    """The image line a*u + b*v + c = 0, normalised so that a^2 + b^2 = 1 and b > 0."""

    a: float
    b: float
    c: float

    def __post_init__(self) -> None:
        a, b, c = float(self.a), float(self.b), float(self.c)
        norm = math.hypot(a, b)
        if not (math.isfinite(norm) and math.isfinite(c)) or norm == 0.0:
            raise ValueError(f"not a line: a={a}, b={b}, c={c}")
        if b < 0 or (b == 0 and a < 0):
            a, b, c = -a, -b, -c
        _set(self, "a", a / norm)
        _set(self, "b", b / norm)
        _set(self, "c", c / norm)

    @classmethod
    def from_points(cls, p0: tuple[float, float], p1: tuple[float, float]) -> HorizonLine:
        """Line through two image points (u, v)."""
        l = np.cross([p0[0], p0[1], 1.0], [p1[0], p1[1], 1.0])
        return cls(*l)

    def scaled(self, sx: float, sy: float) -> HorizonLine:
        """The line in the image scaled by ``sx`` horizontally and ``sy`` vertically (pixel centres onto
        pixel centres: u' + 0.5 = sx (u + 0.5))."""
        a, b, c = self.a, self.b, self.c
        return HorizonLine(a / sx, b / sy, c + a * (0.5 / sx - 0.5) + b * (0.5 / sy - 0.5))

    def v_at(self, u: float | np.ndarray) -> float | np.ndarray:
        """Row of the line at column(s) ``u`` (NaN for a vertical line)."""
        u_arr = np.asarray(u, dtype=np.float64)
        out = np.full(u_arr.shape, np.nan) if self.b == 0.0 else -(self.a * u_arr + self.c) / self.b
        return float(out) if out.ndim == 0 else out

    def signed_distance(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Signed pixel distance of points to the line (positive below the line, where v grows)."""
        return self.a * np.asarray(u, dtype=np.float64) + self.b * np.asarray(v, dtype=np.float64) + self.c

    @property
    def angle(self) -> float:
        """Angle of the line against the image rows in radians (positive: falls to the right)."""
        return math.atan2(-self.a, self.b)

    def endpoints(self, width: int) -> tuple[tuple[float, float], tuple[float, float]]:
        """Points of the line at u = 0 and u = width - 1."""
        u1 = float(width - 1)
        return (0.0, float(self.v_at(0.0))), (u1, float(self.v_at(u1)))


@dataclass(frozen=True)
class Attitude:
    """Camera attitude relative to the water plane.

    roll: rotation about the optical axis, positive when the image's right side goes down;
    pitch: rotation about the camera's x axis, positive when the camera looks up (nose up);
    both in radians. height: camera height above the water in metres.
    """

    roll: float
    pitch: float
    height: float

    @classmethod
    def from_degrees(cls, roll_deg: float, pitch_deg: float, height: float) -> Attitude:
        return cls(math.radians(roll_deg), math.radians(pitch_deg), float(height))

    @property
    def roll_deg(self) -> float:
        return math.degrees(self.roll)

    @property
    def pitch_deg(self) -> float:
        return math.degrees(self.pitch)


@dataclass
class Frame:
    """What a pipeline's ``step`` takes: the (left) camera image (H, W, 3) uint8 RGB and, per pipeline,
    the right image or the LiDAR points (N, 3+) in the LiDAR frame, the calibration, an optional IMU
    attitude, or an IMU horizon in the image's pixels (mono); ``id`` names the frame in its result.
    Sources load one per :class:`~waterseg.sources.FrameRef`; a caller of the Python API builds one
    directly: ``seg.step(Frame(left, right))``."""

    image: np.ndarray
    right: np.ndarray | None = None
    points: np.ndarray | None = None
    calibration: Any = None
    imu: Attitude | None = None
    horizon: HorizonLine | None = None
    id: str = ""
