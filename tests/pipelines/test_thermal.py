"""A thermal-camera pipeline written as a user would (tests/pipelines/thermal_pipeline.py: one file, one
new sensor-role row, one registry line) gets, with no edit anywhere in waterseg: its ``waterseg run thermal``
command with a ``--thermal-topic`` flag, the runner on folders and bags, a fleet, a ROS 2 node mode that
subscribes to its topic, and a line in ``waterseg info``."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from waterseg.classes import Label
from waterseg.cli.main import app, main
from waterseg.io import read_image, write_image
from waterseg.pipelines import PIPELINES, register_pipeline, unregister_pipeline
from waterseg.roles import ROLES, register_role, unregister_role
from waterseg.run.folder import read_frame_log

from .thermal_pipeline import SPEC, THERMAL, ThermalPipeline

H, W = 60, 80


@pytest.fixture
def thermal():
    register_role(THERMAL)  # the one role row
    register_pipeline(SPEC)  # the one registry line
    yield SPEC
    unregister_pipeline("thermal")
    unregister_role("thermal")


def _thermal(rng: np.random.Generator) -> np.ndarray:
    """A grey thermal frame: cold sky (20), water (90 +- 5) from row 25, a warm boat (220) on it."""
    img = np.full((H, W), 20, np.uint8)
    img[25:] = rng.integers(85, 96, (H - 25, W), dtype=np.uint8)
    img[35:42, 30:44] = 220
    return np.repeat(img[..., None], 3, axis=2)


def _folder(root, n=3):
    root.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        write_image(root / f"{i:03d}.png", _thermal(rng))
    return root


def _check_labels(out, rec):
    labels = read_image(out / rec["mask"])
    labels = labels if labels.ndim == 2 else labels[..., 0]
    assert (labels[:25] == Label.SKY).all() and (labels[35:42, 30:44] == Label.OBSTACLE).all()
    assert (labels[45:] == Label.WATER).mean() > 0.99


def test_the_role_table_gives_its_flag_and_topic_and_refuses_a_bad_row(thermal):
    from waterseg.roles import Role

    assert ROLES["thermal"].msgtype_for("/thermal/image_raw") == "sensor_msgs/msg/Image"
    assert ROLES["thermal"].msgtype_for("/thermal/image_raw/compressed") == "sensor_msgs/msg/CompressedImage"
    assert ROLES["thermal"].accepts("sensor_msgs/Image") and not ROLES["thermal"].accepts(
        "sensor_msgs/msg/Imu"
    )
    with pytest.raises(ValueError, match="registered already"):
        register_role(Role("thermal", "image", "image", "/other", ("--other-topic",)))
    with pytest.raises(ValueError, match="unknown message kind"):
        Role("radar", "radar_scan", "image", "/radar", ("--radar-topic",))
    import dataclasses

    with pytest.raises(ValueError, match="no sensor roles"):
        register_pipeline(dataclasses.replace(SPEC, name="sonar", inputs=("sonar",)))
    assert "sonar" not in PIPELINES


def test_run_thermal_on_a_folder_with_its_own_flag(thermal, tmp_path):
    src = _folder(tmp_path / "in")
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["run", "thermal", "--help"])
    assert res.exit_code == 0 and "--thermal-topic" in res.output and "--warm" in res.output
    # the run flags are RunOptions' fields' own: every one the spec shows, and none it does not
    from waterseg.run_config import run_flags

    for _name, rf in run_flags():
        assert (rf.flag in res.output) == (rf.shown_by is None), rf.flag
    assert (
        main(["run", "thermal", "--input", str(src), "--out", str(out), "--warm", "60", "--video", "none"])
        == 0
    )
    log = read_frame_log(out / "frames.jsonl")
    assert [r["status"] for r in log] == ["ok"] * 3
    assert all(r["stages"]["thermal_horizon_row"] == "25" for r in log)
    _check_labels(out, log[0])


def _bag(path, rng):
    """An MCAP bag with a mono16 thermal topic and a colour camera beside it (so the topic is not guessed)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types

    def image(t, data, encoding, step):
        stamp = T["builtin_interfaces/msg/Time"](sec=t, nanosec=0)
        header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="cam")
        return T["sensor_msgs/msg/Image"](
            header=header, height=H, width=W, encoding=encoding, is_bigendian=0, step=step, data=data
        )

    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_th = w.add_connection("/thermal/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        c_rgb = w.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        for t in range(1, 4):
            kelvin = _thermal(rng)[..., 0].astype(np.uint16) * 100 + 20000  # mono16 counts
            msg = image(t, np.frombuffer(kelvin.tobytes(), np.uint8), "mono16", W * 2)
            w.write(c_th, t * 10**9, ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
            rgb = image(t, np.zeros(H * W * 3, np.uint8), "rgb8", W * 3)
            w.write(c_rgb, t * 10**9, ts.serialize_cdr(rgb, "sensor_msgs/msg/Image"))
    return path


def test_run_thermal_on_a_bag_reads_the_thermal_topic(thermal, tmp_path, capsys):
    pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags) is not installed")
    bag = _bag(tmp_path / "drive", np.random.default_rng(1))
    rc = main(["run", "thermal", "--input", str(bag), "--out", str(tmp_path / "o1"), "--video", "none"])
    err = capsys.readouterr().err
    assert rc != 0 and "--thermal-topic" in err and "Traceback" not in err  # two image topics: which one?
    out = tmp_path / "o2"
    args = ["--thermal-topic", "/thermal/image_raw", "--video", "none"]
    assert main(["run", "thermal", "--input", str(bag), "--out", str(out), *args]) == 0
    log = read_frame_log(out / "frames.jsonl")
    assert len(log) == 3 and all(r["status"] == "ok" for r in log)
    _check_labels(out, log[0])
    import yaml

    assert yaml.safe_load((out / "config.yaml").read_text())["run"]["topics"] == {
        "thermal": "/thermal/image_raw"
    }
    # the run's config.yaml repeats it
    assert main(["run", "--config", str(out / "config.yaml"), "--out", str(tmp_path / "o3")]) == 0
    assert len(read_frame_log(tmp_path / "o3" / "frames.jsonl")) == 3


def test_a_folder_of_thermal_drives_is_a_fleet(thermal, tmp_path):
    from waterseg.fleet import read_fleet

    root = tmp_path / "drives"
    for name in ("dawn", "noon"):
        _folder(root / name, n=2)
    out = tmp_path / "out"
    assert (
        main(["run", "thermal", "--input", str(root), "--out", str(out), "--fleet", "--video", "none"]) == 0
    )
    report = read_fleet(out)
    assert report is not None and report["status"] == "done" and report["frames"] == 4
    assert {r["name"] for r in report["sequences"]} == {"dawn", "noon"}


def test_the_node_subscribes_to_the_thermal_topic_and_info_lists_it(thermal, capsys):
    pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags) is not installed")
    from rosbags.typesys import Stores, get_typestore

    from waterseg.info import info_dict
    from waterseg.ros2.messages import rosbags_factory
    from waterseg.ros2.node import NodeCore, _parse, build_segmenter, default_topics

    args = _parse(["--pipeline", "thermal", "--thermal-topic", "/flir/image"])
    assert args.pipeline == "thermal" and args.topic_thermal == "/flir/image"
    assert default_topics()["thermal"] == "/thermal/image_raw"
    ts = get_typestore(Stores.ROS2_HUMBLE)
    core = NodeCore("thermal", build_segmenter("thermal"), rosbags_factory(ts))
    assert core.roles == ("thermal",)
    grey = _thermal(np.random.default_rng(2))[..., 0]
    msg = ts.types["sensor_msgs/msg/Image"](
        header=ts.types["std_msgs/msg/Header"](
            stamp=ts.types["builtin_interfaces/msg/Time"](sec=5, nanosec=0), frame_id="thermal"
        ),
        height=H,
        width=W,
        encoding="mono8",
        is_bigendian=0,
        step=W,
        data=grey.reshape(-1),
    )
    msgs = core.on_message("thermal", msg, "sensor_msgs/msg/Image")
    assert core.frames == 1 and core.last_result is not None and core.last_result.status == "ok"
    assert (core.last_result.labels[35:42, 30:44] == Label.OBSTACLE).all()
    assert any(m.topic.endswith("labels") for m in msgs)
    assert isinstance(build_segmenter("thermal")(None), ThermalPipeline)
    assert info_dict()["pipelines"]["thermal"]["ready"] is True
    assert main(["info"]) == 0 and "thermal" in capsys.readouterr().out


def test_without_its_registration_there_is_no_thermal_anything(tmp_path):
    assert "thermal" not in PIPELINES and "thermal" not in ROLES
    assert main(["run", "thermal", "--input", str(tmp_path), "--out", str(tmp_path / "o")]) != 0


def test_a_plugin_package_adds_the_pipeline_and_its_role_by_entry_points(tmp_path):
    """Installed as a package of its own (here: its dist-info with two entry points on the path), the
    thermal pipeline and its sensor role appear with no line of waterseg's or of the user's code."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    dist = tmp_path / "waterseg_thermal_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: waterseg-thermal-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[waterseg.pipelines]\nthermal = tests.pipelines.thermal_pipeline:SPEC\n\n"
        "[waterseg.roles]\nthermal = tests.pipelines.thermal_pipeline:THERMAL\n\n"
        "[waterseg.sinks]\nbroken = tests.pipelines.no_such_module:Sink\n"
    )
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(root)])}
    code = (
        "from waterseg.pipelines import PIPELINES; from waterseg.roles import ROLES; "
        "from waterseg.sinks import SINKS; "
        "print('thermal' in PIPELINES, ROLES['thermal'].flags[0], 'broken' in SINKS, sorted(SINKS.broken))"
    )
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [
        "True",
        "--thermal-topic",
        "False",
        "['broken']",
    ]  # a broken plugin: reported
    cli = subprocess.run(
        [sys.executable, "-m", "waterseg.cli.main", "run", "thermal", "--help"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert cli.returncode == 0 and "--thermal-topic" in cli.stdout, cli.stderr
    info = subprocess.run(
        [sys.executable, "-m", "waterseg.cli.main", "info"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert info.returncode == 0 and "thermal" in info.stdout
    assert "output broken could not be loaded" in " ".join(info.stderr.split())
