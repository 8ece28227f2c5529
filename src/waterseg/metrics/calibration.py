"""How well a water probability is calibrated: the expected calibration error (ECE) of p(water), pooled over
a dataset's scored pixels. Pure numpy.

The probabilities are put in ``bins`` equal bins of [0, 1] (15, the usual choice; p = 1 falls in the
last); in each bin the mean predicted probability (its confidence) is compared with the share of its
pixels that are water (its accuracy). ECE = sum over bins of (pixels in the bin / all pixels) x
|accuracy - confidence|: 0 for a perfectly calibrated probability; a network that says 0.9 where water is
found 70 % of the time adds 0.2 for those pixels. The maximum calibration error (MCE, the worst bin's gap)
and the reliability table come with it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["ECE_BINS", "CalibrationCounts"]

#: the number of equal bins of [0, 1]
ECE_BINS = 15


@dataclass
class CalibrationCounts:
    """Per bin: pixels, the sum of their probabilities, the number of them that are water."""

    bins: int = ECE_BINS
    count: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    prob_sum: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float64))
    positives: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def __post_init__(self) -> None:
        if self.bins < 1:
            raise ValueError(f"bins must be at least 1, got {self.bins}")
        if self.count.size == 0:
            self.count = np.zeros(self.bins, np.int64)
            self.prob_sum = np.zeros(self.bins, np.float64)
            self.positives = np.zeros(self.bins, np.int64)

    def update(self, prob: np.ndarray, truth: np.ndarray, valid: np.ndarray | None = None) -> None:
        """``prob``: (H, W) water probability in [0, 1]; ``truth``: (H, W) bool, water; ``valid``: the
        pixels scored (None: all). A NaN or a value outside [0, 1] is a ValueError."""
        p = np.asarray(prob, np.float64)
        t = np.asarray(truth, bool)
        if p.shape != t.shape:
            raise ValueError(f"prob {p.shape} and truth {t.shape} must have the same shape")
        if valid is not None:
            v = np.asarray(valid, bool)
            p, t = p[v], t[v]
        else:
            p, t = p.ravel(), t.ravel()
        if p.size and (not np.isfinite(p).all() or p.min() < 0.0 or p.max() > 1.0):
            raise ValueError("prob must be a probability: finite, in [0, 1]")
        b = np.minimum((p * self.bins).astype(np.int64), self.bins - 1)
        self.count += np.bincount(b, minlength=self.bins)
        self.prob_sum += np.bincount(b, weights=p, minlength=self.bins)
        self.positives += np.bincount(b, weights=t, minlength=self.bins).astype(np.int64)

    def merge(self, other: CalibrationCounts) -> CalibrationCounts:
        if other.bins != self.bins:
            raise ValueError("counts of different bins cannot be pooled")
        return CalibrationCounts(
            self.bins,
            self.count + other.count,
            self.prob_sum + other.prob_sum,
            self.positives + other.positives,
        )

    def summary(self) -> dict[str, Any]:
        """``ece`` and ``mce`` (None without a pixel), ``pixels``, and per bin its range, pixels,
        confidence and accuracy (``reliability``)."""
        n = int(self.count.sum())
        nonzero = self.count > 0
        conf = np.divide(self.prob_sum, self.count, out=np.zeros(self.bins), where=nonzero)
        acc = np.divide(self.positives, self.count, out=np.zeros(self.bins), where=nonzero)
        gap = np.abs(acc - conf)
        edges = np.linspace(0.0, 1.0, self.bins + 1)
        return {
            "bins": self.bins,
            "pixels": n,
            "ece": float((self.count * gap).sum() / n) if n else None,
            "mce": float(gap[nonzero].max()) if n else None,
            "reliability": [
                {
                    "range": [float(edges[i]), float(edges[i + 1])],
                    "pixels": int(self.count[i]),
                    "confidence": float(conf[i]) if nonzero[i] else None,
                    "accuracy": float(acc[i]) if nonzero[i] else None,
                }
                for i in range(self.bins)
            ],
        }
