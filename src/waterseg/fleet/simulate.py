"""``waterseg simulate --seeds A-B``: one simulated sequence per seed, each in ``OUT/seed-<n>/`` exactly as
``waterseg simulate --seed n --out OUT/seed-<n>`` writes it, sharded by seed across the engine's workers,
with the fleet's ``fleet.json`` and ``report.md`` beside them. ``resume`` keeps the seeds already written
whole and writes the others again (a seed is deterministic: the same bytes)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from waterseg.config import dump_yaml
from waterseg.errors import ConfigError
from waterseg.fleet.engines import EngineOptions, WorkerContext, engine_session
from waterseg.fleet.run import LOCK_WAIT, drive, read_fleet
from waterseg.io import atomic_write_text
from waterseg.run.folder import MANIFEST, RunFolder

__all__ = ["SimulateJob", "parse_seed_range", "simulate_one", "simulate_seeds"]


def parse_seed_range(text: str) -> list[int]:
    """``1000-1999``, ``1,2,5-7``: the seeds, in order, each once."""
    seeds: list[int] = []
    try:
        for part in (p.strip() for p in text.split(",")):
            if not part:
                continue
            a, sep, b = part.partition("-") if not part.startswith("-") else (part, "", "")
            lo, hi = (int(a), int(b)) if sep else (int(part), int(part))
            if hi < lo:
                raise ValueError
            seeds += [s for s in range(lo, hi + 1) if s not in seeds]
    except ValueError:
        raise ConfigError(
            f"--seeds must be seeds and ranges like 1000-1999 or 1,2,5-7, got {text!r}"
        ) from None
    if not seeds:
        raise ConfigError(f"--seeds names no seed: {text!r}")
    return seeds


def simulate_one(
    out: str | Path,
    config: Any,
    layout: str,
    *,
    jpeg_quality: int = 95,
    overwrite: bool = False,
    progress: Callable[[Any], None] | None = None,
    lock_wait: float = 0.0,
) -> int:
    """One simulated sequence into its own folder (``waterseg simulate``): the folder claimed (a folder of
    other files refused, an earlier dataset replaced only with ``overwrite``), every file recorded before
    it is written; returns the frames written."""
    from waterseg.io import record_writes
    from waterseg.sim import LAYOUTS, generate, write_sequence

    if layout not in LAYOUTS:
        raise ConfigError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
    folder = RunFolder.open(out, command=f"simulate {layout}", overwrite=overwrite, lock_wait=lock_wait)
    try:
        with record_writes(folder.record):
            return write_sequence(
                out, config, layout, generate(config), jpeg_quality=jpeg_quality, progress=progress
            )
    finally:
        folder.close()


@dataclass(frozen=True)
class SimulateJob:
    """One seed's sequence, simulated on a worker (again from the start when its folder holds a part)."""

    name: str
    config: Any
    layout: str
    out: str
    jpeg_quality: int = 95

    def __call__(self, ctx: WorkerContext) -> dict[str, Any]:
        out = Path(self.out)
        t0 = time.perf_counter()
        total = int(self.config.frames)
        n = simulate_one(
            out,
            self.config,
            self.layout,
            jpeg_quality=self.jpeg_quality,
            overwrite=(out / MANIFEST).is_file(),
            progress=lambda _f: ctx.report(kind="frame", name=self.name, total=total),
            lock_wait=LOCK_WAIT,
        )
        wall = time.perf_counter() - t0
        return {
            "name": self.name,
            "status": "done" if n else "failed",
            "seed": int(self.config.seed),
            "frames": n,
            "frames_succeeded": n,
            "failures": 0,
            "frames_processed_this_run": n,
            "wall_s": wall,
            "frames_per_second": n / wall if wall > 0 else None,
        }


def simulate_seeds(
    out: str | Path,
    config: Any,
    seeds: Sequence[int],
    layout: str = "waterseg",
    *,
    jpeg_quality: int = 95,
    engine: EngineOptions | None = None,
    resume: bool = False,
    overwrite: bool = False,
    on_event: Callable[[dict[str, Any]], None] | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Simulate ``config`` once per seed into ``out/seed-<n>/`` on ``engine``; returns the fleet report."""
    engine = engine or EngineOptions()
    with engine_session(engine):
        return _simulate_seeds(
            Path(out).expanduser().absolute(),
            config,
            seeds,
            layout,
            jpeg_quality,
            engine,
            resume,
            overwrite,
            on_event,
            on_done,
        )


def _simulate_seeds(
    out: Path,
    config: Any,
    seeds: Sequence[int],
    layout: str,
    jpeg_quality: int,
    engine: EngineOptions,
    resume: bool,
    overwrite: bool,
    on_event: Callable[[dict[str, Any]], None] | None,
    on_done: Callable[[dict[str, Any]], None] | None,
) -> dict[str, Any]:
    folder = RunFolder.open(
        out, command=f"fleet simulate {layout}", resume=resume, overwrite=overwrite, fleet=True
    )
    earlier = {r["name"]: r for r in (read_fleet(out) or {}).get("sequences", [])} if resume else {}
    records: dict[str, dict[str, Any]] = {}
    names = [f"seed-{s}" for s in seeds]
    try:
        atomic_write_text(folder.claim("config.yaml"), dump_yaml(config))
        jobs = []
        for name, seed in zip(names, seeds, strict=True):
            before = earlier.get(name)
            if before is not None and before.get("status") == "done":
                records[name] = before | {"skipped_this_run": True, "frames_processed_this_run": 0}
                continue
            sub = folder.claim_run(name)
            jobs.append(
                SimulateJob(name, dataclasses.replace(config, seed=seed), layout, str(sub), jpeg_quality)
            )
        inputs = {n: f"seed {s}" for n, s in zip(names, seeds, strict=True)}
        return drive(
            folder,
            f"simulate {layout}",
            names,
            inputs,
            jobs,
            records,
            engine or EngineOptions(),
            on_event,
            on_done,
        )
    finally:
        folder.close()
