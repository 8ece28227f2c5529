"""Shape and value checks used at public entry points (raise ValueError with the argument's name)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = [
    "FOCAL_RANGE_PX",
    "MAX_DISTORTION",
    "MAX_IMAGE_PIXELS",
    "MAX_IMAGE_SIDE",
    "as_image_size",
    "check_array",
    "frozen_array",
]

#: the physical sense a camera model must make (the calibration readers check it, naming the key; the
#: types check it too): focal lengths in pixels, distortion coefficients (real ones, even of the rational
#: model, stay within tens), image sizes (the largest side and pixel count: rectification maps are built at
#: this size before any frame is read)
FOCAL_RANGE_PX = (1.0, 1.0e6)
MAX_DISTORTION = 1.0e4
MAX_IMAGE_SIDE = 32_768
MAX_IMAGE_PIXELS = 1 << 27  # 134 megapixels


def check_array(
    value: object,
    name: str,
    shape: Sequence[int | None],
    dtype: type | np.dtype | None = np.float64,
    finite: bool = False,
) -> np.ndarray:
    """Convert ``value`` to an array and check its shape.

    ``shape`` lists the expected sizes; ``None`` matches any size and a leading ``...`` is
    not supported on purpose (state the rank). ``dtype`` converts (None keeps the input dtype).
    """
    arr = np.asarray(value) if dtype is None else np.asarray(value, dtype=dtype)
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return arr


def frozen_array(value: object, name: str, shape: Sequence[int | None], finite: bool = True) -> np.ndarray:
    """A read-only float64 copy of ``value`` with the given shape, for frozen dataclass fields."""
    arr = check_array(value, name, shape, np.float64, finite=finite).copy()
    arr.setflags(write=False)
    return arr


def as_image_size(value: object, name: str = "image_size") -> tuple[int, int]:
    """Validate an image size given as (width, height)."""
    try:
        w, h = (int(v) for v in value)  # type: ignore[attr-defined]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be (width, height), got {value!r}") from exc
    if w <= 0 or h <= 0:
        raise ValueError(f"{name} must be positive (width, height), got {value!r}")
    if w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE or w * h > MAX_IMAGE_PIXELS:
        raise ValueError(
            f"{name} {w}x{h} is beyond the largest camera image waterseg handles ({MAX_IMAGE_SIDE} px a side, "
            f"{MAX_IMAGE_PIXELS / 1e6:.0f} megapixels)"
        )
    return (w, h)
