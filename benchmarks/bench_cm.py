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
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import write_json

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


def timing(preset: str, runs: int = 5) -> list[dict]:
    import torch

    from waterseg.models import CMNet
    from waterseg.train import create_train_config

    torch.set_num_threads(torch.get_num_threads())
    rows = []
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
            "stages_ms": {k: 1000 * float(np.median(v)) for k, v in stages.items()},
            "params_m": sum(p.numel() for p in model.parameters()) / 1e6,
            "threads": torch.get_num_threads(),
        }
        rows.append(row)
        print(
            f"{arch:<18} {row['total_ms']:>8.1f} ms  "
            + "  ".join(f"{k} {v:.1f}" for k, v in row["stages_ms"].items())
            + f"  ({row['params_m']:.2f} M params)",
            flush=True,
        )
    return rows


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
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    out: dict = {"args": {k: str(v) for k, v in vars(args).items()}}
    if not args.no_timing:
        print("inference at 320x640 with 16384 points, batch 1:")
        out["timing"] = timing(args.preset)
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
        out["tables"] = {}
        for t in (int(x) for x in args.tables.split(",")):
            res = ablate(t, data, args.work / tag, args.preset, progress=print, seeds=seeds, **over)
            print(res["markdown"], flush=True)
            out["tables"][t] = res["rows"]
            write_json("cm", out | {"partial": True})
    path = write_json("cm", out)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
