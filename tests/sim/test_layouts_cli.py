"""On-disk layouts written by the simulator, and `waterseg simulate`."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np
import pytest

import waterseg.calibration as cal
from waterseg.classes import Label
from waterseg.cli.main import main
from waterseg.geometry import project_lidar
from waterseg.io import read_image, read_kitti_velodyne
from waterseg.sim import Simulator, create_config, generate, write_sequence
from waterseg.sim import layouts as layouts_mod


def _cfg(preset="harbour-day", frames=2, seed=5):
    cfg = create_config(preset, frames=frames, seed=seed)
    return dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=160, height=120))


@pytest.fixture(scope="module")
def frames():
    return list(generate(_cfg()))


def test_waterseg_layout_roundtrip(tmp_path, frames):
    cfg = _cfg()
    assert write_sequence(tmp_path, cfg, "waterseg", frames) == 2
    f = frames[1]
    assert np.array_equal(read_image(tmp_path / "left" / "000001.png"), f.left)
    assert np.array_equal(read_image(tmp_path / "right" / "000001.png"), f.right)
    assert np.array_equal(read_image(tmp_path / "labels" / "000001.png", grey=True), f.labels)
    import cv2

    inst = cv2.imread(str(tmp_path / "instances" / "000001.png"), cv2.IMREAD_UNCHANGED)
    assert inst.dtype == np.uint16 and np.array_equal(inst, f.instances)
    assert np.array_equal(np.load(tmp_path / "depth" / "000001.npy"), f.depth)
    disp = cv2.imread(str(tmp_path / "disparity" / "000001.png"), cv2.IMREAD_UNCHANGED) / 256.0
    assert np.allclose(disp, f.disparity, atol=1 / 512)
    pts = read_kitti_velodyne(tmp_path / "lidar" / "000001.bin")
    assert np.array_equal(pts, f.points)
    lab = np.fromfile(tmp_path / "lidar" / "000001.label", dtype=np.uint32)
    assert np.array_equal(lab & 0xFFFF, f.point_labels) and np.array_equal(lab >> 16, f.point_instances)
    meta = json.loads((tmp_path / "meta" / "000001.json").read_text())
    assert np.allclose(meta["plane"]["normal"], f.plane.normal) and meta["timestamp_ns"] == f.timestamp_ns
    assert len(meta["water_edge"]) == 160 and meta["obstacles"] == [vars(o) for o in f.obstacles]
    stereo = cal.load_stereo(tmp_path / "calibration" / "stereo.yaml")
    assert stereo.baseline == pytest.approx(0.12) and np.allclose(
        stereo.rectified.K, f.calibration.rectified.K
    )
    lidar = cal.load_lidar_camera(tmp_path / "calibration" / "lidar_to_left.txt")
    assert np.allclose(lidar.T_cam_lidar, f.lidar_calibration.T_cam_lidar, atol=1e-9)
    info = json.loads((tmp_path / "instances.json").read_text())
    assert {v["kind"] for v in info.values()} >= {"quay", "boat"}
    from waterseg.config import load_yaml
    from waterseg.sim import SimConfig

    assert load_yaml(SimConfig, tmp_path / "config.yaml") == cfg


def test_modd2_layout(tmp_path, frames):
    from scipy.io import loadmat

    cfg = _cfg()
    write_sequence(tmp_path, cfg, "modd2", frames)
    seq = tmp_path / "video_data" / "sim-harbour-day-0005"
    assert sorted(p.name for p in (seq / "frames").iterdir()) == [
        "00000000L.jpg",
        "00000000R.jpg",
        "00000001L.jpg",
        "00000001R.jpg",
    ]
    calib = cal.load(seq / "calibration.yaml")
    assert calib.baseline == pytest.approx(0.12)
    assert "-1.2000000000000000e+02" in (seq / "calibration.yaml").read_text()  # millimetres on disk
    gt = loadmat(tmp_path / "annotations" / "sim-harbour-day-0005" / "ground_truth" / "00000001L.mat")
    boxes = gt["obstacles"].reshape(-1, 4)
    assert len(boxes) == len(frames[1].obstacles)
    if len(boxes):
        o = frames[1].obstacles[0]
        assert boxes[0].tolist() == [o.x0 + 1, o.y0 + 1, o.x1 - o.x0 + 1, o.y1 - o.y0 + 1]
    assert gt["sea_edge"].shape[1] == 2
    img = read_image(seq / "frames" / "00000001L.jpg")
    assert np.abs(img.astype(int) - frames[1].left).mean() < 4  # JPEG


def test_mastr_layout(tmp_path, frames):
    write_sequence(tmp_path, _cfg(), "mastr", frames)
    mask = read_image(tmp_path / "masks" / "0001m.png", grey=True)
    assert np.array_equal(mask, frames[1].labels) and set(np.unique(mask)) <= {0, 1, 2}
    imu = read_image(tmp_path / "imus" / "0001.png", grey=True)
    assert set(np.unique(imu)) <= {0, 1}
    # the horizon mask is 1 below the horizon: water pixels are (nearly all) below it
    assert imu[mask == Label.WATER].mean() > 0.99 and imu[mask == Label.SKY].mean() < 0.05
    assert (tmp_path / "images" / "0001.jpg").is_file()


def test_kitti_layout_projects_labels(tmp_path, frames):
    write_sequence(tmp_path, _cfg(), "kitti", frames)
    base = tmp_path / "training"
    calib = cal.load(base / "calib" / "000001.txt")
    assert isinstance(calib, cal.KittiObjectCalibration)
    assert calib.baseline(2, 3) == pytest.approx(0.12)
    pts = read_kitti_velodyne(base / "velodyne" / "000001.bin")
    labels = np.fromfile(base / "velodyne_labels" / "000001.label", dtype=np.uint32) & 0xFFFF
    gt = read_image(base / "gt_image_2" / "um_road_000001.png")
    water_gt = gt[..., 2] > 0
    assert np.array_equal(water_gt, frames[1].labels == Label.WATER) and (gt[..., 0] == 255).all()
    proj = project_lidar(pts, calib.lidar_camera(2), image_size=(160, 120))
    ref = project_lidar(frames[1].points, frames[1].lidar_calibration)
    assert np.array_equal(proj.valid, ref.valid) and np.array_equal(proj.pixels, ref.pixels)
    assert labels.shape[0] == pts.shape[0]


def test_rerun_after_interruption_leaves_no_half_frames(tmp_path, frames, monkeypatch):
    cfg = _cfg()
    calls = {"n": 0}
    real = layouts_mod.atomic_write_text

    def flaky(path, text):
        if "meta" in str(path) and path.name == "000001.json":
            calls["n"] += 1
            raise KeyboardInterrupt  # interrupted before frame 1 was committed
        real(path, text)

    monkeypatch.setattr(layouts_mod, "atomic_write_text", flaky)
    with pytest.raises(KeyboardInterrupt):
        write_sequence(tmp_path, cfg, "waterseg", frames)
    assert calls["n"] == 1
    assert not (tmp_path / "meta" / "000001.json").exists()  # frame 1 is not committed
    assert not list(tmp_path.rglob(".*.tmp"))  # no temporary files left behind
    monkeypatch.setattr(layouts_mod, "atomic_write_text", real)
    write_sequence(tmp_path, cfg, "waterseg", frames)
    assert (tmp_path / "meta" / "000001.json").exists()
    assert np.array_equal(read_image(tmp_path / "left" / "000001.png"), frames[1].left)


def _tree_digest(root):
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.mark.slow
def test_cli_simulate_is_deterministic(tmp_path):
    args = ["simulate", "--preset", "open-sea", "--frames", "2", "--seed", "3", "--size", "128x96"]
    assert main([*args, "--out", str(tmp_path / "a"), "--layout", "modd2"]) == 0
    assert main([*args, "--out", str(tmp_path / "b"), "--layout", "modd2"]) == 0
    da, db = _tree_digest(tmp_path / "a"), _tree_digest(tmp_path / "b")
    assert da == db and len(da) >= 7
    assert (
        main(
            [*args[:-2], "--seed", "4", "--size", "128x96", "--out", str(tmp_path / "c"), "--layout", "modd2"]
        )
        == 0
    )
    assert _tree_digest(tmp_path / "c") != da


def test_cli_simulate_errors(tmp_path, capsys):
    assert main(["simulate", "--out", str(tmp_path), "--size", "big"]) == 2
    assert "--size must be WIDTHxHEIGHT" in capsys.readouterr().err
    assert main(["simulate", "--out", str(tmp_path), "--layout", "coco"]) == 2
    assert "unknown layout" in capsys.readouterr().err
    assert main(["simulate", "--out", str(tmp_path), "--preset", "mars"]) == 2
    assert "unknown preset" in capsys.readouterr().err


def test_cli_simulate_from_config_file(tmp_path):
    cfg = _cfg("dusk", frames=1, seed=8)
    from waterseg.config import dump_yaml

    (tmp_path / "sim.yaml").write_text(dump_yaml(cfg))
    assert (
        main(
            [
                "simulate",
                "--config",
                str(tmp_path / "sim.yaml"),
                "--frames",
                "1",
                "--seed",
                "8",
                "--size",
                "160x120",
                "--out",
                str(tmp_path / "out"),
                "--no-lidar",
            ]
        )
        == 0
    )
    assert np.array_equal(
        read_image(tmp_path / "out" / "left" / "000000.png"),
        Simulator(dataclasses.replace(cfg, lidar=dataclasses.replace(cfg.lidar, enabled=False)))
        .frame(0)
        .left,
    )
    assert read_kitti_velodyne(tmp_path / "out" / "lidar" / "000000.bin").shape == (0, 4)
