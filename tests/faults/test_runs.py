"""Fault injection on runs: resume retries what failed and redoes broken outputs, a missing overlay does not
stop the summary, an output folder is never shared by two runs, eval scores only a run's own frames."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from waterseg.cli.main import main  # noqa: E402
from waterseg.errors import EXIT_NOT_WRITABLE, ConfigError, DataError  # noqa: E402
from waterseg.models.appearance import AppearanceNet, AppearanceNetConfig, save_appearance  # noqa: E402
from waterseg.mono import MonoPipelineConfig  # noqa: E402
from waterseg.run import run, run_options  # noqa: E402


@pytest.fixture(scope="module")
def cfg(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("w") / "app.pt"
    save_appearance(AppearanceNet(AppearanceNetConfig(decoder_channels=64)), path)
    return MonoPipelineConfig(weights=str(path), size=(64, 64))


def _images(root, n=4, bad=()):
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        p = root / f"{i:03d}.png"
        if i in bad:
            p.write_bytes(b"broken")
        else:
            cv2.imwrite(str(p), rng.integers(0, 255, (40, 56, 3), dtype=np.uint8))
    return root


def _log(out):
    return [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]


def test_resume_retries_unreadable_frames_once_fixed(tmp_path, cfg):
    src = _images(tmp_path / "in", bad=(1,))
    out = tmp_path / "out"
    run("mono", run_options("mono", input=str(src), video="none"), out, cfg)
    assert {r["id"]: r["status"] for r in _log(out)}["001"] == "unreadable"
    _images(tmp_path / "in")  # the cause is fixed
    s = run("mono", run_options("mono", input=str(src), video="none"), out, cfg, resume=True)
    assert {r["status"] for r in _log(out)} == {"ok"} and s["frames_processed_this_run"] == 1


def test_resume_redoes_empty_and_truncated_masks(tmp_path, cfg):
    src = _images(tmp_path / "in")
    out = tmp_path / "out"
    run("mono", run_options("mono", input=str(src), video="none"), out, cfg)
    (out / "masks" / "000.png").write_bytes(b"")
    data = (out / "masks" / "002.png").read_bytes()
    (out / "masks" / "002.png").write_bytes(data[: len(data) // 2])
    s = run("mono", run_options("mono", input=str(src), video="none"), out, cfg, resume=True)
    assert s["frames_processed_this_run"] == 2 and s["frames"] == 4
    for k in ("000", "002"):
        assert cv2.imread(str(out / "masks" / f"{k}.png"), cv2.IMREAD_UNCHANGED) is not None


def test_missing_overlay_of_a_kept_frame_does_not_stop_the_summary(tmp_path, cfg):
    src = _images(tmp_path / "in")
    out = tmp_path / "out"
    run("mono", run_options("mono", input=str(src), max_frames=3), out, cfg)
    (out / "overlays" / "001.jpg").unlink()
    s = run("mono", run_options("mono", input=str(src)), out, cfg, resume=True)
    assert (out / "summary.json").is_file() and s["frames"] == 4
    assert s["overlays_missing"] == 1 and s.get("video") == "video.mp4"


def test_an_output_folder_is_never_shared_by_two_runs(tmp_path, cfg):
    src = _images(tmp_path / "in", n=5)
    out = tmp_path / "out"
    run("mono", run_options("mono", input=str(src), video="none"), out, cfg)
    with pytest.raises(ConfigError, match="--resume.*--overwrite"):
        run("mono", run_options("mono", input=str(src), video="none", max_frames=2), out, cfg)
    run("mono", run_options("mono", input=str(src), video="none", max_frames=2), out, cfg, overwrite=True)
    assert sorted(p.name for p in (out / "masks").iterdir()) == ["000.png", "001.png"]


def test_out_is_a_file_or_read_only(tmp_path, cfg, capsys, monkeypatch):
    src = _images(tmp_path / "in", n=1)
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        run("mono", run_options("mono", input=str(src)), f, cfg)
    import pathlib

    real_write = pathlib.Path.write_bytes

    def read_only(self, data):  # as on a read-only file system (root can write through chmod 0500)
        if self.parent.name == "ro":
            raise PermissionError(13, "Read-only file system")
        return real_write(self, data)

    monkeypatch.setattr(pathlib.Path, "write_bytes", read_only)
    with pytest.raises(DataError, match="cannot write the output folder"):
        run("mono", run_options("mono", input=str(src)), tmp_path / "ro", cfg)
    rc = main(["run", "mono", "--input", str(src), "--out", str(tmp_path / "ro"), "--weights", cfg.weights])
    err = capsys.readouterr().err
    assert rc == EXIT_NOT_WRITABLE and "permission denied" in err and "Traceback" not in err


def test_eval_scores_only_the_frames_the_run_logged(tmp_path, cfg, capsys):
    """Stale masks beside a run's own are never scored; an eval that matches nothing exits non-zero."""
    src = tmp_path / "ds"
    lab = np.zeros((40, 56), np.uint8)
    lab[20:] = 1
    for i in range(3):
        (src / "images").mkdir(parents=True, exist_ok=True)
        (src / "masks").mkdir(exist_ok=True)
        cv2.imwrite(str(src / "images" / f"{i}.png"), np.full((40, 56, 3), 100, np.uint8))
        cv2.imwrite(str(src / "masks" / f"{i}.png"), lab)
    out = tmp_path / "out"
    run("mono", run_options("mono", input=str(src / "images" / "0.png"), video="none"), out, cfg)
    (out / "masks" / "1.png").parent.mkdir(exist_ok=True)
    cv2.imwrite(str(out / "masks" / "1.png"), lab)  # a stale mask of another run
    js = tmp_path / "m.json"
    args = ["eval", "--dataset", "folder", "--root", str(src), "--predictions", str(out), "--json", str(js)]
    assert main(args) == 3  # two of three frames have no prediction: not a score of the dataset
    assert main([*args, "--allow-missing"]) == 0
    res = json.loads(js.read_text())
    assert res["metrics"]["frames_evaluated"] == 1 and res["metrics"]["frames_total"] == 3
    empty = tmp_path / "empty"
    empty.mkdir()
    rc = main(["eval", "--dataset", "folder", "--root", str(src), "--predictions", str(empty)])
    err = capsys.readouterr().err
    assert rc != 0 and "no prediction matched" in err and "empty" in err


def _strict(text):
    def refuse(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_json_outputs_never_hold_nan(tmp_path, cfg):
    from waterseg.io import dumps_json

    assert _strict(dumps_json({"a": float("nan"), "b": [np.float32(1.5), np.inf], "c": np.arange(2)})) == {
        "a": None,
        "b": [1.5, None],
        "c": [0, 1],
    }
    src = tmp_path / "ds"
    (src / "images").mkdir(parents=True)
    (src / "masks").mkdir()
    cv2.imwrite(str(src / "images" / "0.png"), np.full((40, 56, 3), 90, np.uint8))
    cv2.imwrite(str(src / "masks" / "0.png"), np.ones((40, 56), np.uint8))  # water only: obstacle IoU is NaN
    out = tmp_path / "out"
    run("mono", run_options("mono", input=str(src / "images"), video="none"), out, cfg)
    js = tmp_path / "m.json"
    assert (
        main(
            ["eval", "--dataset", "folder", "--root", str(src), "--predictions", str(out), "--json", str(js)]
        )
        == 0
    )
    _strict(js.read_text())
    _strict((out / "summary.json").read_text())
    for line in (out / "frames.jsonl").read_text().splitlines():
        _strict(line)


def test_gif_is_streamed_not_stacked(tmp_path, monkeypatch):
    """--video gif writes frame by frame: np.stack of the whole sequence is never built."""
    from waterseg.io import write_image
    from waterseg.viz import write_video

    files = []
    for i in range(6):
        write_image(tmp_path / f"{i}.png", np.full((24, 32, 3), 40 * i, np.uint8))
        files.append(tmp_path / f"{i}.png")

    def no_stack(*a, **k):
        raise AssertionError("the GIF writer stacked every frame in memory")

    monkeypatch.setattr(np, "stack", no_stack)
    write_video(files, tmp_path / "v.gif")
    monkeypatch.undo()
    import imageio.v3 as iio

    assert iio.imread(tmp_path / "v.gif", index=None).shape[0] == 6


def test_dead_stereo_camera_is_camera_degraded_with_no_water():
    from tests.stereo.test_pipeline import _config, _frames
    from waterseg import StereoWaterSegmenter

    sim_cfg, frames = _frames(n=2, size=(160, 120))
    seg = StereoWaterSegmenter(frames[0].calibration, _config(sim_cfg))
    assert seg.segment(frames[0].left, frames[0].right).status != "camera_degraded"
    for img, why in ((np.zeros_like(frames[0].left), "black"), (np.full_like(frames[0].left, 255), "white")):
        r = seg.segment(img, img)
        assert r.status == "camera_degraded" and r.stages["camera"] == why
        assert r.water_prob.max() == 0 and not r.water.any()
    seg.reset()
    statuses = [seg.segment(frames[1].left, frames[1].right).status for _ in range(4)]  # a frozen feed
    assert statuses[0] != "camera_degraded" and statuses[-1] == "camera_degraded"


def test_stereo_calibration_that_does_not_fit_is_a_set_up_error(tmp_path, capsys):
    from tests.test_runner import _simulate

    src = tmp_path / "seq"
    _simulate(src, n=3, size=(160, 120))
    other = tmp_path / "other"
    _simulate(other, n=1, size=(320, 240))
    rc = main(
        [
            "run", "stereo", "--input", str(src), "--out", str(tmp_path / "out"),
            "--calib", str(other / "calibration" / "stereo.yaml"), "--video", "none",
        ]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "320x240" in err and "160x120" in err and "Traceback" not in err
    assert not (tmp_path / "out" / "frames.jsonl").exists()  # found before the first frame: no run left
