"""The grouped cross-validation protocol: near-duplicate groups, folds, scores, resume, prior scores."""

from __future__ import annotations

import json

import numpy as np
import pytest

from waterseg import Label
from waterseg.train.appearance_cv import assign_folds, near_duplicate_groups, score_predictions


def _frame(seed: int, hz: int = 30, h: int = 64, w: int = 96) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    lab = np.full((h, w), Label.SKY, np.uint8)
    lab[hz:] = Label.WATER
    x0 = int(rng.integers(0, w - 20))
    lab[hz - 10 : hz + 4, x0 : x0 + 16] = Label.OBSTACLE
    img = np.zeros((h, w, 3), np.uint8)
    img[lab == Label.SKY] = rng.integers(120, 255, 3)
    img[lab == Label.WATER] = rng.integers(0, 120, 3)
    img[lab == Label.OBSTACLE] = rng.integers(0, 255, 3)
    return img, lab


def test_near_duplicates_share_a_group_and_a_fold():
    a, _ = _frame(0)
    b, _ = _frame(1)
    c, _ = _frame(2)
    noisy = np.clip(a.astype(int) + 3, 0, 255).astype(np.uint8)  # the same scene, a little brighter
    images = [a, noisy, b, c, a.copy(), b]
    ids = ["type1/001", "type1/002", "type1/010", "type1/020", "type2/001", "type3/050"]
    types = ["type1", "type1", "type1", "type1", "type2", "type3"]
    groups = near_duplicate_groups(images, ids, types)
    # consecutive look-alikes (001, 002), and the same scene in another type (type2/001) join one group;
    # an exact copy far away in numbering and type (type3/050 = type1/010) joins too
    assert groups[0] == groups[1] == groups[4]
    assert groups[2] == groups[5]
    assert len({groups[0], groups[2], groups[3]}) == 3
    folds = assign_folds(groups, types, k=3)
    for g in set(groups):  # no group straddles folds
        assert len({folds[i] for i in range(len(ids)) if groups[i] == g}) == 1
    assert sorted(set(folds)) == [0, 1, 2]  # three groups over three folds


def test_scores_of_a_perfect_and_a_shifted_prediction():
    _, gt = _frame(3, hz=30)
    gt2 = gt.copy()
    gt2[:, :5] = Label.IGNORE  # ignored pixels count for nothing
    perfect = score_predictions([gt, gt2], [gt, gt2], ["day", "night"])
    assert perfect["overall"]["water_iou"] == 1.0 and perfect["overall"]["miou"] == 1.0
    assert perfect["overall"]["water_edge_px"] == 0.0 and perfect["overall"]["obstacle_recall"] == 1.0
    low = np.roll(gt, 4, axis=0)  # the whole scene 4 rows lower: the water's edge 4 px low
    low[:4] = Label.SKY
    s = score_predictions([low], [gt], ["day"])
    assert s["day"]["water_edge_px"] == pytest.approx(4.0)
    water = np.count_nonzero(gt == Label.WATER)
    assert s["day"]["water_iou"] == pytest.approx((water - 4 * 96) / water)
    assert set(perfect) == {"day", "night", "overall"}


@pytest.mark.slow
def test_cross_validation_folds_resume_and_prior_scores_apart(tmp_path):
    """k folds train, score, and write their groups; a second call trains nothing (the folds are done);
    scoring with the labels' horizon as the prior goes to its own file and leaves the scores without one."""
    torch = pytest.importorskip("torch")
    from waterseg.appearance.prior import horizon_from_labels
    from waterseg.train.appearance import LabelledImage, create_appearance_config
    from waterseg.train.appearance_cv import cross_validate

    torch.manual_seed(0)
    items = []
    for s in range(6):
        img, lab = _frame(10 + s, hz=26 + 2 * s)
        items.append(LabelledImage(f"type1/{100 * s:03d}", img, lab, "type1", horizon_from_labels(lab)))
    cfg = create_appearance_config("tiny", size=(96, 64), batch_size=2, epochs=1)
    out = tmp_path / "cv"
    res = cross_validate(cfg, items, out, k=2)
    assert res["k"] == 2 and res["frames_scored"] == 6 and res["folds_run"] == [0, 1]
    meta = json.loads((out / "folds.json").read_text())
    assert set(meta["folds"].values()) == {0, 1} and len(meta["groups"]) == 6
    done = {f: (out / f"fold-{f}" / "done.json").read_text() for f in (0, 1)}
    stamp = {f: (out / f"fold-{f}" / "last.pt").stat().st_mtime_ns for f in (0, 1)}
    again = cross_validate(cfg, items, out, k=2)
    assert again["scores"] == res["scores"]
    assert all((out / f"fold-{f}" / "last.pt").stat().st_mtime_ns == stamp[f] for f in (0, 1))
    prior = cross_validate(cfg, items, out, k=2, use_prior=True)
    assert prior["use_prior"] and all((out / f"fold-{f}" / "done-prior.json").is_file() for f in (0, 1))
    assert {f: (out / f"fold-{f}" / "done.json").read_text() for f in (0, 1)} == done
    assert json.loads((out / "cv-prior.json").read_text())["use_prior"] is True
    assert json.loads((out / "cv.json").read_text())["use_prior"] is False
