import math
import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from waterseg.metrics import RoadCounts, road_counts, road_metrics
from waterseg.metrics.road import THRESHOLDS


def slow_metrics(prob, gt, valid=None):
    """Obviously-correct reference: loop over thresholds and samples."""
    p = np.asarray(prob, dtype=np.float64).ravel()
    if np.asarray(prob).dtype == np.uint8:
        p = p / 255.0
    g = np.asarray(gt, bool).ravel()
    if valid is not None:
        v = np.asarray(valid, bool).ravel()
        p, g = p[v], g[v]
    P, N = int(g.sum()), int((~g).sum())
    curves = []
    for t in THRESHOLDS:
        fn = sum(1 for pi, gi in zip(p, g, strict=True) if gi and pi < t)
        fp = sum(1 for pi, gi in zip(p, g, strict=True) if not gi and pi >= t)
        tp, tn = P - fn, N - fp
        prec = tp / (tp + fp) if tp + fp else 1.0
        rec = tp / P if P else 1.0
        curves.append((t, tp, fp, fn, tn, prec, rec))
    kept = [c for c in curves if not (c[5] == 0 and c[6] == 0)]
    fs = [2 * c[5] * c[6] / (c[5] + c[6]) for c in kept]
    i = int(np.argmax(fs))
    best = kept[i]
    ap = np.mean([max([c[5] for c in kept if c[6] >= r - 1e-12], default=0.0) for r in np.linspace(0, 1, 11)])
    return {
        "MaxF": fs[i],
        "AvgPrec": ap,
        "PRE": best[5],
        "REC": best[6],
        "threshold": best[0],
        "FPR": best[2] / N if N else 0.0,
        "FNR": best[3] / P if P else 0.0,
        "Acc": (best[1] + best[4]) / (P + N),
    }


def test_tiny_hand_computed_case():
    # 2x2: water at the top with probabilities 0.9 and 0.4, non-water 0.6 and 0.1
    prob = np.array([[0.9, 0.4], [0.6, 0.1]])
    gt = np.array([[True, True], [False, False]])
    m = road_metrics(road_counts(prob, gt))
    # the best thresholds give TP 2, FP 1 (t in (0.1, 0.4]): P = 2/3, R = 1, F = 0.8;
    # or TP 1, FP 0 (t in (0.6, 0.9]): P = 1, R = 0.5, F = 2/3 -> MaxF 0.8
    assert m.max_f == pytest.approx(0.8)
    assert m.precision == pytest.approx(2 / 3) and m.recall == pytest.approx(1.0)
    assert m.fpr == pytest.approx(0.5) and m.fnr == 0.0 and m.accuracy == pytest.approx(0.75)
    assert 0.1 < m.threshold <= 0.4
    # AvgPrec: max precision at recall >= r is 1 for r <= 0.5, 2/3 above: (6 * 1 + 5 * 2/3) / 11
    assert m.avg_prec == pytest.approx((6 + 5 * 2 / 3) / 11)


def test_uint8_probabilities_equal_float():
    rng = np.random.default_rng(0)
    q = rng.integers(0, 256, (30, 40)).astype(np.uint8)
    gt = rng.random((30, 40)) < 0.4
    a = road_metrics(road_counts(q, gt))
    b = road_metrics(road_counts(q / 255.0, gt))
    assert a == b


@pytest.mark.parametrize("case", ["no_positives", "no_negatives", "all_ignored", "perfect", "all_wrong"])
def test_degenerate_cases_are_defined_without_warnings(case):
    prob = np.array([0.2, 0.8, 0.5, 1.0])
    gt = {
        "no_positives": [0, 0, 0, 0],
        "no_negatives": [1, 1, 1, 1],
        "all_ignored": [1, 0, 1, 0],
        "perfect": [0, 1, 0, 1],
        "all_wrong": [1, 0, 1, 0],
    }[case]
    valid = np.zeros(4, bool) if case == "all_ignored" else None
    if case == "all_wrong":
        prob = np.array([0.0, 1.0, 0.0, 1.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = road_metrics(road_counts(prob, np.array(gt, bool), valid))
    if case == "all_ignored":
        assert m.empty and all(math.isnan(v) for v in (m.max_f, m.avg_prec, m.accuracy))
        return
    assert not m.empty
    values = m.as_dict()
    assert all(np.isfinite(v) for k, v in values.items() if k != "empty")
    if case == "perfect":
        assert m.max_f == 1.0 and m.accuracy == 1.0 and m.avg_prec == 1.0
    if case == "no_negatives":
        assert m.max_f == 1.0 and m.fpr == 0.0
    if case == "no_positives":
        assert m.recall == 1.0 and m.fnr == 0.0


def test_valid_mask_is_honoured():
    prob = np.array([0.9, 0.1, 0.9, 0.1])
    gt = np.array([True, False, False, True])
    valid = np.array([True, True, False, False])
    assert road_metrics(road_counts(prob, gt, valid)).max_f == 1.0
    assert road_metrics(road_counts(prob, gt)).max_f < 1.0


@given(
    prob=arrays(np.float64, st.integers(1, 60), elements=st.floats(0, 1)),
    seed=st.integers(0, 10_000),
)
def test_vectorised_equals_slow_reference(prob, seed):
    rng = np.random.default_rng(seed)
    gt = rng.random(prob.shape) < 0.5
    valid = rng.random(prob.shape) < 0.85
    if not valid.any():
        return
    fast = road_metrics(road_counts(prob, gt, valid)).as_dict()
    slow = slow_metrics(prob, gt, valid)
    for key, value in slow.items():
        assert fast[key] == pytest.approx(value, abs=1e-12), key


@given(seed=st.integers(0, 10_000), splits=st.integers(1, 6))
def test_invariant_to_frame_splitting(seed, splits):
    rng = np.random.default_rng(seed)
    prob = rng.random(300)
    gt = rng.random(300) < 0.3
    whole = road_metrics(road_counts(prob, gt))
    cuts = np.sort(rng.choice(np.arange(1, 300), size=splits - 1, replace=False)) if splits > 1 else []
    acc = RoadCounts()
    for part_p, part_g in zip(np.split(prob, cuts), np.split(gt, cuts), strict=True):
        acc.update(part_p, part_g)
    assert road_metrics(acc) == whole


def test_shape_errors():
    with pytest.raises(ValueError, match="same shape"):
        road_counts(np.zeros(3), np.zeros(4, bool))
    with pytest.raises(ValueError, match="NaN"):
        road_counts(np.array([np.nan]), np.array([True]))
