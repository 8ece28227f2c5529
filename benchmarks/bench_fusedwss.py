"""FusedWSS accuracy per condition preset, scored as the FusedWSS paper scores MODD2.

    python benchmarks/bench_fusedwss.py [--frames 200] [--size 640x480] [--presets a,b] [--seed 1]
                                        [--preset waterseg] [--set KEY=VALUE ...] [--keep DIR]
                                        [--name fusedwss]

``--preset mono`` runs the appearance network alone (``waterseg run mono`` on the left frames, its own
horizon from the segmentation) and scores it the same way.

For each simulator preset: the sequence is written in the MODD2 layout (JPEG frames, calibration.yaml
in millimetres, sea edge + obstacle boxes), run through ``waterseg.run.run_stereo`` (what
``waterseg run stereo`` does) with the RWPS-alone and point-prompt variants, and scored with
``waterseg.evaluation.evaluate("modd2", ...)`` (what ``waterseg eval --dataset modd2`` does): mIoU per
episode, without the initialisation frames (--skip-first 5) and without failed frames, and horizon
RMSD per episode. The MODD2 protocol's water is "below the sea edge minus the obstacle boxes"; the
exact per-pixel water IoU from the simulator's labels is reported beside it.

Prints a table; writes benchmarks/results/NAME.json (default fusedwss.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import write_json

from waterseg.classes import Label
from waterseg.config import parse_sets
from waterseg.evaluation import EvalOptions, evaluate
from waterseg.io import read_image, write_image
from waterseg.metrics import binary_iou
from waterseg.run import run, run_options
from waterseg.sim import PRESETS, Simulator, create_config
from waterseg.sim.layouts import _write_modd2_header, write_frame
from waterseg.stereo import create_pipeline_config

VARIANTS = {"FusedWSS": "", "RWPS alone": "variants/rwps", "point prompt": "variants/point"}


def run_preset(
    preset: str,
    frames: int,
    size: tuple[int, int],
    seed: int,
    pipeline: str,
    work: Path,
    sets: dict | None = None,
) -> dict:
    cfg = create_config(preset, frames=frames, seed=seed)
    cfg = dataclasses.replace(
        cfg,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(cfg.camera, width=size[0], height=size[1]),
    )
    root = work / preset / "modd2"
    exact = work / preset / "labels"
    sim = Simulator(cfg)
    t0 = time.perf_counter()
    for i in range(frames):
        f = sim.frame(i)
        if i == 0:
            _write_modd2_header(root, cfg, f)
        write_frame(root, f, "modd2", cfg)
        write_image(exact / f"{i:08d}L.png", f.labels)
    t_sim = time.perf_counter() - t0
    seq = next((root / "video_data").iterdir()).name
    out = work / preset / "pred"
    t0 = time.perf_counter()
    if pipeline == "mono":  # the appearance network alone: `waterseg run mono` on the left frames
        from waterseg.mono import MONO_PRESETS

        left = work / preset / "left" / seq
        left.mkdir(parents=True, exist_ok=True)
        for src in sorted((root / "video_data" / seq / "frames").glob("*L.jpg")):
            (left / src.name).unlink(missing_ok=True)
            (left / src.name).symlink_to(src.resolve())
        mono = dataclasses.replace(MONO_PRESETS["default"], **(sets or {}))
        summary = run(
            "mono",
            run_options("mono", input=str(left.parent), overlays=False, video="none"),
            out,
            mono,
            overwrite=True,
        )
        variants = {"appearance alone": ""}
    else:
        over = dict(sets or {})
        over["rwps"] = {**over.get("rwps", {}), "nominal_height": cfg.camera.height_above_water}
        pipe = create_pipeline_config(pipeline, **over)
        summary = run(
            "stereo",
            run_options("stereo", input=str(root), variants=True, overlays=False, bev=False, video="none"),
            out,
            pipe,
            overwrite=True,
        )
        variants = VARIANTS
    t_run = time.perf_counter() - t0
    res: dict = {
        "preset": preset,
        "frames": frames,
        "size": f"{size[0]}x{size[1]}",
        "seed": seed,
        "pipeline": pipeline,
        "statuses": summary["statuses"],
        "mean_stage_ms": summary["mean_stage_ms"],
        "sim_s": t_sim,
        "run_s": t_run,
    }
    for name, sub in variants.items():
        pred = out / sub if sub else out
        if sub:  # a variant shares the frame's plane, horizon and status: score it with the same log
            shutil.copy(out / "frames.jsonl", pred / "frames.jsonl")
        ev = evaluate("modd2", root, pred, EvalOptions(skip_first=5))["metrics"]
        s = ev["sequences"][seq]
        ious = []
        for i in range(frames):
            gt = read_image(exact / f"{i:08d}L.png")
            m = (
                read_image(pred / ("masks" if pipeline == "mono" else "") / seq / f"{i:08d}L.png")
                == Label.WATER
            )
            ious.append(binary_iou(m, gt == Label.WATER, gt != Label.IGNORE))
        res[name] = {
            "miou_modd2": s["miou"],
            "miou_modd2_without_init": s["miou_without_init"],
            "miou_modd2_without_failed": s["miou_without_failed"],
            "failed_frames": s["failed_frames"],
            "miou_exact": float(np.mean(ious)),
            "miou_exact_without_init": float(np.mean(ious[5:])),
            "horizon_rmsd_px": s.get("horizon_rmsd", float("nan")) if name != "point prompt" else None,
        }
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--preset", default="waterseg", help="stereo pipeline preset, or mono: the appearance network alone"
    )
    ap.add_argument("--keep", type=Path, default=None, help="keep the data and predictions here")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="pipeline override KEY=VALUE")
    ap.add_argument("--name", default="fusedwss", help="results file benchmarks/results/NAME.json")
    args = ap.parse_args()
    sets = parse_sets(args.sets)
    size = tuple(int(v) for v in args.size.split("x"))
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench_fusedwss_"))
    rows = []
    print(
        f"{'preset':<12} {'method':<13} {'mIoU':>6} {'w/o init':>8} {'w/o fail':>8} {'exact':>6} {'hz px':>6}  statuses"
    )
    try:
        for preset in args.presets.split(","):
            r = run_preset(preset, args.frames, size, args.seed, args.preset, work, sets)  # type: ignore[arg-type]
            rows.append(r)
            for name in [*VARIANTS, "appearance alone"]:
                if name not in r:
                    continue
                m = r[name]
                hz = "-" if m["horizon_rmsd_px"] is None else f"{m['horizon_rmsd_px']:.2f}"
                st = (
                    ", ".join(f"{k} {v}" for k, v in r["statuses"].items())
                    if name not in ("RWPS alone", "point prompt")
                    else ""
                )
                print(
                    f"{preset:<12} {name:<13} {m['miou_modd2']:>6.3f} {m['miou_modd2_without_init']:>8.3f} "
                    f"{m['miou_modd2_without_failed']:>8.3f} {m['miou_exact']:>6.3f} {hz:>6}  {st}",
                    flush=True,
                )
            write_json(
                args.name, {"results": rows, "partial": True, "args": vars(args) | {"keep": str(args.keep)}}
            )
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    path = write_json(args.name, {"results": rows, "args": vars(args) | {"keep": str(args.keep)}})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
