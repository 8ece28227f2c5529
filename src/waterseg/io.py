"""Small file helpers: atomic writes (write to a temporary file, fsync, rename) and image I/O."""

from __future__ import annotations

import contextlib
import contextvars
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from waterseg._checks import MAX_IMAGE_PIXELS
from waterseg.errors import DataError

__all__ = [
    "as_rgb8",
    "atomic_open",
    "atomic_write_bytes",
    "atomic_write_text",
    "dumps_json",
    "json_safe",
    "read_image",
    "read_kitti_velodyne",
    "record_writes",
    "truncate_log",
    "user_named",
    "write_image",
    "write_kitti_velodyne",
]


_UMASK = os.umask(0)
os.umask(_UMASK)
#: called with each path :func:`atomic_open` is about to write, inside :func:`record_writes`
_RECORDER: contextvars.ContextVar[Callable[[Path], None] | None] = contextvars.ContextVar(
    "waterseg_write_recorder", default=None
)


@contextlib.contextmanager
def record_writes(record: Callable[[Path], None]) -> Iterator[None]:
    """Within the block, ``record(path)`` is called before every atomic write of ``path`` (a command's
    manifest of the files it writes, so that ``--overwrite`` removes exactly those)."""
    token = _RECORDER.set(record)
    try:
        yield
    finally:
        _RECORDER.reset(token)


@contextlib.contextmanager
def user_named() -> Iterator[None]:
    """Within the block, atomic writes are of a file the user named themselves (``--mounting FILE``), not
    of the run folder: no run's recorder sees them."""
    token = _RECORDER.set(None)
    try:
        yield
    finally:
        _RECORDER.reset(token)


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on success it replaces ``path`` atomically.

    On an exception the temporary file is removed and ``path`` is left as it was.
    """
    if mode not in ("wb", "w"):
        raise ValueError("mode must be 'wb' or 'w'")
    path = Path(path)
    recorder = _RECORDER.get()
    if recorder is not None:
        recorder(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        exc.filename = str(path)
        raise
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; a written file gets the usual permissions
    try:
        fh: IO[Any] = (
            os.fdopen(fd, "wb") if mode == "wb" else os.fdopen(fd, "w", encoding="utf-8", newline="\n")
        )
        with fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and (exc.filename is None or exc.filename == tmp):
            exc.filename = str(path)  # the file the user asked for, not its temporary
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically (newlines as \\n)."""
    with atomic_open(path, "w") as fh:
        fh.write(text)


def read_image(path: str | Path, grey: bool = False) -> np.ndarray:
    """Read an image as (H, W, 3) uint8 RGB (or (H, W) with ``grey``); 16-bit PNGs keep uint16.

    Raises DataError naming the file when it is missing or cannot be decoded.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        if path.is_symlink() and not path.exists():
            raise DataError("a symbolic link to nothing (its target is gone)", path)
        if path.is_dir():
            raise DataError("a folder, not an image file", path)
        raise DataError("file not found", path)
    size = _header_size(path)
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        raise DataError(
            f"image is {size[0]}x{size[1]}, beyond the {MAX_IMAGE_PIXELS / 1e6:.0f} megapixels waterseg decodes",
            path,
        )
    buf = np.fromfile(path, dtype=np.uint8)
    flags = cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_UNCHANGED
    try:
        img = cv2.imdecode(buf, flags) if buf.size else None
    except cv2.error as exc:  # OpenCV's own limits (a header beyond CV_IO_MAX_IMAGE_PIXELS, ...)
        first = str(exc).strip().splitlines()[-1][:200] if str(exc).strip() else "cv2.error"
        raise DataError(f"cannot decode image ({first})", path) from None
    if img is None:
        raise DataError("cannot decode image (corrupt or unsupported format)", path)
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
        else:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def as_rgb8(image: np.ndarray) -> np.ndarray:
    """A camera image as (H, W, 3) uint8 RGB, whatever the camera gave: grey (H, W) or (H, W, 1) frames are
    repeated into three channels, RGBA loses its alpha, and an image of more than 8 bits (16-bit machine
    vision and thermal cameras) is scaled by its own range, its lowest value to 0 and its highest to 255,
    frame by frame (a flat frame is black). Float images in [0, 1] are scaled by 255. DataError for an
    array that is no image (empty, or of another shape)."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)) or img.size == 0:
        raise DataError(f"not a camera image: an array of shape {img.shape}")
    if img.dtype == np.bool_:
        img = img.astype(np.uint8) * 255
    if img.dtype != np.uint8:
        if img.dtype.kind == "f":
            img = np.nan_to_num(img.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
            img = np.clip(img * 255.0 if img.max(initial=0.0) <= 1.0 else img, 0, 255).astype(np.uint8)
        elif img.dtype.kind in "ui":
            lo, hi = int(img.min()), int(img.max())
            if hi > lo:
                img = ((img.astype(np.float64) - lo) * (255.0 / (hi - lo)) + 0.5).astype(np.uint8)
            else:
                img = np.zeros(img.shape, np.uint8)
        else:
            raise DataError(f"not a camera image: pixels of type {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    return np.ascontiguousarray(img)


def _pillow_open() -> Any:
    """Pillow's own ``Image.open``, not another library's wrapper of it: ultralytics (the fastsam extra)
    replaces it with one that, on a file Pillow cannot identify, tries to pip-install a HEIF plugin. None
    when it is wrapped by something unknown (OpenCV alone then decides)."""
    import sys

    from PIL import Image

    if getattr(Image.open, "__module__", "") == "PIL.Image":
        return Image.open
    original = getattr(sys.modules.get("ultralytics.utils.patches"), "_image_open", None)
    if callable(original) and getattr(original, "__module__", "") == "PIL.Image":
        return original
    return None


def _header_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from the file's header, read without decoding (None when Pillow cannot tell): a
    header that claims a gigantic image is refused before anything is allocated for it."""
    try:
        import warnings

        from PIL import Image

        opener = _pillow_open()
        if opener is None:
            return None
        limit = Image.MAX_IMAGE_PIXELS
        Image.MAX_IMAGE_PIXELS = None  # Pillow's own decompression-bomb check: decided here instead
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                with opener(path) as im:
                    return int(im.size[0]), int(im.size[1])
        finally:
            Image.MAX_IMAGE_PIXELS = limit
    except Exception:  # Pillow does not know the format: OpenCV decides
        return None


def write_image(path: str | Path, image: np.ndarray, jpeg_quality: int = 95) -> None:
    """Write an (H, W) or (H, W, 3) RGB image atomically; the format follows the suffix."""
    import cv2

    path = Path(path)
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    elif img.ndim != 2:
        raise ValueError(f"image must be (H, W) or (H, W, 3), got {img.shape}")
    suffix = path.suffix.lower()
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if suffix in (".jpg", ".jpeg") else []
    ok, enc = cv2.imencode(suffix, img, params)
    if not ok:
        raise ValueError(f"cannot encode an image as {suffix!r}")
    atomic_write_bytes(path, enc.tobytes())


def read_kitti_velodyne(path: str | Path) -> np.ndarray:
    """Read a KITTI Velodyne scan (.bin of float32 x, y, z, reflectance) as an (N, 4) float32 array."""
    path = Path(path)
    if not path.is_file():
        raise DataError("file not found", path)
    size = path.stat().st_size
    if size % 16:
        raise DataError(f"size {size} bytes is not a multiple of 16 (4 float32 per point): truncated?", path)
    pts = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    if not np.all(np.isfinite(pts[:, :3])):
        raise DataError("scan contains NaN or inf coordinates", path)
    return pts


def write_kitti_velodyne(path: str | Path, points: np.ndarray) -> None:
    """Write an (N, 4) array as a KITTI Velodyne .bin (float32 little-endian) atomically."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ValueError(f"points must be (N, 4) x, y, z, intensity, got {pts.shape}")
    atomic_write_bytes(path, pts.astype("<f4").tobytes())


def truncate_log(path: str | Path, last_epoch: int) -> None:
    """Keep only the log lines of epochs <= ``last_epoch`` (a kill between a log line and its checkpoint
    must not leave an epoch twice after resume); a torn last line is dropped."""
    import json

    path = Path(path)
    if not path.is_file():
        return
    keep = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if int(rec.get("epoch", -1)) <= last_epoch:
            keep.append(json.dumps(rec))
    atomic_write_text(path, "".join(k + "\n" for k in keep))


def json_safe(obj: object) -> object:
    """``obj`` with NaN / inf floats as None (JSON null) and numpy scalars and arrays as plain Python, so
    every JSON file waterseg writes is standard JSON."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps_json(obj: object, **kwargs: object) -> str:
    """``json.dumps`` of :func:`json_safe` (NaN written as null, never as the non-standard NaN)."""
    import json

    return json.dumps(json_safe(obj), allow_nan=False, **kwargs)  # type: ignore[arg-type]
