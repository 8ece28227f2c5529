"""Frames per second of today's FusedWSS preset (``waterseg``) and the fused preset (the learned appearance
network in the agree rule), on torch and with the network exported to ONNX, side by side in one run.

    python benchmarks/bench_fused_speed.py [--frames 25] [--size 640x480]

The fused rows run the network at its own 512x384 and at 384x288 (``learned.size``); "torch" is the
default (the traced, frozen graph), "torch, eager" the plain module (``learned.optimize=False``).

harbour-day frames are simulated first and held in memory; each configuration runs
``StereoWaterSegmenter.step`` on them; the median of the frames after 5 warm-ups. Prints a table; writes
benchmarks/results/fused_speed.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import export_appearance, write_json

from waterseg.sim import Simulator, create_config
from waterseg.stereo import StereoWaterSegmenter, create_pipeline_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=25)
    ap.add_argument("--size", default="640x480")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    cfg = create_config("harbour-day", frames=args.frames, seed=1)
    cfg = dataclasses.replace(
        cfg,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(cfg.camera, width=w, height=h),
    )
    sim = Simulator(cfg)
    frames = [sim.frame(i) for i in range(args.frames)]
    onnx = export_appearance()
    onnx_small = export_appearance((384, 288))
    configs = {
        "waterseg (today)": ("waterseg", {}),
        "fused (torch, eager)": ("fused", {"learned": {"optimize": False}}),
        "fused (torch)": ("fused", {}),
        "fused (onnxruntime)": ("fused", {"learned": {"weights": str(onnx)}}),
        "fused 384x288 (torch)": ("fused", {"learned": {"size": (384, 288)}}),
        "fused 384x288 (onnxruntime)": ("fused", {"learned": {"weights": str(onnx_small)}}),
    }
    rows = []
    print(f"{'configuration':<30} {'median ms':>10} {'frames/s':>9}")
    for name, (preset, over) in configs.items():
        pipe = create_pipeline_config(preset, rwps={"nominal_height": cfg.camera.height_above_water}, **over)
        seg = StereoWaterSegmenter(sim.calibration, pipe)
        times = []
        for f in frames:
            t0 = time.perf_counter()
            seg.segment(f.left, f.right)
            times.append(time.perf_counter() - t0)
        med = 1000 * float(np.median(times[5:]))
        rows.append({"configuration": name, "median_ms": med, "fps": 1000 / med})
        print(f"{name:<30} {med:>10.1f} {1000 / med:>9.2f}", flush=True)
    write_json("fused_speed", {"size": args.size, "frames": args.frames, "rows": rows})


if __name__ == "__main__":
    main()
