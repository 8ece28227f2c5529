"""Fleets on the local engine: what a fleet is, its folder layout (each sequence's run exactly a single
run's), its report and exit codes, resume after a killed driver, overwrite, and simulate --seeds."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from tests.fleet.conftest import FRAMES, SEQUENCES, frame_ids, tree
from waterseg.cli.main import app
from waterseg.errors import EXIT_PARTIAL, ConfigError
from waterseg.fleet import discover_fleet, is_fleet, read_fleet, run_fleet
from waterseg.pipelines import get_pipeline
from waterseg.run import run, run_options

runner = CliRunner()
CORE = ["--preset", "waterseg", "--video", "none"]  # the graph proposer: no network, fast


def test_a_folder_of_inputs_is_a_fleet_and_an_input_is_not(fleet_input: Path) -> None:
    assert is_fleet(fleet_input, "stereo")
    assert not is_fleet(fleet_input / "calm", "stereo")
    entries = discover_fleet(fleet_input, "stereo")
    assert [e.name for e in entries] == sorted(SEQUENCES)
    assert all(e.input.is_absolute() and e.input.parent == fleet_input.resolve() for e in entries)
    with pytest.raises(ConfigError, match="one input, not a fleet"):
        discover_fleet(fleet_input / "calm" / "config.yaml", "stereo")


def test_a_list_file_names_the_sequences_relative_to_itself(fleet_input: Path, tmp_path: Path) -> None:
    listing = tmp_path / "today.txt"
    rel = os.path.relpath(fleet_input / "day", tmp_path)
    listing.write_text(f"# two of them\n{rel}\n\n{fleet_input / 'night'}  # the night one\n")
    entries = discover_fleet(listing, "stereo")
    assert [(e.name, e.input) for e in entries] == [
        ("day", (fleet_input / "day").resolve()),
        ("night", (fleet_input / "night").resolve()),
    ]
    assert is_fleet(listing, "stereo")


def test_names_clash_resolved_by_their_parents(tmp_path: Path, fleet_input: Path) -> None:
    listing = tmp_path / "l.txt"
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    os.symlink(fleet_input / "day", tmp_path / "a" / "run")
    os.symlink(fleet_input / "night", tmp_path / "b" / "run")
    listing.write_text("a/run\nb/run\n")
    names = [e.name for e in discover_fleet(listing, "stereo")]
    assert len(set(names)) == 2 and all("run" in n for n in names)


def test_mono_folders_of_image_folders_are_one_input_unless_fleet(tmp_path: Path) -> None:
    import cv2
    import numpy as np

    for cam in ("bow", "stern"):
        (tmp_path / "photos" / cam).mkdir(parents=True)
        cv2.imwrite(str(tmp_path / "photos" / cam / "0001.png"), np.zeros((8, 8, 3), np.uint8))
    (tmp_path / "photos" / "notes.md").write_text("not an input")
    photos = tmp_path / "photos"
    assert not is_fleet(photos, "mono")  # a folder of images (recursive) is one input of run mono
    assert is_fleet(photos, "mono", fleet=True)
    assert [e.name for e in discover_fleet(photos, "mono", fleet=True)] == ["bow", "stern"]


def test_fleet_runs_each_sequence_exactly_as_a_single_run(fleet_input: Path, tmp_path: Path) -> None:
    out = tmp_path / "fleet"
    res = runner.invoke(app, ["run", "stereo", "--input", str(fleet_input), "--out", str(out), *CORE])
    assert res.exit_code == 0, res.output
    report = read_fleet(out)
    assert report is not None and report["status"] == "done" and report["engine"] == "local"
    assert report["sequences_total"] == len(SEQUENCES) and report["frames"] == len(SEQUENCES) * FRAMES
    by_name = {r["name"]: r for r in report["sequences"]}
    assert set(by_name) == set(SEQUENCES)
    assert all(
        r["status"] == "done" and r["frames"] == FRAMES and r["attempts"] == 1 for r in by_name.values()
    )
    assert "| night | done | 6 | 0 |" in (out / "report.md").read_text()
    # one sequence's folder against a single run of it: the same files, the same bytes (timings aside)
    single = tmp_path / "single"
    spec = get_pipeline("stereo")
    run(
        spec,
        run_options(spec, input=str(fleet_input / "night"), video="none"),
        single,
        spec.resolve_config("waterseg"),
    )
    assert tree(out / "night") == tree(single)
    # the fleet's config.yaml repeats the fleet
    again = runner.invoke(
        app, ["run", "--config", str(out / "config.yaml"), "--out", str(tmp_path / "again")]
    )
    assert again.exit_code == 0, again.output
    assert tree(tmp_path / "again") == tree(out)


def test_a_failed_sequence_is_its_own_and_the_exit_says_partial(fleet_input: Path, tmp_path: Path) -> None:
    listing = tmp_path / "fleet.list"
    listing.write_text(f"{fleet_input / 'day'}\n{tmp_path / 'lost-drive'}\n")
    out = tmp_path / "out"
    res = runner.invoke(app, ["run", "stereo", "--input", str(listing), "--out", str(out), *CORE])
    assert res.exit_code == EXIT_PARTIAL, res.output
    report = read_fleet(out)
    assert report is not None and report["status"] == "partial"
    st = {r["name"]: r for r in report["sequences"]}
    assert st["day"]["status"] == "done"
    assert st["lost-drive"]["status"] == "failed" and "not found" in st["lost-drive"]["error"]
    # nothing succeeded: exit 1
    only_bad = tmp_path / "bad.list"
    only_bad.write_text(f"{tmp_path / 'nowhere'}\n")
    res = runner.invoke(
        app, ["run", "stereo", "--input", str(only_bad), "--out", str(tmp_path / "o2"), "--fleet", *CORE]
    )
    assert res.exit_code == 1 and "every sequence failed" in res.output
    # without --fleet, a list that names nothing that exists is no fleet: the input is not understood
    res = runner.invoke(
        app, ["run", "stereo", "--input", str(only_bad), "--out", str(tmp_path / "o3"), *CORE]
    )
    assert res.exit_code == 3 and not (tmp_path / "o3").exists()


def test_ray_without_a_fleet_and_local_with_workers_are_usage_errors(
    fleet_input: Path, tmp_path: Path
) -> None:
    res = runner.invoke(
        app,
        [
            "run",
            "stereo",
            "--input",
            str(fleet_input / "day"),
            "--out",
            str(tmp_path / "o"),
            "--engine",
            "ray",
        ],
    )
    assert res.exit_code == 2 and "one sequence" in res.output
    res = runner.invoke(
        app, ["run", "stereo", "--input", str(fleet_input), "--out", str(tmp_path / "o"), "--workers", "2"]
    )
    assert res.exit_code == 2 and "--engine ray" in res.output
    assert not (tmp_path / "o").exists()


def test_fleet_and_single_run_folders_are_never_mixed(fleet_input: Path, tmp_path: Path) -> None:
    single = tmp_path / "single"
    res = runner.invoke(
        app, ["run", "stereo", "--input", str(fleet_input / "day"), "--out", str(single), *CORE]
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(
        app, ["run", "stereo", "--input", str(fleet_input), "--out", str(single), "--resume", *CORE]
    )
    assert res.exit_code == 2 and "single run" in res.output
    fleet = tmp_path / "fleet"
    spec = get_pipeline("stereo")
    listing = tmp_path / "one.txt"
    listing.write_text(str(fleet_input / "day") + "\n")
    run_fleet(
        spec, run_options(spec, input=str(listing), video="none"), fleet, spec.resolve_config("waterseg")
    )
    res = runner.invoke(
        app, ["run", "stereo", "--input", str(fleet_input / "day"), "--out", str(fleet), "--resume", *CORE]
    )
    assert res.exit_code == 2 and "fleet run" in res.output


def test_overwrite_removes_the_fleets_files_and_nothing_else(fleet_input: Path, tmp_path: Path) -> None:
    spec = get_pipeline("stereo")
    listing = tmp_path / "two.txt"
    listing.write_text(f"{fleet_input / 'day'}\n{fleet_input / 'calm'}\n")
    out = tmp_path / "out"
    opts = run_options(spec, input=str(listing), video="none")
    run_fleet(spec, opts, out, spec.resolve_config("waterseg"))
    before = tree(out)
    (out / "README.txt").write_text("mine")
    with pytest.raises(ConfigError, match="--resume"):
        run_fleet(spec, opts, out, spec.resolve_config("waterseg"))
    listing.write_text(f"{fleet_input / 'day'}\n")  # the fleet changed: calm's folder must go too
    run_fleet(spec, opts, out, spec.resolve_config("waterseg"), overwrite=True)
    assert (out / "README.txt").read_text() == "mine"
    assert not (out / "calm").exists()
    assert {k: v for k, v in before.items() if k.startswith("day/")} == {
        k: v for k, v in tree(out).items() if k.startswith("day/")
    }
    # a file of the user's inside a sequence's folder: that folder is not the fleet's to write in, the
    # sequence fails with the reason, and the file stays
    (out / "day" / "my-notes.txt").write_text("mine too")
    report = run_fleet(spec, opts, out, spec.resolve_config("waterseg"), overwrite=True)
    assert report["status"] == "failed" and "not a waterseg run folder" in report["sequences"][0]["error"]
    assert (out / "day" / "my-notes.txt").read_text() == "mine too"


def _cli(fleet_input: Path, out: Path, *extra: str) -> list[str]:
    """``waterseg run stereo`` over the fleet into ``out`` as its own process."""
    run = ["run", "stereo", "--input", str(fleet_input), "--out", str(out)]
    return [sys.executable, "-m", "waterseg.cli.main", *run, *CORE, *extra]


def _kill_when(cmd: list[str], ready: Callable[[], bool]) -> None:
    """Start ``cmd``, and SIGKILL it (no clean-up at all) as soon as ``ready()``; fails the test when it
    ends first."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and not ready():
            if proc.poll() is not None:
                pytest.fail("the fleet ended before it could be killed")
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(60)


@pytest.mark.slow
def test_resume_after_a_killed_driver_finishes_only_what_was_left(fleet_input: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"

    def one_done_and_the_next_started() -> bool:
        done = [r for r in _peek(out).get("sequences", []) if r.get("status") == "done"]
        logs = [p for p in out.glob("*/frames.jsonl") if p.stat().st_size > 0]
        return bool(done) and len(logs) > len(done)

    _kill_when(_cli(fleet_input, out), one_done_and_the_next_started)
    killed = _peek(out)
    finished = {r["name"] for r in killed["sequences"] if r.get("status") == "done"}
    assert finished and len(finished) < len(SEQUENCES)
    logged = {p.parent.name: len(frame_ids(p)) for p in out.glob("*/frames.jsonl")}
    res = runner.invoke(
        app, ["run", "stereo", "--input", str(fleet_input), "--out", str(out), "--resume", *CORE]
    )
    assert res.exit_code == 0, res.output
    report = read_fleet(out)
    assert report is not None and report["status"] == "done"
    for r in report["sequences"]:
        ids = frame_ids(out / r["name"] / "frames.jsonl")
        assert len(ids) == len(set(ids)) == FRAMES  # every frame logged once
        if r["name"] in finished:
            assert r.get("skipped_this_run") and r["frames_processed_this_run"] == 0
        else:  # only the frames the killed driver had not logged
            assert r["frames_processed_this_run"] <= FRAMES - min(logged.get(r["name"], 0), FRAMES - 1)
    assert report["frames_processed_this_run"] < len(SEQUENCES) * FRAMES


def _peek(out: Path) -> dict:
    try:
        return json.loads((out / "fleet.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def test_simulate_seeds_equals_the_serial_simulator_seed_by_seed(tmp_path: Path) -> None:
    args = ["--frames", "2", "--size", "160x120", "--no-lidar"]
    res = runner.invoke(app, ["simulate", "--out", str(tmp_path / "many"), "--seeds", "3-4,9", *args])
    assert res.exit_code == 0, res.output
    report = read_fleet(tmp_path / "many")
    assert report is not None and [r["name"] for r in report["sequences"]] == ["seed-3", "seed-4", "seed-9"]
    for seed in (3, 9):
        one = tmp_path / f"one-{seed}"
        assert runner.invoke(app, ["simulate", "--out", str(one), "--seed", str(seed), *args]).exit_code == 0
        assert tree(one) == tree(tmp_path / "many" / f"seed-{seed}")
    res = runner.invoke(
        app, ["simulate", "--out", str(tmp_path / "many"), "--seeds", "3-5", "--resume", *args]
    )
    assert res.exit_code == 0, res.output
    report = read_fleet(tmp_path / "many")
    assert report is not None
    kept = {r["name"]: r.get("skipped_this_run", False) for r in report["sequences"]}
    assert kept == {"seed-3": True, "seed-4": True, "seed-5": False}
    res = runner.invoke(app, ["simulate", "--out", str(tmp_path / "x"), "--seeds", "5-3", *args])
    assert res.exit_code == 2 and "--seeds" in res.output
    res = runner.invoke(app, ["simulate", "--out", str(tmp_path / "x"), "--engine", "ray", *args])
    assert res.exit_code == 2 and "--seeds" in res.output


def test_eval_scores_a_fleet_sequence_by_sequence(fleet_input: Path, tmp_path: Path) -> None:
    out = tmp_path / "fleet"
    assert (
        runner.invoke(app, ["run", "stereo", "--input", str(fleet_input), "--out", str(out), *CORE]).exit_code
        == 0
    )
    res = runner.invoke(
        app, ["eval", "--dataset", "sim", "--predictions", str(out), "--json", str(tmp_path / "m.json")]
    )
    assert res.exit_code == 0, res.output
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["sequences_scored"] == len(SEQUENCES) and m["frames_evaluated"] == len(SEQUENCES) * FRAMES
    single = runner.invoke(
        app,
        [
            "eval",
            "--dataset",
            "sim",
            "--root",
            str(fleet_input / "night"),
            "--predictions",
            str(out / "night"),
            "--json",
            str(tmp_path / "night.json"),
        ],
    )
    assert single.exit_code == 0, single.output
    night = json.loads((tmp_path / "night.json").read_text())["metrics"]["water_miou_by_sequence"]
    rec = next(r for r in m["sequences"] if r["name"] == "night")
    assert rec["water_miou_by_sequence"] == pytest.approx(night)
    assert m["water_miou_by_sequence"] == pytest.approx(
        sum(r["water_miou_by_sequence"] for r in m["sequences"]) / len(SEQUENCES)
    )
    # LaRS' counts pooled over the sequences (not a mean of their F1)
    assert m["lars"]["tp"] == sum(r["result"]["metrics"]["lars"]["tp"] for r in m["sequences"])


def test_a_text_file_that_names_no_input_is_no_fleet(tmp_path: Path) -> None:
    notes = tmp_path / "notes.txt"
    notes.write_text("hello\nworld\n")
    assert not is_fleet(notes, "stereo")
    res = runner.invoke(app, ["run", "stereo", "--input", str(notes), "--out", str(tmp_path / "o")])
    assert res.exit_code == 3 and "cannot tell the input's layout" in res.output
    assert not (tmp_path / "o").exists()


def test_an_unreachable_ray_cluster_is_one_line_and_leaves_nothing(fleet_input: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="the ray extra is not installed")
    out = tmp_path / "o"
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}  # its own process: never connected
    res = subprocess.run(
        _cli(fleet_input, out, "--engine", "ray", "--address", "auto"),
        capture_output=True,
        text=True,
        env=env,
    )
    assert res.returncode == 2 and "cannot reach the Ray cluster at auto" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr and not out.exists()


@pytest.mark.slow
def test_resume_right_after_a_killed_ray_driver_logs_no_frame_twice(
    fleet_input: Path, tmp_path: Path
) -> None:
    """Killing the command that drives a Ray fleet (SIGKILL) can leave its workers running for a moment:
    each holds its sequence's folder, so a --resume started at once waits for them instead of writing the
    same folder, and no frame is logged twice."""
    pytest.importorskip("ray", reason="the ray extra is not installed")
    out = tmp_path / "out"
    _kill_when(
        _cli(fleet_input, out, "--engine", "ray", "--workers", "2"),
        lambda: any(p.stat().st_size > 0 for p in out.glob("*/frames.jsonl")),
    )
    res = subprocess.run(_cli(fleet_input, out, "--resume"), capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    report = read_fleet(out)
    assert report is not None and report["status"] == "done"
    for name in SEQUENCES:
        ids = frame_ids(out / name / "frames.jsonl")
        assert len(ids) == len(set(ids)) == FRAMES
