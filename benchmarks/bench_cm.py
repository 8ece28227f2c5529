"""The camera + LiDAR (CM) networks on simulated data: the paper's four tables, inference time stage by
stage, and training throughput, on this machine's CPU.

    python benchmarks/bench_cm.py [--tables 1,2,3,4] [--seeds 0,1,2] [--train-frames 24] [--val-frames 8]
                                  [--epochs 12] [--preset cpu-small] [--degrade P] [--work DIR]
                                  [--timing-only | --no-timing]

Data (``--split shift``, the default): training sequences of harbour-day, open-sea, dusk and rain,
validation sequences of overexposed, glitter, fog and night (conditions unseen in training), simulated
at 640x320 in the kitti layout (image, LiDAR scan with per-point labels); ``--split mixed`` puts all of
harbour-day, open-sea, overexposed, glitter, fog and night in both splits (other seeds). Every table row trains with the same preset and is scored on the validation split
(``waterseg.train.ablate``). Timing: each 2D network's CM model and image-only twin, randomly
initialised, at 320x640 with 16384 points, batch 1, median of 5 runs after 2 warm-ups, stage by stage.
Prints tables; writes benchmarks/results/cm.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, write_json

PRESETS = ("harbour-day", "open-sea", "overexposed", "glitter", "fog", "night")
#: "shift": train in good conditions, validate in the adverse ones (unseen in training); "mixed": every
#: condition in both splits (the image-only networks saturate there: UNet reached 99.3 % MaxF)
SPLITS = {
    "shift": {
        "train": ("harbour-day", "open-sea", "dusk", "rain"),
        "val": ("overexposed", "glitter", "fog", "night"),
    },
    "mixed": {"train": PRESETS, "val": PRESETS},
}


def make_data(root: Path, n_train: int, n_val: int, seed: int, split_name: str = "shift") -> None:
    from waterseg.sim import create_config, generate, write_sequence

    for split, n, s0 in (("train", n_train, seed), ("val", n_val, seed + 100)):
        for k, preset in enumerate(SPLITS[split_name][split]):
            dst = root / split / preset
            if (dst / "training" / "calib").is_dir() and len(
                list((dst / "training" / "calib").iterdir())
            ) >= n:
                continue
            cfg = create_config(preset, frames=n, seed=s0 + k)
            cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=640, height=320))
            write_sequence(dst, cfg, "kitti", generate(cfg))


def _timing_batch() -> dict:
    import torch

    h, w, n = 320, 640, 16384
    g = torch.Generator().manual_seed(0)
    batch = {
        "image": torch.randn(1, 3, h, w, generator=g),
        "points": torch.cat(
            [
                torch.randn(1, n, 2, generator=g),
                torch.rand(1, n, 1, generator=g) * 50 + 1,
                torch.rand(1, n, 1, generator=g),
            ],
            -1,
        ),
        "pixels": torch.stack(
            [torch.randint(0, w, (1, n), generator=g), torch.randint(0, h, (1, n), generator=g)], -1
        ),
        "valid": torch.ones(1, n, dtype=torch.bool),
    }
    return batch


def timing(preset: str, runs: int = 5) -> list[dict]:
    import torch

    from waterseg.models import CMNet
    from waterseg.train import create_train_config

    torch.set_num_threads(torch.get_num_threads())
    rows = []
    batch = _timing_batch()
    for arch in ("cm-unet", "unet", "cm-fcn", "fcn", "cm-deeplabv3plus", "deeplabv3plus"):
        cfg = create_train_config(preset, arch)
        model = CMNet(cfg.model).eval()
        model.profile = True
        stages: dict[str, list[float]] = {}
        totals = []
        with torch.no_grad():
            for i in range(runs + 2):
                t0 = time.perf_counter()
                model(batch)
                total = time.perf_counter() - t0
                if i >= 2:
                    totals.append(total)
                    for k, v in (model.timings or {}).items():
                        stages.setdefault(k, []).append(v)
        row = {
            "arch": arch,
            "total_ms": 1000 * float(np.median(totals)),
            "min_ms": 1000 * float(np.min(totals)),
            "max_ms": 1000 * float(np.max(totals)),
            "stages_ms": {k: 1000 * float(np.median(v)) for k, v in stages.items()},
            "params_m": sum(p.numel() for p in model.parameters()) / 1e6,
            "threads": torch.get_num_threads(),
        }
        rows.append(row)
        print(
            f"{arch:<18} {row['total_ms']:>8.1f} ms ({row['min_ms']:.0f}-{row['max_ms']:.0f})  "
            + "  ".join(f"{k} {v:.1f}" for k, v in row["stages_ms"].items())
            + f"  ({row['params_m']:.2f} M params)",
            flush=True,
        )
    return rows


def profile(preset: str, arch: str = "cm-unet", runs: int = 3, top: int = 8) -> list[dict]:
    """The torch profiler's heaviest operators (self CPU ms per forward) of ``arch`` on the timing input."""
    import torch
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    from waterseg.models import CMNet
    from waterseg.train import create_train_config

    model = CMNet(create_train_config(preset, arch).model).eval()
    batch = _timing_batch()
    with torch.no_grad():
        for _ in range(2):
            model(batch)
        with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(runs):
                model(batch)
    ops = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)[:top]
    rows = [
        {"op": e.key, "self_ms": e.self_cpu_time_total / 1000 / runs, "calls": e.count // runs} for e in ops
    ]
    total = sum(e.self_cpu_time_total for e in prof.key_averages()) / 1000 / runs
    print(f"{arch} under the profiler: {total:.1f} ms per forward; heaviest operators (self ms per forward):")
    for r in rows:
        print(f"  {r['op']:<32} {r['self_ms']:7.2f}  ({r['calls']} calls)")
    return [{"op": "total", "self_ms": total, "calls": 1}, *rows]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tables", default="1,2,3,4")
    ap.add_argument("--train-frames", type=int, default=24, help="per preset")
    ap.add_argument("--val-frames", type=int, default=8, help="per preset")
    ap.add_argument("--epochs", type=int, default=None)
    ap.add_argument("--preset", default="cpu-small")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--work", type=Path, default=Path(__file__).resolve().parent / "results" / "cm_work")
    ap.add_argument("--timing-only", action="store_true")
    ap.add_argument("--split", default="shift", choices=sorted(SPLITS))
    ap.add_argument("--seeds", default="0", help="train every row once per seed (0,1,2): mean ± std")
    ap.add_argument("--degrade", type=float, default=None, help="camera degradation probability (preset's)")
    ap.add_argument("--no-timing", action="store_true", help="skip the inference timing")
    ap.add_argument("--profile", action="store_true", help="also profile CM-UNet's operators")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    out: dict = {"args": {k: str(v) for k, v in vars(args).items()}}
    prev = RESULTS / "cm.json"
    if prev.is_file():  # a part this run does not redo is kept, with the arguments of the run that made it
        kept = json.loads(prev.read_text())
        parts = (("timing", "profile") if args.no_timing else ()) + (
            ("tables", "data_s") if args.timing_only else ()
        )
        for k in parts:
            if k in kept:
                out[k] = kept[k]
                out[f"{k}_args"] = kept.get(f"{k}_args", kept.get("args"))
    if not args.no_timing:
        print("inference at 320x640 with 16384 points, batch 1, median (min-max) of 5 runs:")
        out["timing"] = timing(args.preset)
        if args.profile:
            out["profile"] = profile(args.preset)
        write_json("cm", out | {"partial": True})
    if not args.timing_only:
        from waterseg.train.ablate import ablate

        t0 = time.perf_counter()
        data = args.work / f"data-{args.split}"
        make_data(data, args.train_frames, args.val_frames, args.seed, args.split)
        out["data_s"] = time.perf_counter() - t0
        over: dict = {"epochs": args.epochs} if args.epochs else {}
        tag = f"runs-{args.split}-{args.preset}"
        if args.degrade is not None:
            over["augment"] = {"degrade": args.degrade}
            tag += f"-degrade{args.degrade:g}"
        # the tables this run does not redo are kept (their arguments were the same but for --tables)
        out["tables"] = {str(k): v for k, v in (kept.get("tables", {}) if prev.is_file() else {}).items()}
        for t in (int(x) for x in args.tables.split(",")):
            res = ablate(t, data, args.work / tag, args.preset, progress=print, seeds=seeds, **over)
            print(res["markdown"], flush=True)
            out["tables"][str(t)] = res["rows"]
            write_json("cm", out | {"partial": True})
    path = write_json("cm", out)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
