"""The appearance network's inputs and outputs as arrays, shared by every backend (torch, onnxruntime)."""

from __future__ import annotations

import cv2
import numpy as np

from waterseg.appearance.base import check_rgb
from waterseg.appearance.prior import prior_map
from waterseg.types import HorizonLine

__all__ = ["network_feed", "network_inputs", "network_output"]


def network_inputs(
    image: np.ndarray, size: tuple[int, int], horizon: HorizonLine | None = None
) -> tuple[np.ndarray, np.ndarray | None, tuple[int, int]]:
    """The appearance network's inputs for an RGB image: (1, 3, H, W) float32 in [0, 1] at ``size``
    (width, height), the (1, 1, H, W) horizon prior when a horizon is given, and the image's (width,
    height). Every backend (torch, onnxruntime) feeds exactly these."""
    img = check_rgb(image)
    h, w = img.shape[:2]
    W, H = size
    x = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA if w > W else cv2.INTER_LINEAR)
    planes = np.empty((1, 3, H, W), np.float32)  # each channel's plane divided by 255 in float32
    for c, plane in enumerate(cv2.split(x)):
        np.divide(plane, np.float32(255.0), out=planes[0, c], dtype=np.float32)
    x = planes
    prior = None
    if horizon is not None:
        scaled = HorizonLine.from_points(
            (0.0, float(horizon.v_at(0.0)) * H / h),
            (W - 1.0, float(horizon.v_at((W - 1.0) * w / W)) * H / h),
        )
        prior = np.ascontiguousarray(prior_map(scaled, (H, W))[None, None], dtype=np.float32)
    return x, prior, (w, h)


def network_feed(
    image: np.ndarray, size: tuple[int, int], horizon: HorizonLine | None, uses_prior: bool
) -> tuple[dict[str, np.ndarray], tuple[int, int]]:
    """({"image": ..., "prior": ...}, the image's (width, height)) for an exported network: the prior is
    fed only to a network that takes one, zeros (unknown) when no horizon is given."""
    x, prior, shape = network_inputs(image, size, horizon if uses_prior else None)
    feed = {"image": x}
    if uses_prior:
        feed["prior"] = prior if prior is not None else np.zeros((1, 1, x.shape[2], x.shape[3]), np.float32)
    return feed, shape


def network_output(prob: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(3, h, w) probabilities at the network's size -> (H, W, 3) float32 at the image's ``shape`` (W, H).
    Bilinear weights sum to one, so the resized probabilities still sum to one (within 1e-6)."""
    planes = np.asarray(prob, dtype=np.float32)
    out = cv2.merge(list(planes)) if planes.shape[0] <= 4 else np.ascontiguousarray(planes.transpose(1, 2, 0))
    if out.ndim == 2:  # a single class: OpenCV's merge gives (h, w)
        out = out[..., None]
    w, h = shape
    if (out.shape[1], out.shape[0]) != (w, h):
        out = np.asarray(cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR), dtype=np.float32)
    return out
