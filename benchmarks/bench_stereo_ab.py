"""The stereo step of this checkout against an earlier commit, on the same host state: the two run
alternately, each in its own process, so a host whose speed drifts slows both alike.

    python benchmarks/bench_stereo_ab.py --against REV [--preset fused] [--runs 4] [--frames 40]
                                         [--weights FILE --backend onnx] [--name stereo_ab]

``REV`` is checked out with ``git worktree`` into a temporary folder (removed at the end) and imported
from there (``PYTHONPATH``). Each run: 640x480 harbour-day simulator frames (seed 1) held in memory, 5
warm-up frames; SGBM alone over the frames, then ``StereoWaterSegmenter.step`` over them (the preset,
nominal height from the simulator), handed the frame and the next one first (``prefetch``) as the run
loop does where the commit's pipeline has it; the run's numbers are the step's mean per frame (its
throughput: work started for the next frame moves time between steps), SGBM alone's median, and their
ratio; SGBM alone runs once before the steps and once after them (a host whose speed drifts moves it
with the steps), and the run's CPU time a frame, both cores together (the work, whatever the order).
A fingerprint of every frame's labels and water probability (rounded to 1e-4) says
whether the two commits give the same results. Prints a table; writes benchmarks/results/NAME.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ROOT, checkout, short_revision, write_json

CHILD = r"""
import dataclasses, hashlib, json, os, sys, time
import numpy as np
from waterseg.geometry import compute_disparity, create_sgbm, create_sgbm_config
from waterseg.sim import Simulator, create_config
from waterseg.stereo import StereoWaterSegmenter, create_pipeline_config
preset, n, learned = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3])
cfg = create_config("harbour-day", frames=n, seed=1)
cfg = dataclasses.replace(cfg, lidar=dataclasses.replace(cfg.lidar, enabled=False))
sim = Simulator(cfg)
frames = [sim.frame(i) for i in range(n)]
pipe = create_pipeline_config(preset, rwps={"nominal_height": cfg.camera.height_above_water}, **learned)
seg = StereoWaterSegmenter(sim.calibration, pipe)
matcher = create_sgbm(create_sgbm_config(pipe.sgbm, cfg.camera.width))
step, sgbm, stages, h = [], [], {}, hashlib.sha1()
def sgbm_alone():  # a pass of SGBM alone over the frames, before the steps and after them
    for i, f in enumerate(frames):
        t0 = time.perf_counter()
        compute_disparity(f.left, f.right, matcher=matcher)
        if i >= 5:
            sgbm.append(time.perf_counter() - t0)
sgbm_alone()
from waterseg.types import Frame
seq = [Frame(f.left, right=f.right, id=str(i)) for i, f in enumerate(frames)]
ahead = hasattr(seg, "prefetch")  # as the run loop does: the frame stepped and the next one
for i, fr in enumerate(seq):
    if i == 5:
        cpu0 = os.times()
    if ahead:
        seg.prefetch(fr)
        if i + 1 < len(seq):
            seg.prefetch(seq[i + 1])
    t1 = time.perf_counter()
    out = seg.step(fr)
    t2 = time.perf_counter()
    h.update(out.labels.tobytes())
    h.update(np.round(out.water_prob, 4).tobytes())
    if i >= 5:
        step.append(t2 - t1)
        for k, v in (out.timings or {}).items():
            stages.setdefault(k, []).append(v)
cpu1 = os.times()
seg.close()
sgbm_alone()
print(json.dumps({
    "cpu_ms": 1000 * (cpu1.user + cpu1.system - cpu0.user - cpu0.system) / len(step),
    "step_ms": 1000 * float(np.mean(step)), "sgbm_ms": 1000 * float(np.median(sgbm)),
    "ratio": float(np.mean(step) / np.median(sgbm)), "fingerprint": h.hexdigest(),
    "stages_ms": {k: 1000 * float(np.median(v)) for k, v in stages.items()},
}))
"""


def _run(src: Path, preset: str, frames: int, learned: dict) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src))
    out = subprocess.run(
        [sys.executable, "-c", CHILD, preset, str(frames), json.dumps(learned)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--against", required=True, help="the earlier commit (any git revision)")
    ap.add_argument("--preset", default="fused")
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--weights", help="the appearance network file both commits run (e.g. an ONNX export)")
    ap.add_argument("--backend", help="its backend (auto, torch, onnx, openvino)")
    ap.add_argument("--name", default="stereo_ab", help="results file benchmarks/results/NAME.json")
    args = ap.parse_args()
    chosen = {"weights": args.weights, "backend": args.backend}
    learned = {"learned": {k: v for k, v in chosen.items() if v}} if any(chosen.values()) else {}
    rev = short_revision(args.against)
    with tempfile.TemporaryDirectory() as tmp, checkout(rev, Path(tmp) / "before") as before:
        runs: dict[str, list[dict]] = {"before": [], "now": []}
        for i in range(args.runs):
            for label, src in (("before", before), ("now", ROOT / "src")):
                r = _run(src, args.preset, args.frames, learned)
                runs[label].append(r)
                print(
                    f"run {i + 1} {label:6s} step {r['step_ms']:6.1f} ms, SGBM {r['sgbm_ms']:5.1f} ms, "
                    f"{r['ratio']:.2f}x, CPU {r['cpu_ms']:5.1f} ms a frame",
                    flush=True,
                )
    rows = {}
    for label, rs in runs.items():
        rows[label] = {
            "step_ms": float(np.median([r["step_ms"] for r in rs])),
            "sgbm_ms": float(np.median([r["sgbm_ms"] for r in rs])),
            "cpu_ms": float(np.median([r["cpu_ms"] for r in rs])),
            "ratio": float(np.median([r["ratio"] for r in rs])),
            "ratio_range": [min(r["ratio"] for r in rs), max(r["ratio"] for r in rs)],
            "fingerprints": sorted({r["fingerprint"] for r in rs}),
            "stages_ms": {
                k: float(np.median([r["stages_ms"].get(k, np.nan) for r in rs])) for k in rs[0]["stages_ms"]
            },
        }
    same = rows["before"]["fingerprints"] == rows["now"]["fingerprints"]
    print(
        f"\n| code | step ms | SGBM alone ms | x SGBM (median, range over {args.runs} runs) | CPU ms a frame |"
    )
    print("|---|---:|---:|---|---:|")
    for label, name in (("before", rev), ("now", "this checkout")):
        r = rows[label]
        lo, hi = r["ratio_range"]
        print(
            f"| {name} | {r['step_ms']:.1f} | {r['sgbm_ms']:.1f} | {r['ratio']:.2f}x ({lo:.2f}-{hi:.2f}) "
            f"| {r['cpu_ms']:.1f} |"
        )
    print(f"\nsame labels and probabilities on every frame: {'yes' if same else 'NO'}")
    write_json(args.name, {"args": vars(args) | {"against": rev}, "rows": rows, "same_results": same})


if __name__ == "__main__":
    main()
