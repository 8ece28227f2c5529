"""Plain matrix text files: ``KEY: values`` with values on the same or the following lines.

Single camera::

    K: fx 0 cx
       0 fy cy
       0 0 1
    D: k1 k2 p1 p2 k3          # optional (OpenCV order)
    image_size: 1280 960       # width height
    R: 1 0 0 0 1 0 0 0 1       # optional extrinsic: X_cam = R X_ref + T
    T: 0 0 0                   # optional, metres

Stereo pair: K1, D1, K2, D2, R, T (left -> right, X_r = R X_l + T, metres) and image_size.
``#`` starts a comment.
"""

from __future__ import annotations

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
from waterseg.types import ArrayValue, CameraIntrinsics, StereoCalibration

__all__ = ["PlainCalibration", "read_plain", "write_plain"]


@dataclass(frozen=True, eq=False)
class PlainCalibration(ArrayValue):
    """K (3, 3), D (n,), R (3, 3), T (3,), optional second camera K2, D2, and image_size."""

    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    T: np.ndarray
    image_size: tuple[int, int] | None = None
    K2: np.ndarray | None = None
    D2: np.ndarray | None = None
    path: Path | None = field(default=None, compare=False)

    @property
    def is_stereo(self) -> bool:
        return self.K2 is not None

    @property
    def transform(self) -> np.ndarray:
        """(4, 4) [R | T]."""
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = self.R, self.T
        return out

    def _size(self) -> tuple[int, int]:
        if self.image_size is None:
            raise CalibrationError("missing (needed for a camera model)", self.path, "image_size")
        return self.image_size

    def intrinsics(self) -> CameraIntrinsics:
        return CameraIntrinsics(K=self.K, image_size=self._size(), distortion=self.D)

    def stereo(self) -> StereoCalibration:
        if self.K2 is None:
            raise CalibrationError("missing (not a stereo calibration)", self.path, "K2")
        d2 = self.D2 if self.D2 is not None else np.zeros(0)
        right = CameraIntrinsics(K=self.K2, image_size=self._size(), distortion=d2)
        try:
            return StereoCalibration(left=self.intrinsics(), right=right, R=self.R, T=self.T)
        except ValueError as exc:
            raise CalibrationError(str(exc), self.path, "T") from None


def read_plain(path: str | Path) -> PlainCalibration:
    """Read a plain K/R/T text file (see the module docstring for the layout)."""
    p = Path(path)
    e = read_key_values(p, multiline=True)
    stereo = "K1" in e or "K2" in e
    k1 = "K1" if stereo else "K"
    K = check_camera_matrix(numbers(e, k1, p, shape=(3, 3)), p, k1)
    d1 = "D1" if stereo else "D"
    D = check_distortion(numbers(e, d1, p, count=(0, 4, 5, 8)), p, d1) if d1 in e else np.zeros(0)
    R = check_rotation(numbers(e, "R", p, shape=(3, 3)), p, "R") if "R" in e or stereo else np.eye(3)
    T = numbers(e, "T", p, count=3) if "T" in e or stereo else np.zeros(3)
    size = None
    if "image_size" in e:
        w, h = numbers(e, "image_size", p, count=2)
        size = check_image_size(float(w), float(h), p, "image_size")
    K2 = D2 = None
    if stereo:
        K2 = check_camera_matrix(numbers(e, "K2", p, shape=(3, 3)), p, "K2")
        D2 = check_distortion(numbers(e, "D2", p, count=(0, 4, 5, 8)), p, "D2") if "D2" in e else np.zeros(0)
    unknown = sorted(set(e) - {"K", "D", "K1", "D1", "K2", "D2", "R", "T", "image_size"})
    if unknown:
        raise CalibrationError(f"unknown key(s) {', '.join(unknown)}", p, unknown[0])
    return PlainCalibration(K=K, D=D, R=R, T=T, image_size=size, K2=K2, D2=D2, path=p)


def _block(key: str, arr: np.ndarray) -> str:
    a = np.asarray(arr, dtype=np.float64)
    if a.ndim == 2:
        pad = " " * (len(key) + 2)
        rows = [format_numbers(r, "{:.10g}") for r in a]
        return f"{key}: {rows[0]}\n" + "".join(f"{pad}{r}\n" for r in rows[1:])
    return f"{key}: {format_numbers(a, '{:.10g}')}\n"


def write_plain(path: str | Path, calib: PlainCalibration) -> None:
    """Write a plain K/R/T text file atomically."""
    stereo = calib.K2 is not None
    text = "# waterseg plain calibration (metres; X_cam = R X_ref + T)\n"
    text += _block("K1" if stereo else "K", calib.K)
    if calib.D.size:
        text += _block("D1" if stereo else "D", calib.D)
    if calib.K2 is not None:
        text += _block("K2", calib.K2)
        if calib.D2 is not None and calib.D2.size:
            text += _block("D2", calib.D2)
    text += _block("R", calib.R) + _block("T", calib.T)
    if calib.image_size is not None:
        text += f"image_size: {calib.image_size[0]} {calib.image_size[1]}\n"
    atomic_write_text(path, text)
