"""Where the free space's error comes from, per pipeline and condition preset, on the simulator's exact
truth: the median relative error within 30 m of the free space as the pipeline gives it, of the exact
labels on the plane the pipeline ranged it on (the plane's share; stereo: RWPS's corrected at the
waterlines, where that is on), and of the pipeline's labels on the exact plane
(the labels' share); the median row by which the labels' end of a bearing lies below the exact one's
(positive: lower, nearer); for stereo, SGBM's median disparity error on the water within 40 m (px), and
on the obstacles (inside their outline) where SGBM can measure them (true disparity at least its smallest
plus the waterline correction's margin) and where it cannot (far); and
the median tilt (deg) of the frame's plane and of the plane its free space was ranged on against the true
plane, and the mean horizon RMSD (px) of the two (the horizon of each plane against the true one).

    python benchmarks/bench_free_space_errors.py [--pipelines stereo,lidar] [--presets a,b] [--seeds 901,902]
                                                 [--frames 20] [--stereo-preset waterseg] [--name free_space_errors]

Prints a table and writes benchmarks/results/NAME.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_planner as bp
from _common import machine, write_json

from waterseg.classes import Label
from waterseg.geometry.horizon import horizon_from_plane
from waterseg.geometry.stereo import compute_disparity, create_sgbm_config
from waterseg.metrics.horizon import horizon_reference_points, horizon_rmsd
from waterseg.navigation import free_space
from waterseg.navigation.free_space import END_OBSTACLE
from waterseg.navigation.truth import free_space_errors
from waterseg.navigation.waterline import MEASURABLE_MARGIN_PX
from waterseg.sim import Simulator, create_config

PRESETS_WITH_NEAR = "harbour-day,calm-mirror,overexposed,fog,rain,night"


def _median(a: list[float]) -> float:
    return float(np.median(a)) if a else float("nan")


def _ranging_plane(pipe, res):
    """The plane the frame's free space was ranged on (stereo: RWPS's corrected at the waterlines, where
    that is on), else the frame's plane."""
    nav = getattr(pipe, "navigator", None)
    last = nav.waterline.last_plane if nav is not None else None
    return last if last is not None else res.plane


def run(kind: str, preset: str, seeds: list[int], frames: int) -> dict[str, float | int]:
    out: dict[str, list[float]] = {
        "as_given": [],
        "exact_labels": [],
        "exact_plane": [],
        "rows": [],
        "bias": [],
        "obstacle": [],
        "far_obstacle": [],
        "tilt": [],
        "tilt_ranging": [],
        "horizon": [],
        "horizon_ranging": [],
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
            ranging = _ranging_plane(pipe, res)
            out["exact_labels"] += free_space_errors(free_space(f.labels, ranging, K), truth, 30.0)
            ref = horizon_reference_points(f.horizon, f.labels.shape[1])
            for key, p in (("", res.plane), ("_ranging", ranging)):
                out["tilt" + key].append(float(np.degrees(p.angle_to(f.plane))))
                out["horizon" + key].append(horizon_rmsd(horizon_from_plane(p, K), ref))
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
                # the obstacles' own (inside their outline, where SGBM can measure them, and far beyond)
                inner = (
                    cv2.erode((f.labels == Label.OBSTACLE).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
                )
                inner &= np.isfinite(d)
                edge = sgbm.min_disparity + MEASURABLE_MARGIN_PX
                for key, sel in (("obstacle", f.disparity >= edge), ("far_obstacle", f.disparity < edge)):
                    m = inner & sel & (f.disparity > 0)
                    if m.any():
                        out[key].append(float(np.median(d[m] - f.disparity[m])))
        pipe.close()
    return {
        "bearings": len(out["as_given"]),
        "as_given": _median(out["as_given"]),
        "exact_labels_on_its_plane": _median(out["exact_labels"]),
        "its_labels_on_the_exact_plane": _median(out["exact_plane"]),
        "end_rows_below": _median(out["rows"]),
        "water_disparity_error_px": _median(out["bias"]),
        "obstacle_disparity_error_px": _median(out["obstacle"]),
        "far_obstacle_disparity_error_px": _median(out["far_obstacle"]),
        "plane_tilt_deg": _median(out["tilt"]),
        "ranging_plane_tilt_deg": _median(out["tilt_ranging"]),
        "horizon_rmsd_px": float(np.mean(out["horizon"])) if out["horizon"] else float("nan"),
        "ranging_horizon_rmsd_px": float(np.mean(out["horizon_ranging"])) if out["horizon"] else float("nan"),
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
        f" {'obst px':>8} {'far px':>7} {'tilt deg':>13} {'horizon px':>12}"
    )
    for kind in args.pipelines.split(","):
        for preset in args.presets.split(","):
            r = run(kind, preset, seeds, args.frames)
            rows[f"{kind}/{preset}"] = r
            print(
                f"{kind + '/' + preset:<24} {r['bearings']:>5} {100 * r['as_given']:>8.1f}% "
                f"{100 * r['exact_labels_on_its_plane']:>8.1f}% {100 * r['its_labels_on_the_exact_plane']:>8.1f}% "
                f"{r['end_rows_below']:>6.1f} {r['water_disparity_error_px']:>8.3f}"
                f" {r['obstacle_disparity_error_px']:>8.3f} {r['far_obstacle_disparity_error_px']:>7.3f}"
                f" {r['plane_tilt_deg']:>5.3f}->{r['ranging_plane_tilt_deg']:<6.3f}"
                f" {r['horizon_rmsd_px']:>5.2f}->{r['ranging_horizon_rmsd_px']:<5.2f}",
                flush=True,
            )
    path = write_json(args.name, {"machine": machine(), "args": vars(args), "rows": rows})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
