"""Simulator render speed: one stereo pair + one LiDAR scan per frame, on this machine's cores.

    python benchmarks/bench_sim.py [--frames N] [--presets a,b] [--sizes 640x480,1280x960]

Prints a table and writes benchmarks/results/sim.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import write_json

from waterseg.sim import PRESETS, Simulator, create_config


def bench(preset: str, size: tuple[int, int], frames: int, lidar: bool = True) -> dict[str, float]:
    cfg = create_config(preset, frames=frames + 1, seed=0)
    cfg = dataclasses.replace(
        cfg,
        camera=dataclasses.replace(cfg.camera, width=size[0], height=size[1]),
        lidar=dataclasses.replace(cfg.lidar, enabled=lidar),
    )
    sim = Simulator(cfg)
    sim.frame(0)  # warm-up: ray tables, textures
    times = []
    points = 0
    for i in range(1, frames + 1):
        t0 = time.perf_counter()
        f = sim.frame(i)
        times.append(time.perf_counter() - t0)
        points += f.points.shape[0]
    med = statistics.median(times)
    return {
        "median_s": med,
        "mean_s": statistics.fmean(times),
        "fps": 1.0 / med,
        "lidar_points_per_frame": points / frames,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--sizes", default="640x480,1280x960")
    args = ap.parse_args()
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    rows = []
    print(f"{'preset':<13} {'size':>9} {'median ms':>10} {'fps':>6} {'lidar pts':>9}")
    for size in sizes:
        for preset in args.presets.split(","):
            r = bench(preset, size, args.frames)  # type: ignore[arg-type]
            rows.append({"preset": preset, "size": f"{size[0]}x{size[1]}", **r})
            print(
                f"{preset:<13} {size[0]:>4}x{size[1]:<4} {1000 * r['median_s']:>10.0f} {r['fps']:>6.2f} "
                f"{r['lidar_points_per_frame']:>9.0f}",
                flush=True,
            )
    path = write_json("sim", {"frames": args.frames, "results": rows})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
