import math
import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from waterseg import Attitude, HorizonLine, Plane
from waterseg.classes import Label
from waterseg.metrics import (
    SegmentationEvaluator,
    attitude_errors,
    binary_iou,
    confusion_matrix,
    danger_zone_mask,
    episode_horizon_rmsd,
    horizon_reference_points,
    horizon_rmsd,
    iou_per_class,
    mean_iou,
    obstacle_detection,
    pixel_accuracy,
    water_edge_errors,
)

O, W, S, I = int(Label.OBSTACLE), int(Label.WATER), int(Label.SKY), int(Label.IGNORE)


def test_confusion_and_iou_hand_computed():
    gt = np.array([[W, W], [O, S]])
    pred = np.array([[W, O], [O, S]])
    conf = confusion_matrix(pred, gt)
    assert conf.shape == (3, 4)
    assert conf[W, W] == 1 and conf[W, O] == 1 and conf[O, O] == 1 and conf[S, S] == 1
    iou = iou_per_class(conf)
    assert iou[O] == pytest.approx(1 / 2) and iou[W] == pytest.approx(1 / 2) and iou[S] == 1.0
    assert mean_iou(conf) == pytest.approx(2 / 3)
    assert pixel_accuracy(conf) == pytest.approx(3 / 4)


def test_ignore_label_is_skipped_and_bad_predictions_are_misses():
    gt = np.array([[W, I], [W, W]])
    pred = np.array([[W, O], [I, W]])
    conf = confusion_matrix(pred, gt)
    assert conf.sum() == 3 and conf[W, 3] == 1  # the IGNORE prediction is a miss for water
    assert iou_per_class(conf)[W] == pytest.approx(2 / 3)
    assert math.isnan(iou_per_class(conf)[O])  # absent from gt; predicted only on an ignored pixel


def slow_iou(pred, gt, cls):
    tp = fp = fn = 0
    for p, g in zip(pred.ravel(), gt.ravel(), strict=True):
        if g == I:
            continue
        tp += p == cls and g == cls
        fp += p == cls and g != cls
        fn += p != cls and g == cls
    return tp / (tp + fp + fn) if tp + fp + fn else float("nan")


@given(seed=st.integers(0, 10_000), n=st.integers(1, 40))
def test_iou_matches_slow_reference(seed, n):
    rng = np.random.default_rng(seed)
    gt = rng.choice([O, W, S, I], size=n)
    pred = rng.choice([O, W, S], size=n)
    iou = iou_per_class(confusion_matrix(pred, gt))
    for cls in (O, W, S):
        ref = slow_iou(pred, gt, cls)
        assert (math.isnan(ref) and math.isnan(iou[cls])) or iou[cls] == pytest.approx(ref)


def test_degenerate_segmentation_cases():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        conf = confusion_matrix(np.full((2, 2), W), np.full((2, 2), I))
        assert conf.sum() == 0 and math.isnan(mean_iou(conf)) and math.isnan(pixel_accuracy(conf))
        assert binary_iou(np.zeros((2, 2), bool), np.zeros((2, 2), bool)) == 1.0


def test_evaluator_says_which_miou():
    ev = SegmentationEvaluator()
    a = np.array([[W, W], [O, O]])
    ev.update(a, a, "f0")
    ev.update(np.array([[W, O], [O, O]]), a, "f1")
    r = ev.result()
    assert r["frames"] == 2
    assert r["water_iou_frame_mean"] == pytest.approx((1.0 + 0.5) / 2)
    assert r["iou_dataset"]["water"] == pytest.approx(3 / 4)
    assert {"miou_dataset", "miou_frame_mean", "pixel_accuracy_dataset"} <= set(r)


def test_horizon_rmsd_and_attitude():
    line = HorizonLine(0.0, 1.0, -100.0)  # v = 100
    pts = np.array([[0, 100], [10, 103], [20, 96]])
    assert horizon_rmsd(line, pts) == pytest.approx(math.sqrt((0 + 9 + 16) / 3))
    assert math.isnan(horizon_rmsd(line, np.zeros((0, 2))))
    ep = episode_horizon_rmsd([line, None, line], [pts, pts, np.array([[5, 102]])])
    assert ep["frames"] == 2 and ep["frames_missing"] == 1
    assert ep["rmsd_frame_mean"] == pytest.approx((math.sqrt(25 / 3) + 2) / 2)
    assert ep["rmsd_pooled"] == pytest.approx(math.sqrt((25 + 4) / 4))
    ref = horizon_reference_points(line, 20)  # every 8th column of a 20 px wide image
    np.testing.assert_allclose(ref[:, 0], [0, 8, 16])
    assert horizon_rmsd(line, ref) == pytest.approx(0.0, abs=1e-9)
    err = attitude_errors(Attitude.from_degrees(179, 1, 1.5), Attitude.from_degrees(-179, -1, 1.4))
    assert err["roll_deg"] == pytest.approx(-2) and err["pitch_deg"] == pytest.approx(2)
    assert err["height_m"] == pytest.approx(0.1)


def _scene(h=40, w=60, edge_row=20):
    gt = np.full((h, w), S, np.uint8)
    gt[edge_row:] = W
    gt[10:edge_row] = O  # shore above the water edge
    return gt, [np.array([[0, edge_row], [w - 1, edge_row]], float)]


def test_water_edge_perfect_and_shifted():
    gt, poly = _scene()
    e = water_edge_errors(gt, poly)
    assert e["edge_detected"] == 1.0 and e["edge_mean_px"] == pytest.approx(
        1.0
    )  # boundary pixel is 1 row above
    pred = gt.copy()
    pred[20:25] = O  # prediction puts the edge 5 px too low
    e2 = water_edge_errors(pred, poly)
    assert e2["edge_mean_px"] == pytest.approx(4.0)
    far = gt.copy()
    far[:] = W  # no obstacle at all: every column is a miss, penalised by the row as MODS does
    e3 = water_edge_errors(far, poly)
    assert e3["edge_detected"] == 0.0 and e3["edge_mean_mods_px"] == pytest.approx(20.0)


def test_water_edge_skips_columns_behind_straddling_boats():
    gt, poly = _scene()
    boxes = np.array([[10, 15, 19, 25]])  # a boat across the edge, columns 10-19
    e = water_edge_errors(gt, poly, boxes)
    assert e["edge_columns"] == 60 - 10


def test_obstacle_detection_tp_fp_fn_and_danger_zone():
    gt, poly = _scene()
    boxes = np.array([[5, 28, 12, 34], [40, 30, 45, 35]])
    pred = gt.copy()
    pred[28:35, 5:13] = O  # first obstacle found
    pred[22:28, 25:33] = O  # a false alarm on the water (48 px)
    pred[36:38, 50:52] = O  # too small to count (4 px)
    dz = np.zeros_like(gt, bool)
    dz[30:, :] = True
    allc, dzc = obstacle_detection(pred, boxes, poly, danger_zone=dz)
    assert (allc.tp, allc.fp, allc.fn) == (1, 1, 1)
    assert allc.f1 == pytest.approx(2 / (2 + 1 + 1))
    assert (dzc.tp, dzc.fp, dzc.fn) == (1, 0, 1)


def test_danger_zone_from_plane():
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    mask = danger_zone_mask(Plane.horizontal(1.0), K, (640, 480), range_m=10.0)
    # a level camera 1 m up: the ground 10 m ahead is at v = cy + f * 1 / 10 = 290
    col = mask[:, 320]
    assert not col[:285].any() and col[295:].all()
