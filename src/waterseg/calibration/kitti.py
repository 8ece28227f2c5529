"""KITTI calibration files: object / tracking, road, and raw (cam_to_cam, velo_to_cam, imu_to_velo).

Object (``calib/NNNNNN.txt``): P0-P3 (3x4 rectified projections), R0_rect (3x3), Tr_velo_to_cam and
Tr_imu_to_velo (3x4). The tracking benchmark's spellings R_rect, Tr_velo_cam, Tr_imu_velo are
accepted. Road adds Tr_cam_to_road (3x4, unrectified camera 0 -> road frame; see
:class:`KittiRoadCalibration`). LiDAR points project into camera i with
``P_i @ R0_rect @ Tr_velo_to_cam`` (homogeneous), which :meth:`KittiObjectCalibration.lidar_camera`
packs into a :class:`~waterseg.types.LidarCameraCalibration`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from waterseg.calibration._parse import (
    check_camera_matrix,
    check_distortion,
    check_image_size,
    check_rotation,
    format_numbers,
    numbers,
    read_key_values,
)
from waterseg.errors import CalibrationError
from waterseg.io import atomic_write_text
from waterseg.types import ArrayValue, CameraIntrinsics, LidarCameraCalibration, Plane, StereoCalibration

__all__ = [
    "KittiObjectCalibration",
    "KittiRawCamToCam",
    "KittiRawRigid",
    "KittiRoadCalibration",
    "read_kitti_object",
    "read_kitti_raw_cam_to_cam",
    "read_kitti_raw_rigid",
    "read_kitti_road",
    "write_kitti_object",
    "write_kitti_raw_cam_to_cam",
    "write_kitti_raw_rigid",
]

_ALIASES = {
    "R0_rect": ("R0_rect", "R_rect"),
    "Tr_velo_to_cam": ("Tr_velo_to_cam", "Tr_velo_cam"),
    "Tr_imu_to_velo": ("Tr_imu_to_velo", "Tr_imu_velo"),
}


def _rigid_3x4(M: np.ndarray, path: Path, key: str) -> np.ndarray:
    check_rotation(M[:, :3], path, key)
    T = np.eye(4)
    T[:3, :] = M
    return T


def _projection(P: np.ndarray, path: Path, key: str) -> np.ndarray:
    check_camera_matrix(P[:, :3], path, key)
    return P


def _lookup(entries: dict[str, str], key: str) -> str:
    for alias in _ALIASES.get(key, (key,)):
        if alias in entries:
            return alias
    return key


def _rigid_rows(T: np.ndarray) -> np.ndarray:
    return np.asarray(T)[:3, :]


@dataclass(frozen=True, eq=False)
class KittiObjectCalibration(ArrayValue):
    """A KITTI object/tracking calibration. P: (4, 3, 4) for cameras 0-3; R0_rect (3, 3); T_* (4, 4)."""

    P: np.ndarray
    R0_rect: np.ndarray
    T_velo_to_cam: np.ndarray
    T_imu_to_velo: np.ndarray | None = None
    path: Path | None = field(default=None, compare=False)

    def rect_from_velo(self) -> np.ndarray:
        """(4, 4) transform from the Velodyne frame to the rectified camera-0 frame (R0_rect @ Tr_velo_to_cam)."""
        R = np.eye(4)
        R[:3, :3] = self.R0_rect
        return R @ self.T_velo_to_cam

    def lidar_camera(
        self, camera: int = 2, image_size: tuple[int, int] | None = None
    ) -> LidarCameraCalibration:
        """Projection of Velodyne points into camera ``camera`` (2 = left colour camera, image_2)."""
        if camera not in (0, 1, 2, 3):
            raise ValueError(f"camera must be 0-3, got {camera}")
        return LidarCameraCalibration(
            P=self.P[camera], T_cam_lidar=self.rect_from_velo(), image_size=image_size
        )

    def intrinsics(self, camera: int, image_size: tuple[int, int]) -> CameraIntrinsics:
        """Rectified intrinsics of camera ``camera`` (K = P[:, :3])."""
        return CameraIntrinsics(K=self.P[camera][:, :3], image_size=image_size)

    def baseline(self, left: int = 2, right: int = 3) -> float:
        """Horizontal distance between two rectified cameras in metres, from their P matrices."""
        fx = self.P[left][0, 0]
        return float((self.P[left][0, 3] - self.P[right][0, 3]) / fx)

    def stereo(self, image_size: tuple[int, int], left: int = 2, right: int = 3) -> StereoCalibration:
        """The rectified pair (left, right) as a StereoCalibration (identity rectification)."""
        K = self.P[left][:, :3]
        return StereoCalibration.from_rectified(K, self.baseline(left, right), image_size)


@dataclass(frozen=True, eq=False)
class KittiRoadCalibration(KittiObjectCalibration):
    """A KITTI road calibration: the object keys plus ``T_cam_to_road`` (4, 4).

    ``T_cam_to_road`` is the rigid transform from the **unrectified** camera-0 frame to the road frame, as
    the road devkit uses it: a road point X (homogeneous, road frame) projects into image 2 with
    ``P2 @ R0_rect @ inv(T_cam_to_road) @ X``. The road frame's axes follow the camera's (x right, y down,
    z forward) and the road surface is its plane y = 0 (the devkit's bird's-eye view keeps the road
    frame's x and z). :meth:`road_plane` gives that plane in the rectified camera-0 frame, the frame
    every P_i projects from.
    """

    T_cam_to_road: np.ndarray | None = None

    def road_plane(self) -> Plane:
        """The road surface (road frame y = 0) in the rectified camera-0 frame, in waterseg's convention:
        the unit normal points from the road towards the camera and ``d`` is the camera's height above the
        road, so ``horizon_from_plane(calib.road_plane(), calib.P[2][:, :3])`` is image 2's horizon."""
        if self.T_cam_to_road is None:
            raise ValueError("this calibration has no Tr_cam_to_road")
        T = np.asarray(self.T_cam_to_road, dtype=np.float64)
        # y_road = T[1, :3] . X_cam + T[1, 3] and X_cam = R0_rect^T X_rect (R0_rect: unrectified -> rectified)
        normal_rect = np.asarray(self.R0_rect, dtype=np.float64) @ T[1, :3]
        a, b, c = (float(v) for v in normal_rect)
        return Plane.from_coefficients(a, b, c, float(T[1, 3]))


def _read_object_entries(path: Path, entries: dict[str, str]) -> dict[str, object]:
    P = np.stack(
        [_projection(numbers(entries, f"P{i}", path, shape=(3, 4)), path, f"P{i}") for i in range(4)]
    )
    k = _lookup(entries, "R0_rect")
    R0 = check_rotation(numbers(entries, k, path, shape=(3, 3)), path, k)
    k = _lookup(entries, "Tr_velo_to_cam")
    T_vc = _rigid_3x4(numbers(entries, k, path, shape=(3, 4)), path, k)
    k = _lookup(entries, "Tr_imu_to_velo")
    T_iv = _rigid_3x4(numbers(entries, k, path, shape=(3, 4)), path, k) if k in entries else None
    return {"P": P, "R0_rect": R0, "T_velo_to_cam": T_vc, "T_imu_to_velo": T_iv, "path": path}


def read_kitti_object(path: str | Path) -> KittiObjectCalibration:
    """Read a KITTI object (or tracking) calibration file."""
    p = Path(path)
    return KittiObjectCalibration(**_read_object_entries(p, read_key_values(p)))  # type: ignore[arg-type]


def read_kitti_road(path: str | Path) -> KittiRoadCalibration:
    """Read a KITTI road calibration file (object keys plus Tr_cam_to_road)."""
    p = Path(path)
    entries = read_key_values(p)
    fields_ = _read_object_entries(p, entries)
    T_road = _rigid_3x4(numbers(entries, "Tr_cam_to_road", p, shape=(3, 4)), p, "Tr_cam_to_road")
    return KittiRoadCalibration(**fields_, T_cam_to_road=T_road)  # type: ignore[arg-type]


def write_kitti_object(path: str | Path, calib: KittiObjectCalibration) -> None:
    """Write a KITTI object (or road, with Tr_cam_to_road) calibration file atomically."""
    lines = [f"P{i}: {format_numbers(calib.P[i])}" for i in range(4)]
    lines.append(f"R0_rect: {format_numbers(calib.R0_rect)}")
    lines.append(f"Tr_velo_to_cam: {format_numbers(_rigid_rows(calib.T_velo_to_cam))}")
    T_iv = calib.T_imu_to_velo if calib.T_imu_to_velo is not None else np.eye(4)
    lines.append(f"Tr_imu_to_velo: {format_numbers(_rigid_rows(T_iv))}")
    if isinstance(calib, KittiRoadCalibration) and calib.T_cam_to_road is not None:
        lines.append(f"Tr_cam_to_road: {format_numbers(_rigid_rows(calib.T_cam_to_road))}")
    atomic_write_text(path, "\n".join(lines) + "\n")


@dataclass(frozen=True, eq=False)
class KittiRawCamera(ArrayValue):
    """One camera of calib_cam_to_cam.txt: raw K, D, R, T (to camera 0), size S, and its rectification."""

    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    T: np.ndarray
    S: tuple[int, int]
    S_rect: tuple[int, int]
    R_rect: np.ndarray
    P_rect: np.ndarray

    def raw(self) -> CameraIntrinsics:
        """The unrectified camera with its distortion."""
        return CameraIntrinsics(K=self.K, image_size=self.S, distortion=self.D)

    def rectified(self) -> CameraIntrinsics:
        """The rectified camera (K = P_rect[:, :3], size S_rect)."""
        return CameraIntrinsics(K=self.P_rect[:, :3], image_size=self.S_rect)


@dataclass(frozen=True, eq=False)
class KittiRawCamToCam(ArrayValue):
    """KITTI raw ``calib_cam_to_cam.txt``: cameras indexed by their number (00-03)."""

    cameras: dict[int, KittiRawCamera]
    calib_time: str = ""
    corner_dist: float | None = None
    path: Path | None = field(default=None, compare=False)

    def rectified_camera(self, camera: int) -> CameraIntrinsics:
        return self._camera(camera).rectified()

    def raw_camera(self, camera: int) -> CameraIntrinsics:
        return self._camera(camera).raw()

    def _camera(self, camera: int) -> KittiRawCamera:
        try:
            return self.cameras[camera]
        except KeyError:
            raise ValueError(f"no camera {camera:02d} in {self.path}; have {sorted(self.cameras)}") from None

    def stereo(self, left: int = 2, right: int = 3) -> StereoCalibration:
        """The raw (distorted, unrectified) pair with R, T from ``left`` to ``right``, rectified by OpenCV."""
        cl, cr = self._camera(left), self._camera(right)
        R = cr.R @ cl.R.T
        T = cr.T - R @ cl.T
        return StereoCalibration(left=cl.raw(), right=cr.raw(), R=R, T=T)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, KittiRawCamToCam):
            return NotImplemented
        return (
            self.cameras.keys() == other.cameras.keys()
            and all(self.cameras[k] == other.cameras[k] for k in self.cameras)
            and self.calib_time == other.calib_time
            and self.corner_dist == other.corner_dist
        )


def _size(entries: dict[str, str], key: str, path: Path) -> tuple[int, int]:
    w, h = numbers(entries, key, path, count=2)
    return check_image_size(float(w), float(h), path, key)


def read_kitti_raw_cam_to_cam(path: str | Path) -> KittiRawCamToCam:
    """Read a KITTI raw ``calib_cam_to_cam.txt``."""
    p = Path(path)
    entries = read_key_values(p)
    ids = sorted(
        {
            int(m.group(1))
            for k in entries
            if (m := re.fullmatch(r"(?:[KDRTSP]|S_rect|R_rect|P_rect)_(\d\d)", k))
        }
    )
    if not ids:
        raise CalibrationError("no camera found (no K_00 ... K_03)", p, "K_00")
    cameras = {}
    for i in ids:
        s = f"{i:02d}"
        cameras[i] = KittiRawCamera(
            K=check_camera_matrix(numbers(entries, f"K_{s}", p, shape=(3, 3)), p, f"K_{s}"),
            D=check_distortion(numbers(entries, f"D_{s}", p, count=(4, 5, 8)), p, f"D_{s}"),
            R=check_rotation(numbers(entries, f"R_{s}", p, shape=(3, 3)), p, f"R_{s}"),
            T=numbers(entries, f"T_{s}", p, count=3),
            S=_size(entries, f"S_{s}", p),
            S_rect=_size(entries, f"S_rect_{s}", p),
            R_rect=check_rotation(numbers(entries, f"R_rect_{s}", p, shape=(3, 3)), p, f"R_rect_{s}"),
            P_rect=_projection(numbers(entries, f"P_rect_{s}", p, shape=(3, 4)), p, f"P_rect_{s}"),
        )
    corner = float(numbers(entries, "corner_dist", p, count=1)[0]) if "corner_dist" in entries else None
    return KittiRawCamToCam(
        cameras=cameras, calib_time=entries.get("calib_time", ""), corner_dist=corner, path=p
    )


def write_kitti_raw_cam_to_cam(path: str | Path, calib: KittiRawCamToCam) -> None:
    """Write a KITTI raw calib_cam_to_cam.txt atomically."""
    lines = [f"calib_time: {calib.calib_time or 'unknown'}"]
    if calib.corner_dist is not None:
        lines.append(f"corner_dist: {calib.corner_dist:.6e}")
    for i, c in sorted(calib.cameras.items()):
        s = f"{i:02d}"
        lines += [
            f"S_{s}: {format_numbers(np.array(c.S), '{:.6e}')}",
            f"K_{s}: {format_numbers(c.K, '{:.6e}')}",
            f"D_{s}: {format_numbers(c.D, '{:.6e}')}",
            f"R_{s}: {format_numbers(c.R, '{:.6e}')}",
            f"T_{s}: {format_numbers(c.T, '{:.6e}')}",
            f"S_rect_{s}: {format_numbers(np.array(c.S_rect), '{:.6e}')}",
            f"R_rect_{s}: {format_numbers(c.R_rect, '{:.6e}')}",
            f"P_rect_{s}: {format_numbers(c.P_rect, '{:.6e}')}",
        ]
    atomic_write_text(path, "\n".join(lines) + "\n")


@dataclass(frozen=True, eq=False)
class KittiRawRigid(ArrayValue):
    """KITTI raw ``calib_velo_to_cam.txt`` or ``calib_imu_to_velo.txt``: T (4, 4) from R and T."""

    T: np.ndarray
    calib_time: str = ""
    delta_f: np.ndarray | None = None
    delta_c: np.ndarray | None = None
    path: Path | None = field(default=None, compare=False)


def read_kitti_raw_rigid(path: str | Path) -> KittiRawRigid:
    """Read a KITTI raw rigid-transform file (R: 9 values, T: 3 values, optional delta_f, delta_c)."""
    p = Path(path)
    entries = read_key_values(p)
    R = check_rotation(numbers(entries, "R", p, shape=(3, 3)), p, "R")
    t = numbers(entries, "T", p, count=3)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    df = numbers(entries, "delta_f", p, count=2) if "delta_f" in entries else None
    dc = numbers(entries, "delta_c", p, count=2) if "delta_c" in entries else None
    return KittiRawRigid(T=T, calib_time=entries.get("calib_time", ""), delta_f=df, delta_c=dc, path=p)


def write_kitti_raw_rigid(path: str | Path, calib: KittiRawRigid) -> None:
    """Write a KITTI raw rigid-transform file atomically."""
    lines = [
        f"calib_time: {calib.calib_time or 'unknown'}",
        f"R: {format_numbers(calib.T[:3, :3], '{:.6e}')}",
        f"T: {format_numbers(calib.T[:3, 3], '{:.6e}')}",
    ]
    if calib.delta_f is not None:
        lines.append(f"delta_f: {format_numbers(calib.delta_f, '{:.6e}')}")
    if calib.delta_c is not None:
        lines.append(f"delta_c: {format_numbers(calib.delta_c, '{:.6e}')}")
    atomic_write_text(path, "\n".join(lines) + "\n")
