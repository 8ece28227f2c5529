"""ONNX export of the CM networks as a split graph (everything learned in ONNX, the point branch's indices
from numpy) and ``run lidar`` on onnxruntime: the numpy indices equal torch's, onnxruntime's
probabilities equal torch's on real KITTI scans, every architecture exports, errors are clear."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
ort = pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")

from tests.conftest import realdata_path  # noqa: E402
from waterseg.calibration import load_lidar_camera  # noqa: E402
from waterseg.cli.main import main  # noqa: E402
from waterseg.config import to_dict  # noqa: E402
from waterseg.errors import ConfigError, DataError  # noqa: E402
from waterseg.export import export_cm_onnx  # noqa: E402
from waterseg.io import read_image  # noqa: E402
from waterseg.lidar import LidarCameraWaterSegmenter  # noqa: E402
from waterseg.lidar.inputs import prepare_frame  # noqa: E402
from waterseg.lidar.neighbourhoods import cm_neighbourhoods  # noqa: E402
from waterseg.lidar.onnx_runtime import OnnxCMNetwork  # noqa: E402
from waterseg.lidar.pipeline import SHIPPED_CHECKPOINT  # noqa: E402
from waterseg.models.checkpoint import save_checkpoint  # noqa: E402
from waterseg.models.cm import (  # noqa: E402
    CMModelConfig,
    CMNet,
    load_model,
)


@pytest.fixture(scope="module")
def shipped_onnx(tmp_path_factory):
    return export_cm_onnx(tmp_path_factory.mktemp("cm") / "cm-unet.onnx")


def _kitti_frames():
    root = realdata_path("kitti-object")
    for img in sorted((root / "image_2").glob("*.png")):
        pts = np.fromfile(root / "velodyne" / f"{img.stem}.bin", np.float32).reshape(-1, 4)
        yield img.stem, read_image(img), pts, load_lidar_camera(root / "calib" / f"{img.stem}.txt")


def test_the_file_is_opset_17_with_its_metadata(shipped_onnx):
    proto = onnx.load(str(shipped_onnx))
    assert max(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")) >= 17
    meta = {p.key: p.value for p in proto.metadata_props}
    assert meta["waterseg_model"] == "cm" and meta["architecture"] == "cm-unet"
    assert (
        meta["input_size"] == "320x160" and meta["num_points"] == "2048" and "0.485" in meta["normalisation"]
    )
    names = [i.name for i in proto.graph.input]
    assert names[:4] == ["image", "points", "pixels", "valid"] and names[4:] == meta["index_inputs"].split(
        ","
    )
    assert [o.name for o in proto.graph.output] == ["probabilities_2d", "probabilities_3d"]
    ops = {n.op_type for n in proto.graph.node}
    assert not ops & {"TopK", "Loop", "ScatterElements", "ScatterND"}  # the indices come from outside
    assert not any(a.name == "antialias" and a.i for n in proto.graph.node for a in n.attribute)


@pytest.mark.realdata
def test_numpy_indices_equal_torchs_on_real_scans():
    model, meta = load_model(SHIPPED_CHECKPOINT)
    size, n = tuple(meta["train_config"]["size"]), int(meta["train_config"]["num_points"])
    levels = [(a, b) for a, b, _ in model.config.point_levels]
    for stem, img, pts, cal in _kitti_frames():
        frame = prepare_frame(img, pts, cal, size, n)
        batch = {k: torch.from_numpy(v[None]) for k, v in frame.items() if k != "index"}
        ref = model.neighbourhoods(batch)
        got = cm_neighbourhoods(
            frame["points"],
            frame["pixels"],
            frame["valid"],
            size,
            levels,
            model.config.image_stride,
            model.config.dilation,
        )
        for (name, a), b in zip(ref.items(), got, strict=True):
            a = a.numpy()
            assert a.shape == b.shape, (stem, name)
            if name.endswith("_d2"):  # float32 roundings of one formula (a GEMM in torch): 1e-4 m^2 apart
                np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-3, err_msg=f"{stem} {name}")
            elif name.endswith(("_knn", "_idx")):  # a neighbourhood is a set: its order does not matter
                assert np.mean(np.sort(a, -1) == np.sort(b, -1)) > 0.999, (stem, name)
            else:
                np.testing.assert_array_equal(a, b, err_msg=f"{stem} {name}")


@pytest.mark.realdata
def test_onnxruntime_matches_torch_on_real_kitti_scans(shipped_onnx):
    for stem, img, pts, cal in _kitti_frames():
        a = LidarCameraWaterSegmenter(SHIPPED_CHECKPOINT, cal).segment(img, pts, stem)
        b = LidarCameraWaterSegmenter(shipped_onnx, cal).segment(img, pts, stem)
        assert b.stages["network"] == "cm-unet" and "neighbourhoods" in b.timings
        assert np.abs(a.water_prob - b.water_prob).max() < 1e-3, stem
        pa, pb = a.point_water_prob, b.point_water_prob
        np.testing.assert_array_equal(np.isfinite(pa), np.isfinite(pb))
        assert np.nanmax(np.abs(pa - pb)) < 1e-3, stem
        assert np.mean(a.labels == b.labels) > 0.9999, stem


ARCHS = [
    ("cm-fcn", {"net2d": "fcn"}),
    ("cm-deeplabv3plus", {"net2d": "deeplabv3plus"}),
    (
        "unet",
        {
            "point_branch": False,
            "image_to_points": False,
            "points_to_image": False,
            "refine_2d": False,
            "refine_3d": False,
        },
    ),
]


@pytest.mark.slow
@pytest.mark.parametrize(("arch", "over"), ARCHS, ids=[a for a, _ in ARCHS])
def test_every_architecture_exports_with_parity(tmp_path, arch, over):
    """Randomly initialised networks of each kind (small: 64 x 32 px, 256 points) export and match torch."""
    torch.manual_seed(0)
    small = {"point_levels": ((64, 8, (16, 16, 32)), (16, 8, (32, 32, 64))), "unet_widths": (16, 32, 64, 128)}
    cfg = dataclasses.replace(CMModelConfig(), **(small | over))
    model = CMNet(cfg).eval()
    ck = tmp_path / f"{arch}.pt"
    save_checkpoint(
        {
            "model": model.state_dict(),
            "model_config": json.dumps(to_dict(cfg)),
            "meta": json.dumps({"train_config": {"size": [64, 32], "num_points": 256}}),
        },
        ck,
    )
    out = tmp_path / f"{arch}.onnx"
    assert main(["export", "onnx", "--model", arch, "--weights", str(ck), "--out", str(out)]) == 0
    net = OnnxCMNetwork(out)
    assert net.arch == arch and net.size == (64, 32) and net.num_points == 256
    # its threads sleep between runs: the point indices' threads run there
    assert (
        net.session.get_session_options().get_session_config_entry("session.intra_op.allow_spinning") == "0"
    )
    rng = np.random.default_rng(1)
    from waterseg.types import LidarCameraCalibration

    cal = LidarCameraCalibration(
        np.array([[60.0, 0, 32, 0], [0, 60.0, 16, 0], [0, 0, 1, 0]]), np.eye(4), (64, 32)
    )
    xyz = np.column_stack([rng.uniform(-4, 4, 600), rng.uniform(-1, 2, 600), rng.uniform(2, 30, 600)])
    pts = np.column_stack([xyz, rng.random(600)]).astype(np.float32)
    img = (rng.random((32, 64, 3)) * 255).astype(np.uint8)
    a = LidarCameraWaterSegmenter(ck, cal).segment(img, pts)
    b = LidarCameraWaterSegmenter(out, cal).segment(img, pts)
    assert np.abs(a.water_prob - b.water_prob).max() < 1e-3
    if cfg.point_branch:
        assert np.nanmax(np.abs(a.point_water_prob - b.point_water_prob)) < 1e-3


@pytest.mark.slow
@pytest.mark.realdata
def test_run_lidar_on_onnxruntime(shipped_onnx, tmp_path):
    root = realdata_path("kitti-object")
    out_t, out_o = tmp_path / "torch", tmp_path / "onnx"
    args = ["run", "lidar", "--input", str(root), "--video", "none", "--no-overlays"]
    assert main([*args, "--out", str(out_t)]) == 0
    assert main([*args, "--out", str(out_o), "--checkpoint", str(shipped_onnx)]) == 0
    for name in sorted(p.name for p in out_t.rglob("*.png")):
        a = read_image(next(out_t.rglob(name)))
        b = read_image(next(out_o.rglob(name)))
        assert np.mean(a == b) > 0.9999, name
    summary = json.loads((out_o / "summary.json").read_text())
    assert summary["config"]["checkpoint"] == str(shipped_onnx) and summary["frames_succeeded"] == 3


def test_clear_errors(shipped_onnx, tmp_path):
    cal = load_lidar_camera_sample()
    with pytest.raises(ConfigError, match="export onnx --model cm-unet"):
        LidarCameraWaterSegmenter(SHIPPED_CHECKPOINT, cal, backend="onnx")
    with pytest.raises(ConfigError, match="exported for 320x160"):
        OnnxCMNetwork(shipped_onnx, size=(640, 320))
    with pytest.raises(ConfigError, match="2048 points"):
        OnnxCMNetwork(shipped_onnx, num_points=16384)
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(DataError, match="bad.onnx"):
        LidarCameraWaterSegmenter(bad, cal)


def load_lidar_camera_sample():
    from waterseg.types import LidarCameraCalibration

    return LidarCameraCalibration(
        np.array([[100.0, 0, 50, 0], [0, 100.0, 25, 0], [0, 0, 1, 0]]), np.eye(4), (100, 50)
    )
