"""The obstacle tracker's settings against the simulator's exact instances, on recorded detections: each
pipeline runs once over the seeds and presets (the obstacles it hands its tracker each frame, and which true
instance each of them shows), then the tracker alone is replayed on those detections with each variant of
its settings. Identity switches per 100 frames (CLEAR-MOT's IDSW, as ``bench_planner.py`` counts them) and
the instance-track matches (how much of the truth the reported tracks cover: a setting that reports tracks
later trades matches for switches) for each variant, on the benchmark's seeds and off them.

    python benchmarks/bench_tracking.py [--pipelines stereo] [--stereo-preset waterseg]
                                        [--presets harbour-day,...] [--seeds 901-912] [--frames 20]
                                        [--bench-seeds 901,902]
                                        [--variant gate_sigmas=4] [--variant gate_sigmas=4,gate_fraction=0.2]
                                        [--name tracking]

Every variant is one set of ``navigation.track`` settings (KEY=VALUE, comma-separated); the defaults are
always the first row. The detections do not depend on the tracker (nothing it says feeds back into the
segmentation or the measurement), so replaying it gives the numbers a whole run with those settings gives.
Prints a table and writes benchmarks/results/NAME.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_planner
from _common import write_json

from waterseg.navigation.config import TrackConfig
from waterseg.navigation.tracking import Tracker
from waterseg.navigation.truth import IdentityCounter, instance_ranges, match_obstacles
from waterseg.sim import PRESETS, Simulator, create_config

#: the presets whose identity switches the planner goal counts ("the harbour presets")
HARBOUR = [name for name, (cfg, *_rest) in PRESETS.items() if cfg.kind == "harbour"]


def _seeds(text: str) -> list[int]:
    """``901,902`` or ``901-912`` (or both, comma-separated)."""
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
    return out


def record(kind: str, preset: str, seed: int, frames: int, size: tuple[int, int]) -> list[dict[str, Any]]:
    """One sequence's frames: the obstacles ``kind``'s pipeline handed its tracker, the frame interval, and
    the true instance (of those in the water) each obstacle shows."""
    cfg = create_config(preset, frames=frames, seed=seed)
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=size[0], height=size[1]))
    sim = Simulator(cfg)
    shots = [sim.frame(i) for i in range(frames)]
    pipe = bench_planner._pipeline(kind, shots[0], cfg.camera, True)
    seen: dict[str, Any] = {}
    original = Tracker.update

    def spy(self: Tracker, obstacles: list, dt: float | None = None) -> Any:
        seen["obstacles"], seen["dt"] = list(obstacles), dt
        return original(self, obstacles, dt)

    out = []
    Tracker.update = spy  # type: ignore[method-assign]
    try:
        for f in shots:
            seen.clear()
            res = pipe.step(bench_planner._frame(kind, f))
            in_water = [i for i, v in f.instance_info.items() if v.in_water]
            truth = instance_ranges(f.instances, f.depth, sim.K, f.plane, in_water, bench_planner.MIN_AREA)
            match = match_obstacles(res.obstacles, res.labels, f.instances, list(truth))
            out.append({"obstacles": seen.get("obstacles", []), "dt": seen.get("dt"), "match": match})
    finally:
        Tracker.update = original  # type: ignore[method-assign]
        pipe.close()
    return out


def replay(frames: list[dict[str, Any]], config: TrackConfig) -> tuple[int, int]:
    """(identity switches, instance-track matches) of a fresh tracker with ``config`` on one sequence."""
    tracker = Tracker(config)
    ids = IdentityCounter()
    for f in frames:
        tracks = tracker.update(f["obstacles"], f["dt"])
        cand: dict[int, list[int]] = {}
        for t in tracks:
            if t.obstacle_id in f["match"]:
                cand.setdefault(f["match"][t.obstacle_id], []).append(t.id)
        ids.update(cand)
    return ids.switches, ids.matches


def _variant(text: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, _, value = item.partition("=")
        out[key.strip()] = bench_planner._value(value)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pipelines", default="stereo")
    ap.add_argument("--stereo-preset", default="waterseg")
    ap.add_argument("--presets", default=",".join(HARBOUR))
    ap.add_argument("--seeds", default="901-912")
    ap.add_argument("--bench-seeds", default="901,902", help="the planner benchmark's own seeds")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--variant", action="append", default=[], metavar="KEY=VALUE[,KEY=VALUE]")
    ap.add_argument("--name", default="tracking")
    args = ap.parse_args()
    bench_planner.STEREO_PRESET[0] = args.stereo_preset
    size = (int(args.size.split("x")[0]), int(args.size.split("x")[1]))
    seeds, bench = _seeds(args.seeds), set(_seeds(args.bench_seeds))
    variants = [{}] + [_variant(v) for v in args.variant]
    configs = [TrackConfig(**v) for v in variants]  # a bad setting fails before the long recording
    rows: dict[str, Any] = {}
    for kind in args.pipelines.split(","):
        recorded = []
        t0 = time.perf_counter()
        for preset in args.presets.split(","):
            for seed in seeds:
                recorded.append((preset, seed, record(kind, preset, seed, args.frames, size)))
        print(f"# {kind}: {len(recorded)} sequences recorded in {time.perf_counter() - t0:.0f} s", flush=True)
        for v, cfg in zip(variants, configs, strict=True):
            tot = {"bench": [0, 0, 0], "off": [0, 0, 0]}
            per_preset: dict[str, list[int]] = {}
            for preset, seed, frames in recorded:
                sw, mt = replay(frames, cfg)
                t = tot["bench" if seed in bench else "off"]
                t[0], t[1], t[2] = t[0] + sw, t[1] + mt, t[2] + len(frames)
                p = per_preset.setdefault(preset, [0, 0, 0])
                p[0], p[1], p[2] = p[0] + sw, p[1] + mt, p[2] + len(frames)
            label = ",".join(f"{k}={val}" for k, val in v.items()) or "defaults"
            name = f"{kind} ({args.stereo_preset})" if kind == "stereo" else kind
            rows[f"{name}/{label}"] = {
                "pipeline": name,
                "settings": v,
                **{
                    key: {
                        "id_switches": s,
                        "matches": m,
                        "frames": n,
                        "id_switches_per_100": 100 * s / n if n else float("nan"),
                    }
                    for key, (s, m, n) in tot.items()
                },
                "per_preset": {
                    p: {"id_switches": s, "matches": m, "frames": n} for p, (s, m, n) in per_preset.items()
                },
            }
    print(
        f"| pipeline | settings | IDSW/100, seeds {args.bench_seeds} | matches | IDSW/100, the other seeds | matches |"
    )
    print("|---|---|---:|---:|---:|---:|")
    for key, r in rows.items():
        b, o = r["bench"], r["off"]
        print(
            f"| {r['pipeline']} | {key.split('/', 1)[1]} | {b['id_switches_per_100']:.2f} ({b['id_switches']}/{b['frames']}) "
            f"| {b['matches']} | {o['id_switches_per_100']:.2f} ({o['id_switches']}/{o['frames']}) | {o['matches']} |"
        )
    path = write_json(args.name, {"args": vars(args), "results": rows})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
