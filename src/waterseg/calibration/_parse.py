"""Shared parsing helpers: every problem becomes a CalibrationError naming the file and the key."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from waterseg._checks import FOCAL_RANGE_PX, MAX_DISTORTION, MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE
from waterseg.errors import CalibrationError

__all__ = [
    "FOCAL_RANGE_PX",
    "MAX_DISTORTION",
    "MAX_IMAGE_PIXELS",
    "MAX_IMAGE_SIDE",
    "check_camera_matrix",
    "check_distortion",
    "check_image_size",
    "check_rotation",
    "format_numbers",
    "numbers",
    "read_key_values",
    "read_text",
]

ROTATION_TOL = 1e-4


#: no calibration file is larger than this (real ones are a few kB)
MAX_CALIBRATION_BYTES = 1 << 20


def read_text(path: str | Path) -> str:
    """The file's text; CalibrationError when missing, unreadable, over 1 MiB or not UTF-8 text."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_CALIBRATION_BYTES:
            raise CalibrationError(
                f"file is {size} bytes; a calibration is at most {MAX_CALIBRATION_BYTES} bytes", p
            )
        data = p.read_bytes()
    except FileNotFoundError:
        raise CalibrationError("file not found", p) from None
    except OSError as exc:
        raise CalibrationError(f"cannot read file ({exc.strerror})", p) from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise CalibrationError("not a text file (not valid UTF-8)", p) from None


def read_key_values(path: str | Path, multiline: bool = False) -> dict[str, str]:
    """Parse ``KEY: value`` lines (blank lines and ``#`` comments skipped).

    With ``multiline``, a line of numbers without a key continues the previous key's value.
    Duplicate keys and lines without a key raise CalibrationError.
    """
    p = Path(path)
    entries: dict[str, str] = {}
    last: str | None = None
    for lineno, raw in enumerate(read_text(p).splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        key, sep, rest = line.partition(":")
        key = key.strip()
        if sep and key and " " not in key and not _is_number(key):
            if key in entries:
                raise CalibrationError(f"appears twice (again on line {lineno})", p, key)
            entries[key] = rest.strip()
            last = key
        elif multiline and last is not None:
            entries[last] = f"{entries[last]} {line}"
        else:
            raise CalibrationError(f"line {lineno}: expected 'KEY: values', got {raw.strip()[:40]!r}", p)
    return entries


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def numbers(
    entries: Mapping[str, object],
    key: str,
    path: str | Path,
    count: int | tuple[int, ...] | None = None,
    shape: tuple[int, ...] | None = None,
) -> np.ndarray:
    """The finite float values of ``key``.

    ``entries[key]`` is a whitespace/comma separated string or a list of values. ``count`` is the
    allowed number(s) of values; ``shape`` reshapes (and implies the count).
    """
    if key not in entries:
        raise CalibrationError("missing", path, key)
    value = entries[key]
    tokens: list[object]
    if isinstance(value, str):
        tokens = list(value.replace(",", " ").replace("[", " ").replace("]", " ").split())
    elif isinstance(value, (list, tuple)):
        tokens = list(value)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        tokens = [value]
    else:
        raise CalibrationError(f"expected numbers, got {type(value).__name__}", path, key)
    out = []
    for tok in tokens:
        if isinstance(tok, bool):
            raise CalibrationError(f"{tok!r} is not a number", path, key)
        if isinstance(tok, str) and "_" in tok:  # float() reads "2_2_8.5" as 228.5: no calibration means that
            raise CalibrationError(f"{tok[:30]!r} is not a number", path, key)
        try:
            x = float(tok)  # type: ignore[arg-type]
        except OverflowError:
            raise CalibrationError(
                f"{str(tok)[:30]!r}... is too large to be a number here", path, key
            ) from None
        except (TypeError, ValueError):
            raise CalibrationError(f"{str(tok)[:30]!r} is not a number", path, key) from None
        if not math.isfinite(x):
            raise CalibrationError(f"value {tok!r} is not finite", path, key)
        out.append(x)
    allowed: tuple[int, ...] | None
    if shape is not None:
        allowed = (int(np.prod(shape)),)
    elif isinstance(count, int):
        allowed = (count,)
    else:
        allowed = count
    if allowed is not None and len(out) not in allowed:
        want = " or ".join(str(a) for a in allowed)
        raise CalibrationError(f"expected {want} values, got {len(out)}", path, key)
    arr = np.array(out, dtype=np.float64)
    return arr.reshape(shape) if shape is not None else arr


def check_rotation(R: np.ndarray, path: str | Path, key: str) -> np.ndarray:
    """Raise CalibrationError unless R (3, 3) is orthonormal with determinant +1."""
    if np.abs(R).max() > 2.0:  # no rotation entry exceeds 1; also keeps R^T R from overflowing
        raise CalibrationError("rotation is not orthonormal (an entry exceeds 1)", path, key)
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > ROTATION_TOL:
        raise CalibrationError(f"rotation is not orthonormal (max |R^T R - I| = {err:.2e})", path, key)
    det = float(np.linalg.det(R))
    if det < 0:
        raise CalibrationError(f"rotation has determinant {det:.4f} (a reflection)", path, key)
    return R


def check_camera_matrix(K: np.ndarray, path: str | Path, key: str) -> np.ndarray:
    """Raise CalibrationError unless K (3, 3) is a camera matrix that makes physical sense: focal lengths
    within :data:`FOCAL_RANGE_PX`, a principal point within a million pixels, last row 0 0 1."""
    if not np.all(np.isfinite(K)):
        raise CalibrationError("not a camera matrix (a value is not finite)", path, key)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0:
        raise CalibrationError("not a camera matrix (need fx, fy > 0 and last row 0 0 1)", path, key)
    lo, hi = FOCAL_RANGE_PX
    for name, f in (("fx", K[0, 0]), ("fy", K[1, 1])):
        if not lo <= f <= hi:
            raise CalibrationError(
                f"focal length {name} = {f:.6g} px is outside what a camera has ({lo:g} to {hi:g} px)",
                path,
                key,
            )
    if abs(K[0, 2]) > hi or abs(K[1, 2]) > hi or abs(K[0, 1]) > hi:
        raise CalibrationError("principal point or skew beyond a million pixels", path, key)
    return K


def check_distortion(D: np.ndarray, path: str | Path, key: str) -> np.ndarray:
    """Raise CalibrationError unless every distortion coefficient is finite and within
    :data:`MAX_DISTORTION`."""
    D = np.asarray(D, dtype=np.float64)
    if not np.all(np.isfinite(D)) or (D.size and float(np.abs(D).max()) > MAX_DISTORTION):
        worst = float(np.abs(np.nan_to_num(D, nan=np.inf)).max())
        raise CalibrationError(
            f"a distortion coefficient of magnitude {worst:.3g} is outside what a lens has (at most "
            f"{MAX_DISTORTION:g})",
            path,
            key,
        )
    return D


def check_image_size(w: float, h: float, path: str | Path, key: str) -> tuple[int, int]:
    """(width, height) as integers; CalibrationError unless both are positive integers, each side at most
    :data:`MAX_IMAGE_SIDE` and the area at most :data:`MAX_IMAGE_PIXELS`."""
    if not (math.isfinite(w) and math.isfinite(h)) or w <= 0 or h <= 0 or w != int(w) or h != int(h):
        raise CalibrationError(f"image size must be two positive integers, got {w:g} {h:g}", path, key)
    w, h = int(w), int(h)
    if w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE or w * h > MAX_IMAGE_PIXELS:
        raise CalibrationError(
            f"image size {w}x{h} is beyond the largest camera image waterseg handles ({MAX_IMAGE_SIDE} px a "
            f"side, {MAX_IMAGE_PIXELS / 1e6:.0f} megapixels)",
            path,
            key,
        )
    return w, h


def format_numbers(values: np.ndarray, fmt: str = "{:.12e}") -> str:
    """Space-separated numbers in row-major order."""
    return " ".join(fmt.format(float(v)) for v in np.asarray(values, dtype=np.float64).ravel())
