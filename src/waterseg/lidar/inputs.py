"""The CM networks' input: an image and its LiDAR points as fixed-size arrays, with consistent
augmentation. Numpy only (no torch): the pipeline (inference) and ``waterseg.train`` (training, which adds
labels and augmentation) share this one path.

``prepare_frame`` resizes the image to ``size`` (the projection is scaled with it, so points keep landing
on the same content), keeps the points that project into the image, samples or pads them to
``num_points`` (padding is marked invalid), and converts labels to the binary water task: 1 water,
0 not water, 255 ignore (2D pixels and 3D points alike).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from waterseg.classes import Label
from waterseg.errors import ConfigError
from waterseg.geometry import project_lidar
from waterseg.geometry.transforms import apply_transform
from waterseg.types import LidarCameraCalibration

__all__ = [
    "DEGRADATIONS",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "AugmentConfig",
    "degrade_image",
    "prepare_frame",
    "scaled_calibration",
]

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
IGNORE = 255


#: camera degradations of the ImageNet-C kind (generic, not the simulator's renderer): a saturated sensor,
#: a dark and noisy one, haze thickening towards the top of the image, sensor noise, defocus blur
DEGRADATIONS = ("overexpose", "underexpose", "haze", "noise", "blur")


def degrade_image(rgb: np.ndarray, kind: str, rng: np.random.Generator) -> np.ndarray:
    """One camera degradation of an (H, W, 3) float image in [0, 1], strength drawn from ``rng``.

    overexpose: gain 1.6-3.5 and a lifted black level, clipped (a sensor saturating in sun and glare);
    underexpose: gain 0.08-0.35, gamma 1-1.6 and shot-like noise (night); haze: blend towards a grey
    airlight 0.55-0.95 with transmission falling from the bottom row to the top (fog, far is thicker);
    noise: Gaussian, sigma 0.03-0.10; blur: Gaussian, sigma 1-3 px (defocus, spray on the lens).
    """
    h = rgb.shape[0]
    out: np.ndarray
    if kind == "overexpose":
        out = rgb * rng.uniform(1.6, 3.5) + rng.uniform(0.0, 0.25)
    elif kind == "underexpose":
        dark = (rgb * rng.uniform(0.08, 0.35)) ** rng.uniform(1.0, 1.6)
        out = dark + rng.normal(0.0, rng.uniform(0.01, 0.04), rgb.shape) * np.sqrt(dark + 0.02)
    elif kind == "haze":
        airlight = rng.uniform(0.55, 0.95) * np.array([1.0, 1.0, 1.0]) + rng.uniform(-0.04, 0.04, 3)
        t_top, t_bottom = rng.uniform(0.05, 0.4), rng.uniform(0.4, 0.9)
        t = np.linspace(t_top, t_bottom, h)[:, None, None]
        out = rgb * t + airlight * (1.0 - t)
    elif kind == "noise":
        out = rgb + rng.normal(0.0, rng.uniform(0.03, 0.10), rgb.shape)
    elif kind == "blur":
        out = cv2.GaussianBlur(np.ascontiguousarray(rgb), (0, 0), rng.uniform(1.0, 3.0))
    else:
        raise ConfigError(f"unknown degradation {kind!r}; choose from {', '.join(DEGRADATIONS)}")
    return np.clip(out, 0.0, 1.0).astype(np.float32)


@dataclass(frozen=True)
class AugmentConfig:
    hflip: float = 0.5  # probability of a horizontal flip (image, labels, pixels and point x together)
    brightness: float = 0.2  # image gain in [1 - b, 1 + b]
    contrast: float = 0.2
    point_jitter: float = 0.01  # m, Gaussian noise on point coordinates
    intensity_jitter: float = 0.05
    #: probability that the image (never the LiDAR) gets one sensor degradation drawn from
    #: ``degrade_kinds`` (see :func:`degrade_image`): the camera fails in ways the LiDAR does not, so the
    #: fused network learns when to lean on the points. 0 (the paper) turns it off.
    degrade: float = 0.0
    degrade_kinds: tuple[str, ...] = DEGRADATIONS

    def __post_init__(self) -> None:
        for name in ("hflip", "degrade"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"augment.{name} must be a probability in [0, 1]")
        unknown = sorted(set(self.degrade_kinds) - set(DEGRADATIONS))
        if unknown or (self.degrade > 0 and not self.degrade_kinds):
            raise ConfigError(
                f"augment.degrade_kinds: unknown {unknown or 'empty list'}; choose from {', '.join(DEGRADATIONS)}"
            )


def scaled_calibration(
    calib: LidarCameraCalibration, src: tuple[int, int], dst: tuple[int, int]
) -> LidarCameraCalibration:
    """The calibration of an image resized from ``src`` to ``dst`` (width, height): P rows scaled."""
    sx, sy = dst[0] / src[0], dst[1] / src[1]
    S = np.diag([sx, sy, 1.0])
    return LidarCameraCalibration(S @ calib.P, calib.T_cam_lidar, dst, calib.distortion)


def prepare_frame(
    image: np.ndarray,
    points: np.ndarray,
    calib: LidarCameraCalibration,
    size: tuple[int, int],
    num_points: int,
    labels: np.ndarray | None = None,
    point_labels: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
    augment: AugmentConfig | None = None,
    normalise: bool = True,
) -> dict[str, np.ndarray]:
    """One frame as arrays: image (3, H, W) float32 normalised (``normalise=False``: RGB in [0, 1], for a
    network that normalises inside, as the ONNX export), points (N, 4) float32 (x, y, z camera frame,
    intensity), pixels (N, 2) int64, valid (N,) bool, index (N,) int64 (row in the input scan, -1 padding);
    with labels: target_2d (H, W) int64; with point labels: target_3d (N,) int64."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) RGB, got {img.shape}")
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points must be (N, 3+), got {pts.shape}")
    w, h = size
    src = (img.shape[1], img.shape[0])
    cal = scaled_calibration(calib, src, (w, h))
    proj = project_lidar(pts, cal, (w, h))
    keep = np.flatnonzero(proj.valid)
    if rng is not None and keep.size > num_points:
        keep = np.sort(rng.choice(keep, num_points, replace=False))
    elif keep.size > num_points:  # deterministic for evaluation: evenly spaced
        keep = keep[np.linspace(0, keep.size - 1, num_points).astype(np.int64)]
    n = keep.size
    xyz = apply_transform(cal.T_cam_lidar, pts[keep, :3])
    inten = pts[keep, 3] if pts.shape[1] > 3 else np.zeros(n)
    out_pts = np.zeros((num_points, 4), np.float32)
    out_pts[:n, :3] = xyz
    out_pts[:n, 3] = inten
    pixels = np.zeros((num_points, 2), np.int64)
    pixels[:n] = proj.pixels[keep]
    valid = np.zeros(num_points, bool)
    valid[:n] = True
    index = np.full(num_points, -1, np.int64)
    index[:n] = keep
    rgb = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA) if src != (w, h) else img
    rgb = rgb.astype(np.float32) / 255.0
    target_2d, target_3d = _targets(labels, point_labels, pts.shape[0], keep, src, (w, h), num_points)
    if augment is not None and rng is not None:
        rgb, target_2d = _augment(rgb, target_2d, pixels[:n], out_pts[:n], augment, rng)
    norm = (rgb - IMAGENET_MEAN) / IMAGENET_STD if normalise else rgb
    out: dict[str, np.ndarray] = {
        "image": np.ascontiguousarray(norm.transpose(2, 0, 1), dtype=np.float32),
        "points": out_pts,
        "pixels": pixels,
        "valid": valid,
        "index": index,
    }
    if target_2d is not None:
        out["target_2d"] = np.ascontiguousarray(target_2d)
    if target_3d is not None:
        out["target_3d"] = target_3d
    return out


def _targets(
    labels: np.ndarray | None,
    point_labels: np.ndarray | None,
    n_points: int,
    keep: np.ndarray,
    src: tuple[int, int],
    size: tuple[int, int],
    num_points: int,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The 2D target (H, W) at ``size`` and the 3D target (num_points,) of the kept points: 1 water, 0 not,
    IGNORE where unlabelled (None where no labels are given)."""
    target_2d = None
    if labels is not None:
        lab = (
            cv2.resize(np.asarray(labels, np.uint8), size, interpolation=cv2.INTER_NEAREST)
            if src != size
            else labels
        )
        target_2d = np.where(lab == Label.WATER, 1, np.where(lab == Label.IGNORE, IGNORE, 0)).astype(np.int64)
    target_3d = None
    if point_labels is not None:
        pl = np.asarray(point_labels)
        if pl.shape[0] != n_points:
            raise ValueError(f"{pl.shape[0]} point labels for {n_points} points")
        target_3d = np.full(num_points, IGNORE, np.int64)
        sel = pl[keep]
        target_3d[: keep.size] = np.where(sel == Label.WATER, 1, np.where(sel == Label.IGNORE, IGNORE, 0))
    return target_2d, target_3d


def _augment(
    rgb: np.ndarray,
    target_2d: np.ndarray | None,
    pixels: np.ndarray,
    points: np.ndarray,
    augment: AugmentConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Training's augmentation of one frame: a horizontal flip of the image, its target, the points' pixels
    and x (``pixels`` and ``points``, the kept rows, in place), brightness and contrast, a degradation, point
    and intensity jitter."""
    w = rgb.shape[1]
    if rng.random() < augment.hflip:
        rgb = rgb[:, ::-1]
        if target_2d is not None:
            target_2d = target_2d[:, ::-1]
        pixels[:, 0] = w - 1 - pixels[:, 0]
        points[:, 0] = -points[:, 0]
    gain = 1 + rng.uniform(-augment.brightness, augment.brightness)
    con = 1 + rng.uniform(-augment.contrast, augment.contrast)
    mean = rgb.mean()
    rgb = np.clip((rgb - mean) * con + mean * gain, 0, 1)
    if augment.degrade > 0 and rng.random() < augment.degrade:
        kind = augment.degrade_kinds[int(rng.integers(len(augment.degrade_kinds)))]
        rgb = degrade_image(rgb, kind, rng)
    n = len(points)
    points[:, :3] += rng.normal(0, augment.point_jitter, (n, 3)).astype(np.float32)
    points[:, 3] += rng.normal(0, augment.intensity_jitter, n).astype(np.float32)
    return rgb, target_2d
