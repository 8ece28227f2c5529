"""RWPS with a wrong mounting: a grid of true camera heights and mount pitches against a configured 1.0 m,
level camera, on simulated sequences at 640x480 (OpenCV SGBM, the FusedWSS MODD2 settings).

    python benchmarks/bench_mounting.py [--frames 100] [--presets harbour-day,open-sea,dusk]
        [--heights 0.5,1.0,2.0,3.0] [--pitches -6,6] [--seed 21] [--calm-frames 120] [--name mounting]

Per cell (true height, true mount pitch): the frame from which RWPS is locked (status ok), water mIoU of
the whole FusedWSS pipeline (``waterseg`` preset) over all frames, horizon RMSD over all frames (the one
definition: per-frame RMSD against the true horizon, mean over frames), and the final mounting estimate's
errors (height, pitch, roll: the sim's mount roll is 0). "before" is RWPS with the previous start (an
initialisation phase gated by the configured mounting, no learned mounting), on the same disparity.
Then calm-mirror recovery: harbour-day with the middle third mirror-calm, horizon RMSD in the calm
stretch with the learned mounting alone, with an IMU (the hull's attitude) and the learned mount offset,
and with the previous start. Prints tables; writes benchmarks/results/mounting.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import write_json

from waterseg import Attitude
from waterseg.classes import Label
from waterseg.fusion.visual_horizon import VisualHorizon
from waterseg.geometry import compute_disparity, create_sgbm, create_sgbm_config
from waterseg.metrics import binary_iou, horizon_reference_points, horizon_rmsd
from waterseg.sim import Simulator, create_config
from waterseg.stereo import RWPS, StereoWaterSegmenter, create_pipeline_config, create_rwps_config

CONFIGURED_HEIGHT = 1.0
SIZE = (640, 480)


def _sim(preset: str, frames: int, seed: int, height: float, pitch: float, calm=()) -> Simulator:
    cfg = create_config(preset, frames=frames, seed=seed)
    cond = dataclasses.replace(cfg.condition, calm_spans=tuple(calm)) if calm else cfg.condition
    cfg = dataclasses.replace(
        cfg,
        condition=cond,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(
            cfg.camera, width=SIZE[0], height=SIZE[1], height_above_water=height, mount_pitch_deg=pitch
        ),
    )
    return Simulator(cfg)


def _lock(statuses: list[str]) -> int | None:
    """The first frame from which three frames in a row are locked (ok)."""
    for i in range(len(statuses) - 2):
        if all(s == "ok" for s in statuses[i : i + 3]):
            return i
    return None


def cell(preset: str, frames: int, seed: int, height: float, pitch: float) -> dict:
    sim = _sim(preset, frames, seed, height, pitch)
    matcher = create_sgbm(create_sgbm_config("fusedwss-modd2", SIZE[0]))
    first = sim.frame(0)
    seg = StereoWaterSegmenter(
        first.calibration, create_pipeline_config("waterseg", rwps={"nominal_height": CONFIGURED_HEIGHT})
    )
    before = RWPS(
        create_rwps_config("waterseg", nominal_height=CONFIGURED_HEIGHT, start="init", mounting_window=0)
    )
    out: dict = {"preset": preset, "height": height, "pitch_deg": pitch, "frames": frames}
    st, st_b, iou, hz, hz_b, step_s = [], [], [], [], [], []
    for i in range(frames):
        f = sim.frame(i) if i else first
        disp = compute_disparity(f.left, f.right, matcher=matcher)
        t0 = time.perf_counter()
        res = seg.step_disparity(f.left, disp, id=str(i))
        step_s.append(time.perf_counter() - t0)
        ref = horizon_reference_points(f.horizon, SIZE[0])
        st.append(res.stages["rwps"])
        iou.append(binary_iou(res.water, f.labels == Label.WATER, f.labels != Label.IGNORE))
        hz.append(horizon_rmsd(res.horizon, ref))
        rb = before.step_disparity(disp, f.calibration)
        st_b.append(rb.status.value)
        hz_b.append(horizon_rmsd(rb.horizon, ref))
    m = seg.rwps.mounting
    out.update(
        lock_frame=_lock(st),
        water_miou=float(np.mean(iou)),
        horizon_rmsd_px=float(np.mean(hz)),
        mounting={
            "height_err_m": None if m is None else m.height - height,
            "pitch_err_deg": None if m is None else m.pitch_deg - pitch,
            "roll_err_deg": None if m is None else m.roll_deg,
        },
        before={"lock_frame": _lock(st_b), "horizon_rmsd_px": float(np.mean(hz_b))},
        step_median_ms=1000 * float(np.median(step_s)),
    )
    return out


def calm(
    frames: int,
    seed: int,
    height: float = 1.4,
    pitch: float = 3.0,
    appearance: bool = True,
    appearance_weights: str | None = None,
) -> dict:
    """harbour-day, the middle third mirror-calm; the camera 1.4 m up and tilted 3 deg (configured: 1.0 m
    level); an IMU on the hull (the camera's attitude minus the mount) in one of the runs."""
    a, b = frames // 3, 2 * frames // 3
    sim = _sim("harbour-day", frames, seed, height, pitch, calm=[(a, b)])
    matcher = create_sgbm(create_sgbm_config("fusedwss-modd2", SIZE[0]))
    runs = {
        "learned mounting": (create_rwps_config("waterseg", nominal_height=CONFIGURED_HEIGHT), False),
        "IMU + learned mount offset": (
            create_rwps_config("waterseg", nominal_height=CONFIGURED_HEIGHT),
            True,
        ),
        "before (configured nominal)": (
            create_rwps_config("waterseg", nominal_height=CONFIGURED_HEIGHT, start="init", mounting_window=0),
            False,
        ),
        "fusedwss-paper": (create_rwps_config("fusedwss-paper", nominal_height=CONFIGURED_HEIGHT), False),
    }
    segmenter = None
    if appearance and importlib.util.find_spec("torch") is not None:
        from waterseg.appearance.learned import create_segmenter

        # the learned network's water-sky boundary as the fallback plane's attitude (RWPS horizon_hint;
        # what the `fused` stereo preset does)
        segmenter = create_segmenter(appearance_weights)
        runs["learned mounting + appearance horizon"] = runs["learned mounting"]
    trackers = {k: RWPS(c) for k, (c, _) in runs.items()}
    hz: dict[str, list[float]] = {k: [] for k in runs}
    used: list[bool] = []
    last = None
    visual = VisualHorizon()
    use_prior = create_pipeline_config("fused").learned.use_prior  # as the fused preset feeds the network
    for i in range(frames):
        f = sim.frame(i)
        disp = compute_disparity(f.left, f.right, matcher=matcher)
        imu = Attitude.from_degrees(f.attitude.roll_deg, f.attitude.pitch_deg - pitch, 0.0)
        ref = horizon_reference_points(f.horizon, SIZE[0])
        hint = None
        if segmenter is not None:  # as the fused preset does it (StereoWaterSegmenter)
            prob = segmenter.predict(f.left, last if use_prior else None)
            tracker = trackers["learned mounting + appearance horizon"]
            hint = visual.observe(
                prob.argmax(axis=2).astype(np.uint8), disp, f.calibration.baseline, tracker.nominal_plane.d
            )
        for k, (_, use_imu) in runs.items():
            with_hint = k.endswith("appearance horizon")
            r = trackers[k].step_disparity(
                disp, f.calibration, imu if use_imu else None, horizon_hint=hint if with_hint else None
            )
            hz[k].append(horizon_rmsd(r.horizon, ref))
            if with_hint:
                last = r.horizon if r.source in ("fit", "previous") else None  # no prior from a guess
                used.append(r.nominal == "appearance")
                if r.ok:
                    visual.confirm(r.horizon, SIZE[0])
    out: dict = {"calm_span": [a, b], "frames": frames, "height": height, "pitch_deg": pitch}
    if used:
        out["appearance_horizon_frames"] = {
            "calm": int(np.sum(used[a:b])),
            "textured": int(np.sum(used[:a]) + np.sum(used[b:])),
        }
    for k, v in hz.items():
        arr = np.array(v)
        out[k] = {
            "horizon_rmsd_calm_px": float(arr[a:b].mean()),
            "horizon_rmsd_textured_px": float(np.concatenate([arr[:a], arr[b:]]).mean()),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--presets", default="harbour-day,open-sea,dusk")
    ap.add_argument("--heights", default="0.5,1.0,2.0,3.0", help="true heights at a level mount (m)")
    ap.add_argument("--pitches", default="-6,6", help="true mount pitches at 1.4 m (deg)")
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--calm-frames", type=int, default=120, help="0: no calm-mirror run")
    ap.add_argument("--name", default="mounting", help="results file benchmarks/results/NAME.json")
    ap.add_argument("--calm-only", action="store_true", help="only the calm-mirror run (no grid)")
    ap.add_argument(
        "--calm-seed", default=None, help="the calm run's seed(s), comma list (default: --seed + 100)"
    )
    ap.add_argument(
        "--appearance-weights", default=None, help="appearance network (.pt / .onnx; default shipped)"
    )
    ap.add_argument("--no-appearance", action="store_true", help="no appearance-horizon row")
    args = ap.parse_args()
    cells = [(float(h), 0.0) for h in args.heights.split(",") if h] + [
        (1.4, float(p)) for p in args.pitches.split(",") if p
    ]
    rows: list[dict] = []
    if args.calm_only:
        args.presets = ""
    head = f"{'preset':<12} {'h m':>4} {'pitch':>5} | {'lock':>4} {'mIoU':>6} {'hz px':>6} {'dh cm':>6} {'dp deg':>6} {'dr deg':>6} | {'before lock':>11} {'hz px':>6}"
    print(head, flush=True)
    for k, preset in enumerate(p for p in args.presets.split(",") if p):
        for h, p in cells:
            r = cell(preset, args.frames, args.seed + k, h, p)
            rows.append(r)
            m = r["mounting"]
            print(
                f"{preset:<12} {h:>4.1f} {p:>5.1f} | {_i(r['lock_frame']):>4} {r['water_miou']:>6.3f} "
                f"{r['horizon_rmsd_px']:>6.2f} {100 * m['height_err_m']:>6.1f} {m['pitch_err_deg']:>6.2f} "
                f"{m['roll_err_deg']:>6.2f} | {_i(r['before']['lock_frame']):>11} {r['before']['horizon_rmsd_px']:>6.2f}",
                flush=True,
            )
            write_json(args.name, {"cells": rows, "partial": True, "configured_height": CONFIGURED_HEIGHT})
    if not args.calm_frames:
        path = write_json(args.name, {"cells": rows, "configured_height": CONFIGURED_HEIGHT})
        print(f"wrote {path}")
        return
    seeds = [int(v) for v in args.calm_seed.split(",")] if args.calm_seed else [args.seed + 100]
    by_seed: dict[int, dict] = {}
    for seed in seeds:
        rec = calm(
            args.calm_frames,
            seed,
            appearance=not args.no_appearance,
            appearance_weights=args.appearance_weights,
        )
        rec["seed"] = seed
        by_seed[seed] = rec
        print(
            f"calm-mirror stretch {rec['calm_span']} (seed {seed}, camera {rec['height']} m, mount {rec['pitch_deg']} deg):"
        )
        for k, v in rec.items():
            if isinstance(v, dict) and "horizon_rmsd_calm_px" in v:
                print(
                    f"  {k:<38} calm {v['horizon_rmsd_calm_px']:6.2f} px, textured {v['horizon_rmsd_textured_px']:5.2f} px"
                )
        if "appearance_horizon_frames" in rec:
            print(f"  frames whose fallback took the appearance horizon: {rec['appearance_horizon_frames']}")
        write_json(
            args.name, {"cells": rows, "calm": by_seed[seeds[0]], "calm_by_seed": by_seed, "partial": True}
        )
    rec = by_seed[seeds[0]]
    if len(seeds) > 1:
        print(f"over seeds {seeds}, calm stretch horizon RMSD px (mean / worst):")
        for k in (k for k, v in rec.items() if isinstance(v, dict) and "horizon_rmsd_calm_px" in v):
            vals = [by_seed[s][k]["horizon_rmsd_calm_px"] for s in seeds]
            print(f"  {k:<38} {np.mean(vals):6.2f} / {np.max(vals):6.2f}")
    path = write_json(
        args.name,
        {"cells": rows, "calm": rec, "calm_by_seed": by_seed, "configured_height": CONFIGURED_HEIGHT},
    )
    print(f"wrote {path}")


def _i(x: int | None) -> str:
    return "-" if x is None else str(x)


if __name__ == "__main__":
    main()
