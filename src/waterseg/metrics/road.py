"""KITTI-road style metrics (the CM paper's): MaxF, AvgPrec, PRE, REC, FPR, FNR, Acc at the MaxF threshold.

Definitions (../shared/design/ARCHITECTURE.md, matching the KITTI road devkit's ``evalExp`` and
``pxEval_maximizeFMeasure``): the prediction is a water probability p in [0, 1]; thresholds
t_k = k / 255, k = 0..255; over the whole dataset FN(t) = positives with p < t, FP(t) = negatives with
p >= t (samples outside the valid mask are ignored); TP = P - FN, TN = N - FP; recall = TP / P,
precision = TP / (TP + FP), F = 2 P R / (P + R). MaxF = max over thresholds; AvgPrec = mean over
r in {0, 0.1, ..., 1} of the largest precision at recall >= r; PRE, REC, FPR = FP / N, FNR = FN / P and
Acc = (TP + TN) / (P + N) are reported at the MaxF threshold.

Degenerate cases are defined, never a division warning: precision is 1 where nothing is predicted
positive (TP + FP = 0); recall is 1 and FNR 0 when there are no positives; FPR is 0 when there are no
negatives; thresholds where precision and recall are both 0 are dropped, as in the devkit. With no valid
sample at all every metric is NaN and ``empty`` is True. Departure from the devkit: it adds 1e-10 to
denominators; we handle zeros exactly, so values agree to ~1e-10.

Counts are accumulated one frame at a time in two 256-bin histograms (constant memory), and the same
functions serve pixels and LiDAR points (pass 1D arrays).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["THRESHOLDS", "RoadCounts", "RoadMetrics", "road_counts", "road_metrics"]

#: t_k = k / 255
THRESHOLDS = np.arange(256, dtype=np.float64) / 255.0


@dataclass
class RoadCounts:
    """Histograms of the probability bin of positives and negatives: bin k holds p with t_k <= p < t_k+1."""

    pos: np.ndarray = field(default_factory=lambda: np.zeros(256, np.int64))
    neg: np.ndarray = field(default_factory=lambda: np.zeros(256, np.int64))

    def __add__(self, other: RoadCounts) -> RoadCounts:
        return RoadCounts(self.pos + other.pos, self.neg + other.neg)

    def __iadd__(self, other: RoadCounts) -> RoadCounts:
        self.pos += other.pos
        self.neg += other.neg
        return self

    @property
    def positives(self) -> int:
        return int(self.pos.sum())

    @property
    def negatives(self) -> int:
        return int(self.neg.sum())

    def update(self, prob: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None) -> RoadCounts:
        """Add one frame (in place); returns self."""
        self += road_counts(prob, gt, valid)
        return self

    def fn_fp(self) -> tuple[np.ndarray, np.ndarray]:
        """FN(t_k) and FP(t_k), k = 0..255."""
        fn = np.concatenate([[0], np.cumsum(self.pos)[:-1]])  # positives with bin < k
        fp = self.negatives - np.concatenate([[0], np.cumsum(self.neg)[:-1]])  # negatives with bin >= k
        return fn, fp


def _bins(prob: np.ndarray) -> np.ndarray:
    p = np.asarray(prob)
    if p.dtype == np.uint8:
        return p.astype(np.int64).ravel()  # a 0-255 probability image: p = q / 255 exactly
    p = np.clip(np.asarray(p, dtype=np.float64).ravel(), 0.0, 1.0)
    if np.isnan(p).any():
        raise ValueError("prob contains NaN")
    return np.searchsorted(THRESHOLDS, p, side="right") - 1  # largest k with k / 255 <= p


def road_counts(prob: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None) -> RoadCounts:
    """Counts of one frame (or point set).

    prob: (...) water probability in [0, 1] (float) or 0-255 (uint8). gt: (...) bool, True = water.
    valid: (...) bool or None (all valid). Shapes must match.
    """
    prob = np.asarray(prob)
    gt = np.asarray(gt, dtype=bool)
    if prob.shape != gt.shape:
        raise ValueError(f"prob {prob.shape} and gt {gt.shape} must have the same shape")
    bins = _bins(prob)
    g = gt.ravel()
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        if v.shape != gt.shape:
            raise ValueError(f"valid {v.shape} must have the shape of gt {gt.shape}")
        keep = v.ravel()
        bins, g = bins[keep], g[keep]
    return RoadCounts(
        np.bincount(bins[g], minlength=256).astype(np.int64),
        np.bincount(bins[~g], minlength=256).astype(np.int64),
    )


@dataclass(frozen=True)
class RoadMetrics:
    """KITTI-road metrics at the MaxF threshold (all in [0, 1]; NaN when ``empty``)."""

    max_f: float
    avg_prec: float
    precision: float
    recall: float
    fpr: float
    fnr: float
    accuracy: float
    threshold: float
    positives: int
    negatives: int
    empty: bool = False

    def as_dict(self, percent: bool = False) -> dict[str, float | int | bool]:
        """Keys as the CM paper's tables: MaxF, AvgPrec, PRE, REC, FPR, FNR, Acc (+ threshold, counts)."""
        s = 100.0 if percent else 1.0
        return {
            "MaxF": self.max_f * s,
            "AvgPrec": self.avg_prec * s,
            "PRE": self.precision * s,
            "REC": self.recall * s,
            "FPR": self.fpr * s,
            "FNR": self.fnr * s,
            "Acc": self.accuracy * s,
            "threshold": self.threshold,
            "positives": self.positives,
            "negatives": self.negatives,
            "empty": self.empty,
        }


def road_metrics(counts: RoadCounts) -> RoadMetrics:
    """Metrics of accumulated counts (see the module docstring for the exact definitions)."""
    P, N = counts.positives, counts.negatives
    if P + N == 0:
        nan = float("nan")
        return RoadMetrics(nan, nan, nan, nan, nan, nan, nan, nan, 0, 0, empty=True)
    fn, fp = counts.fn_fp()
    tp = P - fn
    tn = N - fp
    pred_pos = tp + fp
    precision = np.divide(tp, pred_pos, out=np.ones(256), where=pred_pos > 0)
    recall = tp / P if P > 0 else np.ones(256)
    keep = ~((precision == 0) & (recall == 0))
    if not keep.any():  # every threshold has TP = 0 with positives present
        return RoadMetrics(
            0.0,
            0.0,
            0.0,
            0.0,
            float(fp[0]) / N if N else 0.0,
            1.0,
            float(tn[0]) / (P + N),
            float(THRESHOLDS[0]),
            P,
            N,
        )
    idx = np.flatnonzero(keep)
    pr, rc = precision[idx], recall[idx]
    f = 2 * pr * rc / (pr + rc)
    best_i = int(np.argmax(f))
    k = int(idx[best_i])
    ap = []
    for r in np.linspace(0.0, 1.0, 11):
        sel = rc >= r - 1e-12
        ap.append(float(pr[sel].max()) if sel.any() else 0.0)
    return RoadMetrics(
        max_f=float(f[best_i]),
        avg_prec=float(np.mean(ap)),
        precision=float(precision[k]),
        recall=float(recall[k]),
        fpr=float(fp[k]) / N if N else 0.0,
        fnr=float(fn[k]) / P if P else 0.0,
        accuracy=float(tp[k] + tn[k]) / (P + N),
        threshold=float(THRESHOLDS[k]),
        positives=P,
        negatives=N,
    )
