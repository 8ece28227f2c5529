"""Nothing a user owns is lost or run, tried as a careless and as a hostile user would: run folders that
cannot clobber, an output apart from its input, overwrite that removes only a run's own files, bad frames
that stay one frame, grey and 16-bit cameras, the partial-run exit code, eval that does not score a subset
silently, simulate into its own folder, resource bombs, write errors, calibrations that make no physical
sense, corrupt bag messages, and messages that say what to do."""

from __future__ import annotations

import json
import shutil
import tracemalloc

import cv2
import numpy as np
import pytest

from waterseg.cli.main import main
from waterseg.errors import EXIT_NO_SPACE, EXIT_PARTIAL, CalibrationError, ConfigError, DataError

torch = pytest.importorskip("torch")

from tests.faults.test_runs import cfg  # noqa: E402, F401 - the random appearance network, a fixture
from tests.test_runner import _simulate  # noqa: E402
from waterseg.mono import MonoPipelineConfig, MonoWaterSegmenter  # noqa: E402
from waterseg.run.folder import MANIFEST  # noqa: E402


@pytest.fixture(scope="module")
def weights(cfg):  # noqa: F811
    return cfg.weights


@pytest.fixture(scope="module")
def stereo_seq(tmp_path_factory):
    root = tmp_path_factory.mktemp("stereo") / "seq"
    _simulate(root, n=5, size=(160, 120))
    return root


def _images(root, n=3, size=(56, 40)):
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        cv2.imwrite(str(root / f"{i:03d}.png"), rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))
    return root


def _mono(src, out, weights, *extra):
    args = [
        "run",
        "mono",
        "--input",
        str(src),
        "--out",
        str(out),
        "--weights",
        str(weights),
        "--size",
        "64x64",
    ]
    return main([*args, "--video", "none", *extra])


def _stereo(src, out, *extra):
    args = [
        "run",
        "stereo",
        "--input",
        str(src),
        "--out",
        str(out),
        "--preset",
        "waterseg",
        "--video",
        "none",
    ]
    return main([*args, *extra])


def _log(out):
    return [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]


def _one_line(err):
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith("run ")]
    return len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in err


def _tree(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# -- the output folder ------------------------------------------------------------------------------------
def test_a_folder_of_user_files_is_refused_whatever_the_flags(tmp_path, stereo_seq, weights, capsys):
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "config.yaml").write_text("my: config\n")
    (notes / "summary.json").write_text('{"mine": true}')
    (notes / "000000.png").write_bytes(b"my picture")
    before = _tree(notes)
    for flags in ((), ("--overwrite",), ("--resume",)):
        assert _stereo(stereo_seq, notes, *flags) == 2
        assert "not a waterseg run folder" in capsys.readouterr().err
        assert _mono(stereo_seq / "left", notes, weights, *flags) == 2
        err = capsys.readouterr().err
        assert _one_line(err) and "not empty" in err
    assert _tree(notes) == before


def test_out_is_never_the_input_or_inside_it(tmp_path, weights, capsys):
    src = _images(tmp_path / "photos")
    before = _tree(src)
    for out in (src, src / "out", src / "deep" / "er"):
        assert _mono(src, out, weights) == 2
        err = capsys.readouterr().err
        assert _one_line(err) and "input" in err
    assert _tree(src) == before  # nothing written, not even a folder
    # nor may the input lie inside the output (a run would read its own outputs back as frames)
    outer = tmp_path / "outer"
    outer.mkdir()
    inner = _images(outer / "in")
    assert _mono(inner, outer, weights) == 2


def test_overwrite_removes_only_what_the_run_wrote(tmp_path, weights):
    src = _images(tmp_path / "in", n=3)
    out = tmp_path / "out"
    assert _mono(src, out, weights, "--video", "gif") == 0
    manifest = json.loads((out / MANIFEST).read_text())
    assert {"frames.jsonl", "config.yaml", "summary.json", "video.gif"} <= set(manifest["files"])
    # files the user put beside the run afterwards, named like run files the run never wrote
    (out / "video.mp4").write_bytes(b"the user's own video")
    (out / "masks" / "notes.txt").write_text("keep me")
    (out / "masks" / ".keep.abc123.tmp").write_text("not one of waterseg's temporaries")
    (out / "masks" / ".001.png.k2j4h5l6.tmp").write_bytes(b"a temporary a killed run left")
    assert _mono(src, out, weights, "--max-frames", "1", "--overwrite") == 0
    assert (out / "video.mp4").read_bytes() == b"the user's own video"
    assert (out / "masks" / "notes.txt").read_text() == "keep me"
    assert (out / "masks" / ".keep.abc123.tmp").exists()
    assert not (out / "masks" / ".001.png.k2j4h5l6.tmp").exists()
    assert sorted(p.name for p in (out / "masks").glob("*.png")) == ["000.png"]
    assert not (out / "video.gif").exists()  # the earlier run's video: gone with it (this run made none)
    assert [r["id"] for r in _log(out)] == ["000"]


def test_two_runs_never_write_one_folder_at_once(tmp_path, weights, capsys):
    """A run holds its folder (a lock on the folder itself, no file made) until it ends; a second run into
    it meanwhile (a --resume started while the first is still ending, a killed fleet's worker finishing its
    frame) is one line, exit 2, and writes nothing; once the first is done the second goes ahead."""
    import os
    import subprocess
    import sys

    from waterseg.run.folder import RunFolder

    src = _images(tmp_path / "in", n=2)
    out = tmp_path / "out"
    assert _mono(src, out, weights, "--max-frames", "1") == 0
    before = sorted(p.relative_to(out).as_posix() for p in out.rglob("*"))
    held = RunFolder.open(out, command="folder", resume=True)
    try:
        capsys.readouterr()
        assert _mono(src, out, weights, "--resume") == 2
        assert "being written by another waterseg run" in capsys.readouterr().err
        assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == before
        # another process sees the same (the lock is the kernel's, per open folder)
        code = f"from waterseg.run.folder import RunFolder; RunFolder.open({str(out)!r}, command='x', resume=True)"
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=os.environ)
        assert proc.returncode != 0 and "being written by another waterseg run" in proc.stderr
    finally:
        held.close()
    assert _mono(src, out, weights, "--resume") == 0
    assert [r["id"] for r in _log(out)] == ["000", "001"]


def test_a_set_up_error_leaves_no_run_behind(tmp_path, capsys):
    src = _images(tmp_path / "in")
    out = tmp_path / "out"
    assert (
        main(["run", "mono", "--input", str(src), "--out", str(out), "--weights", str(tmp_path / "no.pt")])
        == 3
    )
    capsys.readouterr()
    assert not out.exists() or not any(out.iterdir())


# -- frames that stay one frame -----------------------------------------------------------------------------
def _pairs(src, root):
    """left/ and right/ folders with a calibration beside them (a stereo camera's own recording)."""
    for side in ("left", "right"):
        shutil.copytree(src / side, root / side)
    shutil.copy(src / "calibration" / "stereo.yaml", root / "calibration.yaml")
    return root


def test_a_wrong_size_frame_mid_sequence_is_that_frame_only_and_resume_finishes(tmp_path, stereo_seq, capsys):
    data = _pairs(stereo_seq, tmp_path / "seq")
    cv2.imwrite(str(data / "left" / "000002.png"), np.zeros((1, 1, 3), np.uint8))
    out = tmp_path / "out"
    assert _stereo(data, out) == EXIT_PARTIAL
    log = _log(out)
    assert [r["id"] for r in log] == [f"{i:06d}" for i in range(5)]
    assert log[2]["status"] == "bad_size" and "1x1" in log[2]["error"] and "160x120" in log[2]["error"]
    assert all(r["status"] not in ("bad_size", "failed", "unreadable") for r in log[3:])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed_frames"] == ["000002"] and summary["frames_succeeded"] == 4
    capsys.readouterr()
    assert _stereo(data, out, "--resume") == EXIT_PARTIAL  # tried again, still the same frame's failure
    assert sorted(r["id"] for r in _log(out)) == [f"{i:06d}" for i in range(5)]  # once each
    shutil.copy(stereo_seq / "left" / "000002.png", data / "left" / "000002.png")  # the frame is fixed
    assert _stereo(data, out, "--resume") == 0
    assert {r["status"] for r in _log(out)} <= {"ok", "initialising"}


def test_a_wrong_size_first_frame_is_a_set_up_error_before_any_map_is_built(
    tmp_path, stereo_seq, monkeypatch
):
    data = _pairs(stereo_seq, tmp_path / "seq")
    cv2.imwrite(str(data / "left" / "000000.png"), np.zeros((1, 1, 3), np.uint8))
    import waterseg.stereo.pipeline as sp

    def never(*a, **k):
        raise AssertionError("the pipeline was built for a frame that does not fit its calibration")

    monkeypatch.setattr(sp.StereoWaterSegmenter, "__init__", never)
    assert _stereo(data, tmp_path / "out") == 2
    assert not (tmp_path / "out" / "frames.jsonl").exists()


def _grey_sequence(src, root, depth):
    shutil.copytree(src, root)
    for side in ("left", "right"):
        for p in sorted((root / side).glob("*.png")):
            g = cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2GRAY)
            if depth == 16:  # a 12-bit camera in a 16-bit container
                g = (g.astype(np.uint16) << 4) + 7
            cv2.imwrite(str(p), g)
    return root


@pytest.mark.parametrize("depth", [8, 16])
def test_grey_and_16_bit_cameras_are_processed(tmp_path, stereo_seq, weights, depth):
    data = _grey_sequence(stereo_seq, tmp_path / f"grey{depth}", depth)
    out = tmp_path / "stereo"
    assert _stereo(data, out) == 0
    log = _log(out)
    assert len(log) == 5 and all(r["status"] in ("ok", "initialising") for r in log)
    assert all((out / r["overlay"]).is_file() for r in log)
    assert _mono(data / "left", tmp_path / "mono", weights) == 0
    assert len(_log(tmp_path / "mono")) == 5


def test_16_bit_frames_are_scaled_by_their_own_range():
    from waterseg.io import as_rgb8

    img = np.array([[1000, 1500], [2000, 1000]], np.uint16)
    out = as_rgb8(img)
    assert out.shape == (2, 2, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out[..., 0], [[0, 128], [255, 0]])
    assert not as_rgb8(np.full((4, 4), 3000, np.uint16)).any()  # a flat frame is black
    rgba = np.zeros((2, 2, 4), np.uint8)
    rgba[..., 1] = 200
    assert as_rgb8(rgba).shape == (2, 2, 3) and (as_rgb8(rgba)[..., 1] == 200).all()
    with pytest.raises(DataError, match="not a camera image"):
        as_rgb8(np.zeros((0, 5), np.uint8))


# -- eval, simulate ----------------------------------------------------------------------------------------
def _labelled_folder(src, n):
    """A dataset in the plain folder layout: images/ and masks/ (all water)."""
    (src / "images").mkdir(parents=True)
    (src / "masks").mkdir()
    for i in range(n):
        cv2.imwrite(str(src / "images" / f"{i}.png"), np.full((40, 56, 3), 90, np.uint8))
        cv2.imwrite(str(src / "masks" / f"{i}.png"), np.ones((40, 56), np.uint8))
    return src


def test_eval_names_the_missing_predictions(tmp_path, weights, capsys):
    src = _labelled_folder(tmp_path / "ds", 5)
    out = tmp_path / "out"
    assert _mono(src / "images", out, weights, "--max-frames", "3") == 0
    args = ["eval", "--dataset", "folder", "--root", str(src), "--predictions", str(out)]
    assert main(args) == 3
    err = capsys.readouterr().err
    assert _one_line(err) and "2 of the 5 frames" in err and "first: 3, 4" in err and "--allow-missing" in err
    assert main([*args, "--allow-missing"]) == 0
    assert "scored 3 of 5 frames" in capsys.readouterr().out


def test_eval_and_resume_both_drop_a_torn_last_line(tmp_path, weights):
    src = _labelled_folder(tmp_path / "ds", 2)
    out = tmp_path / "out"
    assert _mono(src / "images", out, weights) == 0
    with (out / "frames.jsonl").open("a") as fh:
        fh.write('{"id": "9", "status": "o')  # the append a kill tore
    args = ["eval", "--dataset", "folder", "--root", str(src), "--predictions", str(out)]
    assert main(args) == 0
    assert _mono(src / "images", out, weights, "--resume") == 0
    # corruption anywhere but the last line is an error naming the line, for both
    lines = (out / "frames.jsonl").read_text().splitlines()
    (out / "frames.jsonl").write_text("\n".join([lines[0], "{garbage", *lines[1:]]) + "\n")
    assert main(args) == 3
    assert _mono(src / "images", out, weights, "--resume") == 3


def test_simulate_never_mixes_two_datasets_and_cleans_its_temporaries(tmp_path, capsys):
    out = tmp_path / "ds"
    base = ["simulate", "--preset", "open-sea", "--size", "64x48", "--no-lidar", "--out", str(out)]
    assert main([*base, "--frames", "3"]) == 0
    assert len(list((out / "left").glob("*.png"))) == 3
    (out / "left" / ".000009.png.ab12cd34.tmp").write_bytes(b"left by a kill")
    (out / "my-notes.txt").write_text("keep")
    assert main([*base, "--frames", "2"]) == 2  # another dataset is there
    assert "--overwrite" in capsys.readouterr().err
    assert main([*base, "--frames", "2", "--overwrite"]) == 0
    assert sorted(p.name for p in (out / "left").iterdir()) == ["000000.png", "000001.png"]
    assert (out / "my-notes.txt").read_text() == "keep"
    user = tmp_path / "user"
    user.mkdir()
    (user / "x.txt").write_text("mine")
    assert main(["simulate", "--frames", "1", "--size", "64x48", "--no-lidar", "--out", str(user)]) == 2
    assert sorted(p.name for p in user.iterdir()) == ["x.txt"]


# -- resource bombs -----------------------------------------------------------------------------------------
CALIB = """%YAML:1.0
imageSize: [{w}, {h}]
M1: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ {f}, 0., 80., 0., {f}, 60., 0., 0., 1. ]
D1: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ {k1}, 0.01, 0., 0., 0. ]
M2: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 200., 0., 80., 0., 200., 60., 0., 0., 1. ]
D2: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.1, 0.01, 0., 0., 0. ]
R: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]
T: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ -120., 0., 0. ]
"""


def _calib(tmp_path, name="c.yaml", w=160, h=120, f="200.", k1="-0.1", extra=""):
    p = tmp_path / name
    p.write_text(CALIB.format(w=w, h=h, f=f, k1=k1) + extra)
    return p


@pytest.mark.parametrize(
    ("values", "key", "what"),
    [
        ({"w": 100000, "h": 100000}, "imageSize", "beyond the largest"),
        ({"w": 20000, "h": 15000}, "imageSize", "megapixels"),
        ({"f": "1e-300"}, "M1", "focal length"),
        ({"f": "1e300"}, "M1", "focal length"),
        ({"k1": "1e30"}, "D1", "distortion"),
    ],
)
def test_calibrations_outside_physical_sense_name_the_key(tmp_path, stereo_seq, capsys, values, key, what):
    from waterseg import calibration

    p = _calib(tmp_path, **values)
    with pytest.raises(CalibrationError, match=rf"c\.yaml: key '{key}'.*{what}"):
        calibration.load(p)
    assert _stereo(stereo_seq, tmp_path / "out", "--calib", str(p)) == 4
    err = capsys.readouterr().err
    assert _one_line(err) and key in err


def test_duplicate_yaml_keys_are_refused(tmp_path):
    from waterseg import calibration

    p = _calib(tmp_path, extra="imageSize: [320, 240]\n")
    with pytest.raises(CalibrationError, match=r"c\.yaml.*duplicate key 'imageSize'"):
        calibration.load(p)


def test_kitti_calibration_with_an_absurd_focal_is_refused(tmp_path):
    from waterseg import calibration

    src = (
        "P0: 1e308 0 600 0 0 1e308 180 0 0 0 1 0\nP1: 700 0 600 -380 0 700 180 0 0 0 1 0\n"
        "P2: 700 0 600 40 0 700 180 0 0 0 1 0\nP3: 700 0 600 -330 0 700 180 0 0 0 1 0\n"
        "R0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n"
        "Tr_imu_to_velo: 1 0 0 0 0 1 0 0 0 0 1 0\n"
    )
    (tmp_path / "000000.txt").write_text(src)
    with pytest.raises(CalibrationError, match="key 'P0'.*focal length"):
        calibration.load(tmp_path / "000000.txt")


def test_an_image_header_claiming_gigapixels_is_refused_before_decoding(tmp_path):
    import struct
    import zlib

    from waterseg.io import read_image

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    p = tmp_path / "bomb.png"
    ihdr = struct.pack(">IIBBBBB", 30000, 30000, 8, 2, 0, 0, 0)
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)))
    tracemalloc.start()
    with pytest.raises(DataError, match=r"bomb\.png: image is 30000x30000"):
        read_image(p)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 50e6


def test_a_huge_photo_is_processed_at_a_bounded_size_and_answered_at_its_own(weights):
    rng = np.random.default_rng(1)
    img = np.zeros((900, 1200, 3), np.uint8)
    img[:400] = (190, 200, 220)
    img[400:] = (40, 70, 90)
    img = cv2.add(img, rng.integers(0, 20, img.shape, dtype=np.uint8))

    def peak(max_px):
        seg = MonoWaterSegmenter(
            MonoPipelineConfig(weights=str(weights), size=(64, 64), max_work_pixels=max_px)
        )
        tracemalloc.start()
        res = seg.segment(img)
        _, top = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return res, top

    small, small_peak = peak(60_000)
    full, full_peak = peak(10_000_000)
    assert small.stages["work_size"] == "283x212" and "work_size" not in full.stages
    assert small.labels.shape == full.labels.shape == (900, 1200) and small.water_prob.shape == (900, 1200)
    # the per-pixel work happened at the work size: beyond the answer's own arrays at the frame's size
    # (labels and water probability, 5.4 MB here), the small run's peak is a fraction of the full one's
    answer = small.labels.nbytes + small.water_prob.nbytes
    assert small_peak - answer < (full_peak - answer) / 3
    assert np.mean(small.labels == full.labels) > 0.9  # the same answer, at the frame's size
    if small.horizon is not None and full.horizon is not None:
        assert abs(small.horizon.v_at(600.0) - full.horizon.v_at(600.0)) < 10
    for o in small.obstacles:
        assert 0 <= o.box[0] <= o.box[2] < 1200 and 0 <= o.box[1] <= o.box[3] < 900


def test_resized_results_map_pixel_centres_onto_pixel_centres():
    from waterseg.fusion.outputs import Obstacle
    from waterseg.results import FrameResult
    from waterseg.types import HorizonLine

    lab = np.zeros((10, 20), np.uint8)
    lab[5:] = 1
    res = FrameResult(
        lab,
        lab.astype(np.float32),
        horizon=HorizonLine(0.0, 1.0, -4.5),  # between rows 4 and 5
        obstacles=[Obstacle(1, (2, 6, 3, 7), 4, (2.5, 6.5), contact=(2.5, 7.0))],
        water_edge=np.full(20, 5, np.int32),
    )
    big = res.resized((40, 80))
    assert big.labels.shape == (40, 80) and (big.labels[20:] == 1).all() and not big.labels[:20].any()
    assert big.horizon is not None and big.horizon.v_at(10.0) == pytest.approx(19.5)
    assert big.obstacles[0].box == (8, 24, 15, 31) and big.obstacles[0].area == 64
    assert big.obstacles[0].centroid == pytest.approx((11.5, 27.5))
    assert big.water_edge is not None and (big.water_edge == 20).all()


# -- write errors and weights files --------------------------------------------------------------------------
def test_a_full_disk_is_one_line_exit_7_and_the_run_resumes(tmp_path, weights, monkeypatch, capsys):
    import errno

    import waterseg.io as wio

    src = _images(tmp_path / "in", n=4)
    out = tmp_path / "out"
    real = wio.atomic_write_bytes
    calls = {"n": 0}

    def full(path, data):
        if str(path).endswith(".png") and "masks" in str(path):
            calls["n"] += 1
            if calls["n"] > 2:
                raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, data)

    monkeypatch.setattr(wio, "atomic_write_bytes", full)
    assert _mono(src, out, weights) == EXIT_NO_SPACE
    err = capsys.readouterr().err
    assert _one_line(err) and "no space left on the device" in err and "--resume" in err
    monkeypatch.setattr(wio, "atomic_write_bytes", real)
    assert _mono(src, out, weights, "--resume") == 0
    assert [r["id"] for r in _log(out)] == ["000", "001", "002", "003"]


def test_onnx_without_its_metadata_is_a_data_error(tmp_path, capsys):
    onnx = pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from waterseg.export import export_appearance_onnx

    path = export_appearance_onnx(tmp_path / "a.onnx", None, (64, 64))
    model = onnx.load(str(path))
    kept = [p for p in model.metadata_props if p.key != "input_size"]
    del model.metadata_props[:]
    model.metadata_props.extend(kept)
    onnx.save(model, str(path))
    src = _images(tmp_path / "in", n=1)
    assert (
        main(["run", "mono", "--input", str(src), "--out", str(tmp_path / "o"), "--weights", str(path)]) == 3
    )
    err = capsys.readouterr().err
    assert _one_line(err) and "a.onnx" in err and "input_size" in err


def test_a_refused_pickle_is_one_line(tmp_path, capsys):
    import os

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    evil = tmp_path / "evil.pt"
    torch.save({"model": Evil()}, evil)
    src = _images(tmp_path / "in", n=1)
    assert (
        main(["run", "mono", "--input", str(src), "--out", str(tmp_path / "o"), "--weights", str(evil)]) == 3
    )
    err = capsys.readouterr().err
    assert _one_line(err) and "evil.pt" in err and not (tmp_path / "pwned").exists()


# -- bags ----------------------------------------------------------------------------------------------------
def _bag(path, images, corrupt=(), extra_topic=False):
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    Image, Header, Time, Imu = (
        ts.types[t]
        for t in (
            "sensor_msgs/msg/Image",
            "std_msgs/msg/Header",
            "builtin_interfaces/msg/Time",
            "sensor_msgs/msg/Imu",
        )
    )
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        imu = w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts) if extra_topic else None
        for i, img in enumerate(images):
            t = 10**9 + i * 10**8
            h, wd = img.shape[:2]
            data = np.ascontiguousarray(img).reshape(-1)
            if i in corrupt:
                data = data[: len(data) // 3]  # a message whose data does not fill the image
            header = Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="cam")
            msg = Image(
                header=header, height=h, width=wd, encoding="rgb8", is_bigendian=0, step=wd * 3, data=data
            )
            w.write(conn, t, ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
            if imu is not None:
                q, v = ts.types["geometry_msgs/msg/Quaternion"], ts.types["geometry_msgs/msg/Vector3"]
                cov = np.zeros(9)
                m = Imu(header, q(0.0, 0.0, 0.0, 1.0), cov, v(0.0, 0.0, 0.0), cov, v(0.0, 0.0, 9.8), cov)
                w.write(imu, t, ts.serialize_cdr(m, "sensor_msgs/msg/Imu"))
    return path


def test_a_corrupt_bag_image_is_that_frame_numbering_unchanged(tmp_path, weights, recwarn):
    rng = np.random.default_rng(2)
    bag = _bag(
        tmp_path / "b.mcap", [rng.integers(0, 255, (40, 56, 3), dtype=np.uint8) for _ in range(4)], (1,)
    )
    out = tmp_path / "out"
    assert _mono(bag, out, weights) == EXIT_PARTIAL
    log = _log(out)
    assert [r["id"] for r in log] == ["000000", "000001", "000002", "000003"]
    assert log[1]["status"] == "unreadable" and "could not be decoded" in log[1]["error"]
    assert [r["status"] for r in log[2:]] == ["ok", "ok"]
    assert not [w for w in recwarn if "skipped" in str(w.message)]


def test_a_topic_that_is_no_image_is_one_line_and_leaves_no_run(tmp_path, weights, capsys):
    img = np.zeros((40, 56, 3), np.uint8)
    bag = _bag(tmp_path / "b.mcap", [img, img], extra_topic=True)
    out = tmp_path / "out"
    with _no_warnings():
        rc = _mono(bag, out, weights, "--topic", "/imu")
    err = capsys.readouterr().err
    assert rc == 2 and _one_line(err) and "sensor_msgs/msg/Imu" in err and "/camera/image_raw" in err
    assert not out.exists() or not any(out.iterdir())


class _no_warnings:
    def __enter__(self):
        import warnings

        self._cm = warnings.catch_warnings(record=True)
        self.log = self._cm.__enter__()
        warnings.simplefilter("always")
        return self

    def __exit__(self, *exc):
        self._cm.__exit__(*exc)
        assert not [w for w in self.log if "skipped" in str(w.message)], [str(w.message) for w in self.log]


# -- messages that say what to do ----------------------------------------------------------------------------
def test_proposer_weights_for_a_proposer_without_weights(tmp_path, stereo_seq, capsys):
    rc = _stereo(stereo_seq, tmp_path / "out", "--proposer-weights", str(tmp_path / "x.safetensors"))
    err = capsys.readouterr().err
    assert rc == 2 and _one_line(err) and "takes no weights" in err and "--proposer fastsam" in err
    assert "unknown key" not in err


def test_learned_proposer_runs_an_onnx_export(tmp_path, stereo_seq, capsys):
    pytest.importorskip("onnxruntime")
    from waterseg.export import export_appearance_onnx

    path = export_appearance_onnx(tmp_path / "a.onnx", None, (160, 128))
    rc = _stereo(stereo_seq, tmp_path / "out", "--proposer", "learned", "--proposer-weights", str(path))
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "--backend" not in err
    with pytest.raises(ConfigError):  # still a usage error when the size does not fit the export
        from waterseg.appearance.learned import LearnedProposer, LearnedProposerConfig

        LearnedProposer(LearnedProposerConfig(weights=str(path), size=(96, 64)))


# -- a property: random folders of frames ----------------------------------------------------------------
KINDS = ("colour", "grey", "grey16", "rgba", "truncated", "empty", "wrong_size", "huge_header")
READABLE = {"colour", "grey", "grey16", "rgba", "wrong_size"}


def _png_bomb(w=30000, h=30000):
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64))


def _write_frame(path, kind, base, rng):
    """A frame of ``kind`` made from ``base`` (an RGB image of the calibrated size)."""
    h, w = base.shape[:2]
    if kind == "colour":
        cv2.imwrite(str(path), base[..., ::-1])
    elif kind == "grey":
        cv2.imwrite(str(path), cv2.cvtColor(base, cv2.COLOR_RGB2GRAY))
    elif kind == "grey16":
        cv2.imwrite(str(path), cv2.cvtColor(base, cv2.COLOR_RGB2GRAY).astype(np.uint16) * 64 + 100)
    elif kind == "rgba":
        cv2.imwrite(str(path), np.dstack([base[..., ::-1], np.full((h, w), 255, np.uint8)]))
    elif kind == "truncated":
        _ok, enc = cv2.imencode(".png", base)
        path.write_bytes(enc.tobytes()[: len(enc) // 2])
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "wrong_size":
        cv2.imwrite(str(path), cv2.resize(base, (w // 2 + 3, h // 2 + 1))[..., ::-1])
    elif kind == "huge_header":
        path.write_bytes(_png_bomb())


def _check_run(rc, err, out, kinds, ids, pipeline):
    assert "Traceback" not in err, err
    assert rc in (0, 1, 2, EXIT_PARTIAL), (rc, err)
    readable = [k in READABLE and not (pipeline == "stereo" and k == "wrong_size") for k in kinds]
    first = next((k for k in kinds if k in READABLE), None)
    if pipeline == "stereo" and first == "wrong_size":  # the run's first frame decides a set-up error
        assert rc == 2 and not (out / "frames.jsonl").exists()
        return None
    log = {r["id"]: r for r in _log(out)}
    assert sorted(log) == sorted(ids)  # every frame has a line, numbering unchanged
    for i, ok in zip(ids, readable, strict=True):
        if ok:
            assert log[i]["status"] not in ("unreadable", "bad_size", "failed"), log[i]
            assert cv2.imread(str(out / log[i]["mask"]), cv2.IMREAD_UNCHANGED) is not None
        else:
            assert log[i]["status"] in ("unreadable", "bad_size"), log[i]
    want = 0 if all(readable) else 1 if not any(readable) else EXIT_PARTIAL
    assert rc == want, (rc, kinds, err)
    return {
        i: (log[i]["status"], (out / log[i]["mask"]).read_bytes() if "mask" in log[i] else None) for i in log
    }


def _property(tmp_root, run, kinds, base, pipeline, ids):
    import tempfile

    from hypothesis import note

    note(f"{pipeline}: {kinds}")
    case = tempfile.mkdtemp(dir=tmp_root)
    from pathlib import Path

    case = Path(case)
    out = case / "out"
    rc, err = run(case, out)
    first = _check_run(rc, err, out, kinds, ids, pipeline)
    if first is None:
        return
    rc2, err2 = run(case, out, "--resume")
    assert rc2 == rc and "Traceback" not in err2
    assert _check_run(rc2, err2, out, kinds, ids, pipeline) == first  # resuming changes nothing
    summary = json.loads((out / "summary.json").read_text())
    # only the frames that failed were tried again (unreadable ones are not counted as processed)
    assert summary["frames_processed_this_run"] == sum(1 for r in first.values() if r[0] == "bad_size")


@pytest.mark.slow
def test_property_random_frame_folders_through_run_mono(tmp_path_factory, weights, capsys):
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    root = tmp_path_factory.mktemp("prop-mono")
    rng = np.random.default_rng(3)
    base = rng.integers(0, 255, (40, 56, 3), dtype=np.uint8)

    @settings(max_examples=15, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
    @given(st.lists(st.sampled_from(KINDS), min_size=1, max_size=5))
    def prop(kinds):
        seen.update(kinds)

        def run(case, out, *extra):
            src = case / "in"
            if not src.exists():
                src.mkdir()
                for i, k in enumerate(kinds):
                    _write_frame(src / f"{i:03d}.png", k, base, rng)
            capsys.readouterr()
            rc = _mono(src, out, weights, "--set", "optimize=false", *extra)  # no graph tracing per run
            return rc, capsys.readouterr().err

        _property(root, run, kinds, base, "mono", [f"{i:03d}" for i in range(len(kinds))])

    seen: set[str] = set()
    prop()
    assert seen == set(KINDS)  # every kind of frame was tried


@pytest.mark.slow
def test_property_random_frame_folders_through_run_stereo(tmp_path_factory, stereo_seq, capsys):
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    root = tmp_path_factory.mktemp("prop-stereo")
    rng = np.random.default_rng(4)
    lefts = sorted((stereo_seq / "left").glob("*.png"))
    rights = sorted((stereo_seq / "right").glob("*.png"))

    @settings(max_examples=15, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
    @given(st.lists(st.sampled_from(KINDS), min_size=1, max_size=5))
    def prop(kinds):
        seen.update(kinds)
        seen.add("first:" + kinds[0])

        def run(case, out, *extra):
            src = case / "in"
            if not src.exists():
                for side, files in (("left", lefts), ("right", rights)):
                    (src / side).mkdir(parents=True)
                    for i, k in enumerate(kinds):
                        base = cv2.imread(str(files[i]))[..., ::-1]
                        _write_frame(src / side / f"{i:06d}.png", k, base, rng)
                shutil.copy(stereo_seq / "calibration" / "stereo.yaml", src / "calibration.yaml")
            capsys.readouterr()
            rc = _stereo(src, out, "--no-bev", *extra)
            return rc, capsys.readouterr().err

        _property(root, run, kinds, None, "stereo", [f"{i:06d}" for i in range(len(kinds))])

    seen: set[str] = set()
    prop()
    assert set(KINDS) <= seen and "first:wrong_size" in seen and seen - set(KINDS) != {"first:wrong_size"}
