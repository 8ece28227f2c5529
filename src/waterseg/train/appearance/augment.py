"""Augmentation that keeps maritime structure (no vertical flips, small rolls only): scale crops (some
zoomed on the water's far edge), a small roll, horizontal flips, colour / exposure jitter, blur, noise,
JPEG, and synthetic glare, fog, rain and night. Geometric steps move the labels and the prior with the
image; photometric ones touch the image only."""

from __future__ import annotations

import cv2
import numpy as np

from waterseg.classes import Label
from waterseg.train.appearance.config import IGNORE, AppearanceAugment

__all__ = ["augment_frame"]


def _water_edge_row(labels: np.ndarray) -> float | None:
    """The median over columns of the water's first row (its far edge), or None without water."""
    water = labels == Label.WATER
    cols = water.any(axis=0)
    if not cols.any():
        return None
    return float(np.median(water[:, cols].argmax(axis=0)))


def augment_frame(
    image: np.ndarray,
    labels: np.ndarray,
    prior: np.ndarray | None,
    size: tuple[int, int],
    rng: np.random.Generator,
    aug: AppearanceAugment | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """One augmented (image, labels, prior) at ``size`` (width, height). Geometric steps move the labels and
    the prior with the image; photometric steps touch the image only. ``aug=None``: a plain resize."""
    w, h = size
    if aug is None:
        return (
            np.asarray(cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)),
            np.asarray(cv2.resize(labels, (w, h), interpolation=cv2.INTER_NEAREST)),
            None if prior is None else np.asarray(cv2.resize(prior, (w, h), interpolation=cv2.INTER_LINEAR)),
        )
    H, W = labels.shape
    # scale crop with the output aspect (or, a ``band`` share of the time, a closer one centred on the
    # water's far edge), a small roll about the crop centre
    edge = _water_edge_row(labels) if aug.band > 0 and rng.random() < aug.band else None
    s = rng.uniform(*(aug.scale if edge is None else aug.band_scale))
    cw = min(W, H * w / h) * s
    ch = cw * h / w
    cx = rng.uniform(cw / 2, W - cw / 2)
    if edge is None:
        cy = rng.uniform(ch / 2, H - ch / 2)
    else:
        cy = float(np.clip(edge + rng.uniform(-ch / 4, ch / 4), ch / 2, H - ch / 2))
    angle = rng.uniform(-aug.roll_deg, aug.roll_deg) if not aug.plain else 0.0
    M = cv2.getRotationMatrix2D((cx, cy), angle, w / cw)
    M[:, 2] += (w / 2 - cx, h / 2 - cy)
    const = cv2.BORDER_CONSTANT
    interp = cv2.INTER_AREA if w / cw < 1 else cv2.INTER_LINEAR
    img: np.ndarray = np.asarray(
        cv2.warpAffine(image, M, (w, h), flags=interp, borderMode=const, borderValue=(0, 0, 0))
    )
    lab: np.ndarray = np.asarray(
        cv2.warpAffine(labels, M, (w, h), flags=cv2.INTER_NEAREST, borderMode=const, borderValue=IGNORE)
    )
    pr: np.ndarray | None = (
        None
        if prior is None
        else np.asarray(
            cv2.warpAffine(prior, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=const, borderValue=0)
        )
    )
    if rng.random() < aug.flip:
        img, lab = img[:, ::-1], lab[:, ::-1]
        pr = None if pr is None else pr[:, ::-1]
    f = img.astype(np.float32) / 255.0
    if rng.random() < aug.colour:
        f = _colour_jitter(f, rng)
    if not aug.plain:
        f = _photometric(f, rng, aug)
    img = np.clip(f * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if not aug.plain and rng.random() < aug.jpeg:
        q = int(rng.integers(30, 90))
        ok, enc = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, q])
        if ok:
            img = np.asarray(cv2.imdecode(enc, cv2.IMREAD_COLOR))[..., ::-1]
    return (
        np.ascontiguousarray(img),
        np.ascontiguousarray(lab),
        None if pr is None else np.ascontiguousarray(pr),
    )


def _colour_jitter(f: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    f = f * rng.uniform(0.7, 1.3)  # brightness
    m = f.mean()
    f = (f - m) * rng.uniform(0.7, 1.3) + m  # contrast
    g = f.mean(axis=2, keepdims=True)
    f = (f - g) * rng.uniform(0.6, 1.4) + g  # saturation
    f = f * (1 + rng.uniform(-0.06, 0.06, 3)).astype(np.float32)  # white balance / hue shift
    return np.clip(f, 0, 1)


def _photometric(f: np.ndarray, rng: np.random.Generator, aug: AppearanceAugment) -> np.ndarray:
    h, w = f.shape[:2]
    if rng.random() < aug.exposure:
        f = np.clip(f, 0, 1) ** rng.uniform(0.5, 2.0)
    if rng.random() < aug.fog:  # haze thickening towards the top, towards a grey-blue airlight
        a = rng.uniform(0.6, 0.95)
        air = np.array([a, a, min(a + 0.05, 1.0)], np.float32)
        ramp = np.linspace(1.0, 0.3, h, dtype=np.float32)[:, None, None]
        t = rng.uniform(0.3, 0.8) * ramp
        f = f * (1 - t) + air * t
    if rng.random() < aug.glare:  # a low sun: a bright blob, a glitter band below it
        cx, cy = rng.uniform(0, w), rng.uniform(0, h * 0.6)
        r = rng.uniform(0.05, 0.25) * w
        vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
        blob = np.exp(-((uu - cx) ** 2 + (vv - cy) ** 2) / (2 * r * r))
        band = np.exp(-((uu - cx) ** 2) / (2 * (0.6 * r) ** 2)) * (vv > cy)
        sparkle = (rng.random((h, w)) < 0.08).astype(np.float32) * band
        f = f + rng.uniform(0.4, 1.0) * blob[..., None] + rng.uniform(0.3, 0.8) * sparkle[..., None]
    if rng.random() < aug.rain:  # streaks + a veil
        n = int(rng.integers(100, 400))
        layer = np.zeros((h, w), np.float32)
        xs, ys = rng.integers(0, w, n), rng.integers(0, h, n)
        ln = int(rng.integers(6, 16))
        dx = int(rng.integers(-3, 4))
        for x, y in zip(xs, ys, strict=True):
            cv2.line(layer, (int(x), int(y)), (int(x) + dx, int(y) + ln), 1.0, 1)
        layer = np.asarray(cv2.GaussianBlur(layer, (3, 3), 0), np.float32)
        f = f * rng.uniform(0.75, 0.95) + 0.1 + 0.35 * layer[..., None]
    if rng.random() < aug.night:  # dark, blue, noisy, with a few point lights
        f = (np.clip(f, 0, 1) ** rng.uniform(1.2, 2.0)) * rng.uniform(0.15, 0.45)
        f = f * np.array([0.8, 0.9, 1.2], np.float32)
        for _ in range(int(rng.integers(0, 12))):
            x, y = int(rng.integers(0, w)), int(rng.integers(int(h * 0.2), int(h * 0.7)))
            col = tuple(float(c) for c in rng.uniform(0.6, 1.0, 3))
            cv2.circle(f, (x, y), int(rng.integers(1, 4)), col, -1)
        f = f + rng.normal(0, rng.uniform(0.01, 0.04), f.shape).astype(np.float32)
    if rng.random() < aug.blur:
        if rng.random() < 0.5:
            k = int(rng.choice([3, 5, 7]))
            f = cv2.GaussianBlur(f, (k, k), 0)
        else:
            k = int(rng.choice([5, 7, 9]))
            kern = np.zeros((k, k), np.float32)
            kern[k // 2] = 1.0 / k
            rot = cv2.getRotationMatrix2D((k / 2 - 0.5, k / 2 - 0.5), float(rng.uniform(0, 180)), 1.0)
            kern = np.asarray(cv2.warpAffine(kern, rot, (k, k)), np.float32)
            f = cv2.filter2D(f, -1, kern / max(float(kern.sum()), 1e-6))
    if rng.random() < aug.noise:
        f = f + rng.normal(0, rng.uniform(0.01, 0.05), f.shape).astype(np.float32)
    return np.clip(f, 0, 1).astype(np.float32)
