"""What one stereo setting costs, paired in one process: two StereoWaterSegmenters, one with the setting as
given and one with it changed, step the same frames alternately (the order swapped every frame), so a host
whose speed drifts slows both alike. Each frame's step time and its ``outputs`` stage are paired, and the
median of the differences is the cost. Whether the two give the same labels is reported too.

``--run-loop``: each pipeline steps a whole round as ``waterseg run`` does (a Frame, the next one handed
ahead with ``prefetch``, so the next frame's network and proposals run beside this one's fusion and
outputs), the rounds ordered given, changed, changed, given, ...; the cost is the median of the rounds'
paired ratios of frames/s (round by round, the same place in the order). This is what a run's frames/s
sees; the alternating mode above is a step's own cost on the critical path.

    python benchmarks/bench_stereo_setting_cost.py [--set navigation.waterline_correction=false]
                                                   [--preset waterseg] [--frames 40] [--rounds 3]
                                                   [--run-loop] [--name stereo_setting_cost]

640x480 harbour-day simulator frames (seed 1), the first 5 of each round left out. Prints a table and
writes benchmarks/results/NAME.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine, write_json

from waterseg.sim import Simulator, create_config
from waterseg.stereo import StereoWaterSegmenter, create_pipeline_config
from waterseg.types import Frame

WARMUP = 5


def _value(text: str) -> bool | int | float | str:
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _changed(cfg, dotted: str, value):
    head, _, rest = dotted.partition(".")
    if not rest:
        return dataclasses.replace(cfg, **{head: value})
    return dataclasses.replace(cfg, **{head: _changed(getattr(cfg, head), rest, value)})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", default="navigation.waterline_correction=false", help="KEY=VALUE (dotted)")
    ap.add_argument("--preset", default="waterseg")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--run-loop", action="store_true", help="whole rounds stepped as a run does (prefetch)")
    ap.add_argument("--name", default="stereo_setting_cost")
    args = ap.parse_args()
    key, _, text = args.set.partition("=")
    cfg = create_config("harbour-day", frames=args.frames, seed=1)
    cfg = dataclasses.replace(
        cfg,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(cfg.camera, width=640, height=480),
    )
    sim = Simulator(cfg)
    frames = [sim.frame(i) for i in range(args.frames)]
    given = create_pipeline_config(args.preset, rwps={"nominal_height": cfg.camera.height_above_water})
    pipes = {
        "given": StereoWaterSegmenter(frames[0].calibration, given),
        "changed": StereoWaterSegmenter(frames[0].calibration, _changed(given, key, _value(text))),
    }
    if args.run_loop:
        row = _run_loop(pipes, frames, args.rounds)
        path = write_json(args.name, {"machine": machine(), "args": vars(args), "result": row})
        print(f"wrote {path}")
        return
    step: dict[str, list[float]] = {k: [] for k in pipes}
    outputs: dict[str, list[float]] = {k: [] for k in pipes}
    same = True
    for _ in range(args.rounds):
        for p in pipes.values():
            p.reset()
        for i, f in enumerate(frames):
            order = ("given", "changed") if i % 2 else ("changed", "given")
            labels = {}
            for k in order:
                t0 = time.perf_counter()
                r = pipes[k].segment(f.left, f.right)
                dt = time.perf_counter() - t0
                labels[k] = r.labels
                if i >= WARMUP:
                    step[k].append(dt * 1e3)
                    outputs[k].append(r.timings["outputs"] * 1e3)
            same &= bool(np.array_equal(labels["given"], labels["changed"]))
    for p in pipes.values():
        p.close()
    row = {
        "step_ms": {k: float(np.median(v)) for k, v in step.items()},
        "outputs_ms": {k: float(np.median(v)) for k, v in outputs.items()},
        "paired_step_cost_ms": float(np.median(np.subtract(step["given"], step["changed"]))),
        "paired_outputs_cost_ms": float(np.median(np.subtract(outputs["given"], outputs["changed"]))),
        "frames_paired": len(step["given"]),
        "same_labels": same,
    }
    print(f"| {'pipeline':<28} | step ms (median) | outputs stage ms (median) |")
    print("|---|---:|---:|")
    print(
        f"| {args.preset + ' as given':<28} | {row['step_ms']['given']:.2f} | {row['outputs_ms']['given']:.2f} |"
    )
    print(
        f"| {'with ' + args.set:<28} | {row['step_ms']['changed']:.2f} | {row['outputs_ms']['changed']:.2f} |"
    )
    print(
        f"paired over {row['frames_paired']} frames: the setting as given costs {row['paired_step_cost_ms']:+.2f} ms "
        f"a step ({row['paired_outputs_cost_ms']:+.2f} ms of outputs); the same labels: {'yes' if same else 'no'}"
    )
    path = write_json(args.name, {"machine": machine(), "args": vars(args), "result": row})
    print(f"wrote {path}")


def _run_loop(pipes: dict, sim_frames: list, rounds: int) -> dict:
    """Whole rounds, each pipeline stepping every frame as a run does, ordered given/changed/changed/given..."""
    frames = [Frame(f.left, f.right) for f in sim_frames]
    fps: dict[str, list[float]] = {k: [] for k in pipes}
    labels: dict[str, list[np.ndarray]] = {k: [] for k in pipes}
    for p in pipes.values():  # warm: the first frames' imports and allocations
        for f in frames[:WARMUP]:
            p.step(f)
    for r in range(2 * rounds):
        k = ("given", "changed")[(r + r // 2) % 2]  # given, changed, changed, given, given, ...
        p = pipes[k]
        p.reset()
        t0 = time.perf_counter()
        out = []
        for i, f in enumerate(frames):
            if i + 1 < len(frames):
                p.prefetch(frames[i + 1])
            out.append(p.step(f).labels)
        fps[k].append(len(frames) / (time.perf_counter() - t0))
        labels[k] = out
    for p in pipes.values():
        p.close()
    same = all(np.array_equal(a, b) for a, b in zip(labels["given"], labels["changed"], strict=True))
    ratios = np.divide(fps["given"], fps["changed"])
    row = {
        "fps": {k: float(np.median(v)) for k, v in fps.items()},
        "fps_rounds": fps,
        "given_over_changed": float(np.median(ratios)),
        "ratio_rounds": ratios.tolist(),
        "same_labels": same,
    }
    print("| pipeline | frames/s (median of rounds) | rounds |")
    print("|---|---:|---|")
    for k in pipes:
        print(f"| {k} | {row['fps'][k]:.2f} | {', '.join(f'{v:.1f}' for v in fps[k])} |")
    print(
        f"as given / changed: {row['given_over_changed']:.3f}x frames/s (paired rounds "
        f"{', '.join(f'{v:.3f}' for v in ratios)}); the same labels: {'yes' if same else 'no'}"
    )
    return row


if __name__ == "__main__":
    main()
