"""The FastSAM adapter through the real ultralytics code path, offline, with randomly initialised weights.

A yolov8s-seg network (FastSAM's architecture family) is built from ultralytics' own model YAML with a
fixed seed, its class biases raised so that random weights still produce detections, and saved as an
original ultralytics .pt (a pickle). ``waterseg convert fastsam --trust-weights`` turns it into the
safetensors file the adapter loads: the adapter never unpickles. Needs the 'fastsam' extra (CI installs
it)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from waterseg import ConfigError, DataError, HorizonLine
from waterseg.appearance import FastSAMConfig, FastSAMProposer, create_proposer
from waterseg.cli.main import main

if not os.environ.get("CI"):  # in CI a missing extra is a failure, not a skip
    pytest.importorskip("ultralytics", reason="the 'fastsam' extra (ultralytics) is not installed")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def random_weights(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fastsam")
    os.environ["YOLO_OFFLINE"] = "1"
    os.environ.setdefault("YOLO_CONFIG_DIR", str(tmp / "config"))
    import torch
    from ultralytics import YOLO

    torch.manual_seed(0)
    model = YOLO("yolov8s-seg.yaml")  # architecture from the package's YAML: no download
    for branch in model.model.model[-1].cv3:  # class-logit convolutions of the Segment head
        branch[-1].bias.data.fill_(4.0)
    path = tmp / "random-yolov8s-seg.pt"
    model.save(str(path))
    out = tmp / "random-yolov8s-seg.safetensors"
    assert main(["convert", "fastsam", str(path), str(out), "--trust-weights"]) == 0
    return out


def test_original_checkpoints_are_refused_with_the_conversion_to_run(random_weights, capsys):
    original = random_weights.with_suffix(".pt")
    with pytest.raises(DataError, match=r"never unpickles.*waterseg convert fastsam .*--trust-weights"):
        create_proposer("fastsam", weights=str(original))
    # converting needs the owner's word that the file is trusted; nothing is written without it
    dst = random_weights.with_name("again.safetensors")
    assert main(["convert", "fastsam", str(original), str(dst)]) == 2
    err = capsys.readouterr().err
    assert "--trust-weights" in err and "runs any code" in err and not dst.exists()
    assert main(["run", "stereo", "--help"]) == 0
    assert "--trust-weights" not in capsys.readouterr().out  # the conversion is the flag's only home


def test_state_dicts_load_and_foreign_tensors_are_refused(random_weights, tmp_path):
    import torch
    from safetensors.torch import load_file, save_file

    from waterseg.appearance.fastsam import load_fastsam_state

    state = load_file(str(random_weights))
    plain = tmp_path / "state.pt"
    torch.save(state, plain)  # a plain state dict: read with weights_only=True
    net = load_fastsam_state(plain)
    ref = load_fastsam_state(random_weights)
    assert all(
        torch.equal(a, b) for a, b in zip(net.state_dict().values(), ref.state_dict().values(), strict=True)
    )
    partial = dict(state)
    partial.pop(sorted(partial)[-1])
    save_file(partial, str(tmp_path / "partial.safetensors"))
    with pytest.raises(DataError, match=r"partial\.safetensors.*do not fit a YOLOv8s-seg.*1 missing"):
        load_fastsam_state(tmp_path / "partial.safetensors")
    save_file({"w": torch.zeros(3)}, str(tmp_path / "other.safetensors"))
    with pytest.raises(DataError, match="not a FastSAM / YOLOv8-seg network"):
        load_fastsam_state(tmp_path / "other.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json")
    with pytest.raises(DataError, match="junk.safetensors: not a readable safetensors file"):
        load_fastsam_state(tmp_path / "junk.safetensors")


def test_fastsam_adapter_offline(random_weights):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
    prop = create_proposer("fastsam", weights=str(random_weights), imgsz=320, max_det=20)
    assert isinstance(prop, FastSAMProposer)
    horizon = HorizonLine(0.0, 1.0, -100.0)
    p = prop.propose(img, horizon, margin_px=30)
    assert p.masks is not None
    assert p.masks.shape[1:] == (240, 320) and 1 <= len(p) <= 20
    assert not p.masks[:, :70].any()  # nothing above the crop (horizon 100 - margin 30)
    assert p.scores is not None and p.scores.shape == (len(p),)
    assert ((p.scores >= 0.4) & (p.scores <= 1)).all()  # the conf threshold held
    assert {"model", "masks"} <= set(p.timings)


def test_fastsam_adapter_non_retina_masks_are_resized(random_weights):
    img = np.random.default_rng(1).integers(0, 255, (200, 300, 3), dtype=np.uint8)
    p = create_proposer("fastsam", weights=str(random_weights), imgsz=256, retina_masks=False).propose(img)
    assert p.masks is not None and p.masks.shape[1:] == (200, 300)


def test_fastsam_adapter_errors(tmp_path):
    with pytest.raises(ConfigError, match="local weights file"):
        FastSAMProposer(FastSAMConfig())
    with pytest.raises(DataError, match="not found"):
        FastSAMProposer(FastSAMConfig(weights=str(tmp_path / "missing.pt")))
    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(DataError, match=r"broken\.pt: not a weights file"):
        FastSAMProposer(FastSAMConfig(weights=str(bad)))
    with pytest.raises(ConfigError, match="multiple of 32"):
        FastSAMConfig(imgsz=100)


def test_paper_preset_runs_with_fastsam(random_weights):
    import dataclasses

    from waterseg import StereoWaterSegmenter
    from waterseg.sim import Simulator, create_config
    from waterseg.stereo import create_pipeline_config

    cfg = create_config("harbour-day", frames=2, seed=1)
    cfg = dataclasses.replace(
        cfg,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(cfg.camera, width=320, height=240),
    )
    sim = Simulator(cfg)
    pipe = create_pipeline_config(
        "fusedwss-paper",
        fastsam={"weights": str(random_weights), "imgsz": 320},
        rwps={"nominal_height": cfg.camera.height_above_water, "init_frames": 1},
    )
    seg = StereoWaterSegmenter(sim.frame(0).calibration, pipe)
    for i in range(2):
        f = sim.frame(i)
        r = seg.segment(f.left, f.right)
        assert r.labels.shape == (240, 320)
        assert r.stages["fusion"] in ("fused", "plane_only")  # random masks: selected or rejected, never lost
        assert r.status in ("ok", "initialising")
