"""The learned appearance network on simulator frames with its horizon prior filled from geometry: the
true horizon, the horizon RWPS tracks from stereo (what the fused preset feeds it), none, and a wrong
prior (5 degrees off: the true horizon rolled 5 degrees about the image centre and moved by the pixels of
a 5 degree pitch). The network must degrade gracefully with a wrong prior, never collapse.

    python benchmarks/bench_appearance_prior.py [--frames 40] [--size 640x480] [--presets a,b] [--seed 21]
                                                [--weights FILE] [--name appearance_prior]

Water IoU per frame (the network's argmax against the simulator's labels), mean over frames, per preset.
Prints a table; writes benchmarks/results/NAME.json (default appearance_prior.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import write_json

from waterseg.classes import Label
from waterseg.metrics import binary_iou
from waterseg.sim import Simulator, create_config
from waterseg.types import HorizonLine

PRESETS = ("harbour-day", "open-sea", "calm-mirror", "fog", "night", "glitter")
PRIORS = ("true", "rwps", "none", "wrong-5deg")


def wrong_prior(h: HorizonLine, width: int, fy: float, deg: float = 5.0) -> HorizonLine:
    """``h`` rolled by ``deg`` about the image centre column and moved down by a ``deg`` pitch."""
    (u0, v0), (u1, v1) = h.endpoints(width)
    uc, vc = (u0 + u1) / 2, (v0 + v1) / 2 + fy * math.tan(math.radians(deg))
    ang = h.angle + math.radians(deg)
    return HorizonLine.from_points((uc, vc), (uc + math.cos(ang) * 100.0, vc + math.sin(ang) * 100.0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--weights", default=None, help="appearance checkpoint (default: the shipped one)")
    ap.add_argument("--name", default="appearance_prior", help="results file benchmarks/results/NAME.json")
    args = ap.parse_args()
    from waterseg.appearance.learned import LearnedSegmenter
    from waterseg.stereo import StereoWaterSegmenter, create_pipeline_config

    w, h = (int(v) for v in args.size.split("x"))
    seg = LearnedSegmenter(args.weights)
    rows = []
    print(f"{'preset':<12} " + " ".join(f"{p:>11}" for p in PRIORS))
    for preset in args.presets.split(","):
        cfg = create_config(preset, frames=args.frames, seed=args.seed)
        cfg = dataclasses.replace(
            cfg,
            lidar=dataclasses.replace(cfg.lidar, enabled=False),
            camera=dataclasses.replace(cfg.camera, width=w, height=h),
        )
        sim = Simulator(cfg)
        pipe = StereoWaterSegmenter(
            sim.calibration,
            create_pipeline_config(
                "waterseg", proposer="none", rwps={"nominal_height": cfg.camera.height_above_water}
            ),
        )
        ious: dict[str, list[float]] = {p: [] for p in PRIORS}
        for i in range(args.frames):
            f = sim.frame(i)
            rw = pipe.segment(f.left, f.right)
            truth = f.labels == Label.WATER
            priors = {
                "true": f.horizon,
                "rwps": rw.horizon,
                "none": None,
                "wrong-5deg": wrong_prior(f.horizon, w, float(sim.K[1, 1])),
            }
            for name, hz in priors.items():
                water = seg.predict(f.left, hz).argmax(-1) == Label.WATER
                ious[name].append(binary_iou(water, truth))
        row = {"preset": preset, "frames": args.frames} | {p: float(np.mean(v)) for p, v in ious.items()}
        rows.append(row)
        print(f"{preset:<12} " + " ".join(f"{row[p]:>11.3f}" for p in PRIORS), flush=True)
    mean = {p: float(np.mean([r[p] for r in rows])) for p in PRIORS}
    print(f"{'mean':<12} " + " ".join(f"{mean[p]:>11.3f}" for p in PRIORS))
    write_json(
        args.name,
        {
            "size": args.size,
            "seed": args.seed,
            "weights": args.weights or "shipped",
            "rows": rows,
            "mean": mean,
        },
    )


if __name__ == "__main__":
    main()
