"""StereoWaterSegmenter on short simulated sequences: accuracy floor, state, fallbacks, raw input frames."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from waterseg import ConfigError, Label, StereoWaterSegmenter
from waterseg.appearance import Proposals
from waterseg.config import dump_yaml, load_yaml
from waterseg.metrics import binary_iou
from waterseg.sim import Simulator, create_config
from waterseg.stereo import StereoPipelineConfig, create_pipeline_config

pytestmark = pytest.mark.slow


def _frames(preset="harbour-day", n=8, size=(320, 240), seed=1, **cond):
    cfg = create_config(preset, frames=n, seed=seed)
    cfg = dataclasses.replace(
        cfg,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(cfg.camera, width=size[0], height=size[1]),
        condition=dataclasses.replace(cfg.condition, **cond),
    )
    sim = Simulator(cfg)
    return cfg, [sim.frame(i) for i in range(n)]


@pytest.fixture(scope="module")
def harbour():
    return _frames()


def _config(sim_cfg, **kw):
    return create_pipeline_config(
        "waterseg", rwps={"nominal_height": sim_cfg.camera.height_above_water}, **kw
    )


def _iou(mask, frame):
    return binary_iou(mask, frame.labels == Label.WATER, frame.labels != Label.IGNORE)


def test_fused_beats_rwps_and_clears_a_floor(harbour):
    sim_cfg, frames = harbour
    seg = StereoWaterSegmenter(frames[0].calibration, _config(sim_cfg))
    fused, plane, statuses = [], [], []
    for f in frames:
        r = seg.segment(f.left, f.right)
        assert r.labels.shape == f.labels.shape and r.labels.dtype == np.uint8
        assert set(np.unique(r.labels)) <= {Label.OBSTACLE, Label.WATER, Label.SKY}
        fused.append(_iou(r.water, f))
        plane.append(_iou(r.variants["rwps"], f))
        statuses.append(r.status)
    assert np.mean(fused) > 0.93
    assert np.mean(fused) > np.mean(plane) + 0.05
    assert statuses[0] == "ok" and statuses[-1] == "ok"  # the first plausible plane is used at once
    # NHLE from the pipeline: horizon close to the truth on the last frame
    us = np.arange(0, 320, 8.0)
    assert np.sqrt(np.mean((r.horizon.v_at(us) - frames[-1].horizon.v_at(us)) ** 2)) < 3.0
    assert {"disparity", "rwps", "proposals", "fusion", "outputs"} <= set(r.timings)
    assert r.water_edge is not None and r.water_edge.shape == (320,)
    assert r.bev is not None and (r.bev.cells == Label.WATER).any()
    rec = r.log_record()
    assert rec["status"] == "ok" and set(rec["horizon"]) == {"a", "b", "c"} and "roll_deg" in rec["attitude"]
    seg.select_outputs(frozenset())  # a run that writes no grid (no --bev, bag or rerun) does not compute it
    lean = seg.segment(frames[-1].left, frames[-1].right)
    assert lean.bev is None and lean.free_space is not None and lean.obstacles


def test_reset_reruns_identically(harbour):
    sim_cfg, frames = harbour
    seg = StereoWaterSegmenter(frames[0].calibration, _config(sim_cfg))
    first = [seg.segment(f.left, f.right) for f in frames[:4]]
    seg.reset()
    second = [seg.segment(f.left, f.right) for f in frames[:4]]
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a.labels, b.labels)
        assert a.status == b.status and a.plane == b.plane and a.index == b.index


def test_step_disparity_with_true_disparity(harbour):
    sim_cfg, frames = harbour
    seg = StereoWaterSegmenter(frames[0].calibration, _config(sim_cfg))
    for f in frames[:4]:
        r = seg.step_disparity(f.left, f.disparity)
    assert _iou(r.water, frames[3]) > 0.95
    with pytest.raises(ValueError, match="disparity must have shape"):
        seg.step_disparity(frames[0].left, frames[0].disparity[:10])


def test_input_checks(harbour):
    sim_cfg, frames = harbour
    seg = StereoWaterSegmenter(frames[0].calibration, _config(sim_cfg))
    f = frames[0]
    with pytest.raises(ValueError, match="differ in size"):
        seg.segment(f.left, f.right[:100])
    with pytest.raises(ValueError, match="calibration is for"):
        seg.segment(f.left[:100], f.right[:100])
    with pytest.raises(ValueError, match="uint8"):
        seg.segment(f.left.astype(np.float32), f.right)
    r = seg.segment(f.left[..., 0], f.right[..., 0])  # grey images are accepted
    assert r.labels.shape == f.labels.shape


class _Broken:
    name = "broken"

    def propose(self, image, horizon=None, margin_px=50.0) -> Proposals:
        raise RuntimeError("boom")


def test_a_failing_proposer_degrades_the_frame(harbour):
    sim_cfg, frames = harbour
    seg = StereoWaterSegmenter(frames[0].calibration, _config(sim_cfg), proposer=_Broken())
    r = seg.segment(frames[0].left, frames[0].right)
    assert r.status == "proposer_failed" and "boom" in (r.error or "")
    assert r.stages["proposer"] == "failed" and r.stages["fusion"] == "no_proposals"
    np.testing.assert_array_equal(r.water, r.variants["rwps"])  # the plane mask alone


class _Recording:
    """A proposer that records the horizon each call crops at, and on which thread it ran."""

    name = "recording"

    def __init__(self) -> None:
        from waterseg.appearance.graph import GraphProposer

        self.inner = GraphProposer()
        self.calls: list[tuple[object, str]] = []

    def propose(self, image, horizon=None, margin_px=50.0) -> Proposals:
        import threading

        self.calls.append((horizon, threading.current_thread().name))
        return self.inner.propose(image, horizon, margin_px)


def test_early_proposals_run_beside_sgbm_at_the_last_frames_horizon(harbour):
    sim_cfg, frames = harbour
    rec = _Recording()
    seg = StereoWaterSegmenter(frames[0].calibration, _config(sim_cfg, early_proposals=True), proposer=rec)
    results = [seg.segment(f.left, f.right) for f in frames]
    assert all(name.startswith("waterseg-appearance") for _, name in rec.calls)  # the worker thread
    assert rec.calls[0][0] is None  # the first frame has no horizon before it: the whole image
    for (horizon, _), before in zip(rec.calls[1:], results, strict=False):
        assert horizon == before.horizon  # each frame cropped at the one before's horizon
    assert all("proposals_beside" in r.timings for r in results)
    late = StereoWaterSegmenter(frames[0].calibration, _config(sim_cfg, early_proposals=False))
    ious = [_iou(r.water, f) for r, f in zip(results, frames, strict=True)]
    ref = [_iou(late.segment(f.left, f.right).water, f) for f in frames]
    assert np.mean(ious) > 0.93 and abs(np.mean(ious) - np.mean(ref)) < 0.01
    seg.close()
    broken = StereoWaterSegmenter(
        frames[0].calibration, _config(sim_cfg, early_proposals=True), proposer=_Broken()
    )
    r = broken.segment(frames[0].left, frames[0].right)
    assert r.status == "proposer_failed" and "boom" in (r.error or "") and r.stages["proposer"] == "failed"
    broken.close()


def test_calm_mirror_falls_back_to_appearance():
    sim_cfg, frames = _frames("harbour-day", n=10, calm_spans=((6, 10),))
    seg = StereoWaterSegmenter(frames[0].calibration, _config(sim_cfg))
    results = [seg.segment(f.left, f.right) for f in frames]
    calm = results[-1]
    assert calm.stages["fusion"] == "appearance_only"
    assert calm.status != "ok"  # the frame is marked as degraded
    assert _iou(calm.water, frames[-1]) > _iou(calm.variants["rwps"], frames[-1]) + 0.15


def test_raw_distorted_pair_is_rectified_and_mapped_back(harbour):
    from waterseg.types import CameraIntrinsics, StereoCalibration

    sim_cfg, frames = harbour
    cal = frames[0].calibration
    dist = np.array([0.05, 0.0, 0.0, 0.0, 0.0])
    left = CameraIntrinsics(K=cal.left.K, image_size=cal.left.image_size, distortion=dist)
    right = CameraIntrinsics(K=cal.right.K, image_size=cal.right.image_size, distortion=dist)
    raw = StereoCalibration(left, right, cal.R, cal.T)
    assert not raw.is_rectified
    seg = StereoWaterSegmenter(raw, _config(sim_cfg))
    r = seg.segment(frames[0].left, frames[0].right)
    assert r.labels.shape == frames[0].labels.shape
    assert set(r.variants) == {"rwps", "point"} and r.variants["rwps"].shape == frames[0].labels.shape
    rect = StereoWaterSegmenter(raw, _config(sim_cfg, output_frame="rectified")).segment(
        frames[0].left, frames[0].right
    )
    assert not np.array_equal(r.labels, rect.labels)  # the mapping back did something
    # the water's edge is that of the labels each returns (the input frame's, or the rectified one's)
    from waterseg.classes import Label
    from waterseg.fusion.outputs import water_edge

    np.testing.assert_array_equal(r.water_edge, water_edge(r.labels == Label.WATER))
    np.testing.assert_array_equal(rect.water_edge, water_edge(rect.labels == Label.WATER))


def test_config_presets_and_yaml_roundtrip(tmp_path):
    for name in ("waterseg", "fusedwss-paper", "fast"):
        cfg = create_pipeline_config(name)
        assert load_yaml(StereoPipelineConfig, dump_yaml(cfg)) == cfg
    paper = create_pipeline_config("fusedwss-paper")
    assert paper.proposer == "fastsam" and paper.fusion.rule == "iou" and paper.fusion.iou_threshold == 0.1
    assert paper.crop_margin_px == 50 and paper.fastsam.imgsz == 1024 and paper.fastsam.conf == 0.4
    assert create_pipeline_config("waterseg", rwps={"nominal_height": 2.5}).rwps.nominal_height == 2.5
    with pytest.raises(ConfigError, match="unknown pipeline preset"):
        create_pipeline_config("nope")
    with pytest.raises(ConfigError, match="no field"):
        create_pipeline_config("waterseg", colour="red")
    with pytest.raises(ConfigError, match="SGBM preset"):
        StereoPipelineConfig(sgbm="magic")
    from waterseg.types import StereoCalibration

    cal = StereoCalibration.from_rectified(
        np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]]), 0.3, (320, 240)
    )
    with pytest.raises(ConfigError, match="weights"):
        StereoWaterSegmenter(cal, paper)  # FastSAM needs a local weights file


def test_stereo_pipeline_never_imports_torch():
    code = (
        "import sys, numpy as np\n"
        "from waterseg import StereoWaterSegmenter\n"
        "from waterseg.types import StereoCalibration\n"
        "from waterseg.run import run\n"
        "cal = StereoCalibration.from_rectified(np.array([[300.,0,160],[0,300,120],[0,0,1]]), 0.3, (320, 240))\n"
        "seg = StereoWaterSegmenter(cal)\n"
        "img = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)\n"
        "seg.segment(img, img)\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_sgbm_is_a_structured_config_and_a_preset_name_still_reads(tmp_path):
    """The matcher's parameters are settable and recorded (``sgbm.block_size``, ...) on top of a preset
    sized to the width; ``sgbm: fast``, as configs and run files before wrote it, still reads; the matcher a
    pipeline builds is the one the settings say."""
    from waterseg.config import apply_overrides, from_dict, to_dict
    from waterseg.geometry import SGBMSettings, create_sgbm_config

    assert from_dict(StereoPipelineConfig, {"sgbm": "fast"}).sgbm == SGBMSettings("fast")
    assert load_yaml(StereoPipelineConfig, "sgbm: fast\n").sgbm.preset == "fast"
    cfg = apply_overrides(StereoPipelineConfig(), {"sgbm": {"block_size": 7, "uniqueness_ratio": 3}})
    got, base = cfg.sgbm.for_width(640), create_sgbm_config("fusedwss-modd2", 640)
    assert (got.block_size, got.uniqueness_ratio) == (7, 3)
    assert (
        dataclasses.replace(got, block_size=base.block_size, uniqueness_ratio=base.uniqueness_ratio) == base
    )
    saved = to_dict(cfg)["sgbm"]
    assert saved["preset"] == "fusedwss-modd2" and saved["block_size"] == 7 and saved["p1"] is None
    assert load_yaml(StereoPipelineConfig, dump_yaml(cfg)) == cfg  # the YAML round trip
    assert apply_overrides(cfg, {"sgbm": "fast"}).sgbm == SGBMSettings("fast")
    with pytest.raises(ConfigError, match="unknown SGBM preset 'magic'"):
        apply_overrides(StereoPipelineConfig(), {"sgbm": "magic"})
    with pytest.raises(ConfigError, match="p1 < p2"):
        SGBMSettings(p1=200, p2=100)
    sim = Simulator(create_config("harbour-day", frames=1, seed=3))
    seg = StereoWaterSegmenter(sim.calibration, cfg)
    f = sim.frame(0)
    seg.segment(f.left, f.right)
    matcher = seg._match._matcher
    assert matcher.getBlockSize() == 7 and matcher.getUniquenessRatio() == 3
    seg.close()
