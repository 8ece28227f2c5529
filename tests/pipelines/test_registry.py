"""A fourth pipeline is one file (tests/pipelines/toy_pipeline.py) plus one registry line; with no other
edit it gets its ``waterseg run`` command (with --preset / --config / --set and its own flag), the runner's
path with resume and every sink, a ROS 2 node mode and a line in ``waterseg info``."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from waterseg.cli.main import main
from waterseg.io import read_image, write_image
from waterseg.pipelines import PIPELINES, Pipeline, register_pipeline, unregister_pipeline
from waterseg.run.folder import read_frame_log

from .toy_pipeline import SPEC, ToyPipeline


@pytest.fixture
def toy():
    register_pipeline(SPEC)  # the one line
    yield SPEC
    unregister_pipeline("toy")


def _image(rng):
    img = np.full((60, 80, 3), 200, np.uint8)
    img[30:] = rng.integers(0, 100, (30, 80, 3), dtype=np.uint8)  # dark water below row 30
    img[40:46, 10:20] = 250  # a bright buoy on it
    return img


def _toy(src, out, *args):
    """``waterseg run toy --input SRC --out OUT ARGS...``: its exit code."""
    return main(["run", "toy", "--input", str(src), "--out", str(out), *args])


def _frames(root, n=4):
    root.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        write_image(root / f"{i:03d}.png", _image(rng))
    return root


def test_the_toy_gets_a_run_command_with_presets_config_and_sets(toy, tmp_path, capsys):
    src = _frames(tmp_path / "in")
    out = tmp_path / "out"
    assert "toy" in PIPELINES
    rc = _toy(
        src, out, "--preset", "low-horizon", "--set", "dark=120", "--video", "none", "--max-frames", "3"
    )
    assert rc == 0
    log = read_frame_log(out / "frames.jsonl")
    assert [r["id"] for r in log] == ["000", "001", "002"] and all(r["status"] == "ok" for r in log)
    run_file = yaml.safe_load((out / "config.yaml").read_text())
    assert run_file["pipeline"] == "toy" and run_file["config"] == {"horizon": 0.6, "dark": 120.0}
    assert run_file["run"]["max_frames"] == 3 and run_file["run"]["bev"] is False  # the spec's default
    labels = np.asarray(read_image(out / log[0]["mask"]))
    assert (labels[:36] == 2).all() and (labels[36:40] == 1).all()  # sky above 0.6 x 60, dark water below
    assert (labels[40:46, 10:20] == 0).all()  # the buoy
    # its own flag sets its config key
    assert _toy(src, tmp_path / "o2", "--dark", "5", "--video", "none") == 0
    assert yaml.safe_load((tmp_path / "o2" / "config.yaml").read_text())["config"]["dark"] == 5.0
    # --config with a plain config file, and an unknown --set key is one line, exit 2
    plain = tmp_path / "toy.yaml"
    plain.write_text("horizon: 0.5\n")
    assert _toy(src, tmp_path / "o3", "--config", str(plain), "--video", "none") == 0
    assert yaml.safe_load((tmp_path / "o3" / "config.yaml").read_text())["config"]["horizon"] == 0.5
    capsys.readouterr()
    assert _toy(src, tmp_path / "o4", "--set", "colour=1") == 2
    assert "colour" in capsys.readouterr().err


def test_a_run_repeats_from_its_own_config_yaml(toy, tmp_path):
    src = _frames(tmp_path / "in")
    a, b = tmp_path / "a", tmp_path / "b"
    assert _toy(src, a, "--set", "horizon=0.45", "--video", "none", "--no-overlays") == 0
    assert main(["run", "--config", str(a / "config.yaml"), "--out", str(b)]) == 0
    ra, rb = (yaml.safe_load((o / "config.yaml").read_text()) for o in (a, b))
    assert ra == rb and ra["run"]["input"] == str(src) and ra["run"]["overlays"] is False
    for r in read_frame_log(a / "frames.jsonl"):
        assert (a / r["mask"]).read_bytes() == (b / r["mask"]).read_bytes()
    # resume / overwrite belong to one invocation: a repeated run is not resumed because the first one was
    assert main(["run", "--config", str(a / "config.yaml"), "--out", str(b), "--overwrite"]) == 0
    assert not {"resume", "overwrite", "lock_wait"} & set(
        yaml.safe_load((b / "config.yaml").read_text())["run"]
    )
    edited = ra | {"run": ra["run"] | {"resume": True}}
    (tmp_path / "edited.yaml").write_text(yaml.safe_dump(edited))
    assert main(["run", "--config", str(tmp_path / "edited.yaml"), "--out", str(tmp_path / "d")]) == 2
    assert not (tmp_path / "d").exists()
    from waterseg.errors import ConfigError
    from waterseg.run_config import RunOptions

    with pytest.raises(ConfigError, match="give one"):
        RunOptions(input=str(src), resume=True, overwrite=True)
    # the stereo command refuses the toy's run file by name
    assert (
        main(
            [
                "run",
                "stereo",
                "--input",
                str(src),
                "--out",
                str(tmp_path / "c"),
                "--config",
                str(a / "config.yaml"),
            ]
        )
        == 2
    )


def test_the_toy_runs_with_resume_and_every_sink(toy, tmp_path):
    pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags) is not installed")
    from waterseg.run import run
    from waterseg.run_config import RunOptions

    src = _frames(tmp_path / "in", n=5)
    out = tmp_path / "out"
    bag = tmp_path / "toy.mcap"
    opts = RunOptions(input=str(src), max_frames=2, video="gif", water_prob=True)
    s1 = run("toy", opts, out)
    assert s1["frames"] == 2 and s1["statuses"] == {"ok": 2}
    s2 = run("toy", opts.with_(max_frames=5, out_bag=str(bag)), out, resume=True)
    assert s2["frames"] == 5 and s2["frames_processed_this_run"] == 3
    log = read_frame_log(out / "frames.jsonl")
    for r in log:
        assert (
            (out / r["mask"]).is_file()
            and (out / r["overlay"]).is_file()
            and (out / r["water_prob"]).is_file()
        )
    assert (out / "video.gif").is_file() and bag.exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"] == {"horizon": 0.4, "dark": 128.0}
    assert summary["toy_frames"] == 5  # its spec's summarize hook
    # Prefetching: the loop handed every frame to the toy before stepping it
    assert [r["stages"]["prefetched"] for r in log] == ["yes"] * 5


def test_the_toy_is_a_ros2_node_mode_and_a_line_in_info(toy, capsys):
    pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags) is not installed")
    from waterseg.info import info_dict
    from waterseg.ros2.messages import rosbags_factory
    from waterseg.ros2.node import NodeCore, _parse, build_segmenter

    assert _parse(["--pipeline", "toy"]).pipeline == "toy"
    seg = build_segmenter("toy")(None)
    assert isinstance(seg, ToyPipeline) and isinstance(seg, Pipeline)
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    core = NodeCore("toy", build_segmenter("toy"), rosbags_factory(ts))
    image = ts.types["sensor_msgs/msg/Image"](
        header=ts.types["std_msgs/msg/Header"](
            stamp=ts.types["builtin_interfaces/msg/Time"](sec=5, nanosec=0), frame_id="thermal"
        ),
        height=60,
        width=80,
        encoding="rgb8",
        is_bigendian=0,
        step=240,
        data=np.asarray(_image(np.random.default_rng(1))).reshape(-1),
    )
    msgs = core.on_message("image", image, "sensor_msgs/msg/Image")
    assert core.frames == 1 and core.last_result is not None and core.last_result.status == "ok"
    assert any(m.topic.endswith("labels") for m in msgs)
    assert info_dict()["pipelines"]["toy"]["ready"] is True
    assert main(["info"]) == 0 and "toy" in capsys.readouterr().out


def test_registering_twice_or_a_bad_spec_is_refused(toy):
    import dataclasses

    with pytest.raises(ValueError, match="registered already"):
        register_pipeline(dataclasses.replace(SPEC))
    with pytest.raises(ValueError, match="unknown config keys"):
        dataclasses.replace(SPEC, flags=(dataclasses.replace(SPEC.flags[0], key="nope"),))


def test_an_unregistered_toy_leaves_no_command(tmp_path):
    register_pipeline(SPEC)
    unregister_pipeline("toy")
    assert "toy" not in PIPELINES
    assert _toy(tmp_path, tmp_path / "o") == 2
