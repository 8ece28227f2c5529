"""Speed of the geometric stereo stages on 2 cores, reported separately:

- SGBM disparity for each SGBM preset (OpenCV StereoSGBM),
- one RWPS + NHLE step from a given disparity map (points, candidates, RANSAC, validity check, water mask,
  horizon, attitude), i.e. everything but the disparity itself, for the "waterseg" and "fusedwss-paper" presets,

at 640x480 and 1280x960 on simulated harbour-day frames.

    python benchmarks/bench_rwps_speed.py [--frames 20]

Writes benchmarks/results/rwps_speed.json.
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

from waterseg.geometry import SGBM_PRESETS, compute_disparity, create_sgbm, create_sgbm_config
from waterseg.sim import Simulator, create_config
from waterseg.stereo import RWPS, create_rwps_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=20)
    args = ap.parse_args()
    rows = []
    print(f"{'size':>9} {'stage':<34} {'median ms':>10}")
    for size in ((640, 480), (1280, 960)):
        cfg = create_config("harbour-day", frames=args.frames, seed=4)
        cfg = dataclasses.replace(
            cfg,
            lidar=dataclasses.replace(cfg.lidar, enabled=False),
            camera=dataclasses.replace(cfg.camera, width=size[0], height=size[1]),
        )
        sim = Simulator(cfg)
        frames = [sim.frame(i) for i in range(args.frames)]
        disp = None
        for name in SGBM_PRESETS:
            matcher = create_sgbm(create_sgbm_config(name, size[0]))
            ts = []
            for f in frames:
                t0 = time.perf_counter()
                d = compute_disparity(f.left, f.right, matcher=matcher)
                ts.append(time.perf_counter() - t0)
                if name == "fusedwss-modd2":
                    disp = [] if disp is None else disp
                    disp.append(d)
            rows.append(
                {"size": f"{size[0]}x{size[1]}", "stage": f"SGBM {name}", "median_s": statistics.median(ts)}
            )
            print(
                f"{size[0]:>4}x{size[1]:<4} {'SGBM ' + name:<34} {1000 * statistics.median(ts):>10.1f}",
                flush=True,
            )
        assert disp is not None
        for rname in ("waterseg", "fusedwss-paper"):
            rwps = RWPS(create_rwps_config(rname, nominal_height=1.4))
            total, stages = [], {}
            for f, d in zip(frames, disp, strict=True):
                t0 = time.perf_counter()
                res = rwps.step_disparity(d, f.calibration)  # disparity -> points -> plane -> mask -> NHLE
                total.append(time.perf_counter() - t0)
                for k, v in res.timings.items():
                    stages.setdefault(k, []).append(v)
            row = {
                "size": f"{size[0]}x{size[1]}",
                "stage": f"RWPS+NHLE step ({rname})",
                "median_s": statistics.median(total),
                "stages_median_s": {k: statistics.median(v) for k, v in stages.items()},
            }
            rows.append(row)
            detail = ", ".join(f"{k} {1000 * v:.1f}" for k, v in row["stages_median_s"].items())
            print(
                f"{size[0]:>4}x{size[1]:<4} {row['stage']:<34} {1000 * row['median_s']:>10.1f}   ({detail})",
                flush=True,
            )
    path = write_json("rwps_speed", {"frames": args.frames, "results": rows})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
