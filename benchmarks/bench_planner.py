"""The planner outputs against the simulator's exact truth, per pipeline, over unseen seeds and every
condition preset: obstacle range error by band (median / 90th percentile, relative), free-space range error
per bearing, track identity switches per 100 frames, detection F1 inside the danger zone, and what the
outputs cost (each pipeline's step with them on and off, interleaved on the same frames).

    python benchmarks/bench_planner.py [--presets a,b] [--seeds 901,902] [--frames 30] [--size 640x480]
                                       [--nav-set free_space_points=false]
                                       [--stereo-set refine_ranges.enabled=false] [--no-timing]
                                       [--name planner]

Mono runs with an IMU horizon (the simulator's true one), the camera's height and its field of view: its
ranges come from the water contact. Stereo runs the core install's `waterseg` preset (`--stereo-preset fused`: the
default with the nn extra, the appearance network judging the segments), LiDAR the shipped CM network, told
the simulated LiDAR's scan pattern (its ``coverage``: a region its beams cross that gave none back is water
to the planner; ``--no-lidar-coverage``: not told).
Prints a table and writes benchmarks/results/planner.json.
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

from waterseg.navigation import free_space
from waterseg.navigation.truth import (
    IdentityCounter,
    RangeBands,
    free_space_errors,
    instance_ranges,
    match_obstacles,
)
from waterseg.sim import PRESETS, Simulator, create_config
from waterseg.types import Frame

PIPELINES = ("stereo", "lidar", "mono")
MIN_AREA = 30


#: the stereo preset the benchmark runs (--stereo-preset; default: the one `waterseg run stereo` runs here)
STEREO_PRESET = ["waterseg"]
#: navigation settings (--nav-set KEY=VALUE) given to every pipeline with navigation on
NAV_SET: dict[str, object] = {}
#: stereo pipeline settings (--stereo-set a.b=VALUE), nested as create_pipeline_config takes them
STEREO_SET: dict[str, object] = {}
#: whether each pipeline's step is also timed with the outputs off (--no-timing: the scores alone)
TIMED = [True]
#: whether the LiDAR pipeline is told the simulated LiDAR's scan pattern (--no-lidar-coverage: not)
LIDAR_COVERAGE = [True]


def _value(text: str) -> object:
    """A --*-set value: true / false, an int, a float or else the text."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if low.lstrip("-").isdigit():
        return int(low)
    try:
        return float(low)
    except ValueError:
        return text.strip()  # a name, e.g. rejoin=obstacles


def _pipeline(kind: str, first, cam, navigation: bool, lidar=None):
    nav = {"enabled": navigation, **(NAV_SET if navigation else {})}
    if kind == "stereo":
        from waterseg.stereo.pipeline import StereoWaterSegmenter, create_pipeline_config

        cfg = create_pipeline_config(
            STEREO_PRESET[0], rwps={"nominal_height": cam.height_above_water}, navigation=nav, **STEREO_SET
        )
        return StereoWaterSegmenter(first.calibration, cfg)
    if kind == "lidar":
        from waterseg.lidar.pipeline import LidarCameraWaterSegmenter, LidarPipelineConfig
        from waterseg.navigation import NavigationConfig

        coverage = None
        if LIDAR_COVERAGE[0] and lidar is not None:
            from waterseg.lidar.coverage import LidarCoverage

            coverage = LidarCoverage(
                lidar.beams, lidar.vfov_deg, lidar.azimuth_step_deg, lidar.min_range, lidar.max_range
            )
        cfg = LidarPipelineConfig(navigation=NavigationConfig(**nav), coverage=coverage)
        return LidarCameraWaterSegmenter.from_config(cfg, first.lidar_calibration)
    from waterseg.mono import MonoPipelineConfig, MonoWaterSegmenter
    from waterseg.navigation import NavigationConfig

    return MonoWaterSegmenter(
        MonoPipelineConfig(
            camera_height_m=cam.height_above_water,
            hfov_deg=cam.hfov_deg,
            navigation=NavigationConfig(**nav),
        )
    )


def _frame(kind: str, f) -> Frame:
    if kind == "stereo":
        return Frame(f.left, f.right)
    if kind == "lidar":
        return Frame(f.left, points=f.points)
    return Frame(f.left, horizon=f.horizon)


class Score:
    """One pipeline's scores, pooled over sequences."""

    def __init__(self) -> None:
        self.ranges = RangeBands()
        self.free30: list[float] = []
        self.free50: list[float] = []
        self.switches = 0
        self.track_matches = 0
        self.frames = 0
        self.tp = self.fp = self.fn = 0
        self.evidence: dict[str, int] = {}

    def add(self, res, f, K, truth_fs, ids: IdentityCounter, danger: float) -> None:
        in_water = [i for i, v in f.instance_info.items() if v.in_water]
        true_rng = instance_ranges(f.instances, f.depth, K, f.plane, in_water, MIN_AREA)
        match = match_obstacles(res.obstacles, res.labels, f.instances, list(true_rng))
        for o in res.obstacles:
            if o.id in match and o.distance_m is not None:
                self.ranges.add(o.distance_m, true_rng[match[o.id]])
                self.evidence[o.evidence or "none"] = self.evidence.get(o.evidence or "none", 0) + 1
        found = {match[o.id] for o in res.obstacles if o.id in match and not o.static}
        for i, r in true_rng.items():
            if r <= danger:
                if i in found:
                    self.tp += 1
                else:
                    self.fn += 1
        for o in res.obstacles:
            near = o.distance_m is not None and o.distance_m <= danger and not o.static
            if near and o.id not in match:
                self.fp += 1
        self.free30 += free_space_errors(res.free_space, truth_fs, 30.0)
        self.free50 += free_space_errors(res.free_space, truth_fs, 50.0)
        if res.tracks is not None:
            cand: dict[int, list[int]] = {}
            for t in res.tracks:
                if t.obstacle_id in match:
                    cand.setdefault(match[t.obstacle_id], []).append(t.id)
            ids.update(cand)
        self.frames += 1

    def summary(self) -> dict:
        f1 = 2 * self.tp / max(1, 2 * self.tp + self.fp + self.fn) * 100
        pct = lambda a, q: float(np.percentile(a, q)) if a else float("nan")  # noqa: E731
        return {
            "range_error": self.ranges.summary(),
            "free_space_error_30m": {
                "n": len(self.free30),
                "median": pct(self.free30, 50),
                "p90": pct(self.free30, 90),
            },
            "free_space_error_50m": {
                "n": len(self.free50),
                "median": pct(self.free50, 50),
                "p90": pct(self.free50, 90),
            },
            "id_switches": self.switches,
            "track_matches": self.track_matches,
            "frames": self.frames,
            "id_switches_per_100": 100 * self.switches / max(1, self.frames),
            "danger": {"tp": self.tp, "fp": self.fp, "fn": self.fn, "f1": f1},
            "evidence": self.evidence,
        }


def run(preset: str, seed: int, frames: int, size, kinds, scores, timing) -> None:
    cfg = create_config(preset, frames=frames, seed=seed)
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=size[0], height=size[1]))
    sim = Simulator(cfg)
    frames_ = [sim.frame(i) for i in range(frames)]
    K = sim.K
    for kind in kinds:
        on = _pipeline(kind, frames_[0], cfg.camera, True, cfg.lidar)
        off = _pipeline(kind, frames_[0], cfg.camera, False, cfg.lidar) if TIMED[0] else None
        ids = IdentityCounter()
        sc = scores.setdefault((kind, preset), Score())
        t_on = t_off = 0.0
        for i, f in enumerate(frames_):
            fr = _frame(kind, f)
            pairs = ((on, True), (off, False)) if i % 2 else ((off, False), (on, True))
            for pipe, is_on in pairs if off is not None else ((on, True),):
                t0 = time.perf_counter()
                res = pipe.step(fr)
                dt = time.perf_counter() - t0
                if is_on:
                    t_on += dt
                    truth_fs = free_space(f.labels, f.plane, K)
                    sc.add(res, f, K, truth_fs, ids, 15.0)
                else:
                    t_off += dt
        sc.switches += ids.switches
        sc.track_matches += ids.matches
        for p in (on, off) if off is not None else (on,):
            p.close()
        tm = timing.setdefault(kind, [0.0, 0.0])
        tm[0] += t_on
        tm[1] += t_off


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--seeds", default="901,902")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--pipelines", default=",".join(PIPELINES))
    ap.add_argument(
        "--stereo-preset",
        default="waterseg",
        help="the stereo preset (waterseg: the core install's; fused: the default with the nn extra)",
    )
    ap.add_argument(
        "--nav-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a top-level navigation setting (bool, int or float) for every pipeline, e.g. free_space_points=false",
    )
    ap.add_argument(
        "--stereo-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a stereo pipeline setting, dotted (bool, int or float), e.g. refine_ranges.enabled=false",
    )
    ap.add_argument(
        "--no-timing",
        action="store_true",
        help="the scores alone: no run with the outputs off to time against",
    )
    ap.add_argument(
        "--no-lidar-coverage",
        action="store_true",
        help="the LiDAR pipeline without the simulated LiDAR's scan pattern (no region cleared for its beams)",
    )
    ap.add_argument("--name", default="planner")
    args = ap.parse_args()
    TIMED[0] = not args.no_timing
    LIDAR_COVERAGE[0] = not args.no_lidar_coverage
    STEREO_PRESET[0] = args.stereo_preset
    for item in args.nav_set:
        key, _, value = item.partition("=")
        NAV_SET[key.strip()] = _value(value)
    for item in args.stereo_set:
        key, _, value = item.partition("=")
        *parents, leaf = key.strip().split(".")
        node: dict[str, object] = STEREO_SET
        for name in parents:
            child = node.setdefault(name, {})
            assert isinstance(child, dict)
            node = child
        node[leaf] = _value(value)
    size = tuple(int(v) for v in args.size.split("x"))
    kinds = args.pipelines.split(",")
    scores: dict = {}
    timing: dict = {}
    for preset in args.presets.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            t0 = time.perf_counter()
            run(preset, seed, args.frames, size, kinds, scores, timing)
            print(f"# {preset} seed {seed}: {time.perf_counter() - t0:.0f} s", flush=True)
    rows = {f"{k}/{p}": s.summary() for (k, p), s in scores.items()}
    pooled = {}
    for kind in kinds:
        tot = Score()
        for (k, _p), s in scores.items():
            if k != kind:
                continue
            for band, e in s.ranges.errors.items():
                tot.ranges.errors[band] += e
            tot.free30 += s.free30
            tot.free50 += s.free50
            tot.switches += s.switches
            tot.track_matches += s.track_matches
            tot.frames += s.frames
            tot.tp, tot.fp, tot.fn = tot.tp + s.tp, tot.fp + s.fp, tot.fn + s.fn
            for e, n in s.evidence.items():
                tot.evidence[e] = tot.evidence.get(e, 0) + n
        pooled[kind] = tot.summary()
        on, off = timing[kind]
        pooled[kind]["step_ms_on"] = 1000 * on / max(1, tot.frames)
        pooled[kind]["step_ms_off"] = 1000 * off / max(1, tot.frames) if TIMED[0] else float("nan")
    hdr = f"{'pipeline':<8} {'range 0-15':>11} {'15-50':>11} {'0-50':>11} {'50+':>11} {'free<=30':>11} {'free<=50':>11} {'IDSW/100':>8} {'danger F1':>10} {'ms on/off':>11}"
    print(hdr)
    for kind, s in pooled.items():
        r = s["range_error"]
        cell = lambda d: f"{100 * d['median']:.1f}/{100 * d['p90']:.1f}"  # noqa: E731
        print(
            f"{kind:<8} {cell(r['0-15']):>11} {cell(r['15-50']):>11} {cell(r['0-50']):>11} {cell(r['50+']):>11} "
            f"{cell(s['free_space_error_30m']):>11} {cell(s['free_space_error_50m']):>11} "
            f"{s['id_switches_per_100']:>8.2f} {s['danger']['f1']:>10.1f} "
            f"{s['step_ms_on']:>5.1f}/{s['step_ms_off']:<5.1f}"
        )
    harbour = {
        kind: sum(
            s["id_switches"]
            for key, s in rows.items()
            if key.startswith(kind + "/") and PRESETS[key.split("/")[1]][0].kind == "harbour"
        )
        for kind in kinds
    }
    path = write_json(
        args.name,
        {
            "machine": machine(),
            "args": vars(args),
            "pooled": pooled,
            "per_preset": rows,
            "harbour_id_switches": harbour,
        },
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
