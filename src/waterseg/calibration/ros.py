"""ROS CameraInfo YAML, as written by camera_calibration_parsers (ROS 1 and ROS 2).

Keys: image_width, image_height, camera_name, camera_matrix, distortion_model,
distortion_coefficients, rectification_matrix, projection_matrix (each matrix a mapping with
rows, cols, data). Supported distortion models: plumb_bob (5), rational_polynomial (8) and none.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from waterseg._yaml import YAMLTooLarge, load_bounded
from waterseg.calibration._parse import (
    check_camera_matrix,
    check_distortion,
    check_image_size,
    check_rotation,
    numbers,
    read_text,
)
from waterseg.errors import CalibrationError
from waterseg.io import atomic_write_text
from waterseg.types import ArrayValue, CameraIntrinsics, StereoCalibration

__all__ = ["RosCameraInfo", "read_ros_camera_info", "stereo_from_ros", "write_ros_camera_info"]

_MODELS = {"plumb_bob": (5,), "rational_polynomial": (8,), "none": (0,), "": (0,)}


@dataclass(frozen=True, eq=False)
class RosCameraInfo(ArrayValue):
    """sensor_msgs/CameraInfo as stored in YAML. K, R (3, 3); P (3, 4); D (n,)."""

    image_size: tuple[int, int]
    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    P: np.ndarray
    distortion_model: str = "plumb_bob"
    camera_name: str = "camera"
    path: Path | None = field(default=None, compare=False)

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The raw camera (K, D)."""
        return CameraIntrinsics(K=self.K, image_size=self.image_size, distortion=self.D)

    @property
    def rectified(self) -> CameraIntrinsics:
        """The rectified camera (K = P[:, :3], no distortion)."""
        return CameraIntrinsics(K=self.P[:, :3], image_size=self.image_size)


def _matrix(doc: dict[str, Any], key: str, path: Path, shape: tuple[int, ...] | None) -> np.ndarray:
    if key not in doc:
        raise CalibrationError("missing", path, key)
    node = doc[key]
    if not isinstance(node, dict) or "data" not in node:
        raise CalibrationError("expected a mapping with rows, cols and data", path, key)
    rows, cols = node.get("rows"), node.get("cols")
    if shape is None:
        if not isinstance(rows, int) or not isinstance(cols, int):
            raise CalibrationError("needs integer rows and cols", path, key)
        shape = (rows * cols,)
    elif isinstance(rows, int) and isinstance(cols, int) and rows * cols != int(np.prod(shape)):
        raise CalibrationError(
            f"expected {' x '.join(map(str, shape))} values, got rows x cols = {rows} x {cols}", path, key
        )
    return numbers({key: node["data"]}, key, path, shape=shape)


def read_ros_camera_info(path: str | Path) -> RosCameraInfo:
    """Read a camera_calibration_parsers CameraInfo YAML file."""
    p = Path(path)
    try:
        doc = load_bounded(read_text(p))
    except YAMLTooLarge as exc:
        raise CalibrationError(str(exc), p) from None
    except RecursionError:
        raise CalibrationError("nested too deeply", p) from None
    except yaml.YAMLError as exc:
        raise CalibrationError(f"invalid YAML: {getattr(exc, 'problem', exc)}", p) from None
    if not isinstance(doc, dict):
        raise CalibrationError("expected a mapping (ROS CameraInfo YAML)", p)
    w = numbers(doc, "image_width", p, count=1)[0]
    h = numbers(doc, "image_height", p, count=1)[0]
    size = check_image_size(float(w), float(h), p, "image_width")
    model = str(doc.get("distortion_model", "plumb_bob"))
    if model not in _MODELS:
        raise CalibrationError(
            f"distortion model {model!r} is not supported (plumb_bob, rational_polynomial, none)",
            p,
            "distortion_model",
        )
    D = _matrix(doc, "distortion_coefficients", p, None) if "distortion_coefficients" in doc else np.zeros(0)
    if model in ("none", "") and D.size:
        model = "plumb_bob" if D.size == 5 else model
    if D.size not in (0, 4, 5, 8):
        raise CalibrationError(
            f"expected 0, 4, 5 or 8 coefficients, got {D.size}", p, "distortion_coefficients"
        )
    D = check_distortion(D, p, "distortion_coefficients")
    K = check_camera_matrix(_matrix(doc, "camera_matrix", p, (3, 3)), p, "camera_matrix")
    R = (
        check_rotation(_matrix(doc, "rectification_matrix", p, (3, 3)), p, "rectification_matrix")
        if "rectification_matrix" in doc
        else np.eye(3)
    )
    P = (
        _matrix(doc, "projection_matrix", p, (3, 4))
        if "projection_matrix" in doc
        else np.column_stack([K, np.zeros(3)])
    )
    check_camera_matrix(P[:, :3], p, "projection_matrix")
    return RosCameraInfo(
        image_size=size,
        K=K,
        D=D,
        R=R,
        P=P,
        distortion_model=model,
        camera_name=str(doc.get("camera_name", "camera")),
        path=p,
    )


def _yaml_matrix(key: str, value: np.ndarray, rows: int, cols: int) -> str:
    data = ", ".join(f"{float(v):.10g}" for v in np.asarray(value).ravel())
    return f"{key}:\n  rows: {rows}\n  cols: {cols}\n  data: [{data}]\n"


def write_ros_camera_info(path: str | Path, info: RosCameraInfo) -> None:
    """Write a CameraInfo YAML file as camera_calibration_parsers does, atomically."""
    text = (
        f"image_width: {info.image_size[0]}\n"
        f"image_height: {info.image_size[1]}\n"
        f"camera_name: {info.camera_name}\n"
        + _yaml_matrix("camera_matrix", info.K, 3, 3)
        + f"distortion_model: {info.distortion_model}\n"
        + _yaml_matrix("distortion_coefficients", info.D, 1, info.D.size)
        + _yaml_matrix("rectification_matrix", info.R, 3, 3)
        + _yaml_matrix("projection_matrix", info.P, 3, 4)
    )
    atomic_write_text(path, text)


def stereo_from_ros(left: RosCameraInfo, right: RosCameraInfo) -> StereoCalibration:
    """A rectified stereo pair from the left and right CameraInfo (ROS stereo_image_proc convention).

    The right projection holds Tx = -fx * baseline in P[0, 3].
    """
    fx = float(right.P[0, 0])
    baseline = -float(right.P[0, 3]) / fx + float(left.P[0, 3]) / float(left.P[0, 0])
    if baseline <= 0:
        raise CalibrationError(
            f"right projection_matrix gives no positive baseline (P[0, 3] = {right.P[0, 3]:g})",
            right.path,
            "projection_matrix",
        )
    return StereoCalibration.from_rectified(left.P[:, :3], baseline, left.image_size)
