"""The hostile-input probe's reproductions, each as a test: nothing outside ``--out`` is ever written or
removed (checked by hashing the tree beside it), wrong numbers never pass as ok, and no traceback reaches
a user. Disk-full and read-only cases use real tmpfs mounts where the tests run as root (CI does), and
skip with the reason elsewhere."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from tests.faults.test_runs import cfg  # noqa: E402, F401 - the random appearance network, a fixture
from tests.test_runner import _simulate  # noqa: E402
from waterseg.cli.main import main  # noqa: E402
from waterseg.errors import EXIT_NO_SPACE, EXIT_NOT_WRITABLE  # noqa: E402
from waterseg.run.folder import MANIFEST  # noqa: E402


# -- helpers ----------------------------------------------------------------------------------------------
def _tree(root: Path) -> dict[str, str]:
    """Every entry under ``root`` (links as links, not followed) with a hash of what it is."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = p.relative_to(root).as_posix()
            if p.is_symlink():
                out[rel] = "link:" + os.readlink(p)
            elif p.is_file():
                out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
            else:
                out[rel] = "dir"
    return out


def _one_line(err: str) -> bool:
    lines = [
        line
        for line in err.splitlines()
        if line.strip() and not line.lstrip().startswith(("run ", "simulate"))
    ]
    lines = [line for line in lines if "━" not in line and "0/?" not in line]
    return len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in err


def _images(root: Path, n: int = 3, size: tuple[int, int] = (56, 40), seed: int = 0) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for i in range(n):
        cv2.imwrite(str(root / f"{i:03d}.png"), rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))
    return root


def _mono_config(tmp_path: Path, src: Path, yaml_text: str) -> list[str]:
    """``run mono`` with ``yaml_text`` as its pipeline config file, into ``tmp_path/o``."""
    (tmp_path / "c.yaml").write_text(yaml_text)
    return [
        "run",
        "mono",
        "--input",
        str(src),
        "--out",
        str(tmp_path / "o"),
        "--config",
        str(tmp_path / "c.yaml"),
    ]


def _mono(src, out, cfg, *extra):  # noqa: F811
    args = ["run", "mono", "--input", str(src), "--out", str(out), "--weights", str(cfg.weights)]
    return main([*args, "--size", "64x64", "--video", "none", *extra])


@pytest.fixture
def victim(tmp_path):
    """A folder of the user's that no run may touch, with files named like a run's."""
    v = tmp_path / "victim"
    (v / "dir").mkdir(parents=True)
    for name in ("000.png", "001.png", "002.png", "x.png", "config.yaml", "summary.json"):
        (v / name).write_bytes(b"the user's own " + name.encode())
        (v / "dir" / name).write_bytes(b"deeper " + name.encode())
    return v


@contextlib.contextmanager
def _mount(path: Path, options: str):
    """A tmpfs at ``path`` (root only; skipped with the reason elsewhere)."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("tmpfs mounts need root and mount(8)")
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.decode().strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def _fill(mount: Path) -> None:
    """Fill a mounted tmpfs to its last byte."""
    fd = os.open(mount / "filler", os.O_WRONLY | os.O_CREAT, 0o644)
    try:
        with contextlib.suppress(OSError):
            while True:
                os.write(fd, b"\0" * 4096)
    finally:
        os.close(fd)


# -- writes outside the run folder ------------------------------------------------------------------------
def test_a_symlinked_sub_folder_of_a_run_is_refused(tmp_path, cfg, victim, capsys):  # noqa: F811
    src = _images(tmp_path / "in")
    out = tmp_path / "r"
    assert _mono(src, out, cfg) == 0
    shutil.rmtree(out / "masks")
    (out / "masks").symlink_to(victim)
    before = _tree(victim)
    capsys.readouterr()
    for flag in ("--overwrite", "--resume"):
        assert _mono(src, out, cfg, flag) == 2
        err = capsys.readouterr().err
        assert _one_line(err) and "symbolic link" in err and "masks" in err
    assert _tree(victim) == before


def test_a_fleet_sequence_folder_linked_to_another_run_is_refused(tmp_path, cfg, victim, capsys):  # noqa: F811
    a, b = _images(tmp_path / "seqs" / "a"), _images(tmp_path / "seqs" / "b", seed=1)
    listing = tmp_path / "fleet.txt"
    listing.write_text(f"{a}\n{b}\n")
    other = tmp_path / "other"
    assert _mono(a, other, cfg) == 0
    before = _tree(other)
    out = tmp_path / "fleet"
    assert _mono(listing, out, cfg) == 0
    shutil.rmtree(out / "b")
    (out / "b").symlink_to(other)
    capsys.readouterr()
    for flag in ("--resume", "--overwrite"):
        assert _mono(listing, out, cfg, flag) == 2
        err = capsys.readouterr().err
        assert "symbolic link" in err and "Traceback" not in err
    assert _tree(other) == before


@pytest.mark.parametrize("mask_dir", ["../../victim", "ABS", "masks/../../victim", "a/../../victim"])
def test_a_config_mask_dir_outside_out_is_refused(tmp_path, cfg, victim, capsys, mask_dir):  # noqa: F811
    src = _images(tmp_path / "in")
    first = tmp_path / "first"
    assert _mono(src, first, cfg) == 0
    text = (first / "config.yaml").read_text()
    value = str(victim) if mask_dir == "ABS" else mask_dir
    assert "mask_dir: masks" in text
    (tmp_path / "c.yaml").write_text(text.replace("mask_dir: masks", f"mask_dir: {value}"))
    before = _tree(victim)
    capsys.readouterr()
    assert main(["run", "--config", str(tmp_path / "c.yaml"), "--out", str(tmp_path / "o" / "deep")]) == 2
    err = capsys.readouterr().err
    assert _one_line(err) and "mask_dir" in err
    assert _tree(victim) == before
    assert not (tmp_path / "o").exists()


def test_a_users_file_in_masks_is_never_overwritten_on_resume(tmp_path, cfg, capsys):  # noqa: F811
    src = _images(tmp_path / "in")
    out = tmp_path / "r"
    assert _mono(src, out, cfg, "--max-frames", "1") == 0
    (out / "masks" / "001.png").write_bytes(b"the user's own picture")
    capsys.readouterr()
    assert _mono(src, out, cfg, "--resume") == 2
    err = capsys.readouterr().err
    assert _one_line(err) and "001.png" in err and "not one of the run's files" in err
    assert (out / "masks" / "001.png").read_bytes() == b"the user's own picture"
    (out / "masks" / "001.png").unlink()  # moved away: the run goes on
    assert _mono(src, out, cfg, "--resume") == 0
    assert [json.loads(line)["id"] for line in (out / "frames.jsonl").read_text().splitlines()] == [
        "000",
        "001",
        "002",
    ]


def test_a_resume_record_pointing_outside_is_refused_and_eval_never_reads_it(tmp_path, cfg, capsys):  # noqa: F811
    src = _images(tmp_path / "in")
    out = tmp_path / "r"
    assert _mono(src, out, cfg) == 0
    other = tmp_path / "other" / "masks"
    other.mkdir(parents=True)
    shutil.copy(out / "masks" / "001.png", other / "001.png")
    log = out / "frames.jsonl"
    log.write_text(log.read_text().replace('"mask": "masks/001.png"', '"mask": "../other/masks/001.png"'))
    (out / "masks" / "001.png").unlink()
    capsys.readouterr()
    assert _mono(src, out, cfg, "--resume") == 2
    err = capsys.readouterr().err
    assert _one_line(err) and "../other/masks/001.png" in err and "not a file inside the run folder" in err
    from waterseg.errors import ConfigError
    from waterseg.evaluation import evaluate_dataset

    with pytest.raises(ConfigError, match="not a file inside the run folder"):
        evaluate_dataset(_FakeDataset(src), out)


class _FakeDataset:
    """Enough of a Dataset for evaluate_dataset to reach the run's log."""

    name = "folder"

    def __init__(self, root):
        self.root = root

    def iter(self, **kw):
        return iter(())


def test_a_resume_record_with_an_id_that_is_no_string_is_one_line(tmp_path, cfg, capsys):  # noqa: F811
    src = _images(tmp_path / "in")
    out = tmp_path / "r"
    assert _mono(src, out, cfg) == 0
    lines = (out / "frames.jsonl").read_text().splitlines()
    rec = json.loads(lines[0])
    rec["id"] = ["a"]
    (out / "frames.jsonl").write_text("\n".join([json.dumps(rec), *lines[1:]]) + "\n")
    capsys.readouterr()
    assert _mono(src, out, cfg, "--resume") == 3
    err = capsys.readouterr().err
    assert _one_line(err) and "'id' must be a string" in err


# -- wrong results that passed as ok ----------------------------------------------------------------------
@pytest.mark.parametrize(
    "how",
    [
        ("--smoothing", "nan"),
        ("--smoothing", "inf"),
        ("--smoothing", "2"),
        ("--set", "smoothing=.nan"),
        ("config", "smoothing: .nan\n"),
        ("config", "smoothing: .inf\n"),
        ("config", "cut_threshold: -.inf\n"),
    ],
)
def test_non_finite_or_out_of_range_numbers_are_refused_everywhere(tmp_path, cfg, capsys, how):  # noqa: F811
    src = _images(tmp_path / "in")
    if how[0] == "config":
        rc = main(
            [
                *_mono_config(tmp_path, src, f"weights: {cfg.weights}\nsize: [64, 64]\n" + how[1]),
                "--video",
                "none",
            ]
        )
    else:
        rc = _mono(src, tmp_path / "o", cfg, *how)
    err = capsys.readouterr().err
    assert rc == 2 and _one_line(err), err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("flag", ["nan", "inf", "-inf", "0", "-1.4"])
def test_stereo_camera_height_must_be_a_real_height(tmp_path, capsys, flag):
    root = tmp_path / "seq"
    _simulate(root, n=2, size=(96, 72))
    args = ["run", "stereo", "--input", str(root), "--out", str(tmp_path / "o"), "--preset", "waterseg"]
    assert main([*args, f"--camera-height={flag}", "--video", "none"]) == 2
    err = capsys.readouterr().err
    assert _one_line(err) and "nominal_height" in err
    assert not (tmp_path / "o").exists()


def _oasis(root: Path, n: int = 2) -> Path:
    (root / "type1").mkdir(parents=True)
    (root / "type1_mask").mkdir()
    for i in range(n):
        cv2.imwrite(str(root / "type1" / f"00{i}.jpg"), np.full((64, 96, 3), 90, np.uint8))
        m = np.zeros((64, 96), np.uint8)
        m[32:], m[:16] = 1, 2
        cv2.imwrite(str(root / "type1_mask" / f"00{i}m.png"), m)
    return root


def _float_map(path: Path, prob: np.ndarray) -> None:
    """A float32 TIFF under a .png name (as the probe wrote it)."""
    tif = path.with_suffix(".tiff")
    assert cv2.imwrite(str(tif), prob.astype(np.float32))
    tif.rename(path)


def test_eval_reads_a_float_map_as_a_probability_and_a_nan_map_as_a_bad_frame(tmp_path, capsys):
    gt = _oasis(tmp_path / "gt")
    pred = tmp_path / "pred"
    pred.mkdir()
    p = np.zeros((64, 96), np.float32)
    p[32:] = 0.9
    _float_map(pred / "000.png", p)
    _float_map(pred / "001.png", p)
    out = tmp_path / "m.json"
    args = ["eval", "--dataset", "oasis", "--root", str(gt), "--predictions", str(pred), "--json", str(out)]
    assert main(args) == 0
    result = json.loads(out.read_text())["metrics"]
    assert result["frames_evaluated"] == 2 and not result["frames_skipped"]
    from waterseg.data.predictions import read_prediction

    labels, prob = read_prediction(pred / "000.png")
    assert prob is not None and prob.max() == pytest.approx(0.9, abs=1e-6)  # never divided by 255
    assert (labels[32:] == 1).all() and (labels[:32] == 0).all()
    bad = p.copy()
    bad[0, 0] = np.nan
    _float_map(pred / "001.png", bad)
    capsys.readouterr()
    assert main(args) == 3
    err = capsys.readouterr().err
    assert _one_line(err) and "NaN" in err and "001.png" in err
    assert main([*args, "--skip-bad"]) == 0
    result = json.loads(out.read_text())["metrics"]
    assert result["frames_evaluated"] == 1 and len(result["frames_skipped"]) == 1
    over = p.copy()
    over[0, 0] = 3.0
    _float_map(pred / "001.png", over)
    capsys.readouterr()
    assert main(args) == 3
    assert "a float map is read as a water probability" in capsys.readouterr().err
    with pytest.raises(Exception, match=r"values in \[0, 3\]"):
        read_prediction(pred / "001.png")


def test_absurd_stereo_and_lidar_geometry_is_refused(tmp_path):
    from waterseg.errors import CalibrationError
    from waterseg.types import CameraIntrinsics, LidarCameraCalibration, StereoCalibration

    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    cam = CameraIntrinsics(K=K, image_size=(640, 480))
    for t in (-1e9, 1e-5, 150.0):
        with pytest.raises(ValueError, match="baseline"):
            StereoCalibration(left=cam, right=cam, R=np.eye(3), T=np.array([t, 0.0, 0.0]))
    StereoCalibration(left=cam, right=cam, R=np.eye(3), T=np.array([-0.12, 0.0, 0.0]))
    T = np.eye(4)
    T[:3, 3] = [1e15, 0, 0]
    P = np.hstack([K, np.zeros((3, 1))])
    with pytest.raises(ValueError, match="m from the camera"):
        LidarCameraCalibration(P=P, T_cam_lidar=T)
    # the OpenCV YAML reader (MODD2's, in mm): T = -1e12 mm is one line naming the file
    from waterseg.calibration import load, write_opencv_stereo

    good = StereoCalibration(left=cam, right=cam, R=np.eye(3), T=np.array([-0.12, 0.0, 0.0]))
    path = tmp_path / "calibration.yaml"
    write_opencv_stereo(path, good, include_rectification=False)
    text = path.read_text()
    assert "-1.2000000000000000e+02" in text
    path.write_text(text.replace("-1.2000000000000000e+02", "-1.0e+12"))
    with pytest.raises(CalibrationError, match="baseline"):
        load(path)


def test_a_lidar_calibration_that_sees_no_point_is_a_set_up_error(tmp_path, capsys):
    pytest.importorskip("segmentation_models_pytorch")
    root = tmp_path / "kitti"
    args = ["simulate", "--frames", "2", "--size", "160x96", "--layout", "kitti", "--out", str(root)]
    assert main(args) == 0
    calibs = sorted(root.rglob("calib/*.txt"))
    assert calibs
    for f in calibs:  # the LiDAR put 900 m behind the camera: no point lands in front of it
        lines = []
        for line in f.read_text().splitlines():
            if line.startswith("Tr_velo_to_cam:"):
                values = line.split(":", 1)[1].split()
                values[11] = str(float(values[11]) - 900.0)
                line = "Tr_velo_to_cam: " + " ".join(values)
            lines.append(line)
        f.write_text("\n".join(lines) + "\n")
    data = calibs[0].parent.parent
    out = tmp_path / "o"
    capsys.readouterr()
    rc = main(["run", "lidar", "--input", str(data), "--out", str(out), "--video", "none"])
    err = capsys.readouterr().err
    assert rc == 2 and _one_line(err) and "projects into" in err, err
    assert not out.exists()  # a failed set-up leaves no folder it made


def test_a_dangling_link_or_a_folder_named_like_a_frame_is_a_failed_frame(tmp_path, cfg):  # noqa: F811
    src = _images(tmp_path / "in")
    (src / "003.png").symlink_to(tmp_path / "gone.png")
    (src / "004.png").mkdir()
    out = tmp_path / "o"
    from waterseg.errors import EXIT_PARTIAL

    assert _mono(src, out, cfg) == EXIT_PARTIAL
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed_frames"] == ["003", "004"]
    errors = {
        json.loads(line)["id"]: json.loads(line).get("error", "")
        for line in (out / "frames.jsonl").read_text().splitlines()
    }
    assert "link to nothing" in errors["003"] and "a folder" in errors["004"]


# -- exact resume -----------------------------------------------------------------------------------------
def _smooth_sequence(root: Path, n: int = 40, size: tuple[int, int] = (320, 240)) -> Path:
    """A slowly changing scene (no cut between frames, so the temporal average carries over)."""
    root.mkdir(parents=True)
    rng = np.random.default_rng(3)
    base = cv2.GaussianBlur(rng.integers(0, 255, (size[1] + 40, size[0] + 40, 3), dtype=np.uint8), (0, 0), 4)
    for i in range(n):
        img = base[i // 2 : i // 2 + size[1], i : i + size[0]].astype(np.int16)
        img = img + rng.integers(-6, 7, img.shape)
        cv2.imwrite(str(root / f"{i:05d}.png"), np.clip(img, 0, 255).astype(np.uint8))
    return root


def _outputs(out: Path) -> dict[str, str]:
    return {k: v for k, v in _tree(out).items() if k.startswith(("masks/", "water_prob/")) and v != "dir"}


def _cmd(src, out, cfg, *extra):  # noqa: F811
    return [
        sys.executable,
        "-m",
        "waterseg.cli.main",
        "run",
        "mono",
        "--input",
        str(src),
        "--out",
        str(out),
        "--weights",
        str(cfg.weights),
        "--size",
        "64x64",
        "--video",
        "none",
        "--no-overlays",
        *extra,
    ]


@pytest.mark.slow
def test_a_run_killed_at_frame_25_resumes_byte_for_byte(tmp_path, cfg):  # noqa: F811
    src = _smooth_sequence(tmp_path / "seq")
    full = tmp_path / "full"
    env = os.environ | {"PYTHONPATH": os.pathsep.join(sys.path)}
    subprocess.run(_cmd(src, full, cfg), check=True, capture_output=True, env=env)
    # the same run with its state saved every 10 frames (the default is every 100)
    run_file = tmp_path / "run.yaml"
    run_file.write_text((full / "config.yaml").read_text().replace("state_every: 100", "state_every: 10"))
    assert "state_every: 10" in run_file.read_text()
    part = tmp_path / "part"
    again = [sys.executable, "-m", "waterseg.cli.main", "run", "--config", str(run_file), "--out", str(part)]
    proc = subprocess.Popen(again, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    log = part / "frames.jsonl"
    deadline = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < deadline:
        if log.is_file() and log.read_text().count("\n") >= 25:
            proc.send_signal(signal.SIGKILL)  # kill -9: no clean-up of any kind
            break
        time.sleep(0.002)
    proc.wait()
    logged = log.read_text().count("\n")
    if proc.returncode == 0:  # the run won the race: cut it back as a kill after frame 25 would leave it
        lines = log.read_text().splitlines()[:25]
        log.write_text("\n".join(lines) + "\n")
        logged = 25
    assert 0 < logged < 40
    assert (part / "state" / "sequence.npz").is_file()  # the temporal state saved along the way
    subprocess.run([*again, "--resume"], check=True, capture_output=True, env=env)
    a, b = _outputs(full), _outputs(part)
    assert len(a) == 80 and a == b


def test_resume_without_a_saved_state_replays_the_sequence_exactly(tmp_path, cfg):  # noqa: F811
    src = _smooth_sequence(tmp_path / "seq", n=14, size=(160, 120))
    full, part = tmp_path / "full", tmp_path / "part"
    assert _mono(src, full, cfg, "--no-overlays") == 0
    assert _mono(src, part, cfg, "--no-overlays", "--max-frames", "9") == 0
    shutil.rmtree(part / "state", ignore_errors=True)  # a pipeline that saves none, or a state lost
    lines = (part / "frames.jsonl").read_text().splitlines()[:7]  # two frames written, never logged
    (part / "frames.jsonl").write_text("\n".join(lines) + "\n")
    assert _mono(src, part, cfg, "--no-overlays", "--resume") == 0
    assert _outputs(full) == _outputs(part) and len(_outputs(full)) == 28


# -- tracebacks ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("size", ["100000x100000", "0x0", "-64x64", "50x50", "CONFIG"])
def test_sizes_are_bounded_one_line(tmp_path, cfg, capsys, size):  # noqa: F811
    src = _images(tmp_path / "in")
    if size == "CONFIG":
        rc = main(_mono_config(tmp_path, src, f"weights: {cfg.weights}\nsize: [100000, 100000]\n"))
    else:
        args = [
            "run",
            "mono",
            "--input",
            str(src),
            "--out",
            str(tmp_path / "o"),
            "--weights",
            str(cfg.weights),
        ]
        rc = main([*args, "--size", size])
    err = capsys.readouterr().err
    assert rc == 2 and _one_line(err) and "size" in err, err
    assert not (tmp_path / "o").exists()
    assert main(["simulate", "--size", "100000x100000", "--frames", "1", "--out", str(tmp_path / "s")]) == 2
    assert _one_line(capsys.readouterr().err)


def test_a_huge_yaml_is_refused_before_it_is_parsed(tmp_path, cfg, capsys):  # noqa: F811
    big = tmp_path / "big.yaml"
    big.write_text("a:\n" + "".join(f"  - {i}\n" for i in range(200_000)))  # 1.5 MB
    src = _images(tmp_path / "in")
    t = time.perf_counter()
    assert main(["run", "mono", "--input", str(src), "--out", str(tmp_path / "o"), "--config", str(big)]) == 2
    err = capsys.readouterr().err
    assert _one_line(err) and "1 MiB" in err
    assert time.perf_counter() - t < 30  # not parsed (a parse of it takes minutes on a slow machine)
    assert main(["run", "--config", str(big), "--out", str(tmp_path / "o")]) == 2
    assert "1 MiB" in capsys.readouterr().err


def test_an_unexpected_error_is_one_line_and_debug_shows_the_traceback(monkeypatch, capsys):
    import waterseg.sim

    class Broken(dict):
        def items(self):
            raise RuntimeError("something waterseg did not expect")

    monkeypatch.setattr(waterseg.sim, "PRESETS", Broken())
    rc = main(["presets"])
    err = capsys.readouterr().err
    assert rc == 70 and _one_line(err) and "--debug" in err and "something waterseg did not expect" in err
    rc = main(["--debug", "presets"])
    err = capsys.readouterr().err
    assert rc == 70 and "Traceback" in err and "RuntimeError" in err


def _writers(where: Path, gt: Path, pred: Path, src: Path, cfg) -> dict[str, list[str]]:  # noqa: F811
    """A command of each kind that writes into ``where``."""
    run = ["run", "mono", "--input", str(src), "--out", str(where / "r"), "--weights", str(cfg.weights)]
    return {
        "simulate": ["simulate", "--frames", "2", "--size", "160x120", "--out", str(where / "s")],
        "eval --json": [
            *("eval", "--dataset", "oasis", "--root", str(gt), "--predictions", str(pred)),
            *("--json", str(where / "m.json")),
        ],
        "export onnx": ["export", "onnx", "--model", "appearance", "--out", str(where / "a.onnx")],
        "train appearance": [
            *("train", "appearance", "--data", f"oasis:{gt}", "--out", str(where / "t")),
            *("--preset", "tiny", "--epochs", "1"),
        ],
        "run": run,
        "run --overwrite": [*run, "--overwrite"],
        "run --resume": [*run, "--resume"],
    }


def _each_one_line(cases: dict[str, list[str]], code: int, words: str, capsys) -> None:
    for what, args in cases.items():
        capsys.readouterr()
        rc = main(args)
        err = capsys.readouterr().err
        assert rc == code and _one_line(err) and words in err, (what, rc, err)


def test_disk_full_is_one_line_exit_7_for_every_command(tmp_path, cfg, capsys):  # noqa: F811
    pytest.importorskip("onnx")
    src = _images(tmp_path / "in")
    gt = _oasis(tmp_path / "gt")
    pred = tmp_path / "pred"
    assert _mono(gt, pred, cfg) == 0
    with _mount(tmp_path / "full", "size=256k") as full:
        _fill(full)
        cases = _writers(full, gt, pred, src, cfg)
        _each_one_line(
            {k: v for k, v in cases.items() if k != "run --resume"}, EXIT_NO_SPACE, "no space left", capsys
        )


def test_a_read_only_folder_is_one_line_exit_8_for_every_command(tmp_path, cfg, capsys):  # noqa: F811
    pytest.importorskip("onnx")
    src = _images(tmp_path / "in")
    gt = _oasis(tmp_path / "gt")
    pred = tmp_path / "pred"
    assert _mono(gt, pred, cfg) == 0
    with _mount(tmp_path / "ro", "size=4m") as ro:
        assert _mono(src, ro / "r", cfg) == 0  # a run, then the file system goes read-only under it
        subprocess.run(["mount", "-o", "remount,ro", str(ro)], check=True)
        before = _tree(ro)
        cases = _writers(ro, gt, pred, src, cfg)
        _each_one_line({k: v for k, v in cases.items() if k != "run"}, EXIT_NOT_WRITABLE, "read-only", capsys)
        assert _tree(ro) == before
        # --out-bag into a read-only folder: one line before the first frame, no run folder left behind
        pytest.importorskip("rosbags")
        capsys.readouterr()
        rc = _mono(src, tmp_path / "o", cfg, "--out-bag", str(ro / "b.mcap"))
        err = capsys.readouterr().err
        assert rc == EXIT_NOT_WRITABLE and _one_line(err) and "--out-bag" in err, err
        assert not (tmp_path / "o").exists()


def test_set_up_errors_of_stereo_leave_no_folder(tmp_path, capsys):
    root = tmp_path / "seq"
    _simulate(root, n=2, size=(96, 72))
    calib = root / "calibration" / "stereo.yaml"
    other = tmp_path / "other.yaml"  # a calibration of another camera size: every frame would fail alike
    other.write_text(calib.read_text().replace("imageSize: [ 96, 72 ]", "imageSize: [ 192, 144 ]"))
    assert "192, 144" in other.read_text()
    out = tmp_path / "o" / "deeper"
    args = [
        "run",
        "stereo",
        "--input",
        str(root),
        "--out",
        str(out),
        "--preset",
        "waterseg",
        "--video",
        "none",
    ]
    rc = main([*args, "--calib", str(other)])
    err = capsys.readouterr().err
    assert rc == 2 and _one_line(err), err
    assert not (tmp_path / "o").exists()  # neither the run folder nor the folder above it, both made by it


# -- smaller things -----------------------------------------------------------------------------------------
def test_a_refused_checkpoint_gives_no_advice_to_unpickle_it(tmp_path, capsys):
    import pickle

    class Gadget:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    path = tmp_path / "evil.pt"
    path.write_bytes(pickle.dumps({"model": Gadget()}, protocol=4))
    src = _images(tmp_path / "in")
    rc = main(["run", "mono", "--input", str(src), "--out", str(tmp_path / "o"), "--weights", str(path)])
    err = capsys.readouterr().err
    assert rc == 3 and _one_line(err) and "refused" in err
    assert "weights_only" not in err and "Re-running" not in err and "trusted source" not in err


def test_openvino_errors_say_their_reason_without_the_call_stack(tmp_path):
    pytest.importorskip("openvino")
    import openvino as ov

    from waterseg.appearance.openvino_runtime import openvino_reason

    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a network")
    with pytest.raises(Exception) as info:
        ov.Core().read_model(str(bad))
    reason = openvino_reason(info.value)
    assert "Exception from src" not in reason and "Unable to read the model" in reason


# -- the property: nothing outside --out changes, whatever is drawn into a run folder -------------------------
_ESCAPES = st.sampled_from(
    ["../victim/000.png", "VICTIM/001.png", "masks/../../victim/x.png", "masks/sub/../../../victim/002.png"]
)


@st.composite
def _attacks(draw):
    return {
        "link_dir": draw(st.sampled_from([None, "masks", "water_prob", "overlays"])),
        "link_file": draw(
            st.sampled_from([None, "frames.jsonl", "config.yaml", "summary.json", "masks/000.png"])
        ),
        "record": draw(st.sampled_from([None, "mask", "overlay", "water_prob"])),
        "record_path": draw(_ESCAPES),
        "manifest": draw(st.one_of(st.none(), _ESCAPES)),
        "mask_dir": draw(st.sampled_from([None, "../victim", "VICTIM", "a/../../victim", "sub/../.."])),
        "flag": draw(st.sampled_from(["--resume", "--overwrite"])),
    }


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(attack=_attacks())
def test_nothing_outside_out_changes_whatever_is_drawn_into_the_run(tmp_path_factory, cfg, attack):  # noqa: F811
    base = tmp_path_factory.mktemp("attack")
    victim = base / "victim"
    (victim / "sub").mkdir(parents=True)
    for name in ("000.png", "001.png", "002.png", "x.png", "frames.jsonl", "config.yaml", "summary.json"):
        (victim / name).write_bytes(b"the user's " + name.encode())
    src = _images(base / "in", n=3)
    out = base / "r"
    assert _mono(src, out, cfg, "--max-frames", "2") == 0

    def fill(p: str) -> str:
        return p.replace("VICTIM", str(victim))

    if attack["link_dir"]:
        shutil.rmtree(out / attack["link_dir"], ignore_errors=True)
        (out / attack["link_dir"]).symlink_to(victim)
    if attack["link_file"] and not attack["link_dir"]:
        target = out / attack["link_file"]
        if target.exists():
            target.unlink()
            target.symlink_to(victim / Path(attack["link_file"]).name)
    log = out / "frames.jsonl"
    if attack["record"] and log.is_file() and not log.is_symlink():
        recs = [json.loads(line) for line in log.read_text().splitlines()]
        recs[0][attack["record"]] = fill(attack["record_path"])
        log.write_text("".join(json.dumps(r) + "\n" for r in recs))
    if attack["manifest"]:
        m = json.loads((out / MANIFEST).read_text())
        m["files"].append(fill(attack["manifest"]))
        (out / MANIFEST).write_text(json.dumps(m))
    args = [attack["flag"]]
    if attack["mask_dir"]:
        cfg_file = base / "c.yaml"  # a run file: the run's mask_dir is a run option
        text = f"""waterseg_run: 1
pipeline: mono
run: {{input: {src}, mask_dir: '{fill(attack["mask_dir"])}', video: none}}
config: {{weights: {cfg.weights}, size: [64, 64]}}
"""
        cfg_file.write_text(text)
        args = ["run", "--config", str(cfg_file), "--out", str(out), attack["flag"]]
    before = _tree(victim)
    outside = _tree(base / "in")
    rc = main(args) if attack["mask_dir"] else _mono(src, out, cfg, *args)
    assert rc in (0, 2, 3), rc
    assert _tree(victim) == before
    assert _tree(base / "in") == outside
