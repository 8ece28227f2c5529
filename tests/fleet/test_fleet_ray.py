"""Fleets on a Ray cluster started in this process (2 CPUs): equal to the serial run byte for byte, a
worker killed mid-sequence is replaced and its sequence resumed without a frame done twice, simulate
--seeds sharded by seed. Skipped without the ray extra."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.fleet.conftest import FRAMES, SEQUENCES, frame_ids, tree
from waterseg.fleet import EngineOptions, read_fleet, run_fleet
from waterseg.pipelines import get_pipeline
from waterseg.run import run_options

ray = pytest.importorskip("ray", reason="the ray extra is not installed")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster() -> Iterator[None]:
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    try:
        yield
    finally:
        ray.shutdown()


def _fleet(fleet_input: Path, out: Path, engine: EngineOptions, **kw: Any) -> dict[str, Any]:
    spec = get_pipeline("stereo")
    opts = run_options(spec, input=str(fleet_input), video="none")
    return run_fleet(spec, opts, out, spec.resolve_config("waterseg"), engine=engine, **kw)


def test_ray_fleet_equals_the_serial_run_byte_for_byte(
    cluster: None, fleet_input: Path, tmp_path: Path
) -> None:
    local = _fleet(fleet_input, tmp_path / "local", EngineOptions("local"))
    events: list[dict[str, Any]] = []
    remote = _fleet(fleet_input, tmp_path / "ray", EngineOptions("ray", workers=2), on_event=events.append)
    assert local["status"] == remote["status"] == "done"
    assert remote["engine"] == "ray" and remote["workers"] == 2 and remote["worker_restarts"] == 0
    assert tree(tmp_path / "ray") == tree(tmp_path / "local")  # masks, pictures, frames.jsonl (timings aside)
    assert len(tree(tmp_path / "ray")) > len(SEQUENCES) * FRAMES
    workers = {r["worker"]["name"] for r in remote["sequences"]}
    assert len(workers) == 2  # both workers ran sequences
    pids = {r["worker"]["pid"] for r in remote["sequences"]}
    assert os.getpid() not in pids
    frames = [e for e in events if e.get("kind") == "frame"]
    assert len(frames) == len(SEQUENCES) * FRAMES  # every frame reported to the driver's progress


def _die_once(name: str, record: dict[str, Any], attempt: int) -> None:
    """In the worker: the first time the 'night' sequence reaches its fourth frame, the worker process
    dies as an out-of-memory kill would end it (no clean-up, no exception)."""
    if name == "night" and attempt == 1 and record["id"].endswith("000003"):
        os._exit(137)


def test_a_killed_worker_is_replaced_and_its_sequence_resumed(
    cluster: None, fleet_input: Path, tmp_path: Path
) -> None:
    events: list[dict[str, Any]] = []
    report = _fleet(
        fleet_input,
        tmp_path / "ray",
        EngineOptions("ray", workers=2),
        on_frame=_die_once,
        on_event=events.append,
    )
    assert report["status"] == "done", report
    assert report["worker_restarts"] == 1
    night = next(r for r in report["sequences"] if r["name"] == "night")
    assert night["attempts"] == 2 and night["resumed"]
    assert night["frames_processed_this_run"] < FRAMES  # the second attempt did only what was left
    for name in SEQUENCES:
        ids = frame_ids(tmp_path / "ray" / name / "frames.jsonl")
        assert len(ids) == len(set(ids)) == FRAMES  # no frame logged twice, none lost
    assert any(e.get("kind") == "retry" and e["name"] == "night" for e in events)
    # the sequences no worker died on are the serial run's, byte for byte
    local = _fleet(fleet_input, tmp_path / "local", EngineOptions("local"))
    assert local["status"] == "done"
    a, b = tree(tmp_path / "ray"), tree(tmp_path / "local")
    assert {k: v for k, v in a.items() if not k.startswith("night/")} == {
        k: v for k, v in b.items() if not k.startswith("night/")
    }


def test_a_worker_that_keeps_dying_fails_its_sequence_not_the_fleet(
    cluster: None, fleet_input: Path, tmp_path: Path
) -> None:
    listing = tmp_path / "two.txt"
    listing.write_text(f"{fleet_input / 'night'}\n{fleet_input / 'day'}\n")
    spec = get_pipeline("stereo")
    report = run_fleet(
        spec,
        run_options(spec, input=str(listing), video="none"),
        tmp_path / "out",
        spec.resolve_config("waterseg"),
        engine=EngineOptions("ray", workers=2, retries=1),
        on_frame=_always_die_on_night,
    )
    st = {r["name"]: r for r in report["sequences"]}
    assert st["day"]["status"] == "done"
    assert st["night"]["status"] == "failed" and "died 2 times" in st["night"]["error"]
    assert report["status"] == "partial"


def _always_die_on_night(name: str, record: dict[str, Any], attempt: int) -> None:
    if name == "night":
        os._exit(137)


def test_simulate_on_ray_equals_the_serial_simulator(cluster: None, tmp_path: Path) -> None:
    from waterseg.fleet.simulate import simulate_seeds
    from waterseg.sim import create_config

    cfg = create_config("harbour-day", frames=2)
    import dataclasses

    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=160, height=120))
    remote = simulate_seeds(tmp_path / "ray", cfg, [7, 8, 9], engine=EngineOptions("ray", workers=2))
    local = simulate_seeds(tmp_path / "local", cfg, [7, 8, 9])
    assert remote["status"] == local["status"] == "done"
    for seed in (7, 8, 9):
        assert tree(tmp_path / "ray" / f"seed-{seed}") == tree(tmp_path / "local" / f"seed-{seed}")
    report = read_fleet(tmp_path / "ray")
    assert report is not None and report["engine"] == "ray"


def test_the_cli_runs_and_scores_a_fleet_on_ray(cluster: None, fleet_input: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from waterseg.cli.main import app

    runner = CliRunner()
    out = tmp_path / "out"
    args = ["run", "stereo", "--input", str(fleet_input), "--out", str(out), "--preset", "waterseg"]
    res = runner.invoke(app, [*args, "--video", "none", "--engine", "ray", "--workers", "2"])
    assert res.exit_code == 0, res.output
    assert "4 sequences (ray, 2 workers)" in res.output
    res = runner.invoke(
        app,
        [
            "eval",
            "--dataset",
            "sim",
            "--predictions",
            str(out),
            "--engine",
            "ray",
            "--json",
            str(tmp_path / "m.json"),
        ],
    )
    assert res.exit_code == 0, res.output
    import json

    m = json.loads((tmp_path / "m.json").read_text())
    assert (
        m["engine"] == "ray" and m["sequences_scored"] == len(SEQUENCES) and m["water_miou_by_sequence"] > 0.9
    )
