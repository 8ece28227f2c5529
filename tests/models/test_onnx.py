"""ONNX export of the appearance network and the onnxruntime backend: parity with torch on real photos,
the file's metadata, `run mono` on an .onnx file, and clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("torch")
ort = pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")

from tests.conftest import realdata_path  # noqa: E402
from waterseg.appearance.learned import LearnedSegmenter, create_segmenter  # noqa: E402
from waterseg.appearance.onnx_runtime import OnnxSegmenter  # noqa: E402
from waterseg.cli.main import main  # noqa: E402
from waterseg.errors import ConfigError, DataError  # noqa: E402
from waterseg.export import export_appearance_onnx  # noqa: E402
from waterseg.io import read_image, write_image  # noqa: E402
from waterseg.types import HorizonLine  # noqa: E402

SIZE = (256, 192)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    return export_appearance_onnx(tmp_path_factory.mktemp("onnx") / "appearance.onnx", size=SIZE)


def test_the_file_is_opset_17_with_its_metadata_and_no_antialias(exported):
    proto = onnx.load(str(exported))
    assert max(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")) >= 17
    meta = {p.key: p.value for p in proto.metadata_props}
    assert meta["waterseg_model"] == "appearance" and meta["classes"] == "obstacle,water,sky"
    assert meta["input_size"] == "256x192" and "0.5" in meta["normalisation"] and meta["waterseg_version"]
    assert [i.name for i in proto.graph.input] == ["image", "prior"]
    assert not any(a.name == "antialias" and a.i for n in proto.graph.node for a in n.attribute)


@pytest.mark.realdata
def test_onnxruntime_matches_torch_on_real_photos(exported):
    root = realdata_path("oasis-dev")
    photos = (
        sorted(root.glob("type*/*.jpg"))[::40][:3]
        + sorted(realdata_path("wasr-examples").glob("images/*.jpg"))[:1]
    )
    torch_seg = LearnedSegmenter(size=SIZE)
    onnx_seg = OnnxSegmenter(exported)
    for path in photos:
        img = read_image(path)
        for horizon in (
            None,
            HorizonLine.from_points((0.0, img.shape[0] * 0.4), (img.shape[1] - 1.0, img.shape[0] * 0.45)),
        ):
            a, b = torch_seg.predict(img, horizon), onnx_seg.predict(img, horizon)
            assert a.shape == b.shape == (*img.shape[:2], 3)
            assert np.abs(a - b).max() < 1e-3, path


def test_run_mono_on_an_onnx_file(exported, tmp_path):
    img = (np.random.default_rng(0).random((120, 160, 3)) * 255).astype(np.uint8)
    write_image(tmp_path / "frame.png", img)
    out = tmp_path / "out"
    rc = main(
        [
            "run",
            "mono",
            "--input",
            str(tmp_path / "frame.png"),
            "--out",
            str(out),
            "--weights",
            str(exported),
            "--video",
            "none",
        ]
    )
    assert rc == 0
    mask = read_image(out / "masks" / "frame.png")
    assert mask.shape == (120, 160) and set(np.unique(mask)) <= {0, 1, 2}
    assert json.loads((out / "summary.json").read_text())["config"]["weights"] == str(exported)


def test_clear_errors(exported, tmp_path, capsys):
    with pytest.raises(ConfigError, match="export onnx"):
        create_segmenter(None, backend="onnx")
    with pytest.raises(ConfigError, match="exported for 256x192"):
        OnnxSegmenter(exported, size=(512, 384))
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(DataError, match="bad.onnx"):
        OnnxSegmenter(bad)
    assert main(["export", "onnx", "--model", "cm-fcn", "--out", str(tmp_path / "x.onnx")]) == 2
    assert "ships no weights" in capsys.readouterr().err
    assert main(["export", "onnx", "--model", "segformer", "--out", str(tmp_path / "x.onnx")]) == 2
    assert "choose appearance" in capsys.readouterr().err
