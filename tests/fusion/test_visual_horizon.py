"""The horizon seen by the appearance network (waterseg.fusion.visual_horizon): the water-sky line as it
is, a shore line only with its offset learned while the plane was confirmed."""

from __future__ import annotations

import numpy as np
import pytest

from waterseg.appearance.prior import fit_horizon_line, water_top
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
    # no disparity on the shore (or no baseline): no offset; the last hint is held for hold_frames frames
    nan = np.full(lab.shape, np.nan, np.float32)
    for _ in range(vis.hold_frames):
        assert vis.observe(lab, nan, 0.2, 1.4) == hint and vis.kind == "held"
    assert vis.observe(lab, nan, 0.2, 1.4) is None and vis.kind == "shore"
    assert vis.observe(lab) is None
    assert vis.observe(lab, disparity, 0.2, 1.4) is not None  # seen again: held afresh
    vis.reset()
    assert vis.observe(lab) is None


def test_stereo_finds_the_horizon_behind_a_receding_shore_and_a_near_boat():
    """Per column the water's top is raised by h d / B: a shore whose distance falls from 200 m on the left
    to 60 m on the right (its edge tilts against the horizon) and a boat at 15 m in front of it (a step in
    the edge) still give the true horizon; the plain straight-shore line alone would be tilted."""
    h, w, f, B, H = 240, 320, 300.0, 0.2, 1.4
    horizon_v, slope = 100.0, 0.03
    u = np.arange(w, dtype=np.float64)
    true_v = horizon_v + slope * (u - w / 2)
    dist = np.linspace(200.0, 60.0, w)  # the shore's distance per column
    dist[200:240] = 15.0  # a near boat
    edge = true_v + f * H / dist  # where the water meets what stands at that distance
    v = np.arange(h)[:, None]
    lab = np.where(v < true_v[None, :] - 15, Label.SKY, Label.OBSTACLE).astype(np.uint8)
    lab[v >= np.ceil(edge)[None, :]] = Label.WATER
    disparity = np.full((h, w), np.nan, np.float32)
    obstacle = lab == Label.OBSTACLE
    rng = np.random.default_rng(1)
    disparity[obstacle] = (f * B / np.broadcast_to(dist, (h, w)))[obstacle] + rng.normal(
        0, 0.05, obstacle.sum()
    )
    truth = HorizonLine.from_points((0, true_v[0]), (w - 1, true_v[-1]))
    vis = VisualHorizon(hold_frames=0)
    hint = vis.observe(lab, disparity, baseline=B, height=H)
    assert vis.kind == "shore_stereo"
    assert np.allclose(_rows(hint), _rows(truth), atol=1.5)
    # without stereo there is no offset to apply, and the water's edge alone is not the horizon's slope
    assert vis.observe(lab) is None
    cols, tops = water_top(lab)
    edge_line = fit_horizon_line(cols, tops, w)
    dv = _rows(edge_line) - _rows(truth)
    assert abs(dv[2] - dv[0]) > 4.0  # tilted against the horizon by the receding shore
    # water that meets the sky needs no disparity: columns of open sea count with no offset
    lab2, truth2 = _labels(horizon_v=90.0, slope=-0.04)
    hint2 = vis.observe(lab2, np.full(lab2.shape, np.nan, np.float32), baseline=B, height=H)
    assert vis.kind == "sky" and np.allclose(_rows(hint2), _rows(truth2), atol=1.0)


def test_lines_from_a_given_water_top_equal_those_computed_afresh():
    """The visual horizon finds the water's top once and hands it to the three lines: the same lines as
    each finding it itself."""
    from waterseg.geometry.labels import horizon_from_labels, water_edge_points

    rng = np.random.default_rng(0)
    for k in range(20):
        lab = np.full((60, 80), Label.SKY, np.uint8)
        edge = 20 + (np.arange(80) * rng.uniform(-0.2, 0.2) + rng.normal(0, 1.5 * (k % 3), 80)).astype(int)
        for u, e in enumerate(edge):
            lab[max(e, 0) :, u] = Label.WATER
        lab[rng.integers(25, 60, 40), rng.integers(0, 80, 40)] = Label.OBSTACLE
        top = water_top(lab)
        assert horizon_from_labels(lab, top=top) == horizon_from_labels(lab)
        for got, want in zip(water_edge_points(lab, top), water_edge_points(lab), strict=True):
            np.testing.assert_array_equal(got, want)


def test_column_median_is_numpys_nanmedian_to_the_bit():
    from waterseg.geometry.stereo import column_nanmedian

    rng = np.random.default_rng(5)
    for _ in range(50):
        d = rng.random((9, 200)) * rng.uniform(1, 100)
        d[rng.random(d.shape) < rng.uniform(0, 0.8)] = np.nan
        d[rng.integers(0, 9, 200), np.arange(200)] = rng.random(200)  # a finite value in every column
        np.testing.assert_array_equal(column_nanmedian(d), np.nanmedian(d, axis=0))
    # a column with no finite value: NaN, as numpy's (which also warns)
    d = np.array([[1.0, np.nan], [3.0, np.nan]])
    np.testing.assert_array_equal(column_nanmedian(d), [2.0, np.nan])
