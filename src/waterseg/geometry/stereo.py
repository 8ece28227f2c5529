"""Stereo geometry: rectification, SGBM disparity, disparity <-> depth <-> points.

Pure numpy plus OpenCV (cv2.stereoRectify, cv2.initUndistortRectifyMap, cv2.StereoSGBM).
Disparities are float32 pixels with NaN where invalid; images are H x W x 3 uint8 RGB or H x W grey.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING, NamedTuple

import cv2
import numpy as np

from waterseg._checks import check_array
from waterseg.errors import ConfigError
from waterseg.types import StereoRectification, stereo_rectify

if TYPE_CHECKING:
    from waterseg.types import StereoCalibration

__all__ = [
    "SGBM_PRESETS",
    "RectificationMaps",
    "SGBMConfig",
    "SGBMSettings",
    "StereoRectification",
    "column_nanmedian",
    "compute_disparity",
    "create_sgbm",
    "create_sgbm_config",
    "depth_to_disparity",
    "disparity_to_depth",
    "disparity_to_points",
    "rectification_maps",
    "rectify_left",
    "rectify_pair",
    "stereo_rectify",
]


class RectificationMaps(NamedTuple):
    """Pixel maps for cv2.remap, each (H, W) float32."""

    left_x: np.ndarray
    left_y: np.ndarray
    right_x: np.ndarray
    right_y: np.ndarray


def rectification_maps(calib: StereoCalibration) -> RectificationMaps:
    """cv2.initUndistortRectifyMap maps for both cameras of ``calib`` (output size = left image size)."""
    size = calib.left.image_size
    maps = []
    for cam, Rr, Pr in ((calib.left, calib.R1, calib.P1), (calib.right, calib.R2, calib.P2)):
        dist = cam.distortion if cam.has_distortion else np.zeros(5)
        assert Rr is not None and Pr is not None
        mx, my = cv2.initUndistortRectifyMap(cam.K, dist, Rr, Pr, size, cv2.CV_32FC1)
        maps += [mx, my]
    return RectificationMaps(*maps)


def rectify_pair(
    left: np.ndarray, right: np.ndarray, maps: RectificationMaps, interpolation: int = cv2.INTER_LINEAR
) -> tuple[np.ndarray, np.ndarray]:
    """Remap a raw stereo pair with precomputed :func:`rectification_maps`."""
    return rectify_left(left, maps, interpolation), cv2.remap(
        right, maps.right_x, maps.right_y, interpolation
    )


def rectify_left(
    left: np.ndarray, maps: RectificationMaps, interpolation: int = cv2.INTER_LINEAR
) -> np.ndarray:
    """The left image of :func:`rectify_pair` alone."""
    return cv2.remap(left, maps.left_x, maps.left_y, interpolation)


@dataclass(frozen=True)
class SGBMConfig:
    """Parameters of cv2.StereoSGBM (names as in OpenCV, snake_case).

    ``num_disparities`` is a positive multiple of 16. ``mode`` is one of "sgbm", "hh", "sgbm3way", "hh4".
    """

    min_disparity: int = 0
    num_disparities: int = 64
    block_size: int = 5
    p1: int = 8 * 3 * 5**2
    p2: int = 32 * 3 * 5**2
    disp12_max_diff: int = -1
    pre_filter_cap: int = 0
    uniqueness_ratio: int = 10
    speckle_window_size: int = 0
    speckle_range: int = 0
    mode: str = "sgbm"

    def __post_init__(self) -> None:
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise ConfigError(
                f"num_disparities must be a positive multiple of 16, got {self.num_disparities}"
            )
        if self.block_size < 1:
            raise ConfigError(f"block_size must be >= 1, got {self.block_size}")
        if not 0 <= self.p1 < self.p2:
            raise ConfigError(f"SGBM needs 0 <= p1 < p2, got p1={self.p1}, p2={self.p2}")
        if self.mode not in _SGBM_MODES:
            raise ConfigError(f"mode must be one of {sorted(_SGBM_MODES)}, got {self.mode!r}")


_SGBM_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM if hasattr(cv2, "STEREO_SGBM_MODE_SGBM") else 0,
    "hh": cv2.STEREO_SGBM_MODE_HH if hasattr(cv2, "STEREO_SGBM_MODE_HH") else 1,
    "sgbm3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY if hasattr(cv2, "STEREO_SGBM_MODE_SGBM_3WAY") else 2,
    "hh4": cv2.STEREO_SGBM_MODE_HH4 if hasattr(cv2, "STEREO_SGBM_MODE_HH4") else 3,
}


def _num_disparities_for(width: int, fraction: float) -> int:
    return max(16, round(width * fraction / 16.0) * 16)


def _fusedwss_modd2(width: int) -> SGBMConfig:
    """The FusedWSS settings for MODD2: numDisparities = 8 % of the width rounded to a multiple of 16."""
    b = 4
    return SGBMConfig(
        min_disparity=1,
        num_disparities=_num_disparities_for(width, 0.08),
        block_size=b,
        p1=8 * 3 * b**2,
        p2=32 * 3 * b**2,
        uniqueness_ratio=0,
        speckle_window_size=200,
        speckle_range=1,
    )


def _fast(width: int) -> SGBMConfig:
    """A faster CPU setting: 3-way SGBM, 5x5 blocks, the same disparity range as fusedwss-modd2."""
    b = 5
    return SGBMConfig(
        min_disparity=1,
        num_disparities=_num_disparities_for(width, 0.08),
        block_size=b,
        p1=8 * 3 * b**2,
        p2=32 * 3 * b**2,
        uniqueness_ratio=5,
        speckle_window_size=100,
        speckle_range=1,
        mode="sgbm3way",
    )


#: Named SGBM presets; each maps the image width to a config.
SGBM_PRESETS: dict[str, Callable[[int], SGBMConfig]] = {
    "fusedwss-modd2": _fusedwss_modd2,
    "fast": _fast,
}


@dataclass(frozen=True)
class SGBMSettings:
    """The stereo matcher as a pipeline configures it: a preset (:data:`SGBM_PRESETS`) sized to the image
    width, and any of OpenCV's parameters set on top of it (None: the preset's for that width). In YAML
    ``sgbm: fast`` is the preset alone; ``sgbm: {preset: fusedwss-modd2, block_size: 7}`` sets one
    parameter; ``--set sgbm.uniqueness_ratio=5`` likewise."""

    preset: str = "fusedwss-modd2"
    min_disparity: int | None = None
    num_disparities: int | None = None
    block_size: int | None = None
    p1: int | None = None
    p2: int | None = None
    disp12_max_diff: int | None = None
    pre_filter_cap: int | None = None
    uniqueness_ratio: int | None = None
    speckle_window_size: int | None = None
    speckle_range: int | None = None
    mode: str | None = None

    def __post_init__(self) -> None:
        if self.preset not in SGBM_PRESETS:
            raise ConfigError(f"unknown SGBM preset {self.preset!r}; choose one of {', '.join(SGBM_PRESETS)}")
        self.for_width(640)  # the parameters set are checked now, not at the first frame

    @classmethod
    def from_value(cls, value: object, where: str = "sgbm") -> SGBMSettings:
        """A preset's name (``sgbm: fast``, as configs before the structured settings wrote it) or the
        settings themselves."""
        if isinstance(value, SGBMSettings):
            return value
        if isinstance(value, str):
            return cls(value)
        raise ConfigError(f"{where}: a preset name or a mapping of SGBM settings, got {value!r}")

    def for_width(self, width: int) -> SGBMConfig:
        """The matcher's parameters for images ``width`` pixels wide."""
        base = SGBM_PRESETS[self.preset](int(width))
        changes = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "preset"}
        return replace(base, **{k: v for k, v in changes.items() if v is not None})


def create_sgbm_config(name: str | SGBMSettings, width: int) -> SGBMConfig:
    """The SGBM preset ``name`` (or the settings) for images ``width`` pixels wide."""
    if isinstance(name, SGBMSettings):
        return name.for_width(width)
    try:
        factory = SGBM_PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown SGBM preset {name!r}; choose one of {', '.join(SGBM_PRESETS)}") from None
    return factory(int(width))


def create_sgbm(config: SGBMConfig) -> cv2.StereoSGBM:
    """A cv2.StereoSGBM matcher with ``config``'s parameters."""
    return cv2.StereoSGBM.create(
        minDisparity=config.min_disparity,
        numDisparities=config.num_disparities,
        blockSize=config.block_size,
        P1=config.p1,
        P2=config.p2,
        disp12MaxDiff=config.disp12_max_diff,
        preFilterCap=config.pre_filter_cap,
        uniquenessRatio=config.uniqueness_ratio,
        speckleWindowSize=config.speckle_window_size,
        speckleRange=config.speckle_range,
        mode=_SGBM_MODES[config.mode],
    )


def _grey(image: np.ndarray, name: str) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(np.ascontiguousarray(img, dtype=np.uint8), cv2.COLOR_RGB2GRAY)
    if img.ndim == 2:
        return np.ascontiguousarray(img, dtype=np.uint8)
    raise ValueError(f"{name} must be (H, W) grey or (H, W, 3) RGB, got {img.shape}")


def compute_disparity(
    left: np.ndarray,
    right: np.ndarray,
    config: SGBMConfig | None = None,
    matcher: cv2.StereoSGBM | None = None,
) -> np.ndarray:
    """Disparity of a rectified pair with OpenCV's SGBM.

    left, right: (H, W, 3) uint8 RGB or (H, W) uint8, rectified. Pass either ``config`` or a
    prebuilt ``matcher`` (reuse it across frames). Returns (H, W) float32 disparity in pixels,
    NaN where SGBM found none.
    """
    gl, gr = _grey(left, "left"), _grey(right, "right")
    if gl.shape != gr.shape:
        raise ValueError(f"left and right must have the same size, got {gl.shape} and {gr.shape}")
    if matcher is None:
        matcher = create_sgbm(config or _fusedwss_modd2(gl.shape[1]))
    raw = matcher.compute(gl, gr)
    invalid_value = (matcher.getMinDisparity() - 1) * 16
    disp = raw.astype(np.float32) / 16.0
    disp[raw <= invalid_value] = np.nan
    return disp


def disparity_to_depth(disparity: np.ndarray, focal: float, baseline: float) -> np.ndarray:
    """Depth Z = f * B / d. disparity: (...) pixels; NaN or d <= 0 give NaN. Returns (...) metres."""
    disp = np.asarray(disparity, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(disp > 0, focal * baseline / disp, np.nan)


def depth_to_disparity(depth: np.ndarray, focal: float, baseline: float) -> np.ndarray:
    """Disparity d = f * B / Z. depth: (...) metres; NaN or Z <= 0 give NaN (inf gives 0)."""
    z = np.asarray(depth, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(z > 0, focal * baseline / z, np.nan)


def disparity_to_points(disparity: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """3D points in the rectified left camera frame from a disparity map and the Q matrix.

    disparity: (H, W) float pixels, NaN or <= 0 where invalid. Q: (4, 4) from stereoRectify.
    Returns (H, W, 3) float32, NaN where the disparity is invalid (unlike cv2.reprojectImageTo3D,
    which returns huge values there).
    """
    disp = check_array(disparity, "disparity", (None, None), np.float32)
    Q = check_array(Q, "Q", (4, 4))
    h, w = disp.shape
    u = np.arange(w, dtype=np.float32)[None, :]
    v = np.arange(h, dtype=np.float32)[:, None]
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(disp) & (disp > 0)
    d = np.where(valid, disp, np.float32(np.nan))
    q = Q.astype(np.float32)

    def row(i: int) -> np.ndarray | np.float32:
        # q[i] . (u, v, d, 1), in the order the full sum takes, without the terms whose coefficient is 0
        # (a rectified Q has several): adding an exact 0 changes no finite value, and an invalid pixel is
        # NaN whatever its sum
        out: np.ndarray | np.float32 | None = None
        for coef, term in ((q[i, 0], u), (q[i, 1], v), (q[i, 2], d)):
            if coef != 0:
                out = coef * term if out is None else out + coef * term
        return q[i, 3] if out is None else out + q[i, 3]

    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.float32(1.0) / row(3)
        pts = np.empty((h, w, 3), np.float32)
        for i in range(3):
            np.multiply(row(i), inv, out=pts[..., i])
    if q[3, 2] == 0:  # W does not carry the disparity's NaN: mark the invalid pixels
        pts[~valid] = np.nan
    return pts


def column_nanmedian(d: np.ndarray) -> np.ndarray:
    """``np.nanmedian(d, axis=0)`` of a (K, N) array (disparities down each column; NaN: none), the same
    values (the middle one, or the mean of the middle two; NaN for a column with none) by one sort (NaN
    sorts last): numpy's goes through masked arrays for a short axis, five times slower."""
    x = np.sort(d, axis=0)
    k = np.count_nonzero(np.isfinite(x), axis=0)
    j = np.arange(x.shape[1])
    med = (x[np.maximum(k - 1, 0) // 2, j] + x[k // 2 - (k == 0), j]) / 2
    return np.where(k > 0, med, np.nan)
