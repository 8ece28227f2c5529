"""A small fleet of simulated stereo sequences, shared by the fleet tests (written once per session)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from waterseg.sim import create_config, generate, write_sequence

SEQUENCES = {
    "calm": ("calm-mirror", 1),
    "day": ("harbour-day", 2),
    "night": ("night", 3),
    "open": ("open-sea", 4),
}
FRAMES = 6


@pytest.fixture(scope="session")
def fleet_input(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("fleet") / "recordings"
    for name, (preset, seed) in SEQUENCES.items():
        cfg = create_config(preset, frames=FRAMES, seed=seed)
        cfg = dataclasses.replace(
            cfg,
            camera=dataclasses.replace(cfg.camera, width=320, height=240),
            lidar=dataclasses.replace(cfg.lidar, enabled=False),
        )
        write_sequence(root / name, cfg, "waterseg", generate(cfg))
    return root


def tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` by its relative path, with frames.jsonl's timings left out (and the files
    that hold timings or workers only: summary.json, fleet.json, report.md)."""
    out = {}
    for p in sorted(root.rglob("*")):
        if not p.is_file() or p.name in ("summary.json", "fleet.json", "report.md"):
            continue
        rel = p.relative_to(root).as_posix()
        if p.name == "frames.jsonl":
            recs = [json.loads(line) for line in p.read_text().splitlines()]
            for r in recs:
                r.pop("timings_ms", None)
            out[rel] = json.dumps(recs, sort_keys=True).encode()
        else:
            out[rel] = p.read_bytes()
    return out


def frame_ids(log: Path) -> list[str]:
    return [json.loads(line)["id"] for line in log.read_text().splitlines() if line.strip()]
