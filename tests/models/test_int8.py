"""The INT8 appearance network and the OpenVINO backend: the shipped INT8 file is the shipped weights',
its labels agree with fp32 on real photos, ``export onnx --int8`` with either quantizer, the backend rule
(auto), OpenVINO's compile cache, and clear errors."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")

from tests.conftest import realdata_path  # noqa: E402
from waterseg._shipped import (  # noqa: E402
    SHIPPED_INT8_SIZE,
    shipped_appearance_int8,
    shipped_appearance_weights,
)
from waterseg.appearance.learned import LearnedSegmenter, create_segmenter, default_backend  # noqa: E402
from waterseg.cli.main import main  # noqa: E402
from waterseg.errors import ConfigError, DataError  # noqa: E402
from waterseg.export import export_appearance_onnx  # noqa: E402
from waterseg.io import read_image, write_image  # noqa: E402
from waterseg.onnxrt import choose_backend  # noqa: E402

HINT = "waterseg export onnx"


def _meta(path) -> dict[str, str]:
    return {p.key: p.value for p in onnx.load(str(path)).metadata_props}


def test_the_shipped_int8_network_is_the_shipped_weights_quantized():
    path = shipped_appearance_int8()
    assert path is not None and path.stat().st_size < 10e6
    meta = _meta(path)
    digest = hashlib.sha256(shipped_appearance_weights().read_bytes()).hexdigest()
    assert meta["source_weights_sha256"] == digest, "rebuild it: scripts/build_int8.sh"
    assert meta["precision"] == "int8" and meta["runtime"] == "openvino" and meta["quantizer"] == "nncf"
    assert meta["input_size"] == "{}x{}".format(*SHIPPED_INT8_SIZE)
    # calibrated on oasis-dev (MIT, the weights' own training photos), so it carries no other data's terms
    assert meta["calibration"].startswith("61 frames, evenly spaced over 122 of oasis:oasis-dev")
    ids = meta["calibration_ids"].split(",")
    assert len(ids) == 61 and all(i.startswith("oasis:type") for i in ids)
    assert "conv_stem" in meta["fp32_layers"] and float(meta["calibration_agreement"]) > 0.99


@pytest.mark.realdata
def test_openvino_int8_agrees_with_fp32_on_real_photos():
    pytest.importorskip("openvino")
    from waterseg.appearance.openvino_runtime import OpenVinoSegmenter

    root = realdata_path("oasis-dev")
    photos = sorted(root.glob("type*/*.jpg"))[::30][:5]
    fp32 = LearnedSegmenter()
    int8 = OpenVinoSegmenter(shipped_appearance_int8())
    agree = []
    for path in photos:
        img = read_image(path)
        a, b = fp32.predict(img), int8.predict(img)
        assert b.shape == a.shape and np.allclose(b.sum(-1), 1, atol=1e-3)
        agree.append(np.mean(a.argmax(-1) == b.argmax(-1)))
    assert min(agree) > 0.985 and np.mean(agree) > 0.995, agree


def _photos(tmp_path, n: int = 6):
    """A folder of simulator frames (real-looking water, sky and boats) to calibrate on."""
    from waterseg.sim import create_config, generate

    folder = tmp_path / "calib"
    folder.mkdir()
    for i, frame in enumerate(generate(create_config("harbour-day", seed=3, frames=n))):
        write_image(folder / f"{i:03d}.png", frame.left)
    return folder


@pytest.fixture(scope="module")
def small_fp32(tmp_path_factory):
    return export_appearance_onnx(tmp_path_factory.mktemp("int8") / "fp32.onnx", size=(256, 192))


@pytest.mark.slow
@pytest.mark.parametrize("quantizer", ["onnxruntime", "nncf"])
def test_export_int8_with_either_quantizer(tmp_path, small_fp32, quantizer):
    if quantizer == "nncf":
        pytest.importorskip("nncf")
        pytest.importorskip("openvino")
    folder = _photos(tmp_path)
    out = tmp_path / "int8.onnx"
    rc = main(
        [
            "export",
            "onnx",
            "--model",
            "appearance",
            "--int8",
            "--quantizer",
            quantizer,
            "--calibration",
            str(folder),
            "--calibration-frames",
            "4",
            "--size",
            "256x192",
            "--out",
            str(out),
        ]
    )
    assert rc == 0 and out.is_file()
    meta = _meta(out)
    assert meta["precision"] == "int8" and meta["quantizer"] == quantizer
    assert meta["calibration"].startswith("4 frames, evenly spaced over 6 of calib")
    assert meta["runtime"] == ("openvino" if quantizer == "nncf" else "onnxruntime")
    ops = {n.op_type for n in onnx.load(str(out)).graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    # it runs where auto sends it, and its labels mostly agree with the fp32 export's
    seg = create_segmenter(str(out))
    ref = create_segmenter(str(small_fp32), backend="onnx")
    img = read_image(sorted(folder.glob("*.png"))[5])
    agree = np.mean(seg.predict(img).argmax(-1) == ref.predict(img).argmax(-1))
    assert agree > 0.97
    assert float(meta["calibration_agreement"]) > 0.97


def test_the_backend_rule():
    pytest.importorskip("openvino")
    assert choose_backend("auto", None, HINT, openvino=True) == "openvino"
    assert choose_backend("auto", None, HINT) == "torch"  # the CM network: no OpenVINO
    assert choose_backend("auto", "model.pt", HINT, openvino=True) == "torch"
    assert choose_backend("auto", "model.xml", HINT, openvino=True) == "openvino"
    assert choose_backend("openvino", "model.onnx", HINT, openvino=True) == "openvino"
    assert choose_backend("auto", shipped_appearance_int8(), HINT, openvino=True) == "openvino"
    for backend, path, words in (
        ("openvino", "model.onnx", "unknown backend"),  # not for the CM network
        ("openvino", "model.pt", "runs an exported network"),
        ("onnx", "model.xml", "OpenVINO IR"),
        ("torch", "model.xml", "OpenVINO IR"),
    ):
        with pytest.raises(ConfigError, match=words):
            choose_backend(backend, path, HINT, openvino=backend != "openvino" or path != "model.onnx")


def test_auto_runs_the_shipped_network_on_openvino_only_where_int8_fits(small_fp32):
    pytest.importorskip("openvino")
    assert default_backend()[0] == "openvino"
    assert "fastest" in default_backend()[1]
    assert default_backend(size=(384, 288))[0] == "torch"  # the INT8 network runs at 512x384 only
    assert default_backend(device="cuda")[0] == "torch"
    assert default_backend(optimize=False)[0] == "torch"
    assert default_backend(backend="torch")[0] == "torch"
    assert default_backend(weights=str(small_fp32))[0] == "onnx"  # an fp32 export: onnxruntime, the reference


def test_the_compile_cache_and_its_switch(tmp_path, small_fp32, monkeypatch):
    pytest.importorskip("openvino")
    from waterseg.appearance.openvino_runtime import OpenVinoSegmenter, cache_dir

    monkeypatch.setenv("WATERSEG_CACHE_DIR", str(tmp_path / "cache"))
    seg = OpenVinoSegmenter(small_fp32, threads=1)
    assert seg.cache == tmp_path / "cache" / "openvino" and any(seg.cache.glob("*.blob"))
    img = (np.random.default_rng(0).random((96, 128, 3)) * 255).astype(np.uint8)
    again = OpenVinoSegmenter(small_fp32, threads=1)  # from the cache: the same probabilities
    np.testing.assert_allclose(seg.predict(img), again.predict(img), atol=1e-6)
    monkeypatch.setenv("WATERSEG_CACHE_DIR", "off")
    assert cache_dir() is None and OpenVinoSegmenter(small_fp32).cache is None


def _sim_photos(n: int) -> list[np.ndarray]:
    from waterseg.sim import create_config, generate

    return [f.left for f in generate(create_config("harbour-day", seed=5, frames=n))]


def test_openvino_streams_run_images_side_by_side_with_the_same_probabilities():
    """Two streams: two threads run images at once (a third waits for a free request) and every image
    gets the probabilities the one-stream network gives it."""
    pytest.importorskip("openvino")
    from concurrent.futures import ThreadPoolExecutor

    from waterseg.appearance.openvino_runtime import OpenVinoSegmenter

    one = OpenVinoSegmenter(shipped_appearance_int8())
    two = OpenVinoSegmenter(shipped_appearance_int8(), streams=2)
    assert one.parallel == 1 and two.parallel == 2
    photos = _sim_photos(6)
    expected = [one.predict(p) for p in photos]
    with ThreadPoolExecutor(3) as pool:
        got = list(pool.map(two.predict, photos))
    for a, b in zip(expected, got, strict=True):
        assert b.shape == a.shape
        np.testing.assert_allclose(b, a, atol=1e-5)
        assert np.mean(a.argmax(-1) == b.argmax(-1)) > 0.9999
    with pytest.raises(ConfigError, match="streams must be at least 1"):
        OpenVinoSegmenter(shipped_appearance_int8(), streams=0)
    # only OpenVINO has streams: the other backends are built as they are
    assert not hasattr(create_segmenter(backend="torch", streams=2), "parallel")


def test_openvino_errors(tmp_path, small_fp32):
    pytest.importorskip("openvino")
    from waterseg.appearance.openvino_runtime import OpenVinoSegmenter
    from waterseg.export import export_cm_onnx

    with pytest.raises(DataError, match="not found"):
        OpenVinoSegmenter(tmp_path / "missing.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(DataError, match="not a model OpenVINO can read") as exc:
        OpenVinoSegmenter(bad)
    assert str(bad) in str(exc.value)
    cm = export_cm_onnx(tmp_path / "cm.onnx")
    with pytest.raises(DataError, match="not an appearance network"):
        OpenVinoSegmenter(cm)
    with pytest.raises(ConfigError, match="exported for 256x192"):
        OpenVinoSegmenter(small_fp32, size=(512, 384))


def test_export_int8_usage_errors(tmp_path, capsys):
    base = ["export", "onnx", "--out", str(tmp_path / "x.onnx")]
    q = ["--quantizer", "onnxruntime"]
    cases = (
        (["--int8", *q], "needs calibration photos"),
        (["--calibration", str(tmp_path)], "go with --int8"),
        (["--int8", "--quantizer", "tflite", "--calibration", str(tmp_path)], "--quantizer 'tflite'"),
        (["--model", "cm-unet", "--int8", "--calibration", str(tmp_path)], "quantizes the appearance"),
        (["--int8", *q, "--calibration", str(tmp_path / "none")], "calibration photos not found"),
        (["--int8", *q, "--calibration", str(tmp_path)], "holds no images"),
    )
    for extra, words in cases:
        rc = main([*base, *extra])
        err = capsys.readouterr().err
        assert rc != 0 and words in err and "Traceback" not in err, (extra, err)
        assert len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x.onnx").exists()
