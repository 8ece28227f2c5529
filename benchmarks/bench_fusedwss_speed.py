"""End-to-end FusedWSS speed on this machine, stage by stage.

    python benchmarks/bench_fusedwss_speed.py [--frames 30] [--sizes 640x480,1280x960] [--no-fastsam]

Frames (harbour-day) are simulated first and held in memory; then each pipeline preset runs
``StereoWaterSegmenter.step`` on them (5 warm-up frames not timed): median milliseconds per stage and
end-to-end frames per second. Peer in the same run: the paper's proposer, FastSAM-s (a YOLOv8s-seg
network; randomly initialised weights, which cost the same time as trained ones; its class biases are
raised so it returns a full set of masks), with the paper's settings (imgsz 1024, retina masks) on the
CPU, when the 'fastsam' extra is installed. Run it alone: timings on 2 cores vary 2-3x with load.
Prints a table; writes benchmarks/results/fusedwss_speed.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import write_json

from waterseg.sim import Simulator, create_config
from waterseg.stereo import StereoWaterSegmenter, create_pipeline_config

STAGES = ("rectify", "disparity", "rwps", "proposals", "fusion", "outputs")


def frames_for(size: tuple[int, int], n: int) -> tuple[object, list]:
    cfg = create_config("harbour-day", frames=n, seed=1)
    cfg = dataclasses.replace(
        cfg,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(cfg.camera, width=size[0], height=size[1]),
    )
    sim = Simulator(cfg)
    return cfg, [sim.frame(i) for i in range(n)]


def time_pipeline(cfg, frames, preset: str, warmup: int = 5, **overrides) -> dict:
    pipe = create_pipeline_config(preset, rwps={"nominal_height": cfg.camera.height_above_water}, **overrides)
    seg = StereoWaterSegmenter(frames[0].calibration, pipe)
    per: dict[str, list[float]] = {k: [] for k in (*STAGES, "total")}
    for i, f in enumerate(frames):
        t0 = time.perf_counter()
        r = seg.segment(f.left, f.right)
        total = time.perf_counter() - t0
        if i < warmup:
            continue
        for k in STAGES:
            per[k].append(r.timings.get(k, 0.0))
        per["total"].append(total)
    med = {k: 1000 * float(np.median(v)) for k, v in per.items()}
    return {"median_ms": med, "fps": 1000.0 / med["total"], "frames_timed": len(per["total"])}


def time_fastsam(frames, n: int = 8) -> dict | None:
    try:
        import torch
        from ultralytics import YOLO
    except ImportError:
        return None
    os.environ.setdefault("YOLO_OFFLINE", "1")
    tmp = Path(tempfile.mkdtemp(prefix="fastsam_speed_"))
    torch.manual_seed(0)
    model = YOLO("yolov8s-seg.yaml")
    for branch in model.model.model[-1].cv3:
        branch[-1].bias.data.fill_(4.0)
    original = tmp / "random-fastsam-s.pt"
    model.save(str(original))
    from waterseg.appearance import create_proposer
    from waterseg.cli.main import main as cli

    # waterseg never unpickles a checkpoint: the random one is converted once, as a user converts theirs
    path = tmp / "random-fastsam-s.safetensors"
    if cli(["convert", "fastsam", str(original), str(path), "--trust-weights"]) != 0:
        raise SystemExit("error: converting the random FastSAM checkpoint failed")
    prop = create_proposer("fastsam", weights=str(path))  # paper settings: imgsz 1024, conf 0.4, iou 0.9
    ts = []
    for i, f in enumerate(frames[: n + 2]):
        t0 = time.perf_counter()
        p = prop.propose(f.left, f.horizon, 50.0)
        if i >= 2:
            ts.append(time.perf_counter() - t0)
    return {"median_ms": 1000 * float(np.median(ts)), "masks": len(p), "threads": torch.get_num_threads()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--sizes", default="640x480,1280x960")
    ap.add_argument("--presets", default="waterseg,fast")
    ap.add_argument("--no-fastsam", action="store_true")
    args = ap.parse_args()
    rows = []
    print(f"{'size':<10} {'preset':<9} " + " ".join(f"{s:>9}" for s in (*STAGES, "total")) + "    fps")
    for size_s in args.sizes.split(","):
        size = tuple(int(v) for v in size_s.split("x"))
        cfg, frames = frames_for(size, args.frames)  # type: ignore[arg-type]
        for preset in args.presets.split(","):
            r = time_pipeline(cfg, frames, preset)
            r |= {"size": size_s, "preset": preset}
            rows.append(r)
            m = r["median_ms"]
            print(
                f"{size_s:<10} {preset:<9} "
                + " ".join(f"{m[s]:>9.1f}" for s in (*STAGES, "total"))
                + f" {r['fps']:>6.2f}",
                flush=True,
            )
        if not args.no_fastsam:
            fs = time_fastsam(frames)
            if fs is not None:
                fs |= {"size": size_s, "preset": "FastSAM-s proposer alone (paper settings, CPU)"}
                rows.append(fs)
                print(
                    f"{size_s:<10} FastSAM-s proposer alone (imgsz 1024, CPU): {fs['median_ms']:.0f} ms, {fs['masks']} masks"
                )
    path = write_json("fusedwss_speed", {"results": rows, "args": vars(args)})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
