"""OpenCV FileStorage YAML, as MODD2 and MODS ship their stereo calibrations.

Keys: M1, D1 (left camera matrix and distortion), M2, D2 (right), R, T (left -> right, X_r = R X_l + T),
imageSize (width, height); optionally R1, R2, P1, P2, Q (a stored rectification).

Units: MODD2 stores T in **millimetres**. waterseg works in metres, so ``translation_unit="auto"``
(the default) reads T as millimetres when |T| > 10 (no boat stereo rig has a 10 m baseline) and as
metres otherwise; pass "mm" or "m" to decide explicitly. A stored rectification is kept and its
translation terms (P2[:, 3], Q's last row) are rescaled to metres consistently.

The file is parsed with PyYAML's safe loader (the ``%YAML:1.0`` directive and ``!!opencv-matrix``
tags that OpenCV writes are understood), so errors can name the key that is wrong.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from waterseg._yaml import SAFE_LOADER, YAMLTooLarge, load_bounded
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
from waterseg.types import CameraIntrinsics, StereoCalibration

__all__ = ["read_opencv_stereo", "read_opencv_yaml", "write_opencv_stereo", "write_opencv_yaml"]

TranslationUnit = Literal["auto", "mm", "m"]
_MM_THRESHOLD = 10.0


class _OpenCVMatrix(dict[str, Any]):
    """Marker for a mapping tagged !!opencv-matrix."""


class _Loader(SAFE_LOADER):
    pass


def _construct_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> _OpenCVMatrix:
    return _OpenCVMatrix(loader.construct_mapping(node, deep=True))  # type: ignore[arg-type]


for _tag in ("tag:yaml.org,2002:opencv-matrix", "!opencv-matrix", "tag:yaml.org,2002:opencv-nd-matrix"):
    _Loader.add_constructor(_tag, _construct_matrix)

_DIRECTIVE = re.compile(r"^\s*%YAML[:\s]\s*\d+\.\d+\s*$", re.MULTILINE)


def read_opencv_yaml(path: str | Path) -> dict[str, Any]:
    """Parse an OpenCV FileStorage YAML file into a dict; matrices become float64 arrays."""
    p = Path(path)
    text = _DIRECTIVE.sub("", read_text(p), count=1)
    try:
        doc = load_bounded(text, _Loader)
    except YAMLTooLarge as exc:
        raise CalibrationError(str(exc), p) from None
    except RecursionError:
        raise CalibrationError("nested too deeply", p) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise CalibrationError(f"invalid YAML{where}: {getattr(exc, 'problem', exc)}", p) from None
    if not isinstance(doc, dict):
        raise CalibrationError("expected a mapping of keys (OpenCV FileStorage YAML)", p)
    return {str(k): (_matrix(v, p, str(k)) if isinstance(v, _OpenCVMatrix) else v) for k, v in doc.items()}


_MAX_DIM = 64  # no calibration matrix has a side longer than this


def _matrix(node: dict[str, Any], path: Path, key: str) -> np.ndarray:
    if "sizes" in node:
        sizes = node["sizes"]
        if (
            not isinstance(sizes, list)
            or not sizes
            or not all(isinstance(s, int) and not isinstance(s, bool) and 0 < s <= _MAX_DIM for s in sizes)
        ):
            raise CalibrationError(f"'sizes' must be a list of integers in 1..{_MAX_DIM}", path, key)
        shape = tuple(sizes)
    else:
        rows, cols = node.get("rows"), node.get("cols")
        if not all(
            isinstance(v, int) and not isinstance(v, bool) and 0 < v <= _MAX_DIM for v in (rows, cols)
        ):
            raise CalibrationError(f"matrix needs integer 'rows' and 'cols' in 1..{_MAX_DIM}", path, key)
        shape = (int(rows), int(cols))  # type: ignore[arg-type]
    if "data" not in node:
        raise CalibrationError("matrix has no 'data'", path, key)
    data = node["data"]
    if not isinstance(data, list):
        data = [data]
    return numbers({key: data}, key, path, shape=shape)


def _get(
    doc: dict[str, Any], key: str, path: Path, shape: tuple[int, ...], aliases: tuple[str, ...] = ()
) -> np.ndarray:
    for k in (key, *aliases):
        if k in doc:
            value = doc[k]
            if isinstance(value, np.ndarray):
                if value.size != int(np.prod(shape)):
                    raise CalibrationError(
                        f"expected {int(np.prod(shape))} values, got {value.size}", path, k
                    )
                return value.reshape(shape)
            return numbers({k: value}, k, path, shape=shape)
    raise CalibrationError("missing", path, key)


def _distortion(doc: dict[str, Any], key: str, path: Path) -> np.ndarray:
    if key not in doc:
        raise CalibrationError("missing", path, key)
    value = doc[key]
    arr = value.ravel() if isinstance(value, np.ndarray) else numbers({key: value}, key, path)
    if arr.size in (4, 5, 8):
        return check_distortion(arr, path, key)
    if arr.size in (12, 14) and not np.any(arr[8:]):
        return check_distortion(arr[:8], path, key)  # thin-prism / tilt terms present but zero
    raise CalibrationError(f"expected 4, 5 or 8 distortion coefficients, got {arr.size}", path, key)


def _image_size(doc: dict[str, Any], path: Path) -> tuple[int, int]:
    for key in ("imageSize", "image_size", "ImageSize"):
        if key in doc:
            value = doc[key]
            arr = value.ravel() if isinstance(value, np.ndarray) else numbers({key: value}, key, path)
            if arr.size != 2:
                raise CalibrationError(f"expected two values (width, height), got {arr.size}", path, key)
            return check_image_size(float(arr[0]), float(arr[1]), path, key)
    if "image_width" in doc and "image_height" in doc:
        w = numbers(doc, "image_width", path, count=1)[0]
        h = numbers(doc, "image_height", path, count=1)[0]
        return check_image_size(float(w), float(h), path, "image_width")
    raise CalibrationError("missing (the image size, width then height)", path, "imageSize")


def _unit_scale(T: np.ndarray, unit: TranslationUnit, path: Path) -> float:
    if unit == "mm":
        return 1e-3
    if unit == "m":
        return 1.0
    if unit != "auto":
        raise ValueError(f"translation_unit must be 'auto', 'mm' or 'm', got {unit!r}")
    return 1e-3 if float(np.linalg.norm(T)) > _MM_THRESHOLD else 1.0


def read_opencv_stereo(path: str | Path, translation_unit: TranslationUnit = "auto") -> StereoCalibration:
    """Read a MODD2/MODS-style stereo calibration (OpenCV YAML) as a StereoCalibration in metres."""
    p = Path(path)
    doc = read_opencv_yaml(p)
    size = _image_size(doc, p)
    M1 = check_camera_matrix(_get(doc, "M1", p, (3, 3), ("K1", "cameraMatrix1")), p, "M1")
    M2 = check_camera_matrix(_get(doc, "M2", p, (3, 3), ("K2", "cameraMatrix2")), p, "M2")
    D1 = _distortion(doc, "D1", p)
    D2 = _distortion(doc, "D2", p)
    R = check_rotation(_get(doc, "R", p, (3, 3)), p, "R")
    T = _get(doc, "T", p, (3,))
    if not np.any(T):
        raise CalibrationError("baseline is zero", p, "T")
    s = _unit_scale(T, translation_unit, p)
    rect: dict[str, np.ndarray | None] = {"R1": None, "R2": None, "P1": None, "P2": None, "Q": None}
    if all(k in doc for k in rect):
        rect["R1"] = check_rotation(_get(doc, "R1", p, (3, 3)), p, "R1")
        rect["R2"] = check_rotation(_get(doc, "R2", p, (3, 3)), p, "R2")
        P1 = _get(doc, "P1", p, (3, 4)).copy()
        P2 = _get(doc, "P2", p, (3, 4)).copy()
        for name, Pm in (("P1", P1), ("P2", P2)):  # a stored rectification is used as it is: check it now
            check_camera_matrix(Pm[:, :3], p, name)
        Q = _get(doc, "Q", p, (4, 4)).copy()
        P1[:, 3] *= s
        P2[:, 3] *= s
        Q[3, :] /= s
        rect.update(P1=P1, P2=P2, Q=Q)
    try:
        return StereoCalibration(
            left=CameraIntrinsics(K=M1, image_size=size, distortion=D1),
            right=CameraIntrinsics(K=M2, image_size=size, distortion=D2),
            R=R,
            T=T * s,
            **rect,
        )
    except ValueError as exc:
        raise CalibrationError(str(exc), p) from None


def _yaml_matrix(name: str, value: np.ndarray) -> str:
    arr = np.atleast_2d(np.asarray(value, dtype=np.float64))
    data = ", ".join(f"{float(v):.16e}" for v in arr.ravel())
    return f"{name}: !!opencv-matrix\n   rows: {arr.shape[0]}\n   cols: {arr.shape[1]}\n   dt: d\n   data: [ {data} ]\n"


def write_opencv_yaml(path: str | Path, entries: dict[str, Any]) -> None:
    """Write arrays (as !!opencv-matrix) and scalars/lists in OpenCV FileStorage YAML 1.0, atomically."""
    parts = ["%YAML:1.0\n---\n"]
    for key, value in entries.items():
        if isinstance(value, np.ndarray):
            parts.append(_yaml_matrix(key, value))
        elif isinstance(value, (list, tuple)):
            parts.append(f"{key}: [ {', '.join(str(v) for v in value)} ]\n")
        else:
            parts.append(f"{key}: {value}\n")
    atomic_write_text(path, "".join(parts))


def write_opencv_stereo(
    path: str | Path,
    calib: StereoCalibration,
    translation_unit: Literal["mm", "m"] = "mm",
    include_rectification: bool = True,
) -> None:
    """Write a stereo calibration in the MODD2 layout (T in millimetres by default)."""
    s = 1e3 if translation_unit == "mm" else 1.0
    entries: dict[str, Any] = {
        "imageSize": list(calib.image_size),
        "M1": calib.left.K,
        "D1": calib.left.distortion if calib.left.has_distortion else np.zeros(5),
        "M2": calib.right.K,
        "D2": calib.right.distortion if calib.right.has_distortion else np.zeros(5),
        "R": calib.R,
        "T": calib.T.reshape(3, 1) * s,
    }
    if include_rectification:
        assert calib.P1 is not None and calib.P2 is not None and calib.Q is not None
        P1, P2, Q = calib.P1.copy(), calib.P2.copy(), calib.Q.copy()
        P1[:, 3] *= s
        P2[:, 3] *= s
        Q[3, :] /= s
        entries.update(R1=calib.R1, R2=calib.R2, P1=P1, P2=P2, Q=Q)
    write_opencv_yaml(path, entries)
