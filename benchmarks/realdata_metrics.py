"""Metrics of the published MaSTr1325 prediction samples against their ground truth (real data).

    python benchmarks/realdata_metrics.py [--root ../shared/realdata]

Decodes Mask_N.png (exact MaSTr colours) and Valid_N.png (anti-aliased: nearest colour) and prints the
water IoU and KITTI-road metrics per frame and over the three frames; writes
benchmarks/results/realdata_metrics.json.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import write_json

from waterseg.classes import Label
from waterseg.data import decode_rgb
from waterseg.data.predictions import MASTR_COLORS
from waterseg.io import read_image
from waterseg.metrics import RoadCounts, SegmentationEvaluator, binary_iou, road_counts, road_metrics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--root", default=str(Path(__file__).resolve().parents[2] / "shared" / "realdata"))
    args = ap.parse_args()
    root = Path(args.root) / "mastr1325-samples"
    if not root.is_dir():
        sys.exit(f"{root} not found")
    colors = MASTR_COLORS.astype(np.int32)
    seg = SegmentationEvaluator()
    total = RoadCounts()
    rows = []
    print(f"{'frame':>6} {'water IoU':>9} {'MaxF':>6} {'PRE':>6} {'REC':>6} {'Acc':>6}")
    for n in (10, 50, 120):
        gt = decode_rgb(read_image(root / f"Mask_{n}.png"), colors)
        pred = decode_rgb(read_image(root / f"Valid_{n}.png"), colors, tolerance=255.0)
        iou = binary_iou(pred == Label.WATER, gt == Label.WATER)
        c = road_counts((pred == Label.WATER).astype(float), gt == Label.WATER)
        total += c
        seg.update(pred, gt, str(n))
        m = road_metrics(c).as_dict(percent=True)
        rows.append({"frame": n, "water_iou": iou, **m})
        print(f"{n:>6} {iou:>9.4f} {m['MaxF']:>6.2f} {m['PRE']:>6.2f} {m['REC']:>6.2f} {m['Acc']:>6.2f}")
    allm = road_metrics(total).as_dict(percent=True)
    res = seg.result()
    print(
        f"{'all':>6} {res['water_iou_frame_mean']:>9.4f} {allm['MaxF']:>6.2f} {allm['PRE']:>6.2f} "
        f"{allm['REC']:>6.2f} {allm['Acc']:>6.2f}   (IoU: per-frame mean; road metrics: dataset-wide)"
    )
    print(f"dataset-wide mIoU (obstacle, water, sky): {res['miou_dataset']:.4f}")
    path = write_json("realdata_metrics", {"frames": rows, "road_all": allm, "segmentation": res})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
