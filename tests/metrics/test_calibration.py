"""The water probability's expected calibration error: hand-computed cases, and eval reports it for a run
that wrote its water probabilities."""

from __future__ import annotations

import numpy as np
import pytest

from waterseg.metrics.calibration import CalibrationCounts


def test_a_calibrated_probability_has_no_error_and_an_overconfident_one_its_gap():
    c = CalibrationCounts()
    # 100 pixels at 0.9 of which 90 are water, 100 at 0.1 of which 10: calibrated
    p = np.r_[np.full(100, 0.9), np.full(100, 0.1)]
    t = np.r_[np.arange(100) < 90, np.arange(100) < 10]
    c.update(p, t)
    s = c.summary()
    assert s["ece"] == pytest.approx(0.0, abs=1e-12) and s["pixels"] == 200
    # 0.9 where only 70 % is water: a 0.2 gap on half the pixels -> ECE 0.1
    c2 = CalibrationCounts()
    c2.update(p, np.r_[np.arange(100) < 70, np.arange(100) < 10])
    assert c2.summary()["ece"] == pytest.approx(0.1) and c2.summary()["mce"] == pytest.approx(0.2)


def test_bins_edges_valid_pixels_and_pooling():
    c = CalibrationCounts(bins=15)
    p = np.array([[0.0, 1.0], [0.5, 0.5]])
    t = np.array([[False, True], [True, False]])
    c.update(p, t, valid=np.array([[True, True], [True, False]]))
    s = c.summary()
    assert s["pixels"] == 3 and s["reliability"][-1]["pixels"] == 1  # p = 1 falls in the last bin
    assert s["reliability"][7]["accuracy"] == 1.0 and s["reliability"][7]["confidence"] == 0.5
    assert s["ece"] == pytest.approx(0.5 / 3)
    both = c.merge(c)
    assert both.summary()["ece"] == pytest.approx(s["ece"]) and both.summary()["pixels"] == 6
    with pytest.raises(ValueError, match="probability"):
        c.update(np.array([np.nan]), np.array([True]))
    with pytest.raises(ValueError, match="probability"):
        c.update(np.array([1.5]), np.array([True]))


def test_eval_reports_the_ece_of_a_runs_water_probabilities(tmp_path):
    pytest.importorskip("torch")
    import json

    import torch

    from tests.faults.test_hostile import _oasis
    from waterseg.cli.main import main
    from waterseg.models.appearance import AppearanceNet, AppearanceNetConfig, save_appearance

    torch.manual_seed(0)
    weights = tmp_path / "app.pt"
    save_appearance(AppearanceNet(AppearanceNetConfig(decoder_channels=64)), weights)
    gt = _oasis(tmp_path / "gt")
    run = tmp_path / "run"
    args = [
        "run",
        "mono",
        "--input",
        str(gt),
        "--out",
        str(run),
        "--weights",
        str(weights),
        "--size",
        "64x64",
    ]
    assert main([*args, "--video", "none"]) == 0
    out = tmp_path / "m.json"
    assert (
        main(["eval", "--dataset", "oasis", "--root", str(gt), "--predictions", str(run), "--json", str(out)])
        == 0
    )
    cal = json.loads(out.read_text())["metrics"]["calibration"]
    assert cal["frames"] == 2 and cal["bins"] == 15 and 0.0 <= cal["ece"] <= 1.0
    assert sum(b["pixels"] for b in cal["reliability"]) == cal["pixels"] > 0
