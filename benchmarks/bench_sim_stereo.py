"""How OpenCV SGBM fares on simulated water, per preset: share of water pixels below the horizon
(inside SGBM's disparity range) with a disparity, and with one within 1 px of the truth.

    python benchmarks/bench_sim_stereo.py [--frames 4,15] [--seed 3] [--sgbm fusedwss-modd2]

Prints a table and writes benchmarks/results/sim_stereo.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import write_json

from waterseg.classes import Label
from waterseg.geometry import compute_disparity, create_sgbm_config
from waterseg.sim import PRESETS, Simulator, create_config


def measure(preset: str, frames: list[int], seed: int, sgbm_name: str) -> dict[str, float]:
    cfg = create_config(preset, frames=max(frames) + 1, seed=seed)
    cfg = dataclasses.replace(cfg, lidar=dataclasses.replace(cfg.lidar, enabled=False))
    sim = Simulator(cfg)
    valid = correct = total = 0
    for i in frames:
        f = sim.frame(i)
        sgbm = create_sgbm_config(sgbm_name, f.left.shape[1])
        d = compute_disparity(f.left, f.right, sgbm)
        h, w = f.labels.shape
        u, v = np.meshgrid(np.arange(w), np.arange(h))
        lo, hi = sgbm.min_disparity, sgbm.min_disparity + sgbm.num_disparities - 1
        water = (f.labels == Label.WATER) & (f.horizon.signed_distance(u, v) > 2)
        water &= (f.disparity >= lo) & (f.disparity < hi)
        ok = np.isfinite(d) & water
        valid += int(ok.sum())
        correct += int((ok & (np.abs(d - f.disparity) <= 1.0)).sum())
        total += int(water.sum())
    return {"valid": valid / total, "correct_1px": correct / total, "water_pixels": total}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", default="4,15")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--sgbm", default="fusedwss-modd2")
    args = ap.parse_args()
    frames = [int(v) for v in args.frames.split(",")]
    rows = []
    print(f"{'preset':<13} {'valid':>6} {'correct':>8}")
    for preset in PRESETS:
        r = measure(preset, frames, args.seed, args.sgbm)
        rows.append({"preset": preset, **r})
        print(f"{preset:<13} {r['valid']:>6.2f} {r['correct_1px']:>8.2f}", flush=True)
    path = write_json("sim_stereo", {"frames": frames, "seed": args.seed, "sgbm": args.sgbm, "results": rows})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
