"""Where the free space's error comes from, per pipeline and condition preset, on the simulator's exact
truth: the median relative error within 30 m of the free space as the pipeline gives it, of the exact
labels on the pipeline's water plane (the plane's share), and of the pipeline's labels on the exact plane
(the labels' share); the median row by which the labels' end of a bearing lies below the exact one's
(positive: lower, nearer); and, for stereo, SGBM's median disparity error on the water within 40 m (px).

    python benchmarks/bench_free_space_errors.py [--pipelines stereo,lidar] [--presets a,b] [--seeds 901,902]
                                                 [--frames 20] [--stereo-preset waterseg] [--name free_space_errors]

Prints a table and writes benchmarks/results/NAME.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_planner as bp
from _common import machine, write_json

from waterseg.classes import Label
from waterseg.geometry.stereo import compute_disparity, create_sgbm_config
from waterseg.navigation import free_space
from waterseg.navigation.free_space import END_OBSTACLE
from waterseg.navigation.truth import free_space_errors
from waterseg.sim import Simulator, create_config

PRESETS_WITH_NEAR = "harbour-day,calm-mirror,overexposed,fog,rain,night"


def _median(a: list[float]) -> float:
    return float(np.median(a)) if a else float("nan")


def run(kind: str, preset: str, seeds: list[int], frames: int) -> dict[str, float | int]:
    out: dict[str, list[float]] = {
        "as_given": [],
        "exact_labels": [],
        "exact_plane": [],
        "rows": [],
        "bias": [],
    }
    for seed in seeds:
        cfg = create_config(preset, frames=frames, seed=seed)
        cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=640, height=480))
        sim = Simulator(cfg)
        K = sim.K
        first = sim.frame(0)
        pipe = bp._pipeline(kind, first, cfg.camera, True)
        sgbm = create_sgbm_config(pipe.config.sgbm, 640) if kind == "stereo" else None
        for i in range(frames):
            f = sim.frame(i)
            res = pipe.step(bp._frame(kind, f))
            truth = free_space(f.labels, f.plane, K)
            if res.plane is None or res.labels.shape != f.labels.shape:
                continue
            out["as_given"] += free_space_errors(res.free_space, truth, 30.0)
            out["exact_labels"] += free_space_errors(free_space(f.labels, res.plane, K), truth, 30.0)
            theirs = free_space(res.labels, f.plane, K)
            out["exact_plane"] += free_space_errors(theirs, truth, 30.0)
            assert truth.pixels is not None and theirs.pixels is not None
            ok = (
                np.isfinite(truth.ranges_m)
                & (truth.ranges_m <= 30.0)
                & (truth.ends == END_OBSTACLE)
                & np.isfinite(theirs.pixels[:, 1])
            )
            out["rows"] += list((theirs.pixels[ok, 1] - truth.pixels[ok, 1]).astype(float))
            if sgbm is not None:
                d = compute_disparity(f.left, f.right, sgbm)
                water = (f.labels == Label.WATER) & (f.depth < 40.0) & np.isfinite(d)
                out["bias"].append(float(np.median(d[water] - f.disparity[water])))
        pipe.close()
    return {
        "bearings": len(out["as_given"]),
        "as_given": _median(out["as_given"]),
        "exact_labels_on_its_plane": _median(out["exact_labels"]),
        "its_labels_on_the_exact_plane": _median(out["exact_plane"]),
        "end_rows_below": _median(out["rows"]),
        "water_disparity_error_px": _median(out["bias"]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pipelines", default="stereo,lidar")
    ap.add_argument("--presets", default=PRESETS_WITH_NEAR)
    ap.add_argument("--seeds", default="901,902")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--stereo-preset", default="waterseg")
    ap.add_argument("--name", default="free_space_errors")
    args = ap.parse_args()
    bp.STEREO_PRESET[0] = args.stereo_preset
    seeds = [int(s) for s in args.seeds.split(",")]
    rows = {}
    print(
        f"{'pipeline/preset':<24} {'n':>5} {'as given':>9} {'exact lab':>9} {'exact pl':>9} {'rows':>6} {'bias px':>8}"
    )
    for kind in args.pipelines.split(","):
        for preset in args.presets.split(","):
            r = run(kind, preset, seeds, args.frames)
            rows[f"{kind}/{preset}"] = r
            print(
                f"{kind + '/' + preset:<24} {r['bearings']:>5} {100 * r['as_given']:>8.1f}% "
                f"{100 * r['exact_labels_on_its_plane']:>8.1f}% {100 * r['its_labels_on_the_exact_plane']:>8.1f}% "
                f"{r['end_rows_below']:>6.1f} {r['water_disparity_error_px']:>8.3f}",
                flush=True,
            )
    path = write_json(args.name, {"machine": machine(), "args": vars(args), "rows": rows})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
