"""Bird's-eye view of the water plane: a metric grid whose cells are looked up in an image label map."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from waterseg.errors import ConfigError
from waterseg.types import Plane

__all__ = ["BEVConfig", "BEVGrid", "bev_grid", "plane_grid_pixels"]


@dataclass(frozen=True)
class BEVConfig:
    forward_m: float = 40.0  # grid reaches this far ahead of the camera's foot point
    lateral_m: float = 20.0  # ... and this far to each side
    resolution_m: float = 0.2

    def __post_init__(self) -> None:
        if self.forward_m <= 0 or self.lateral_m <= 0 or self.resolution_m <= 0:
            raise ConfigError("bev: forward_m, lateral_m and resolution_m must be positive")


@dataclass
class BEVGrid:
    """cells (rows, cols) uint8 labels (Label values; 255 = unknown); row 0 is the far edge, the camera's
    foot point is at the bottom centre. ``resolution_m`` per cell."""

    cells: np.ndarray
    resolution_m: float
    forward_m: float
    lateral_m: float


def _grid_axes(plane: Plane, config: BEVConfig) -> tuple[np.ndarray, ...]:
    """(foot, fwd, right, f (rows,), lat (cols,)) of the grid on ``plane``: its cell centres are
    ``foot + f[r] * fwd + lat[c] * right``."""
    n = np.asarray(plane.normal, float)
    foot = -plane.d * n
    z = np.array([0.0, 0.0, 1.0])
    fwd = z - (z @ n) * n
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, n)  # n points up (towards the camera: -y), so fwd x n points right (+x)
    res = config.resolution_m
    rows = round(config.forward_m / res)
    cols = 2 * round(config.lateral_m / res)
    f = (rows - 0.5 - np.arange(rows)) * res  # row 0 = far
    lat = (np.arange(cols) + 0.5) * res - config.lateral_m
    return foot, fwd, right, f, lat


def plane_grid_pixels(plane: Plane, K: np.ndarray, config: BEVConfig) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (rows, cols, 2) of every grid cell centre on ``plane`` and a validity mask (in
    front of the camera). Axes: forward = the camera's optical axis projected onto the plane, right =
    forward x up."""
    foot, fwd, right, f, lat = _grid_axes(plane, config)
    X = (
        foot[None, None, :]
        + f[:, None, None] * fwd[None, None, :]
        + lat[None, :, None] * right[None, None, :]
    )
    proj = X @ np.asarray(K, float).T
    zc = proj[..., 2]
    ok = zc > 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = proj[..., :2] / np.where(ok, zc, 1.0)[..., None]
    return uv, ok


def bev_grid(labels: np.ndarray, plane: Plane, K: np.ndarray, config: BEVConfig | None = None) -> BEVGrid:
    """Look up each grid cell of ``plane`` in ``labels`` (H, W) uint8; cells outside the image are 255.

    A cell is labelled with the class of the pixel that sees its point on the plane, so an obstacle
    casts its label over the water behind it (what a single camera can know)."""
    cfg = config or BEVConfig()
    h, w = labels.shape
    # plane_grid_pixels' projection, one image coordinate at a time from the grid's two axes (a quarter
    # of the time of the (rows, cols, 3) points and their product with K; the same cells)
    foot, fwd, right, f, lat = _grid_axes(plane, cfg)
    Kf = np.asarray(K, float)
    a, b, c = Kf @ foot, Kf @ fwd, Kf @ right
    col, row = f[:, None], lat[None, :]
    zc = (a[2] + col * b[2]) + row * c[2]
    ok = zc > 1e-6
    zc[~ok] = 1.0
    inv = 1.0 / zc
    u = np.floor(((a[0] + col * b[0]) + row * c[0]) * inv)
    v = np.floor(((a[1] + col * b[1]) + row * c[1]) * inv)
    inside = ok & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    cells = np.ascontiguousarray(labels).reshape(-1).take(np.where(inside, v * w + u, 0).astype(np.intp))
    cells = cells.astype(np.uint8, copy=False)
    cells[~inside] = 255
    return BEVGrid(cells, cfg.resolution_m, cfg.forward_m, cfg.lateral_m)
