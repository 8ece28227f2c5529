"""What appearance alone gives on real maritime photos: the offline graph proposer on ../shared/realdata/oasis-dev.

    python benchmarks/bench_appearance_realdata.py [--root ../shared/realdata/oasis-dev] [--method felzenszwalb]

No stereo there, so no plane: per image (122 real photos, 512x384, labels obstacle / water / sky)
- point prompt: the segment under the bottom-centre pixel (the paper's FastSAM-alone baseline), full image;
- horizon crop: the ground-truth horizon (a line fitted to the top of the annotated water, per column)
  crops the image 50 px above it (scaled to the image height), and the segments that touch the bottom
  edge below it are water (the pipeline's no-plane fallback);
- oracle selection: every segment whose majority is water is selected: the best any selection rule could
  do with these segments (the proposer's own ceiling).
Water IoU per image (ignore pixels excluded), mean per type (1 day, 2 adverse weather, 3 night) and
overall; proposer time per image. The learned network's cross-validated rows (from
benchmarks/results/appearance_cv*.json, written by bench_appearance_cv.py) are printed in the same table. Prints a table; writes benchmarks/results/appearance_realdata.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, write_json

from waterseg.appearance import GraphProposer, GraphProposerConfig
from waterseg.classes import Label
from waterseg.data import open_dataset
from waterseg.fusion import fuse, point_prompt
from waterseg.metrics import binary_iou
from waterseg.types import HorizonLine

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "oasis-dev"


def gt_horizon(labels: np.ndarray) -> HorizonLine | None:
    """A line through the top of the annotated water, per column (least squares, trimmed once)."""
    water = labels == Label.WATER
    cols = np.flatnonzero(water.any(axis=0))
    if cols.size < 10:
        return None
    top = np.argmax(water[:, cols], axis=0).astype(float)
    A = np.column_stack([cols, np.ones(cols.size)])
    coef, *_ = np.linalg.lstsq(A, top, rcond=None)
    keep = np.abs(top - A @ coef) < max(3 * np.std(top - A @ coef), 2.0)
    coef, *_ = np.linalg.lstsq(A[keep], top[keep], rcond=None)
    m, c = float(coef[0]), float(coef[1])
    return HorizonLine.from_points((0.0, c), (labels.shape[1] - 1.0, m * (labels.shape[1] - 1) + c))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, default=ROOT)
    ap.add_argument("--method", default="felzenszwalb", choices=["felzenszwalb", "slic"])
    ap.add_argument("--max-width", type=int, default=256)
    args = ap.parse_args()
    if not args.root.is_dir():
        sys.exit(f"{args.root} not found (it lives in ../shared/realdata beside the repository)")
    ds = open_dataset("oasis", args.root)
    prop = GraphProposer(GraphProposerConfig(method=args.method, max_width=args.max_width))
    per_type: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    times = []
    for s in ds:
        gt = s.labels
        assert gt is not None
        valid = gt != Label.IGNORE
        water = gt == Label.WATER
        t0 = time.perf_counter()
        full = prop.propose(s.image)
        times.append(time.perf_counter() - t0)
        hz = gt_horizon(gt)
        margin = 50.0 * s.image.shape[0] / 960.0  # FusedWSS's 50 px at MODD2's 1280x960
        crop = prop.propose(s.image, hz, margin)
        res = {
            "point prompt": point_prompt(full),
            "horizon crop + bottom segments": fuse(None, crop, hz).water,
            "point prompt, horizon crop": point_prompt(crop),
        }
        major = full.overlaps(water) * 2 > full.areas()
        res["oracle selection"] = full.union(major)
        for k, m in res.items():
            iou = binary_iou(m, water, valid)
            per_type[s.sequence][k].append(iou)
            per_type["all"][k].append(iou)
    methods = list(per_type["all"])
    types = [*sorted(t for t in per_type if t != "all"), "all"]
    print(f"{'method':<32} " + " ".join(f"{t:>8}" for t in types))
    table = {}
    for k in methods:
        table[k] = {t: float(np.mean(per_type[t][k])) for t in types}
        print(f"{k:<32} " + " ".join(f"{table[k][t]:>8.3f}" for t in types))
    # the learned network's grouped 5-fold cross-validation (bench_appearance_cv.py), in the same table
    learned = {}
    for name in ("appearance_cv", "appearance_cv_baseline"):
        cv = RESULTS / f"{name}.json"
        if cv.is_file():
            for run, r in json.loads(cv.read_text())["runs"].items():
                sc = r["scores"]
                row = {t if t != "overall" else "all": sc[t]["water_iou"] for t in sc}
                learned[f"learned: {run} (5-fold CV)"] = row
                print(
                    f"{'learned: ' + run:<32} " + " ".join(f"{row.get(t, float('nan')):>8.3f}" for t in types)
                )
    counts = {t: len(per_type[t][methods[0]]) for t in types}
    print("images:", counts, f"proposer median {1000 * np.median(times):.1f} ms per image")
    path = write_json(
        "appearance_realdata",
        {
            "root": str(args.root),
            "proposer": vars(prop.config),
            "water_iou_mean": table,
            "learned_cross_validated": learned,
            "images": counts,
            "proposer_median_ms": 1000 * float(np.median(times)),
        },
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
