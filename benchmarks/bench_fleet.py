"""A fleet on this machine: the local engine against Ray with one and two workers, on the same fleet.

    python benchmarks/bench_fleet.py [--sequences 8] [--frames 12] [--size 640x480] [--preset PRESET]

The fleet: ``--sequences`` simulated stereo sequences (the condition presets in turn, seeds 1..), run by
``waterseg run stereo`` with the default preset of this install (``--preset`` to change it), no video.
Rows, each the same fleet into a new folder:
- ``local``: ``--engine local`` (this process, one sequence after another, every core to each);
- ``ray, 1 worker`` / ``ray, 2 workers``: ``--engine ray`` on a Ray cluster started once before the rows
  (its start-up is reported apart: a cluster that runs all day pays it once).
Per row: wall time, frames per second, speed-up over local; for Ray the overhead per sequence
(``(ray 1-worker wall - local wall) / sequences``: scheduling, the actor's start and its network load, the
progress events), and whether every output equals the local run's (frames.jsonl apart from timings).
Then a paper estimate for N nodes: throughput = N x workers per node x a worker's frames per second, with
the overhead per sequence added to each sequence. Prints a table; writes benchmarks/results/fleet.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import write_json

PRESETS = ("harbour-day", "open-sea", "calm-mirror", "glitter", "fog", "rain", "night", "dusk")


def make_fleet(root: Path, sequences: int, frames: int, size: tuple[int, int]) -> Path:
    from waterseg.sim import create_config, generate, write_sequence

    fleet = root / "fleet"
    for i in range(sequences):
        cfg = create_config(PRESETS[i % len(PRESETS)], frames=frames, seed=i + 1)
        cfg = dataclasses.replace(
            cfg,
            camera=dataclasses.replace(cfg.camera, width=size[0], height=size[1]),
            lidar=dataclasses.replace(cfg.lidar, enabled=False),
        )
        write_sequence(fleet / f"seq{i + 1:02d}", cfg, "waterseg", generate(cfg))
    return fleet


def outputs(root: Path) -> dict[str, bytes]:
    out = {}
    for p in sorted(root.rglob("*")):
        if not p.is_file() or p.name in ("summary.json", "fleet.json", "report.md"):
            continue
        data = p.read_bytes()
        if p.name == "frames.jsonl":
            recs = [json.loads(line) for line in data.decode().splitlines()]
            for r in recs:
                r.pop("timings_ms", None)
            data = json.dumps(recs, sort_keys=True).encode()
        out[p.relative_to(root).as_posix()] = data
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sequences", type=int, default=8)
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--preset", default=None, help="stereo preset (default: this install's default)")
    args = ap.parse_args()
    import ray

    from waterseg.fleet import EngineOptions, run_fleet
    from waterseg.pipelines import get_pipeline
    from waterseg.run import run_options

    size = tuple(int(v) for v in args.size.split("x"))
    spec = get_pipeline("stereo")
    cfg = spec.resolve_config(args.preset)
    preset = args.preset or (spec.default_preset() if spec.default_preset else next(iter(spec.presets)))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        fleet = make_fleet(root, args.sequences, args.frames, size)  # type: ignore[arg-type]
        opts = run_options(spec, input=str(fleet), video="none")
        rows: list[dict[str, Any]] = []

        def row(name: str, engine: EngineOptions) -> None:
            out = root / name.replace(" ", "-").replace(",", "")
            t0 = time.perf_counter()
            report = run_fleet(spec, opts, out, cfg, engine=engine)
            wall = time.perf_counter() - t0
            assert report["status"] == "done", report
            rows.append(
                {"engine": name, "wall_s": wall, "frames": report["frames"], "out": out, "report": report}
            )
            print(f"  {name}: {wall:.1f} s", flush=True)

        row("local", EngineOptions("local"))
        t0 = time.perf_counter()
        ray.init(include_dashboard=False, log_to_driver=False, logging_level="ERROR")
        ray_start = time.perf_counter() - t0
        try:
            row("ray, 1 worker", EngineOptions("ray", workers=1))
            row("ray, 2 workers", EngineOptions("ray", workers=2))
        finally:
            ray.shutdown()
        local = rows[0]
        ref = outputs(local["out"])
        for r in rows:
            r["frames_per_second"] = r["frames"] / r["wall_s"]
            r["speedup_vs_local"] = local["wall_s"] / r["wall_s"]
            r["equal_to_local"] = outputs(r["out"]) == ref
            r["worker_cpus"] = r["report"].get("worker_cpus")
            r["workers"] = r["report"].get("workers")
            del r["out"], r["report"]
        overhead = (rows[1]["wall_s"] - local["wall_s"]) / args.sequences
        per_worker_fps = rows[2]["frames_per_second"] / 2  # a 1-CPU worker's frames per second
        seq_s = args.frames / per_worker_fps
        estimate = []
        for nodes, cores in ((1, 2), (4, 2), (16, 2), (4, 16), (16, 16)):
            workers = nodes * cores
            fps = workers * args.frames / (seq_s + max(overhead, 0.0))
            estimate.append(
                {"nodes": nodes, "cores_per_node": cores, "workers": workers, "frames_per_second": fps}
            )
    print(f"\nfleet: {args.sequences} sequences x {args.frames} frames, {args.size}, stereo preset {preset}")
    print(f"Ray cluster start (once): {ray_start:.1f} s")
    print(f"{'engine':<16}{'wall s':>8}{'frames/s':>10}{'x local':>9}{'workers':>9}{'CPUs each':>11}  equal")
    for r in rows:
        print(
            f"{r['engine']:<16}{r['wall_s']:>8.1f}{r['frames_per_second']:>10.2f}{r['speedup_vs_local']:>9.2f}"
            f"{r['workers']:>9}{r['worker_cpus'] or '':>11}  {r['equal_to_local']}"
        )
    print(f"Ray overhead per sequence: {overhead:.2f} s; a 1-CPU worker: {per_worker_fps:.2f} frames/s")
    print("paper estimate (sequences of the same length, one worker per core):")
    for e in estimate:
        print(
            f"  {e['nodes']:>3} nodes x {e['cores_per_node']:>2} cores: {e['frames_per_second']:.1f} frames/s"
        )
    path = write_json(
        "fleet",
        {
            "sequences": args.sequences,
            "frames_per_sequence": args.frames,
            "size": args.size,
            "preset": preset,
            "ray_start_s": ray_start,
            "rows": rows,
            "ray_overhead_per_sequence_s": overhead,
            "worker_frames_per_second": per_worker_fps,
            "estimate": estimate,
        },
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
