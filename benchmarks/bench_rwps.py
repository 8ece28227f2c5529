"""RWPS + NHLE accuracy on simulated sequences, per condition preset, with OpenCV SGBM disparity.

    python benchmarks/bench_rwps.py [--frames 200] [--size 1280x960] [--presets a,b] [--seed 1]

For each preset: horizon RMSD (px; waterseg.metrics.horizon's one definition: the per-frame RMSD against the
true horizon every 8 columns, averaged over frames; the pooled RMSD is kept as ``horizon_rmsd_pooled_px``), median |roll|, |pitch| error
(deg), median |height| error (m), water IoU of the RWPS mask alone, and the share of frames per status,
for the "waterseg" and "fusedwss-paper" RWPS presets on the same disparity. Also a calm-mirror
recovery run (harbour-day with frames 60-120 mirror-calm): the frames until the horizon error is below
3 px again after the calm stretch. Prints a table; writes benchmarks/results/rwps.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import write_json

from waterseg.classes import Label
from waterseg.geometry import compute_disparity, create_sgbm, create_sgbm_config
from waterseg.metrics import binary_iou, horizon_reference_points, horizon_rmsd, rms
from waterseg.sim import PRESETS, Simulator, create_config
from waterseg.stereo import RWPS, create_rwps_config

RWPS_NAMES = ("waterseg", "fusedwss-paper")


def run(preset: str, frames: int, size: tuple[int, int], seed: int, calm_spans=()) -> dict:
    cfg = create_config(preset, frames=frames, seed=seed)
    cond = dataclasses.replace(cfg.condition, calm_spans=tuple(calm_spans)) if calm_spans else cfg.condition
    cfg = dataclasses.replace(
        cfg,
        condition=cond,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(cfg.camera, width=size[0], height=size[1]),
    )
    sim = Simulator(cfg)
    sgbm_cfg = create_sgbm_config("fusedwss-modd2", size[0])
    matcher = create_sgbm(sgbm_cfg)
    trackers = {
        n: RWPS(create_rwps_config(n, nominal_height=cfg.camera.height_above_water)) for n in RWPS_NAMES
    }
    per = {
        n: {"hz": [], "roll": [], "pitch": [], "height": [], "iou": [], "status": [], "t": []}
        for n in RWPS_NAMES
    }
    t_sgbm = []
    for i in range(frames):
        f = sim.frame(i)
        t0 = time.perf_counter()
        disp = compute_disparity(f.left, f.right, matcher=matcher)
        t_sgbm.append(time.perf_counter() - t0)
        water = f.labels == Label.WATER
        for name, tracker in trackers.items():
            t0 = time.perf_counter()
            res = tracker.step_disparity(disp, f.calibration)
            per[name]["t"].append(time.perf_counter() - t0)
            p = per[name]
            p["hz"].append(horizon_rmsd(res.horizon, horizon_reference_points(f.horizon, size[0])))
            p["roll"].append(abs(res.attitude.roll_deg - f.attitude.roll_deg))
            p["pitch"].append(abs(res.attitude.pitch_deg - f.attitude.pitch_deg))
            p["height"].append(abs(res.attitude.height - f.attitude.height))
            p["iou"].append(binary_iou(res.mask, water))
            p["status"].append(res.status.value)
    out = {
        "preset": preset,
        "frames": frames,
        "size": f"{size[0]}x{size[1]}",
        "sgbm_median_s": float(np.median(t_sgbm)),
    }
    for name, p in per.items():
        counts = Counter(p["status"])
        out[name] = {
            "horizon_rmsd_px": float(np.mean(p["hz"])),
            "horizon_rmsd_pooled_px": rms(p["hz"]),
            "roll_err_median_deg": float(np.median(p["roll"])),
            "pitch_err_median_deg": float(np.median(p["pitch"])),
            "height_err_median_m": float(np.median(p["height"])),
            "water_iou_mean": float(np.mean(p["iou"])),
            "status_share": {k: v / frames for k, v in sorted(counts.items())},
            "step_median_s": float(np.median(p["t"])),
            "horizon_px_per_frame": p["hz"],
        }
    return out


def recovery(frames: int, size: tuple[int, int], seed: int) -> dict:
    a, b = frames // 3, 2 * frames // 3
    r = run("harbour-day", frames, size, seed, calm_spans=[(a, b)])
    out = {"calm_span": [a, b], "frames": frames}
    for name in RWPS_NAMES:
        hz = np.array(r[name]["horizon_px_per_frame"])
        bad_in_calm = float(np.mean(hz[a:b] > 3.0))
        after = np.flatnonzero(hz[b:] <= 3.0)
        out[name] = {
            "share_of_calm_frames_over_3px": bad_in_calm,
            "frames_to_recover_after_calm": int(after[0]) if after.size else None,
            "horizon_rmsd_in_calm_px": float(np.mean(hz[a:b])),
            "horizon_rmsd_pooled_in_calm_px": rms(hz[a:b]),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--size", default="1280x960")
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-recovery", action="store_true")
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    rows = []
    print(
        f"{'preset':<12} {'rwps':<15} {'hz px':>6} {'roll':>6} {'pitch':>6} {'h m':>6} {'IoU':>6} status shares"
    )
    for preset in args.presets.split(","):
        r = run(preset, args.frames, size, args.seed)  # type: ignore[arg-type]
        rows.append(r)
        for name in RWPS_NAMES:
            m = r[name]
            shares = ", ".join(f"{k} {v:.2f}" for k, v in m["status_share"].items())
            print(
                f"{preset:<12} {name:<15} {m['horizon_rmsd_px']:>6.2f} {m['roll_err_median_deg']:>6.3f} "
                f"{m['pitch_err_median_deg']:>6.3f} {m['height_err_median_m']:>6.3f} {m['water_iou_mean']:>6.3f} "
                f"{shares}",
                flush=True,
            )
        write_json("rwps", {"results": rows, "partial": True})
    rec = None if args.no_recovery else recovery(args.frames, size, args.seed)  # type: ignore[arg-type]
    if rec:
        print("calm-mirror recovery:", json.dumps({k: v for k, v in rec.items()}))
    path = write_json("rwps", {"results": rows, "recovery": rec, "sgbm": "fusedwss-modd2"})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
