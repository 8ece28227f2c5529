"""Drawing primitives: label overlays, colour maps for depth / disparity, LiDAR points, horizon lines,
captions and contact sheets.

All functions take and return (H, W, 3) uint8 RGB images and never modify their inputs.
"""

from __future__ import annotations

import cv2
import numpy as np

from waterseg.classes import DISPLAY_COLORS, Label
from waterseg.types import HorizonLine

__all__ = [
    "colorize_scalar",
    "contact_sheet",
    "draw_horizon",
    "draw_points",
    "label_text",
    "overlay_labels",
]


def overlay_labels(image: np.ndarray, labels: np.ndarray, alpha: float = 0.45) -> np.ndarray:
    """Blend the display colours (:data:`waterseg.classes.DISPLAY_COLORS`) over ``image``; IGNORE pixels
    stay as they are."""
    img = np.ascontiguousarray(image, dtype=np.uint8)
    ids = np.ascontiguousarray(labels, dtype=np.uint8)
    out = img.copy()
    if ids.size == 0:
        return out
    values = np.arange(256, dtype=np.float32)[:, None]
    palette = {int(k): c for k, c in DISPLAY_COLORS.items()}
    for label in np.flatnonzero(cv2.calcHist([ids], [0], None, [256], [0, 256]).ravel()):  # those present
        if label == Label.IGNORE:  # IGNORE pixels stay as they are
            continue
        color = np.asarray(palette.get(int(label), (0, 0, 0)), np.float32)  # unknown labels: black
        # every (value, channel) blended once, in float32 as per pixel: (1 - a) x + a c, clipped, truncated;
        # then OpenCV's table lookup and a masked copy instead of float arithmetic on every pixel
        lut = np.clip((1 - alpha) * values + alpha * color[None, :], 0, 255).astype(np.uint8)
        cv2.copyTo(cv2.LUT(img, lut.reshape(256, 1, 3)), (ids == label).view(np.uint8), out)
    return out


def colorize_scalar(
    values: np.ndarray,
    vmin: float | None = None,
    vmax: float | None = None,
    colormap: int = cv2.COLORMAP_TURBO,
    invalid: tuple[int, int, int] = (0, 0, 0),
) -> np.ndarray:
    """(H, W) float -> (H, W, 3) RGB with a colour map; NaN / inf pixels get ``invalid``."""
    v = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(v)
    if not ok.any():
        return np.full((*v.shape, 3), invalid, np.uint8)
    lo = float(np.percentile(v[ok], 1)) if vmin is None else vmin
    hi = float(np.percentile(v[ok], 99)) if vmax is None else vmax
    scaled = np.zeros(v.shape, np.uint8)
    scaled[ok] = np.clip((v[ok] - lo) / max(hi - lo, 1e-9) * 255, 0, 255).astype(np.uint8)
    rgb = cv2.applyColorMap(scaled, colormap)[..., ::-1].copy()
    rgb[~ok] = invalid
    return rgb


def draw_points(image: np.ndarray, pixels: np.ndarray, colors: np.ndarray, radius: int = 1) -> np.ndarray:
    """Draw points (N, 2) int (u, v) with per-point RGB colours (N, 3) uint8."""
    out = image.copy()
    h, w = out.shape[:2]
    if radius <= 0:
        ok = (pixels[:, 0] >= 0) & (pixels[:, 0] < w) & (pixels[:, 1] >= 0) & (pixels[:, 1] < h)
        out[pixels[ok, 1], pixels[ok, 0]] = colors[ok]
        return out
    for (u, v), c in zip(pixels, colors, strict=True):
        cv2.circle(out, (int(u), int(v)), radius, tuple(int(x) for x in c), -1, cv2.LINE_AA)
    return out


def draw_horizon(
    image: np.ndarray, line: HorizonLine, color: tuple[int, int, int] = (255, 0, 255), thickness: int = 2
) -> np.ndarray:
    """Draw a horizon line across the image."""
    out = image.copy()
    (u0, v0), (u1, v1) = line.endpoints(out.shape[1])
    if np.isfinite([v0, v1]).all():
        cv2.line(
            out,
            (int(round(u0)), int(round(v0))),
            (int(round(u1)), int(round(v1))),
            color,
            thickness,
            cv2.LINE_AA,
        )
    return out


def label_text(image: np.ndarray, text: str, scale: float = 0.5) -> np.ndarray:
    """Write ``text`` in the top-left corner on a dark band."""
    out = image.copy()
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    cv2.rectangle(out, (0, 0), (tw + 8, th + base + 6), (0, 0, 0), -1)
    cv2.putText(out, text, (4, th + 3), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def contact_sheet(rows: list[list[np.ndarray]], gap: int = 4) -> np.ndarray:
    """Tile equally sized RGB images in rows, with ``gap`` white pixels between them."""
    h, w = rows[0][0].shape[:2]
    n_cols = max(len(r) for r in rows)
    sheet = np.full((len(rows) * (h + gap) - gap, n_cols * (w + gap) - gap, 3), 255, np.uint8)
    for i, row in enumerate(rows):
        for j, img in enumerate(row):
            sheet[i * (h + gap) : i * (h + gap) + h, j * (w + gap) : j * (w + gap) + w] = img
    return sheet
