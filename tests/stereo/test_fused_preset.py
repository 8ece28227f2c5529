"""The fused preset end to end: the learned appearance network judged with the plane (the agree rule),
the disagreement as a stage status, a frames.jsonl number and a mark in the overlay."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch", reason="the fused preset runs the learned appearance network (nn extra)")

from tests.stereo.test_rwps import _sim
from waterseg.stereo import StereoWaterSegmenter, create_pipeline_config
from waterseg.viz import render_result
from waterseg.viz.results import DISAGREEMENT_RGB

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("preset", ["harbour-day", "calm-mirror"])
def test_fused_preset_reports_agreement(preset):
    sim = _sim(preset, frames=3, seed=5)
    cfg = sim.config
    pipe = create_pipeline_config(
        "fused", rwps={"nominal_height": cfg.camera.height_above_water, "appearance_gate": 0.5}
    )
    seg = StereoWaterSegmenter(sim.calibration, pipe)
    for i in range(3):
        f = sim.frame(i)
        r = seg.segment(f.left, f.right, id=str(i))
        assert r.stages["fusion"] in ("agreed", "appearance_only")
        assert r.stages["agreement"] in ("agree", "disagree")
        assert r.stages["rwps_gate"] in ("gated", "not_gated")  # appearance into geometry
        assert r.stages["visual_horizon"] in (
            "shore_stereo",
            "held",
            "sky",
            "shore",
            "none",
        )  # the network's horizon, for a lost plane
        assert r.disagreement is not None and r.disagreement.shape == r.labels.shape
        rec = r.log_record()
        assert 0.0 <= rec["disagreement_fraction"] <= 1.0
        water_iou = np.count_nonzero(r.water & (f.labels == 1)) / max(
            np.count_nonzero(r.water | (f.labels == 1)), 1
        )
        assert water_iou > 0.7, (preset, i, water_iou)
    # a disagreement is drawn: magenta hatching where it is, nothing of it elsewhere
    r.disagreement = np.zeros_like(r.labels, bool)
    r.disagreement[150:200, 100:200] = True
    r.stages["agreement"] = "disagree"
    pic = render_result(f.left, r)
    inside = np.all(pic[150:200, 100:200] == DISAGREEMENT_RGB, axis=-1).mean()
    outside = np.all(pic[:, 250:] == DISAGREEMENT_RGB, axis=-1).mean()
    assert inside > 0.25 and outside == 0.0


def test_the_network_alongside_sgbm_changes_nothing_and_its_errors_reach_the_caller():
    """step() runs the network on a worker thread while SGBM matches: the frames equal the serial path
    (step_disparity with the same matcher's disparity), and a network that raises fails that step only."""
    from waterseg.geometry.stereo import compute_disparity, create_sgbm, create_sgbm_config

    sim = _sim("harbour-day", frames=3, seed=6)
    pipe = create_pipeline_config("fused", rwps={"nominal_height": sim.config.camera.height_above_water})
    threaded = StereoWaterSegmenter(sim.calibration, pipe)
    serial = StereoWaterSegmenter(sim.calibration, pipe)
    frames = [sim.frame(i) for i in range(3)]
    for f in frames:
        a = threaded.segment(f.left, f.right)
        matcher = create_sgbm(create_sgbm_config(pipe.sgbm, f.left.shape[1]))
        b = serial.step_disparity(f.left, compute_disparity(f.left, f.right, matcher=matcher))
        assert np.array_equal(a.labels, b.labels) and a.horizon == b.horizon
        assert a.stages == b.stages and a.timings["appearance"] > 0
        # the point sample and the bird's-eye grid come from the worker thread: the same as computed here
        assert np.array_equal(a.cloud, b.cloud) and np.array_equal(a.cloud_labels, b.cloud_labels)
        assert a.bev is not None and np.array_equal(a.bev.cells, b.bev.cells)
        assert [o.box for o in a.obstacles] == [o.box for o in b.obstacles]
        assert np.array_equal(a.water_edge, b.water_edge)
    assert threaded._worker is not None

    real = threaded._appearance.predict
    calls = []

    def fails_once(image, horizon=None):
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("out of memory in the network")
        return real(image, horizon)

    threaded._appearance.predict = fails_once
    with pytest.raises(RuntimeError, match="out of memory"):
        threaded.segment(frames[0].left, frames[0].right)
    assert threaded.segment(frames[1].left, frames[1].right).stages["fusion"] in ("agreed", "appearance_only")
    threaded.close()
    assert threaded._worker is None


def test_fused_without_proposals_runs_and_finds_the_water():
    """The fused preset without the graph proposals (proposer=none): the network's verdict per pixel below
    the plane's horizon."""
    sim = _sim("harbour-day", frames=3, seed=6)
    nominal = {"nominal_height": sim.config.camera.height_above_water}
    direct = StereoWaterSegmenter(
        sim.calibration, create_pipeline_config("fused", rwps=nominal, proposer="none")
    )
    fused = StereoWaterSegmenter(sim.calibration, create_pipeline_config("fused", rwps=nominal))
    assert direct.config.proposer == "none" and direct.config.fusion.rule == "agree"
    for i in range(3):
        f = sim.frame(i)
        a, b = direct.segment(f.left, f.right), fused.segment(f.left, f.right)
        # the fused preset's proposals run beside SGBM (their own time), the direct one has none
        assert a.timings.get("proposals", 0.0) < 1e-3 < b.timings["proposals_beside"]
        assert "proposals_beside" not in a.timings
        truth = f.labels == 1

        def iou(labels, truth=truth):
            return np.logical_and(labels == 1, truth).sum() / np.logical_or(labels == 1, truth).sum()

        # as right about the water as the fused preset with its proposals (within 0.02), and right
        assert iou(a.labels) > 0.9 and iou(a.labels) > iou(b.labels) - 0.02, (iou(a.labels), iou(b.labels))
    direct.close()
    fused.close()


def test_the_learned_proposer_shares_the_networks_one_pass():
    """proposer=learned in the agree rule: the network runs once a frame, beside SGBM, and its regions are
    the segments the plane judges."""
    sim = _sim("harbour-day", frames=2, seed=6)
    nominal = {"nominal_height": sim.config.camera.height_above_water}
    seg = StereoWaterSegmenter(
        sim.calibration, create_pipeline_config("fused", rwps=nominal, proposer="learned")
    )
    assert seg._appearance is seg.proposer.segmenter
    calls = []
    real = seg._appearance.predict

    def counted(image, horizon=None):
        calls.append(1)
        return real(image, horizon)

    seg._appearance.predict = counted
    for i in range(2):
        f = sim.frame(i)
        r = seg.segment(f.left, f.right)
        assert r.stages["fusion"] == "agreed" and r.timings["proposals"] < r.timings["appearance"]
    assert len(calls) == 2
    seg.close()


def test_the_learned_backend_reaches_the_stereo_network():
    """``learned.backend`` (and ``learned.threads``) choose the agree rule's network in the stereo pipeline
    as they do in mono: torch here, not the install's fastest backend."""
    from waterseg.appearance.learned import LearnedSegmenter

    sim = _sim("harbour-day", frames=1, seed=6)
    pipe = create_pipeline_config(
        "fused",
        rwps={"nominal_height": sim.config.camera.height_above_water},
        learned={"backend": "torch"},
    )
    seg = StereoWaterSegmenter(sim.calibration, pipe)
    assert isinstance(seg._appearance, LearnedSegmenter)
    f = sim.frame(0)
    r = seg.segment(f.left, f.right)
    assert r.stages["fusion"] in ("agreed", "appearance_only")
    seg.close()


def test_the_stereo_network_on_onnxruntime_sleeps_between_runs(tmp_path):
    """Beside SGBM the network's onnxruntime threads must not spin on SGBM's core between runs; mono's
    network (run back to back) keeps onnxruntime's spinning default."""
    pytest.importorskip("onnxruntime")
    from waterseg.appearance.onnx_runtime import OnnxSegmenter
    from waterseg.cli.main import main
    from waterseg.mono import MonoPipelineConfig, MonoWaterSegmenter

    onnx = tmp_path / "appearance.onnx"
    assert main(["export", "onnx", "--model", "appearance", "--out", str(onnx)]) == 0
    sim = _sim("harbour-day", frames=1, seed=6)
    pipe = create_pipeline_config(
        "fused",
        rwps={"nominal_height": sim.config.camera.height_above_water},
        learned={"weights": str(onnx), "backend": "onnx"},
    )
    seg = StereoWaterSegmenter(sim.calibration, pipe)
    assert isinstance(seg._appearance, OnnxSegmenter)
    key = "session.intra_op.allow_spinning"
    assert seg._appearance.session.get_session_options().get_session_config_entry(key) == "0"
    f = sim.frame(0)
    assert seg.segment(f.left, f.right).stages["fusion"] in ("agreed", "appearance_only")
    seg.close()
    mono = MonoWaterSegmenter(MonoPipelineConfig(weights=str(onnx), backend="onnx"))
    assert isinstance(mono.segmenter, OnnxSegmenter)
    with pytest.raises(RuntimeError, match="does not have configuration"):  # not set: the default, spinning
        mono.segmenter.session.get_session_options().get_session_config_entry(key)


def test_the_next_frames_network_and_proposals_started_ahead_give_the_same_results(monkeypatch):
    """Handed the next frame (``prefetch``, as the run loop does), the step matches that frame's pair once
    its own disparity is there, and starts its network and graph proposals once its own RWPS has fitted;
    every label and probability is the one of a pipeline
    that is not handed anything: across a reset, a dead-camera frame, a frame handed as a future of its
    read, a read that failed and a frame handed but never stepped. close() stops the thread."""
    import threading
    from concurrent.futures import Future

    from waterseg.stereo.ahead import NextFrame
    from waterseg.types import Frame

    taken: list[bool] = []
    take = NextFrame.take

    def counted(self, left, horizon):
        jobs = take(self, left, horizon)
        taken.append(jobs is not None)
        return jobs

    monkeypatch.setattr(NextFrame, "take", counted)
    matched: list[bool] = []
    take_pair = NextFrame.take_pair

    def counted_pair(self, left, right):
        pair = take_pair(self, left, right)
        if left is not None:  # a step's (not one dropping the match started before)
            matched.append(pair is not None)
        return pair

    monkeypatch.setattr(NextFrame, "take_pair", counted_pair)
    sim = _sim("harbour-day", frames=9, seed=5)
    pipe = create_pipeline_config("fused", rwps={"nominal_height": sim.config.camera.height_above_water})
    images = [sim.frame(i) for i in range(9)]
    black = np.zeros_like(images[0].left)

    def frames():
        out = [Frame(f.left.copy(), right=f.right.copy(), id=str(i)) for i, f in enumerate(images)]
        out[6] = Frame(black.copy(), right=black.copy(), id="6")  # a dead camera
        return out

    plain = StereoWaterSegmenter(sim.calibration, pipe)
    expected = []
    for i, fr in enumerate(frames()):
        if i == 4:
            plain.reset()
        expected.append(plain.step(fr))
    plain.close()

    seg = StereoWaterSegmenter(sim.calibration, pipe)
    fs = frames()
    failed: Future = Future()
    failed.set_exception(OSError("a broken file"))
    taken.clear()
    matched.clear()
    for i, fr in enumerate(fs):
        if i == 4:
            seg.reset()
        seg.prefetch(fr)
        if i == 2:
            seg.prefetch(failed)  # the next read failed: nothing starts ahead
        elif i == 7:
            seg.prefetch(Frame(images[0].left.copy(), right=images[0].right.copy(), id="never stepped"))
        elif i + 1 < len(fs):
            read: Future = Future()
            read.set_result(fs[i + 1])
            seg.prefetch(read)
        r = seg.step(fr)
        np.testing.assert_array_equal(r.labels, expected[i].labels)
        np.testing.assert_array_equal(r.water_prob, expected[i].water_prob)
        assert r.status == expected[i].status and r.horizon == expected[i].horizon
        if i == 0:
            assert any(t.name.startswith("waterseg-ahead") for t in threading.enumerate())
            assert any(t.name.startswith("waterseg-match") for t in threading.enumerate())
    # taken at frames 1, 2 and 5; not at 0, 3 (the read failed), 4 (reset), 7 (after the dead camera), 8
    assert taken == [False, True, True, False, False, True, False, False]
    # the pair matched ahead: at 1, 2, 4 (a match is kept across a reset) and 5; not at 0, 3, 7 (the one
    # started was the dead camera's, which never matched) and 8 (the frame handed was never stepped); the
    # dead camera's own step (6) matches nothing
    assert matched == [False, True, True, False, True, True, False, False]
    seg.close()
    assert not any(t.name.startswith(("waterseg-ahead", "waterseg-match")) for t in threading.enumerate())


def test_a_pair_that_failed_to_match_ahead_is_matched_by_the_step_itself():
    """A match started ahead that failed (or was started for other arrays) is dropped: take_pair gives
    None, and the step matches the pair itself (raising its own error where there is one)."""
    from waterseg.stereo.ahead import NextFrame
    from waterseg.types import Frame

    def broken(left, right):
        raise ValueError("no match")

    img = np.zeros((4, 6, 3), np.uint8)
    nxt = NextFrame()
    nxt.upcoming = Frame(img, right=img.copy())
    nxt.start_pair(lambda f: True, broken)
    assert nxt.take_pair(nxt.upcoming.image, nxt.upcoming.right) is None
    nxt.start_pair(lambda f: True, lambda a, b: (a, b, a[..., 0], 0.0))
    assert nxt.take_pair(img.copy(), nxt.upcoming.right) is None  # other arrays
    nxt.start_pair(lambda f: False, lambda a, b: (a, b, a[..., 0], 0.0))  # does not fit: nothing starts
    assert nxt.take_pair(nxt.upcoming.image, nxt.upcoming.right) is None
    nxt.start_pair(lambda f: True, lambda a, b: (a, b, a[..., 0], 0.0))
    left, right, disparity, seconds = nxt.take_pair(nxt.upcoming.image, nxt.upcoming.right)
    assert left is img and right is nxt.upcoming.right and disparity.shape == (4, 6) and seconds == 0.0
    nxt.close()


def test_match_ahead_off_matches_each_pair_in_its_own_step():
    """``match_ahead=False``: no thread matches the next pair, and the labels are the same."""
    import dataclasses

    from waterseg.types import Frame

    sim = _sim("harbour-day", frames=3, seed=2)
    frames = [Frame(f.left, right=f.right, id=str(i)) for i, f in enumerate(sim.frame(i) for i in range(3))]
    cfg = create_pipeline_config("waterseg", rwps={"nominal_height": sim.config.camera.height_above_water})
    labels = {}
    for ahead in (True, False):
        seg = StereoWaterSegmenter(sim.calibration, dataclasses.replace(cfg, match_ahead=ahead))
        out = []
        for i, fr in enumerate(frames):
            seg.prefetch(fr)
            if i + 1 < len(frames):
                seg.prefetch(frames[i + 1])
            out.append(seg.step(fr).labels)
            if i == 1:  # this pipeline's own match thread
                assert (seg._next._match_pool is not None) == ahead
        seg.close()
        labels[ahead] = out
    for a, b in zip(labels[True], labels[False], strict=True):
        np.testing.assert_array_equal(a, b)
