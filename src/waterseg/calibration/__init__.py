"""Calibration readers and writers, with format detection.

======================  ==========================================  ===============================
format name             files                                       :func:`load` returns
======================  ==========================================  ===============================
``opencv-yaml``         MODD2 / MODS ``calibration.yaml``            StereoCalibration (metres)
``kitti-object``        KITTI object / tracking ``calib/*.txt``      KittiObjectCalibration
``kitti-road``          KITTI road ``calib/*.txt``                   KittiRoadCalibration
``kitti-raw-cam``       KITTI raw ``calib_cam_to_cam.txt``           KittiRawCamToCam
``kitti-raw-rigid``     KITTI raw ``calib_velo_to_cam.txt`` etc.     KittiRawRigid
``ros-camera-info``     ROS CameraInfo YAML                          RosCameraInfo
``plain``               plain K / R / T text                         PlainCalibration
======================  ==========================================  ===============================

:func:`load_stereo` and :func:`load_lidar_camera` convert whatever they are given to the common
types. Every malformed file raises :class:`~waterseg.errors.CalibrationError` naming the file,
the key and the problem.

Layer: building blocks. It imports from its own layer and the ones below (core); never from above
(tests/test_architecture.py's LAYERS).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2

from waterseg.calibration._parse import read_text
from waterseg.calibration.kitti import (
    KittiObjectCalibration,
    KittiRawCamera,
    KittiRawCamToCam,
    KittiRawRigid,
    KittiRoadCalibration,
    read_kitti_object,
    read_kitti_raw_cam_to_cam,
    read_kitti_raw_rigid,
    read_kitti_road,
    write_kitti_object,
    write_kitti_raw_cam_to_cam,
    write_kitti_raw_rigid,
)
from waterseg.calibration.opencv_yaml import (
    read_opencv_stereo,
    read_opencv_yaml,
    write_opencv_stereo,
    write_opencv_yaml,
)
from waterseg.calibration.plain import PlainCalibration, read_plain, write_plain
from waterseg.calibration.ros import (
    RosCameraInfo,
    read_ros_camera_info,
    stereo_from_ros,
    write_ros_camera_info,
)
from waterseg.errors import CalibrationError, ConfigError
from waterseg.registry import Registry
from waterseg.types import LidarCameraCalibration, StereoCalibration

__all__ = [
    "FORMATS",
    "KittiObjectCalibration",
    "KittiRawCamToCam",
    "KittiRawCamera",
    "KittiRawRigid",
    "KittiRoadCalibration",
    "PlainCalibration",
    "RosCameraInfo",
    "detect_format",
    "load",
    "load_lidar_camera",
    "load_stereo",
    "read_kitti_object",
    "read_kitti_raw_cam_to_cam",
    "read_kitti_raw_rigid",
    "read_kitti_road",
    "read_opencv_stereo",
    "read_opencv_yaml",
    "read_plain",
    "read_ros_camera_info",
    "stereo_from_ros",
    "write_kitti_object",
    "write_kitti_raw_cam_to_cam",
    "write_kitti_raw_rigid",
    "write_opencv_stereo",
    "write_opencv_yaml",
    "write_plain",
    "write_ros_camera_info",
]

#: Format name -> reader.
FORMATS: Registry[Callable[[Path], Any]] = Registry(
    "format",
    {
        "opencv-yaml": read_opencv_stereo,
        "kitti-object": read_kitti_object,
        "kitti-road": read_kitti_road,
        "kitti-raw-cam": read_kitti_raw_cam_to_cam,
        "kitti-raw-rigid": read_kitti_raw_rigid,
        "ros-camera-info": read_ros_camera_info,
        "plain": read_plain,
    },
    entry_points="waterseg.calibration_formats",
)

_KEY = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*:", re.MULTILINE)


def detect_format(path: str | Path) -> str:
    """Name of the calibration format of ``path``, decided from its content."""
    p = Path(path)
    text = read_text(p)
    head = text[:4096]
    if head.lstrip().startswith("%YAML") or "opencv-matrix" in head:
        return "opencv-yaml"
    keys = set(_KEY.findall(text))
    if {"camera_matrix", "image_width"} <= keys:
        return "ros-camera-info"
    if {"P0", "P1", "P2", "P3"} <= keys and keys & {"Tr_velo_to_cam", "Tr_velo_cam"}:
        return "kitti-road" if "Tr_cam_to_road" in keys else "kitti-object"
    if any(re.fullmatch(r"P_rect_\d\d", k) for k in keys) or any(re.fullmatch(r"K_\d\d", k) for k in keys):
        return "kitti-raw-cam"
    if {"R", "T"} <= keys and keys & {"calib_time", "delta_f", "delta_c"}:
        return "kitti-raw-rigid"
    if {"M1", "M2", "R", "T"} <= keys:
        return "opencv-yaml"
    if keys & {"K", "K1"}:
        return "plain"
    # nothing matched: name the most likely format and the keys it lacks
    best = max(_SIGNATURES, key=lambda kv: (len(keys & kv[1]) / len(kv[1]), -len(kv[1])))
    have = keys & best[1]
    if have:
        missing = ", ".join(sorted(best[1] - keys))
        raise CalibrationError(
            f"looks like a {best[0]} calibration but lacks {missing}", p, sorted(best[1] - keys)[0]
        )
    raise CalibrationError(
        "unrecognised calibration format (expected OpenCV YAML, KITTI object/road/raw, ROS CameraInfo "
        "or plain K/R/T text)",
        p,
    )


#: (format, the keys that identify it) for naming what an unrecognised file lacks
_SIGNATURES: tuple[tuple[str, set[str]], ...] = (
    ("kitti-object", {"P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam"}),
    ("kitti-road", {"P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_cam_to_road"}),
    ("ros-camera-info", {"camera_matrix", "image_width", "image_height", "distortion_coefficients"}),
    ("opencv-yaml", {"M1", "M2", "D1", "D2", "R", "T", "imageSize"}),
    ("kitti-raw-rigid", {"R", "T", "calib_time"}),
)


def load(path: str | Path, format: str | None = None) -> Any:
    """Read a calibration file; ``format`` (a key of :data:`FORMATS`) overrides detection."""
    p = Path(path)
    name = format or detect_format(p)
    try:
        reader = FORMATS.lookup(name)
    except ConfigError as exc:
        raise CalibrationError(str(exc), p) from None
    try:
        return reader(p)
    except CalibrationError:
        raise
    except RecursionError:
        raise CalibrationError("nested too deeply", p) from None
    except (ValueError, TypeError, OverflowError, ArithmeticError, KeyError, IndexError, cv2.error) as exc:
        # any other failure of a malformed file is still a calibration error naming the file
        raise CalibrationError(
            f"malformed {name} calibration ({type(exc).__name__}: {str(exc)[:200]})", p
        ) from None


def load_stereo(
    path: str | Path, image_size: tuple[int, int] | None = None, format: str | None = None
) -> StereoCalibration:
    """A StereoCalibration from any format that describes a pair.

    KITTI object/road files give the rectified pair of cameras 2 and 3 (``image_size`` needed);
    KITTI raw gives the raw colour pair 2-3 (or the grey pair 0-1); plain files need K1, K2, R, T.
    """
    p = Path(path)
    calib = load(p, format)
    if isinstance(calib, StereoCalibration):
        return calib
    if isinstance(calib, KittiObjectCalibration):
        if image_size is None:
            raise ValueError(f"{p}: KITTI object calibrations hold no image size; pass image_size")
        return calib.stereo(image_size)
    if isinstance(calib, KittiRawCamToCam):
        pair = (2, 3) if {2, 3} <= calib.cameras.keys() else (0, 1)
        return calib.stereo(*pair)
    if isinstance(calib, PlainCalibration):
        return calib.stereo()
    raise CalibrationError(f"a {type(calib).__name__} does not describe a stereo pair", p)


def load_lidar_camera(
    path: str | Path, camera: int = 2, image_size: tuple[int, int] | None = None, format: str | None = None
) -> LidarCameraCalibration:
    """A LidarCameraCalibration from a KITTI object/road file (camera ``camera``) or a plain file.

    A plain file gives K (with D), and R, T as the LiDAR -> camera extrinsic.
    """
    p = Path(path)
    calib = load(p, format)
    if isinstance(calib, KittiObjectCalibration):
        return calib.lidar_camera(camera, image_size)
    if isinstance(calib, PlainCalibration):
        import numpy as np

        P = np.column_stack([calib.K, np.zeros(3)])
        try:
            return LidarCameraCalibration(
                P=P,
                T_cam_lidar=calib.transform,
                image_size=image_size or calib.image_size,
                distortion=calib.D,
            )
        except ValueError as exc:
            raise CalibrationError(str(exc), p) from None
    raise CalibrationError(f"a {type(calib).__name__} does not describe a LiDAR-camera pair", p)
