"""Lines of a label map (numpy only): the top of the water in each column, and the horizon or shore line
fitted through it. Used by the pipelines (the visual horizon, obstacles on the water), by training (the
horizon prior of a labelled photo) and by the metrics (the water-edge error); pixel (u, v)'s centre is
the image point (u, v) (:func:`waterseg.geometry.horizon.horizon_distance_map`).
"""

from __future__ import annotations

import numpy as np

from waterseg.classes import Label
from waterseg.geometry.horizon import horizon_distance_map
from waterseg.types import HorizonLine

__all__ = [
    "fit_horizon_line",
    "horizon_from_labels",
    "shore_line_from_labels",
    "water_edge_points",
    "water_top",
]


def water_top(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(columns, rows) of the top of the water region connected to the bottom of each column: the first
    water row scanning up from the bottom until a non-water, non-ignore pixel ends the run."""
    lab = np.asarray(labels)
    h = lab.shape[0]
    water = lab == Label.WATER
    ok = (water | (lab == Label.IGNORE))[::-1]  # bottom row first
    # columns whose bottom holds water (within the last 3 rows)
    starts = water[max(h - 3, 0) :].any(axis=0)
    full = ok.all(axis=0)
    run = np.where(full, h, np.argmin(ok, axis=0))  # length of the water / ignore run from the bottom
    top = h - run
    # the run must hold water (not ignore alone): the last water row at or below top
    rows_idx = np.arange(h)[:, None]
    has_water = (water & (rows_idx >= top[None, :])).any(axis=0)
    keep = starts & (run > 0) & has_water
    cols = np.flatnonzero(keep)
    return cols.astype(np.float64), top[keep].astype(np.float64)


def water_edge_points(
    labels: np.ndarray, top: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) image points of the water's top edge: in each column of :func:`water_top`, the boundary
    between the first water pixel (row ``top``, centre at v = top) and the pixel above it, v = top - 0.5.
    A line fitted to them is the boundary itself, not half a pixel below it. ``top``: :func:`water_top`
    of these labels, when the caller has it already."""
    u, v = water_top(labels) if top is None else top
    return u, v - 0.5


def fit_horizon_line(
    u: np.ndarray, v: np.ndarray, width: int, *, iterations: int = 3, min_points: int = 10
) -> HorizonLine | None:
    """A robust least-squares line v = m u + c through (u, v) (trimmed at 2.5 MAD twice); None with fewer
    than ``min_points`` points or a slope above 45 degrees."""
    u = np.asarray(u, np.float64)
    v = np.asarray(v, np.float64)
    keep = np.isfinite(u) & np.isfinite(v)
    if keep.sum() < min_points:
        return None
    coef = np.zeros(2)
    for _ in range(iterations):
        if keep.sum() < min_points:
            return None
        A = np.column_stack([u[keep], np.ones(int(keep.sum()))])
        coef, *_ = np.linalg.lstsq(A, v[keep], rcond=None)
        r = v - (coef[0] * u + coef[1])
        mad = float(np.median(np.abs(r[keep]))) + 1e-6
        keep = keep & (np.abs(r) < max(2.5 * 1.4826 * mad, 1.5))
    m, c = float(coef[0]), float(coef[1])
    if abs(m) > 1.0:
        return None
    return HorizonLine.from_points((0.0, c), (width - 1.0, m * (width - 1.0) + c))


def horizon_from_labels(
    labels: np.ndarray, *, sky_only: bool = True, top: tuple[np.ndarray, np.ndarray] | None = None
) -> HorizonLine | None:
    """The horizon a label map implies: a robust line through the columns where water meets sky directly
    (``sky_only``; the sea horizon), or through the top of the water in every column. None when too few
    columns show it (a shore hides it), or when the line is not a horizon: more than 1 % of the water lies
    more than 3 px above it. ``top``: :func:`water_top` of these labels, when the caller has it already."""
    lab = np.asarray(labels)
    h, w = lab.shape
    u, v = water_top(lab) if top is None else top
    if sky_only and u.size:
        sky = lab[np.clip(v.astype(int) - 1, 0, h - 1), u.astype(int)] == Label.SKY  # above the first water
        u, v = u[sky], v[sky]
    line = fit_horizon_line(u, v - 0.5, w, min_points=max(10, w // 20))  # through the edge above it
    if line is None:
        return None
    water = lab == Label.WATER
    n_water = int(np.count_nonzero(water))
    if n_water:
        # pixel centres; the distance of every pixel, then counted over the water (no gather of its pixels)
        above = horizon_distance_map(line, (h, w)) < -3.0
        above &= water  # the water more than 3 px above the line
        if np.count_nonzero(above) > 0.01 * n_water:
            return None
    return line


def shore_line_from_labels(labels: np.ndarray, max_residual_px: float = 3.0) -> HorizonLine | None:
    """Where shore hides the sea horizon: a robust line along the top of the water in every column, kept
    only when the water's edge is that straight (median residual at most ``max_residual_px``): a far,
    level shore, just below the true horizon."""
    lab = np.asarray(labels)
    w = lab.shape[1]
    u, v = water_edge_points(lab)
    line = fit_horizon_line(u, v, w, min_points=max(10, w // 4))
    if line is None:
        return None
    r = np.abs(np.asarray(line.v_at(u)) - v)
    return line if float(np.median(r)) <= max_residual_px else None
