"""Semantic segmentation metrics: confusion counts, IoU per class, mIoU, pixel accuracy, water IoU.

Two stages (counts, then pure functions). "Dataset-wide" means computed from the confusion matrix
summed over all frames; "per frame" means computed for each frame and then averaged over frames (the
FusedWSS paper's mIoU is the per-frame water IoU averaged over an episode). Outputs name which.
IGNORE (255) in the ground truth is never counted. A class absent from both prediction and ground
truth has an undefined IoU (NaN), which means skip.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from waterseg.classes import Label

__all__ = [
    "CLASSES",
    "SegmentationEvaluator",
    "binary_iou",
    "confusion_matrix",
    "iou_per_class",
    "mean_iou",
    "pixel_accuracy",
    "water_iou",
    "water_top_error",
]

#: The evaluated classes, in confusion-matrix order.
CLASSES = (Label.OBSTACLE, Label.WATER, Label.SKY)


def confusion_matrix(
    pred: np.ndarray, gt: np.ndarray, num_classes: int = 3, ignore: int = int(Label.IGNORE)
) -> np.ndarray:
    """(C, C + 1) int64 counts: rows = ground-truth class, columns = predicted class, and a last column
    for pixels whose prediction is none of the C classes (e.g. IGNORE in a prediction: a miss that lowers
    recall without adding to another class). Ground truth equal to ``ignore`` is skipped."""
    pred = np.asarray(pred)
    gt = np.asarray(gt)
    if pred.shape != gt.shape:
        raise ValueError(f"pred {pred.shape} and gt {gt.shape} must have the same shape")
    g = gt.ravel().astype(np.int64)
    p = pred.ravel().astype(np.int64)
    keep = (g != ignore) & (g >= 0) & (g < num_classes)
    g, p = g[keep], p[keep]
    p = np.where((p >= 0) & (p < num_classes), p, num_classes)
    conf = np.bincount(g * (num_classes + 1) + p, minlength=num_classes * (num_classes + 1))
    return conf.reshape(num_classes, num_classes + 1).astype(np.int64)


def iou_per_class(conf: np.ndarray) -> np.ndarray:
    """(C,) IoU = TP / (TP + FP + FN) from a (C, C + 1) confusion matrix; NaN where the class is absent
    from both ground truth and prediction."""
    conf = np.asarray(conf)
    c = conf.shape[0]
    tp = np.diag(conf[:, :c]).astype(np.float64)
    union = conf.sum(axis=1) + conf[:, :c].sum(axis=0) - tp
    out = np.full(c, np.nan)
    np.divide(tp, union, out=out, where=union > 0)
    return out


def mean_iou(conf: np.ndarray) -> float:
    """Mean of the defined class IoUs (NaN when none is defined)."""
    iou = iou_per_class(conf)
    ok = np.isfinite(iou)
    return float(iou[ok].mean()) if ok.any() else float("nan")


def pixel_accuracy(conf: np.ndarray) -> float:
    """Correct / all evaluated pixels (NaN when there are none)."""
    conf = np.asarray(conf)
    total = float(conf.sum())
    return float(np.trace(conf[:, : conf.shape[0]])) / total if total > 0 else float("nan")


def binary_iou(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None) -> float:
    """IoU of two boolean masks over the valid pixels; 1.0 when both are empty (nothing to get wrong)."""
    p = np.asarray(pred, dtype=bool)
    g = np.asarray(gt, dtype=bool)
    if p.shape != g.shape:
        raise ValueError(f"pred {p.shape} and gt {g.shape} must have the same shape")
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        p, g = p & v, g & v
    union = int(np.count_nonzero(p | g))
    return float(np.count_nonzero(p & g)) / union if union else 1.0


def water_iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """One frame's water IoU: the water class of ``pred`` against that of the label map ``gt`` over its
    labelled pixels (``gt != IGNORE``); 1.0 when neither has water. The one definition every benchmark,
    training log and cross-validation reports ("water IoU", mean per image)."""
    valid = np.asarray(gt) != Label.IGNORE
    return binary_iou(np.asarray(pred) == Label.WATER, np.asarray(gt) == Label.WATER, valid)


def water_top_error(pred: np.ndarray, gt: np.ndarray) -> float:
    """One frame's water-edge error in px: over the columns where ``gt`` has water connected to the
    bottom, the mean |predicted - true| row of the top of that water (a column where the prediction has
    none counts as the true row's distance to the bottom); NaN when ``gt`` has no such column."""
    from waterseg.geometry.labels import water_top

    gt = np.asarray(gt)
    gu, gv = water_top(gt)
    if gu.size == 0:
        return float("nan")
    pu, pv = water_top(np.where(gt == Label.IGNORE, Label.IGNORE, np.asarray(pred)).astype(np.uint8))
    prow = np.full(gt.shape[1], float(gt.shape[0]))
    prow[pu.astype(int)] = pv
    return float(np.mean(np.abs(prow[gu.astype(int)] - gv)))


@dataclass
class SegmentationEvaluator:
    """Accumulates the dataset-wide confusion matrix and per-frame water IoU, one frame at a time."""

    num_classes: int = 3
    conf: np.ndarray = field(default_factory=lambda: np.zeros((3, 4), np.int64))
    frame_water_iou: list[float] = field(default_factory=list)
    frame_miou: list[float] = field(default_factory=list)
    frame_ids: list[str] = field(default_factory=list)

    def update(self, pred: np.ndarray, gt: np.ndarray, frame_id: str = "") -> dict[str, float]:
        """Add one frame; returns its per-frame metrics."""
        conf = confusion_matrix(pred, gt, self.num_classes)
        self.conf += conf
        w = water_iou(pred, gt)
        miou = mean_iou(conf)
        self.frame_water_iou.append(w)
        self.frame_miou.append(miou)
        self.frame_ids.append(frame_id)
        return {"water_iou": w, "miou": miou}

    def result(self) -> dict[str, object]:
        conf = self.conf
        iou = iou_per_class(conf)
        names = [Label(c).name.lower() for c in CLASSES[: self.num_classes]]
        frames = np.array(self.frame_water_iou)
        fm = np.array(self.frame_miou)
        return {
            "frames": len(self.frame_ids),
            "iou_dataset": {n: float(v) for n, v in zip(names, iou, strict=True)},
            "miou_dataset": mean_iou(conf),
            "pixel_accuracy_dataset": pixel_accuracy(conf),
            "water_iou_frame_mean": float(frames.mean()) if frames.size else float("nan"),
            "miou_frame_mean": float(np.nanmean(fm)) if np.isfinite(fm).any() else float("nan"),
        }
