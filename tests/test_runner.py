"""`waterseg run stereo`, `waterseg eval` on its output, and `waterseg demo`, end to end in tmp_path."""

from __future__ import annotations

import dataclasses
import json
import shutil
import threading

import numpy as np
import pytest

from waterseg.cli.main import main
from waterseg.errors import EXIT_PARTIAL
from waterseg.io import read_image
from waterseg.sim import create_config, generate, write_sequence

pytestmark = pytest.mark.slow


def _simulate(root, layout="waterseg", n=6, size=(320, 240), seed=2, preset="harbour-day"):
    cfg = create_config(preset, frames=n, seed=seed)
    cfg = dataclasses.replace(
        cfg,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(cfg.camera, width=size[0], height=size[1]),
    )
    write_sequence(root, cfg, layout, generate(cfg))
    return cfg


@pytest.fixture(scope="module")
def sim_seq(tmp_path_factory):
    root = tmp_path_factory.mktemp("seq") / "harbour"
    cfg = _simulate(root)
    return root, cfg


def _run(src, out, *extra):
    return main(["run", "stereo", "--input", str(src), "--out", str(out), *extra])


def _eval(dataset, root, pred, js, *extra):
    rc = main(
        [
            "eval",
            "--dataset",
            dataset,
            "--root",
            str(root),
            "--predictions",
            str(pred),
            "--json",
            str(js),
            *extra,
        ]
    )
    return rc, json.loads(js.read_text())["metrics"] if rc == 0 else None


def _log(out):
    return [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]


def test_run_stereo_with_a_corrupt_frame(sim_seq, tmp_path):
    src, cfg = sim_seq
    data = tmp_path / "harbour"
    shutil.copytree(src, data)
    (data / "left" / "000003.png").write_bytes(b"\x89PNG this is not an image")
    out = tmp_path / "out"
    # some frames failed: the run's own exit code, neither success nor a failed run
    assert (
        _run(data, out, "--camera-height", str(cfg.camera.height_above_water), "--variants") == EXIT_PARTIAL
    )
    log = _log(out)
    assert [r["id"] for r in log] == [f"{i:06d}" for i in range(6)]
    bad = log[3]
    assert bad["status"] == "unreadable" and "000003.png" in bad["error"]
    assert not (out / "harbour" / "000003.png").exists()
    for r in log[:3] + log[4:]:
        assert r["status"] in ("ok", "initialising")
        mask = read_image(out / "harbour" / f"{r['id']}.png")
        assert mask.shape == (240, 320) and set(np.unique(mask)) <= {0, 1, 2}
        assert (out / "overlays" / "harbour" / f"{r['id']}.jpg").is_file()
        assert (out / "bev" / "harbour" / f"{r['id']}.png").is_file()
        assert (out / "variants" / "rwps" / "harbour" / f"{r['id']}.png").is_file()
        assert r["variants"] == {n: f"variants/{n}/harbour/{r['id']}.png" for n in ("rwps", "point")}
        assert {"disparity", "rwps", "proposals", "fusion", "total"} <= set(r["timings_ms"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 6 and summary["failed_frames"] == ["000003"]
    assert summary["statuses"]["unreadable"] == 1 and summary["frames_per_second"] > 0
    assert summary["config"]["proposer"] == "graph" and summary["video"] == "video.mp4"
    assert (out / "video.mp4").stat().st_size > 1000
    _assert_h264(out / "video.mp4", 5)  # the 5 frames with an overlay (frame 3 was unreadable)
    assert (out / "config.yaml").is_file()
    assert not list(out.rglob("*.tmp*"))  # nothing half-written is left behind
    # the run is scored by waterseg eval (the sim layout knows the true horizon)
    js = tmp_path / "eval.json"
    rc, metrics = _eval("sim", data, out, js, "--skip-bad")
    assert rc == 0
    m = metrics
    assert m["frames_evaluated"] == 5 and m["water_miou_by_sequence"] > 0.9 and m["horizon_rmsd"] < 5.0


def test_resume_continues_an_interrupted_run(sim_seq, tmp_path):
    src, cfg = sim_seq
    out = tmp_path / "out"
    args = ["--video", "gif", "--camera-height", str(cfg.camera.height_above_water)]
    assert _run(src, out, *args, "--max-frames", "3") == 0
    assert len(_log(out)) == 3
    first = {r["id"]: read_image(out / "harbour" / f"{r['id']}.png") for r in _log(out)}
    with (out / "frames.jsonl").open("a") as fh:
        fh.write('{"id": "000003", "status": "o')  # a torn line from the interruption
    assert _run(src, out, *args, "--resume") == 0
    log = _log(out)
    assert [r["id"] for r in log] == [f"{i:06d}" for i in range(6)]  # each frame once, in order
    for k, mask in first.items():  # the frames of the first run are kept as they were
        np.testing.assert_array_equal(read_image(out / "harbour" / f"{k}.png"), mask)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 6 and summary["frames_processed_this_run"] == 3
    assert (out / "video.gif").is_file()
    # without --resume an earlier run is never mixed in: refused, or replaced with --overwrite
    assert _run(src, out, *args, "--max-frames", "2", "--video", "none") == 2
    assert len(_log(out)) == 6
    (out / "notes.txt").write_text("a user's own file")
    assert _run(src, out, *args, "--max-frames", "2", "--video", "none", "--overwrite") == 0
    assert len(_log(out)) == 2
    assert sorted(p.name for p in (out / "harbour").iterdir()) == [
        "000000.png",
        "000001.png",
    ]  # no stale masks
    assert (out / "notes.txt").is_file() and not (out / "video.gif").exists()


def test_modd2_layout_run_and_eval(tmp_path):
    data = tmp_path / "modd2"
    cfg = _simulate(data, layout="modd2", n=5)
    out = tmp_path / "pred"
    assert (
        _run(data, out, "--no-overlays", "--no-bev", "--camera-height", str(cfg.camera.height_above_water))
        == 0
    )
    seq = next((data / "video_data").iterdir()).name
    assert (out / seq / "00000001L.png").is_file()
    js = tmp_path / "eval.json"
    rc, metrics = _eval("modd2", data, out, js, "--skip-first", "2")
    assert rc == 0
    res = metrics
    assert 0.9 < res["water_miou_by_sequence"] <= 1.0 and np.isfinite(res["horizon_rmsd"])
    s = res["sequences"][seq]
    assert {"miou", "miou_without_init", "miou_without_failed", "horizon_rmsd"} <= set(s)


def test_stereo_folder_with_calib_and_mods_masks(sim_seq, tmp_path):
    src, _cfg = sim_seq
    data = tmp_path / "pairs"
    (data / "left").mkdir(parents=True)
    (data / "right").mkdir()
    for i in range(3):
        shutil.copy(src / "left" / f"{i:06d}.png", data / "left" / f"cam_{i:03d}.png")
        shutil.copy(src / "right" / f"{i:06d}.png", data / "right" / f"cam_{i:03d}.png")
    out = tmp_path / "out"
    args = ["run", "stereo", "--input", str(data), "--out", str(out), "--video", "none"]
    assert main(args) == 2  # no calibration: a clear config error
    assert main([*args, "--calib", str(src / "calibration" / "stereo.yaml"), "--mask-format", "mods"]) == 0
    mask = read_image(out / "waterseg" / "cam_002.png")
    assert mask.shape == (240, 320, 3)  # MODS colours
    assert {tuple(c) for c in mask.reshape(-1, 3)} <= {(0, 0, 0), (255, 0, 0), (0, 255, 0)}


def test_run_errors(tmp_path):
    o = tmp_path / "o"
    assert _run(tmp_path / "nope", o) == 3
    (tmp_path / "empty").mkdir()
    assert _run(tmp_path / "empty", o) == 3
    assert _run(tmp_path, o, "--layout", "x") == 2
    assert _run(tmp_path, o, "--preset", "x") == 2
    assert _run(tmp_path, o, "--mask-format", "x", "--layout", "stereo-folder") in (2, 3)


def test_ros2_bag_input(sim_seq, tmp_path):
    pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags) is not installed")
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    src, cfg = sim_seq
    from waterseg.calibration import load_stereo

    cal = load_stereo(src / "calibration" / "stereo.yaml")
    ts = get_typestore(Stores.ROS2_HUMBLE)
    Image, Info = ts.types["sensor_msgs/msg/Image"], ts.types["sensor_msgs/msg/CameraInfo"]
    Header, Time, Roi = (
        ts.types["std_msgs/msg/Header"],
        ts.types["builtin_interfaces/msg/Time"],
        ts.types["sensor_msgs/msg/RegionOfInterest"],
    )

    def header(t):
        return Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="cam")

    def info(P):
        return Info(
            header=header(0),
            height=240,
            width=320,
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=cal.left.K.reshape(-1),
            r=np.eye(3).reshape(-1),
            p=P.reshape(-1),
            binning_x=0,
            binning_y=0,
            roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )

    bag = tmp_path / "bag"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns = {
            n: w.add_connection(f"/stereo/{n}/image_raw", "sensor_msgs/msg/Image", typestore=ts)
            for n in ("left", "right")
        }
        infos = {
            n: w.add_connection(f"/stereo/{n}/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
            for n in ("left", "right")
        }
        w.write(infos["left"], 1, ts.serialize_cdr(info(cal.P1), "sensor_msgs/msg/CameraInfo"))
        w.write(infos["right"], 1, ts.serialize_cdr(info(cal.P2), "sensor_msgs/msg/CameraInfo"))
        for i in range(4):
            t = 10**9 + i * 10**8
            for n in ("left", "right"):
                img = read_image(src / n / f"{i:06d}.png")
                msg = Image(
                    header=header(t),
                    height=240,
                    width=320,
                    encoding="rgb8",
                    is_bigendian=0,
                    step=960,
                    data=img.reshape(-1),
                )
                w.write(conns[n], t, ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    out = tmp_path / "out"
    assert _run(bag, out, "--video", "none", "--camera-height", str(cfg.camera.height_above_water)) == 0
    log = _log(out)
    assert len(log) == 4 and all(r["status"] in ("ok", "initialising") for r in log)
    assert (out / "bag" / "000003.png").is_file()


def _assert_h264(path, frames):
    """An MP4 browsers play: H.264 in yuv420p (read back by ffmpeg), with every frame (read by OpenCV)."""
    import cv2
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    gen.close()
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p"), meta
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n == frames


def test_demo_writes_a_report(tmp_path):
    from waterseg.evaluation import evaluate

    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "12", "--size", "320x240"]) == 0
    report = (out / "report.html").read_text()
    assert "FusedWSS" in report and "RWPS alone" in report and "point prompt" in report
    assert "data:image/png;base64," in report  # self-contained
    assert "<video controls" in report and "data:video/mp4;base64," in report  # the H.264 run video
    res = json.loads((out / "demo.json").read_text())
    learned = res["learned_appearance"]
    base = {"RWPS alone", "point prompt", "FusedWSS"}
    if "skipped" in learned:  # the core install: today's rows, and the report says how to get the fourth
        assert set(res["methods"]) == base and "nn extra" in learned["skipped"]
    else:  # with the nn extra: the fused preset's row, scored by eval on its own run
        from waterseg.demo import LEARNED

        assert set(res["methods"]) == base | {LEARNED} and LEARNED in report
        row = res["methods"][LEARNED]
        ev = evaluate("sim", out / "data" / "harbour-calm", out / "run-fused")["metrics"]
        assert row["horizon_rmsd"] == pytest.approx(ev["horizon_rmsd"])
        assert row["miou"] == pytest.approx(np.mean([f["water_iou"] for f in ev["per_frame"]]))
        assert learned["statuses"] and learned["fps"] > 0
    fused, rwps = res["methods"]["FusedWSS"], res["methods"]["RWPS alone"]
    assert fused["miou"] > rwps["miou"] and fused["miou_calm"] > rwps["miou_calm"] + 0.15
    assert res["calm_span"] == [4, 8] and len(res["per_frame_iou"]["FusedWSS"]) == 12
    assert (out / "run" / "video.mp4").is_file()
    # one horizon RMSD: the demo's number is eval's on the same outputs, and the per-frame mean
    assert fused["horizon_rmsd"] == pytest.approx(res["evaluation"]["horizon_rmsd"])
    assert rwps["horizon_rmsd"] == fused["horizon_rmsd"]
    assert res["evaluation"]["horizon_rmsd"] <= res["evaluation"]["horizon_rmsd_pooled"]
    again = evaluate("sim", out / "data" / "harbour-calm", out / "run")["metrics"]
    assert again["horizon_rmsd"] == pytest.approx(fused["horizon_rmsd"])
    lidar = res["lidar"]
    if "skipped" in lidar:  # without the nn extra the demo says how to get the camera + LiDAR part
        assert "nn extra" in lidar["skipped"] and "Camera + LiDAR pipeline: skipped" in report
    else:  # the shipped checkpoint on simulated fog
        assert (
            0.5 < lidar["miou"] <= 1.0
            and lidar["maxf_2d"] > 80
            and "Camera + LiDAR pipeline (CM-UNet" in report
        )
    assert (
        main(["demo", "--out", str(tmp_path / "md"), "--frames", "10", "--size", "320x240", "--format", "md"])
        == 0
    )
    md = (tmp_path / "md" / "report.md").read_text()
    assert "| FusedWSS |" in md and (tmp_path / "md" / "report_files" / "iou_per_frame.png").is_file()


def test_config_file_reruns_the_same_pipeline(sim_seq, tmp_path):
    src, cfg = sim_seq
    out1, out2 = tmp_path / "a", tmp_path / "b"
    common = ["--video", "none", "--no-overlays", "--no-bev", "--max-frames", "2"]
    h = str(cfg.camera.height_above_water)
    assert _run(src, out1, "--preset", "fast", "--camera-height", h, *common) == 0
    assert _run(src, out2, "--config", str(out1 / "config.yaml"), *common) == 0
    a, b = (json.loads((o / "summary.json").read_text())["config"] for o in (out1, out2))
    assert (
        a == b
        and a["sgbm"]["preset"] == "fast"
        and a["rwps"]["nominal_height"] == cfg.camera.height_above_water
    )
    for r in _log(out1):
        np.testing.assert_array_equal(
            read_image(out1 / "harbour" / f"{r['id']}.png"), read_image(out2 / "harbour" / f"{r['id']}.png")
        )
    # a run file written before the SGBM settings were structured (``sgbm: fast``) replays the same
    import yaml

    old = yaml.safe_load((out1 / "config.yaml").read_text())
    old["config"]["sgbm"] = "fast"
    (tmp_path / "old.yaml").write_text(yaml.safe_dump(old))
    assert main(["run", "--config", str(tmp_path / "old.yaml"), "--out", str(tmp_path / "o3")]) == 0
    for r in _log(out1):
        np.testing.assert_array_equal(
            read_image(out1 / "harbour" / f"{r['id']}.png"),
            read_image(tmp_path / "o3" / "harbour" / f"{r['id']}.png"),
        )
    bad = tmp_path / "bad.yaml"
    bad.write_text("fusion:\n  rule: majority\n")
    assert _run(src, tmp_path / "c", "--config", str(bad)) == 2


def test_run_stereo_config_from_preset_file_and_set(sim_seq, tmp_path, capsys):
    """--preset, --config and --set build one config (the flags are named keys of it); --set reaches every
    nested field and an unknown key is one usage line; without --variants no variant masks are written."""
    src, cfg = sim_seq
    out = tmp_path / "a"
    common = ["--video", "none", "--no-overlays", "--no-bev", "--max-frames", "2"]
    args = ["--preset", "fast", "--set", f"rwps.nominal_height={cfg.camera.height_above_water}"]
    assert _run(src, out, *args, "--set", "fusion.rule=iou", "--rule", "point", *common) == 0
    used = json.loads((out / "summary.json").read_text())["config"]
    assert (
        used["sgbm"]["preset"] == "fast" and used["rwps"]["nominal_height"] == cfg.camera.height_above_water
    )
    assert used["fusion"]["rule"] == "iou"  # --set comes after the convenience flags
    assert not (out / "variants").exists() and all("variants" not in r for r in _log(out))
    capsys.readouterr()
    assert _run(src, tmp_path / "b", "--set", "rwps.bogus=1", *common) == 2
    err = capsys.readouterr().err
    assert "bogus" in err and "Traceback" not in err and len(err.strip().splitlines()) <= 3
    assert _run(src, tmp_path / "c", "--preset", "nope", *common) == 2
    assert "unknown pipeline preset 'nope'" in capsys.readouterr().err
    assert _run(src, tmp_path / "d", "--proposer", "none", "--proposer-weights", str(src), *common) == 2


def test_stereo_folder_without_left_is_one_line(tmp_path, capsys):
    (tmp_path / "right").mkdir()
    assert _run(tmp_path, tmp_path / "o", "--layout", "stereo-folder") == 3
    err = capsys.readouterr().err
    assert "no left/ folder" in err and "Traceback" not in err


def test_sources_know_their_frame_count(sim_seq, tmp_path):
    """Dataset and folder sources tell the progress bar their total."""
    from waterseg.run import mono_frames, stereo_frames

    src, _ = sim_seq
    layout, frames = stereo_frames(src)
    refs = list(frames)
    assert layout == "sim" and [r.total for r in refs] == [6] * 6
    kind, frames, count = mono_frames(src / "left")
    assert kind == "folder" and count == 6 and {r.total for r in frames} == {6}


def _event_log():
    """(events, log): a list the run loop's threads append to through ``log``, under a lock."""
    events: list[str] = []
    lock = threading.Lock()

    def log(e: str) -> None:
        with lock:
            events.append(e)

    return events, log


def test_the_next_frame_is_read_while_this_one_steps_and_each_once(tmp_path):
    """The run loop reads one frame ahead on a thread: frame n + 1's read starts before frame n's step
    ends, every frame is read once, a resumed run never reads the frames it keeps, frames beyond
    ``max_frames`` are never read, and an unreadable frame is still that frame's failure."""
    import time

    from waterseg.errors import DataError
    from waterseg.results import FrameResult
    from waterseg.run import run_sequence
    from waterseg.run_config import RunOptions
    from waterseg.sources import Frame, FrameRef

    events, log = _event_log()
    img = np.full((16, 16, 3), 90, np.uint8)

    def load(i: int) -> Frame:
        log(f"read {i}")
        if i == 2:
            raise DataError("a broken file", f"{i}.png")
        return Frame(img)

    def frames(n: int = 6):
        for i in range(n):
            yield FrameRef(f"{i}", "", f"{i}", i, lambda i=i: load(i))

    class Slow:
        def reset(self) -> None:
            pass

        def close(self) -> None:
            pass

        def step(self, frame):
            log(f"step {frame.id} begins")
            time.sleep(0.05)  # long enough for the next read to start
            log(f"step {frame.id} ends")
            return FrameResult(np.ones((16, 16), np.uint8), np.ones((16, 16), np.float32), id=frame.id)

    def run(out, **kw):
        options = RunOptions(input=str(tmp_path / "in"), video="none", overlays=False, **kw.pop("opts", {}))
        return run_sequence(frames(), lambda c: Slow(), out, None, "toy", tmp_path / "in", options, **kw)

    summary = run(tmp_path / "o")
    assert summary["frames"] == 6 and summary["statuses"] == {"ok": 5, "unreadable": 1}
    assert sorted(e for e in events if e.startswith("read")) == [f"read {i}" for i in range(6)]
    assert events.index("read 1") < events.index("step 0 ends")  # read ahead, during the step

    events.clear()  # resume: the kept frames are not read again (the unreadable one is retried)
    summary = run(tmp_path / "o", opts={"resume": True})
    assert [e for e in events if e.startswith("read")] == ["read 2"]
    assert summary["frames"] == 6

    events.clear()
    summary = run(tmp_path / "o2", opts={"max_frames": 3})
    assert summary["frames"] == 3 and sorted(e for e in events if e.startswith("read")) == [
        "read 0",
        "read 1",
        "read 2",
    ]


def test_a_pipeline_is_handed_as_many_frames_ahead_as_its_lookahead(tmp_path):
    """A Prefetching pipeline's prefetch gets the frame about to be stepped, then the next ``lookahead``
    frames (the reads of the next two frames are under way), fewer at the end, none to a frame that a
    resumed run keeps; every frame is read once. A ``prefetch`` without ``lookahead`` is not the protocol
    and is never called."""
    from concurrent.futures import Future

    from waterseg.results import FrameResult
    from waterseg.run import run_sequence
    from waterseg.run_config import RunOptions
    from waterseg.sources import Frame, FrameRef

    img = np.full((16, 16, 3), 90, np.uint8)
    reads: list[int] = []

    def load(i: int) -> Frame:
        reads.append(i)
        return Frame(img, id=str(i))

    def frames(n: int = 5):
        for i in range(n):
            yield FrameRef(f"{i}", "", f"{i}", i, lambda i=i: load(i))

    class Ahead:
        def __init__(self, lookahead: int | None) -> None:
            if lookahead is not None:
                self.lookahead = lookahead
            self.calls: list[list[str]] = []  # the frames handed to prefetch before each step
            self.pending: list[str] = []

        def reset(self) -> None:
            pass

        def close(self) -> None:
            pass

        def prefetch(self, frame) -> None:
            self.pending.append((frame.result() if isinstance(frame, Future) else frame).id)

        def step(self, frame):
            self.calls.append(self.pending)
            self.pending = []
            return FrameResult(np.ones((16, 16), np.uint8), np.ones((16, 16), np.float32), id=frame.id)

    def run(out, lookahead, resume=False):
        toy = Ahead(lookahead)
        options = RunOptions(input=str(tmp_path / "in"), video="none", overlays=False, resume=resume)
        run_sequence(frames(), lambda c: toy, out, None, "toy", tmp_path / "in", options)
        return toy.calls

    assert run(tmp_path / "none", None) == [[]] * 5
    assert run(tmp_path / "one", 1) == [["0", "1"], ["1", "2"], ["2", "3"], ["3", "4"], ["4"]]
    two = [["0", "1", "2"], ["1", "2", "3"], ["2", "3", "4"], ["3", "4"], ["4"]]
    assert run(tmp_path / "two", 2) == two and sorted(reads) == sorted([0, 1, 2, 3, 4] * 3)
    (tmp_path / "two" / "frames.jsonl").write_text(
        "\n".join((tmp_path / "two" / "frames.jsonl").read_text().splitlines()[:3]) + "\n"
    )
    resumed = run(tmp_path / "two", 2, resume=True)  # frames 0-2 are kept (stepped to warm up alone)
    assert resumed[-2:] == [["3", "4"], ["4"]] and not any(resumed[:-2])


def test_a_selective_pipeline_is_told_the_optional_results_its_sinks_read(tmp_path):
    """The run loop tells a Selective pipeline, once built, the optional results its outputs read: the
    bird's-eye grid only with --bev (or a bag, or rerun); a pipeline without ``select_outputs`` is left
    alone."""
    from waterseg.results import OPTIONAL_OUTPUTS, FrameResult
    from waterseg.run import run_sequence
    from waterseg.run_config import RunOptions
    from waterseg.sinks import SINKS
    from waterseg.sources import Frame, FrameRef

    img = np.full((16, 16, 3), 90, np.uint8)

    class Toy:
        def __init__(self) -> None:
            self.selected: list[frozenset[str]] = []

        def reset(self) -> None:
            pass

        def close(self) -> None:
            pass

        def step(self, frame):
            return FrameResult(np.ones((16, 16), np.uint8), np.ones((16, 16), np.float32), id=frame.id)

    class Selecting(Toy):
        def select_outputs(self, names: frozenset[str]) -> None:
            self.selected.append(names)

    def run(out, toy, **opts):
        options = RunOptions(input=str(tmp_path / "in"), video="none", overlays=False, **opts)
        frames = (FrameRef(f"{i}", "", f"{i}", i, lambda i=i: Frame(img, id=str(i))) for i in range(3))
        run_sequence(frames, lambda c: toy, out, None, "toy", tmp_path / "in", options)
        return toy.selected

    assert run(tmp_path / "plain", Selecting(), bev=False) == [frozenset()]  # built once, for the first frame
    assert run(tmp_path / "bev", Selecting(), bev=True) == [frozenset({"bev"})]
    assert run(tmp_path / "old", Toy()) == []
    assert SINKS["bev"].reads == SINKS["rerun"].reads == SINKS["ros-bag"].reads == OPTIONAL_OUTPUTS


def test_a_frame_is_written_while_the_next_one_steps_and_logged_once_written(tmp_path):
    """The sinks of frame n run on a thread while frame n + 1 steps; frames.jsonl gets frame n's line, in
    the source's order, only once all its outputs are written. A write that fails ends the run with the
    frames before it logged; an interrupt keeps the last stepped frame whose outputs were written."""
    import time

    from waterseg.errors import DataError
    from waterseg.results import FrameResult
    from waterseg.run import run_sequence
    from waterseg.run_config import RunOptions
    from waterseg.sinks import Sink
    from waterseg.sources import Frame, FrameRef

    events, log = _event_log()
    img = np.full((16, 16, 3), 90, np.uint8)

    def frames(n: int = 6):
        for i in range(n):
            yield FrameRef(f"{i}", "", f"{i}", i, lambda: Frame(img))

    class Toy:
        stop_at: int | None = None

        def reset(self) -> None:
            pass

        def close(self) -> None:
            pass

        def step(self, frame):
            if int(frame.id) == self.stop_at:
                raise KeyboardInterrupt
            log(f"step {frame.id} begins")
            time.sleep(0.03)
            log(f"step {frame.id} ends")
            return FrameResult(np.ones((16, 16), np.uint8), np.ones((16, 16), np.float32), id=frame.id)

    class Recorder(Sink):
        name = "recorder"
        keys = ()

        def __init__(self, out, fail_at=None):
            self.out, self.fail_at = out, fail_at

        def write(self, ctx, ref, frame, result, rec):
            logged = (self.out / "frames.jsonl").read_text().splitlines()
            log(f"write {ref.id} begins, {len(logged)} logged")
            if int(ref.id) == self.fail_at:
                raise OSError(28, "No space left on device")
            time.sleep(0.03)
            log(f"write {ref.id} ends")

    def run(out, fail_at=None, stop_at=None):
        toy = Toy()
        toy.stop_at = stop_at
        options = RunOptions(input=str(tmp_path / "in"), video="none", overlays=False)
        return run_sequence(
            frames(),
            lambda c: toy,
            out,
            None,
            "toy",
            tmp_path / "in",
            options,
            sinks=[Recorder(out, fail_at)],
        )

    def logged(out):
        return [json.loads(line)["id"] for line in (out / "frames.jsonl").read_text().splitlines()]

    summary = run(tmp_path / "o")
    assert summary["frames"] == 6 and summary["statuses"] == {"ok": 6}
    assert logged(tmp_path / "o") == [str(i) for i in range(6)]
    for i in range(6):  # when frame i's outputs are being written, its line is not in frames.jsonl yet
        assert f"write {i} begins, {i} logged" in events or f"write {i} begins, {i - 1} logged" in events
    assert events.index("write 0 begins, 0 logged") < events.index("step 1 ends")  # beside the next step
    recs = [json.loads(line) for line in (tmp_path / "o" / "frames.jsonl").read_text().splitlines()]
    assert all((tmp_path / "o" / r["mask"]).is_file() for r in recs)

    events.clear()
    with pytest.raises(DataError, match="no space left"):
        run(tmp_path / "full", fail_at=3)
    assert logged(tmp_path / "full") == ["0", "1", "2"]  # the frame whose write failed is not logged

    events.clear()
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path / "stopped", stop_at=4)
    assert logged(tmp_path / "stopped") == ["0", "1", "2", "3"]  # frame 3 was being written: kept
    events.clear()  # a resumed run writes the frames after it (those before are stepped to warm up only)
    summary = run_sequence(
        frames(),
        lambda c: Toy(),
        tmp_path / "stopped",
        None,
        "toy",
        tmp_path / "in",
        RunOptions(input=str(tmp_path / "in"), video="none", overlays=False, resume=True),
        sinks=[Recorder(tmp_path / "stopped")],
    )
    assert summary["statuses"] == {"ok": 6} and logged(tmp_path / "stopped") == [str(i) for i in range(6)]
    assert [e.split(",")[0] for e in events if "begins," in e] == ["write 4 begins", "write 5 begins"]
