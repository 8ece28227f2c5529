"""The horizon seen by the appearance network (waterseg.fusion.visual_horizon): the water-sky line as it
is, a shore line only with its offset learned while the plane was confirmed."""

from __future__ import annotations

import numpy as np
import pytest

from waterseg.classes import Label
from waterseg.fusion.visual_horizon import VisualHorizon, shift_line
from waterseg.types import HorizonLine


def _labels(horizon_v=100.0, shore_px=0, slope=0.02, h=240, w=320):
    """Sky above a tilted horizon, water below it; with ``shore_px`` a band of shore (obstacle) between
    the horizon and the water's edge, ``shore_px`` below it."""
    v, u = np.mgrid[0:h, 0:w]
    line = horizon_v + slope * (u - w / 2)
    lab = np.where(v < line, Label.SKY, Label.WATER).astype(np.uint8)
    if shore_px:
        lab[(v >= line - 12) & (v < line + shore_px)] = Label.OBSTACLE
    return lab, HorizonLine.from_points(
        (0, horizon_v - slope * w / 2), (w - 1, horizon_v + slope * (w / 2 - 1))
    )


def _rows(line, w=320):
    return np.asarray(line.v_at(np.array([0.0, w / 2, w - 1.0])))


def test_water_meeting_sky_is_the_hint_at_once():
    lab, truth = _labels()
    vis = VisualHorizon()
    hint = vis.observe(lab)
    assert vis.kind == "sky" and np.allclose(_rows(hint), _rows(truth), atol=1.0)


def test_a_shore_line_needs_its_learned_offset():
    lab, truth = _labels(shore_px=7)
    vis = VisualHorizon(min_frames=3)
    assert vis.observe(lab) is None and vis.kind == "shore"  # nothing learned: no hint
    for _ in range(3):  # the plane is confirmed: the line lies 7 px below its horizon
        vis.observe(lab)
        vis.confirm(truth, 320)
    assert vis.offset("shore") == pytest.approx(7.0, abs=1.0)
    hint = vis.observe(lab)
    assert np.allclose(_rows(hint), _rows(truth), atol=1.0)
    # a boat that rolls on: the seen line moves with it and the hint follows
    lab2, truth2 = _labels(horizon_v=120.0, shore_px=7, slope=-0.05)
    assert np.allclose(_rows(vis.observe(lab2)), _rows(truth2), atol=1.5)


def test_an_implausible_offset_is_not_learned_and_reset_forgets():
    lab, truth = _labels(shore_px=7)
    vis = VisualHorizon(min_frames=1, max_offset_px=5.0)
    vis.observe(lab)
    vis.confirm(truth, 320)
    assert vis.offset("shore") is None
    vis = VisualHorizon(min_frames=1)
    vis.observe(lab)
    vis.confirm(truth, 320)
    assert vis.offset("shore") is not None
    vis.reset()
    assert vis.offset("shore") is None and vis.kind == "none"


def test_shift_line_moves_along_rows():
    line = HorizonLine.from_points((0, 50), (99, 60))
    assert np.allclose(shift_line(line, 5).v_at(np.array([0.0, 99.0])), [55, 65])


def test_stereo_measures_the_shore_offset_without_a_confirmed_plane():
    """No plane was ever confirmed: the shore's disparity gives its depression below the horizon,
    h d / B pixels (camera 1.4 m up, baseline 0.2 m, the shore 7 px below the horizon: d = 1 px)."""
    lab, truth = _labels(shore_px=7)
    disparity = np.full(lab.shape, np.nan, np.float32)
    disparity[lab == Label.OBSTACLE] = 1.0 + np.random.default_rng(0).normal(
        0, 0.1, (lab == Label.OBSTACLE).sum()
    )
    vis = VisualHorizon()
    hint = vis.observe(lab, disparity, baseline=0.2, height=1.4)
    assert vis.kind == "shore_stereo"
    assert np.allclose(_rows(hint), _rows(truth), atol=1.0)
    # no disparity on the shore (or no baseline): no offset, no hint
    assert vis.observe(lab, np.full(lab.shape, np.nan, np.float32), 0.2, 1.4) is None
    assert vis.observe(lab) is None
