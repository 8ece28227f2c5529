"""What the planner outputs' navigator costs a stereo frame, replayed: the stereo pipeline (the core
``waterseg`` preset) runs over 640x480 simulator frames once, each frame's ``Navigator.update`` call (the
labels, the obstacle pixels, the plane, the stereo points and the rectified pair the obstacles' disparity
is refined against) is recorded, and the calls are then replayed in a fresh process, a fresh navigator each
round: the best round's mean per frame, for the whole update and for its parts (each timed by wrapping the
function the navigator calls). The same recorded calls replayed on an earlier commit (``--against REV``,
checked out with ``git worktree``) time the two on the same inputs, one process after the other, round by
round alternating. One thread, no pipeline around it: the navigator's own CPU time, not the step's wall
time (the step overlaps it with the next frame's matching; ``bench_stereo_ab.py`` times that).

    python benchmarks/bench_stereo_navigation.py [--presets harbour-day,fog] [--frames 20] [--rounds 7]
                                                 [--against REV] [--name stereo_navigation]

Prints a table and writes benchmarks/results/NAME.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import checkout, machine, short_revision, write_json

#: the replay, run as ``python -c CHILD CALLS ROUNDS`` with the code to time on PYTHONPATH; prints JSON
CHILD = r"""
import functools, json, pickle, sys, time
import waterseg.navigation.navigator as nav
import waterseg.navigation.tracking as tracking
calls = pickle.load(open(sys.argv[1], "rb"))
parts = {}
def timed(owner, name, key):
    f = getattr(owner, name, None)
    if f is None:
        return
    @functools.wraps(f)
    def g(*a, **k):
        t0 = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            parts[key] = parts.get(key, 0.0) + time.perf_counter() - t0
    setattr(owner, name, g)
for name in ("depth_ranges", "split_by_depth", "rejoin_fragments", "obstacle_components",
             "measure_obstacles", "_obstacle_points"):
    timed(nav, name, name)
timed(tracking.Tracker, "update", "tracker")
best, best_parts = None, {}
for _ in range(int(sys.argv[2])):
    parts.clear()
    navigator = nav.Navigator()
    t0 = time.perf_counter()
    for args, kwargs in calls:
        navigator.update(*args, **kwargs)
    ms = (time.perf_counter() - t0) / len(calls) * 1000
    if best is None or ms < best:
        best, best_parts = ms, {k: v / len(calls) * 1000 for k, v in parts.items()}
print(json.dumps({"update_ms": best, "parts_ms": best_parts}))
"""


def _record(presets: list[str], frames: int, path: Path) -> int:
    """Run the stereo pipeline over the presets' frames (seed 1), recording each Navigator.update call."""
    import waterseg.navigation.navigator as nav
    from waterseg.sim import Simulator, create_config
    from waterseg.stereo.pipeline import StereoWaterSegmenter, create_pipeline_config
    from waterseg.types import Frame

    calls = []
    orig = nav.Navigator.update

    def record(self, *args, **kwargs):
        calls.append((args, kwargs))
        return orig(self, *args, **kwargs)

    nav.Navigator.update = record  # type: ignore[method-assign]
    try:
        for preset in presets:
            cfg = create_config(preset, frames=frames, seed=1)
            cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=640, height=480))
            sim = Simulator(cfg)
            first = sim.frame(0)
            pcfg = create_pipeline_config("waterseg", rwps={"nominal_height": cfg.camera.height_above_water})
            pipe = StereoWaterSegmenter(first.calibration, pcfg)
            for i in range(frames):
                f = sim.frame(i)
                pipe.step(Frame(f.left, f.right))
            pipe.close()
    finally:
        nav.Navigator.update = orig  # type: ignore[method-assign]
    with open(path, "wb") as fh:
        pickle.dump(calls, fh)
    return len(calls)


def _replay(calls: Path, rounds: int, src: Path | None) -> dict:
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src) + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(calls), str(rounds)], env=env, capture_output=True, text=True
    )
    if out.returncode:
        raise SystemExit(f"error: the replay failed:\n{out.stderr.strip()}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", default="harbour-day,fog")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=7, help="replays per pass (the best counts)")
    ap.add_argument("--passes", type=int, default=3, help="passes, alternating the commits")
    ap.add_argument("--against", help="an earlier commit to replay the same calls on")
    ap.add_argument("--name", default="stereo_navigation")
    args = ap.parse_args()
    against = short_revision(args.against) if args.against else None
    with tempfile.TemporaryDirectory() as tmp:
        calls = Path(tmp) / "calls.pkl"
        n = _record(args.presets.split(","), args.frames, calls)
        runs: dict[str, list[dict]] = {"this checkout": []}
        if against is None:
            for _ in range(args.passes):
                runs["this checkout"].append(_replay(calls, args.rounds, None))
        else:
            runs[against] = []
            with checkout(against, Path(tmp) / "against") as src:
                for k in range(args.passes):
                    order = [(against, src), ("this checkout", None)]
                    for label, where in order if k % 2 == 0 else order[::-1]:
                        runs[label].append(_replay(calls, args.rounds, where))
    rows = {}
    print(
        f"{n} recorded frames ({args.presets}, seed 1, 640x480); the best of {args.rounds} replays, per frame"
    )
    print(f"| code | Navigator.update ms | {' | '.join(PARTS)} |")
    print("|---|---:|" + "---:|" * len(PARTS))
    for label, passes in runs.items():
        best = min(passes, key=lambda r: r["update_ms"])
        rows[label] = {"update_ms": best["update_ms"], "passes_ms": [r["update_ms"] for r in passes], **best}
        cells = " | ".join(f"{best['parts_ms'].get(p, float('nan')):.2f}" for p in PARTS)
        print(f"| {label} | {best['update_ms']:.2f} | {cells} |")
    path = write_json(args.name, {"machine": machine(), "args": vars(args), "frames": n, "results": rows})
    print(f"wrote {path}")


PARTS = (
    "depth_ranges",
    "split_by_depth",
    "rejoin_fragments",
    "obstacle_components",
    "measure_obstacles",
    "tracker",
    "_obstacle_points",
)

if __name__ == "__main__":
    main()
