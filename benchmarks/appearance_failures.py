"""Known failure cases of the appearance network, as pictures: the held-out frames of the grouped
cross-validation where each fold's model did worst (water IoU), with ground truth beside the prediction.

    python benchmarks/appearance_failures.py [--work benchmarks/results/appearance_cv/cpu] [--worst 6]

Needs the finished folds of ``bench_appearance_cv.py`` (their ``last.pt`` files). Writes
docs/images/appearance_failures.jpg (rows: image | ground truth | prediction) and
benchmarks/results/appearance_failures.json (every held-out frame's water IoU).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, write_json

from waterseg.io import write_image
from waterseg.metrics import water_iou
from waterseg.models.appearance import AppearanceNet
from waterseg.models.checkpoint import load_checkpoint
from waterseg.train.appearance import create_appearance_config, load_labelled, predict_items
from waterseg.viz import label_text, overlay_labels

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "oasis-dev"
DOCS = Path(__file__).resolve().parents[1] / "docs" / "images"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, default=ROOT)
    ap.add_argument("--work", type=Path, default=RESULTS / "appearance_cv" / "cpu")
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--worst", type=int, default=6)
    args = ap.parse_args()
    items = load_labelled([("oasis", args.root)])
    folds = json.loads((args.work / "folds.json").read_text())["folds"]
    cfg = create_appearance_config(args.preset)
    scored = []
    for f in sorted(set(folds.values())):
        ck = args.work / f"fold-{f}" / "last.pt"
        if not ck.is_file():
            continue
        model = AppearanceNet(cfg.model)
        model.load_state_dict(load_checkpoint(ck)["model"])
        test = [it for it in items if folds[it.id] == f]
        for it, p in zip(test, predict_items(model, test, cfg), strict=True):
            pred = p.argmax(-1).astype(np.uint8)
            scored.append((water_iou(pred, it.labels), it, pred))
    scored.sort(key=lambda t: t[0])
    rows = []
    for iou, it, pred in scored[: args.worst]:
        a = label_text(it.image, it.id.split(":")[-1])
        b = label_text(overlay_labels(it.image, it.labels, 0.5), "ground truth")
        c = label_text(overlay_labels(it.image, pred, 0.5), f"prediction, water IoU {iou:.3f}")
        rows.append(np.hstack([cv2.resize(x, (320, 240), interpolation=cv2.INTER_AREA) for x in (a, b, c)]))
    if rows:
        write_image(DOCS / "appearance_failures.jpg", np.vstack(rows), jpeg_quality=85)
    write_json("appearance_failures", {"water_iou": {it.id: iou for iou, it, _ in scored}})
    for iou, it, _ in scored[: args.worst]:
        print(f"{it.id}: water IoU {iou:.3f}")


if __name__ == "__main__":
    main()
