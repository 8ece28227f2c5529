"""MODS-style water-edge and obstacle-detection metrics.

Follows the protocol of the MODS evaluation toolkit (Bovcon et al.; ``detect_wateredge.py`` and
``detect_obstacles.py`` of bborja/mods_evaluation), on waterseg's label maps:

Water edge. The ground-truth water edge is given as polylines; per column the true edge row is the
polyline's row there. Columns where a ground-truth obstacle box straddles the edge are not evaluated
(the edge cannot be pinpointed behind a boat). The predicted edge is the set of lower boundaries of
predicted obstacle regions (an obstacle pixel whose pixel below is not an obstacle). For each evaluated
column the error is the Euclidean distance from the true edge point to the nearest predicted lower
boundary (a distance transform); a column whose error exceeds ``max_distance`` (20 px, as MODS) is a
miss. Reported: ``edge_mean_px`` over the detected columns, ``edge_rmse_px`` likewise, and
``edge_mean_mods_px`` with misses penalised by the true edge row as the toolkit does, and the share of
detected columns.

Obstacles. A ground-truth obstacle (box area >= ``area_threshold``, 25 px as MODS's 5^2) is a TP when
predicted obstacle pixels cover at least ``min_overlap`` (0.15) of its box, else a FN. FPs are the
connected components of predicted obstacle pixels, at least ``area_threshold`` in area, that lie below the
true water edge (on water, where nothing was annotated) and outside every ground-truth box. With a
danger-zone mask the same counts are also made for obstacles / components that touch it.

Departures from the toolkit (documented): no DEXTR coverage correction, no splitting of one wide FP
component into several by width, no expansion of land regions by 1 % of the width, and no IMU-horizon
filtering of components above obstacles that straddle the horizon.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from waterseg.classes import Label
from waterseg.types import Plane

__all__ = [
    "DetectionCounts",
    "danger_zone_mask",
    "edge_rows_from_polylines",
    "obstacle_detection",
    "water_edge_errors",
]


def edge_rows_from_polylines(polylines: Sequence[np.ndarray], width: int) -> np.ndarray:
    """(W,) float row of the water edge per column from polylines of (u, v) points; NaN where undefined."""
    rows = np.full(width, np.nan)
    for poly in polylines:
        p = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
        if len(p) == 0:
            continue
        order = np.argsort(p[:, 0], kind="stable")
        p = p[order]
        u0, u1 = int(np.ceil(p[0, 0])), int(np.floor(p[-1, 0]))
        if len(p) == 1:
            u0 = u1 = int(round(p[0, 0]))
        us = np.arange(max(u0, 0), min(u1, width - 1) + 1)
        if us.size:
            rows[us] = np.interp(us, p[:, 0], p[:, 1])
    return rows


def _straddled_columns(edge_rows: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    bad = np.zeros(edge_rows.size, bool)
    for x0, y0, x1, y1 in np.asarray(boxes, dtype=np.float64).reshape(-1, 4):
        cols = np.arange(max(int(x0), 0), min(int(x1), edge_rows.size - 1) + 1)
        if cols.size == 0:
            continue
        r = edge_rows[cols]
        ok = np.isfinite(r)
        if np.any(ok & (y0 < r) & (y1 > r)):
            bad[cols] = True
    return bad


def water_edge_errors(
    pred_labels: np.ndarray,
    edge_polylines: Sequence[np.ndarray],
    gt_boxes: np.ndarray | None = None,
    max_distance: float = 20.0,
) -> dict[str, float]:
    """Water-edge errors of one frame (see the module docstring).

    pred_labels: (H, W) Label map. edge_polylines: true edge as (K, 2) arrays of (u, v), 0-based pixels.
    gt_boxes: (M, 4) obstacle boxes (x0, y0, x1, y1), inclusive, 0-based.
    """
    pred = np.asarray(pred_labels)
    h, w = pred.shape
    rows = edge_rows_from_polylines(edge_polylines, w)
    boxes = np.zeros((0, 4)) if gt_boxes is None else np.asarray(gt_boxes).reshape(-1, 4)
    evaluated = np.isfinite(rows) & ~_straddled_columns(rows, boxes)
    obstacle = pred == Label.OBSTACLE
    lower = np.zeros_like(obstacle)
    lower[:-1] = obstacle[:-1] & ~obstacle[1:]
    lower[-1] = obstacle[-1]
    cols = np.flatnonzero(evaluated)
    if cols.size == 0:
        nan = float("nan")
        return {
            "edge_mean_px": nan,
            "edge_rmse_px": nan,
            "edge_mean_mods_px": nan,
            "edge_detected": nan,
            "edge_columns": 0,
        }
    if lower.any():
        dist = ndimage.distance_transform_edt(~lower)
        r = np.clip(np.rint(rows[cols]).astype(int), 0, h - 1)
        err = dist[r, cols]
    else:
        err = np.full(cols.size, np.inf)
    hit = err <= max_distance
    mods = np.where(hit, err, rows[cols])
    return {
        "edge_mean_px": float(err[hit].mean()) if hit.any() else float("nan"),
        "edge_rmse_px": float(np.sqrt((err[hit] ** 2).mean())) if hit.any() else float("nan"),
        "edge_mean_mods_px": float(mods.mean()),
        "edge_detected": float(hit.mean()),
        "edge_columns": int(cols.size),
    }


@dataclass
class DetectionCounts:
    tp: int = 0
    fp: int = 0
    fn: int = 0

    def __iadd__(self, other: DetectionCounts) -> DetectionCounts:
        self.tp += other.tp
        self.fp += other.fp
        self.fn += other.fn
        return self

    @property
    def f1(self) -> float:
        d = 2 * self.tp + self.fp + self.fn
        return 2 * self.tp / d if d else float("nan")

    @property
    def precision(self) -> float:
        d = self.tp + self.fp
        return self.tp / d if d else float("nan")

    @property
    def recall(self) -> float:
        d = self.tp + self.fn
        return self.tp / d if d else float("nan")

    def as_dict(self) -> dict[str, float]:
        return {
            "TP": self.tp,
            "FP": self.fp,
            "FN": self.fn,
            "F1": self.f1,
            "precision": self.precision,
            "recall": self.recall,
        }


def obstacle_detection(
    pred_labels: np.ndarray,
    gt_boxes: np.ndarray,
    edge_polylines: Sequence[np.ndarray],
    danger_zone: np.ndarray | None = None,
    min_overlap: float = 0.15,
    area_threshold: int = 25,
) -> tuple[DetectionCounts, DetectionCounts]:
    """TP / FP / FN of one frame, overall and inside the danger zone (zeros without a zone)."""
    pred = np.asarray(pred_labels)
    h, w = pred.shape
    obstacle = pred == Label.OBSTACLE
    boxes = np.asarray(gt_boxes, dtype=np.int64).reshape(-1, 4)
    dz = np.zeros((h, w), bool) if danger_zone is None else np.asarray(danger_zone, dtype=bool)
    all_c, dz_c = DetectionCounts(), DetectionCounts()
    in_box = np.zeros((h, w), bool)
    for x0, y0, x1, y1 in boxes:
        x0c, y0c, x1c, y1c = max(x0, 0), max(y0, 0), min(x1, w - 1), min(y1, h - 1)
        if x1c < x0c or y1c < y0c:
            continue
        in_box[y0c : y1c + 1, x0c : x1c + 1] = True
        area = (x1 - x0 + 1) * (y1 - y0 + 1)
        if area < area_threshold:
            continue
        covered = obstacle[y0c : y1c + 1, x0c : x1c + 1].sum() / area
        inside = bool(dz[y0c : y1c + 1, x0c : x1c + 1].any())
        if covered >= min_overlap:
            all_c.tp += 1
            dz_c.tp += inside
        else:
            all_c.fn += 1
            dz_c.fn += inside
    rows = edge_rows_from_polylines(edge_polylines, w)
    below = np.zeros((h, w), bool)
    vv = np.arange(h)[:, None]
    ok = np.isfinite(rows)
    below[:, ok] = vv > rows[None, ok]
    candidates = obstacle & below & ~in_box
    labels, n = ndimage.label(candidates)
    if n:
        areas = np.bincount(labels.ravel(), minlength=n + 1)
        touches = np.bincount(labels[dz].ravel(), minlength=n + 1) if dz.any() else np.zeros(n + 1, int)
        for i in range(1, n + 1):
            if areas[i] >= area_threshold:
                all_c.fp += 1
                dz_c.fp += bool(touches[i] > 0)
    return all_c, dz_c


def danger_zone_mask(
    plane: Plane, K: np.ndarray, image_size: tuple[int, int], range_m: float = 15.0
) -> np.ndarray:
    """(H, W) bool: pixels whose ray meets the water plane within ``range_m`` of the point below the camera.

    MODS builds its danger zone from the IMU plane with a 15 m range the same way (as a projected polygon).
    """
    w, h = image_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(np.asarray(K, dtype=np.float64)).T
    n, d = plane.normal, plane.d
    denom = rays @ n
    hits = denom < 0
    t = np.zeros(denom.shape)
    t[hits] = -d / denom[hits]
    X = rays * t[..., None]
    foot = -d * n  # the point of the plane below the camera
    dist = np.linalg.norm(X - foot, axis=-1)
    return hits & (dist <= range_m)
