"""A human summary of any calibration waterseg reads (``waterseg calib show``): image size, focal length
and principal point, the stereo baseline, and the LiDAR-to-camera translation and rotation."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from waterseg.calibration.kitti import (
    KittiObjectCalibration,
    KittiRawCamToCam,
    KittiRawRigid,
    KittiRoadCalibration,
)
from waterseg.calibration.plain import PlainCalibration
from waterseg.calibration.ros import RosCameraInfo
from waterseg.types import CameraIntrinsics, LidarCameraCalibration, StereoCalibration

__all__ = ["rotation_summary", "summary_lines"]


def _size(size: tuple[int, int] | None) -> str:
    return f"{size[0]} x {size[1]} px" if size is not None else "not in the file (the images decide)"


def _camera(K: np.ndarray, name: str = "camera") -> str:
    K = np.asarray(K, float)
    return (
        f"{name}: focal {K[0, 0]:.2f} x {K[1, 1]:.2f} px, principal point ({K[0, 2]:.2f}, {K[1, 2]:.2f}) px"
    )


def rotation_summary(R: np.ndarray) -> str:
    """A rotation as its angle about an axis, and as roll / pitch / yaw (x, y, z Euler, degrees)."""
    R = np.asarray(R, float)
    angle = math.degrees(math.acos(float(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    norm = float(np.linalg.norm(axis))
    axis_s = (
        f" about ({axis[0] / norm:+.3f}, {axis[1] / norm:+.3f}, {axis[2] / norm:+.3f})" if norm > 1e-9 else ""
    )
    roll = math.degrees(math.atan2(R[2, 1], R[2, 2]))
    pitch = math.degrees(math.asin(float(np.clip(-R[2, 0], -1, 1))))
    yaw = math.degrees(math.atan2(R[1, 0], R[0, 0]))
    return f"{angle:.3f} deg{axis_s} (x / y / z Euler: {roll:+.3f}, {pitch:+.3f}, {yaw:+.3f} deg)"


def _translation(t: np.ndarray) -> str:
    t = np.asarray(t, float).ravel()
    return f"({t[0]:+.4f}, {t[1]:+.4f}, {t[2]:+.4f}) m, |t| = {float(np.linalg.norm(t)):.4f} m"


def _lidar(T: np.ndarray, frame: str) -> list[str]:
    """LiDAR -> camera transform lines, and where the LiDAR sits in the camera frame."""
    T = np.asarray(T, float)
    origin = -T[:3, :3].T @ T[:3, 3]
    return [
        f"LiDAR to {frame}: translation {_translation(T[:3, 3])}",
        f"LiDAR to {frame}: rotation {rotation_summary(T[:3, :3])}",
        f"the LiDAR in the {frame} frame at ({origin[0]:+.3f}, {origin[1]:+.3f}, {origin[2]:+.3f}) m "
        "(x right, y down, z forward)",
    ]


def _stereo(s: StereoCalibration) -> list[str]:
    lines = [
        f"image size: {_size(s.image_size)}",
        _camera(s.left.K, "left camera"),
        _camera(s.right.K, "right camera"),
        f"baseline: {s.baseline:.4f} m",
        f"left to right camera: translation {_translation(s.T)}",
        f"left to right camera: rotation {rotation_summary(s.R)}",
        f"distortion: left {len(s.left.distortion)} / right {len(s.right.distortion)} coefficients",
    ]
    if s.P1 is not None:
        lines.append(_camera(s.P1[:, :3], "rectified left camera"))
    return lines


def summary_lines(calib: Any) -> list[str]:
    """The summary of a calibration object (any type :func:`waterseg.calibration.load` returns)."""
    if isinstance(calib, StereoCalibration):
        return _stereo(calib)
    if isinstance(calib, LidarCameraCalibration):
        return [
            f"image size: {_size(calib.image_size)}",
            _camera(calib.P[:, :3]),
            *_lidar(calib.T_cam_lidar, "camera"),
        ]
    if isinstance(calib, CameraIntrinsics):
        return [
            f"image size: {_size(calib.image_size)}",
            _camera(calib.K),
            f"distortion: {len(calib.distortion)} coefficients",
        ]
    if isinstance(calib, RosCameraInfo):
        return [
            f"image size: {_size(calib.image_size)}",
            _camera(calib.K),
            _camera(calib.P[:, :3], "rectified (P)"),
            f"distortion: {calib.distortion_model}, {len(calib.D)} coefficients",
            f"stereo baseline from P: {-calib.P[0, 3] / calib.P[0, 0]:.4f} m"
            if calib.P[0, 3]
            else "P has no baseline (a left or mono camera)",
        ]
    if isinstance(calib, KittiObjectCalibration):
        kind = "KITTI road" if isinstance(calib, KittiRoadCalibration) else "KITTI object"
        lines = [
            f"{kind}: rectified cameras 0-3 (image size: not in the file)",
            _camera(calib.P[2][:, :3], "camera 2 (left colour)"),
            f"baseline cameras 2-3: {calib.baseline(2, 3):.4f} m, cameras 0-1: {calib.baseline(0, 1):.4f} m",
            *_lidar(calib.rect_from_velo(), "rectified camera 0"),
        ]
        if isinstance(calib, KittiRoadCalibration):
            p = calib.road_plane()
            lines.append(
                f"road plane (rectified camera 0): normal ({p.normal[0]:+.4f}, {p.normal[1]:+.4f}, {p.normal[2]:+.4f}), camera height {p.height:.3f} m"
            )
        return lines
    if isinstance(calib, KittiRawCamToCam):
        lines = [f"KITTI raw cameras {sorted(calib.cameras)}"]
        for c in sorted(calib.cameras):
            cam = calib.rectified_camera(c)
            lines.append(f"camera {c}: {_size(cam.image_size)}; " + _camera(cam.K, "rectified"))
        if {2, 3} <= calib.cameras.keys():
            lines.append(f"baseline cameras 2-3: {calib.stereo(2, 3).baseline:.4f} m")
        return lines
    if isinstance(calib, KittiRawRigid):
        return [
            f"rigid transform: translation {_translation(calib.T[:3, 3])}",
            f"rigid transform: rotation {rotation_summary(calib.T[:3, :3])}",
        ]
    if isinstance(calib, PlainCalibration):
        lines = [f"image size: {_size(calib.image_size)}", _camera(calib.K)]
        if calib.is_stereo:
            assert calib.K2 is not None
            lines += [_camera(calib.K2, "second camera"), f"baseline: {float(np.linalg.norm(calib.T)):.4f} m"]
            lines += [
                f"camera to second camera: translation {_translation(calib.T)}",
                f"camera to second camera: rotation {rotation_summary(calib.R)}",
            ]
        else:
            lines += _lidar(calib.transform, "camera")
        return lines
    return [f"a {type(calib).__name__} (no summary; see --json)"]
