"""How well the cross-validation's networks fit the photos they trained on, beside their held-out scores:

    python benchmarks/bench_appearance_fit.py --runs baseline,cpu-nobal,cpu-512,cpu-512-50ep

For each run (a work folder of ``bench_appearance_cv.py`` under ``--work``) and each finished fold, the fold's
last checkpoint predicts the fold's own training photos (the other four folds', without augmentation and
without a prior, at the training size) and is scored as the held-out photos are (water IoU per image, mIoU
pooled, obstacle recall, water-edge error). A network that cannot fit its training photos to the issue's
held-out bars (0.98 water IoU, 0.95 mIoU) will not reach them on photos it has not seen: the gap between the
two columns is generalisation, the gap to 1 on the training photos is fit (capacity, schedule, augmentation,
label noise). Nothing is trained. Prints a table, writes benchmarks/results/appearance_fit.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, write_json
from appearance_report import TYPES, fold_scores

from waterseg.config import from_dict
from waterseg.train.appearance import AppearanceTrainConfig, load_labelled
from waterseg.train.appearance_cv import score_predictions


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", default="../shared/realdata/oasis-dev")
    ap.add_argument("--runs", default="baseline,cpu-nobal,cpu-512,cpu-512-50ep")
    ap.add_argument("--work", default=str(RESULTS / "appearance_cv"))
    ap.add_argument("--name", default="appearance_fit")
    args = ap.parse_args()

    import numpy as np
    import torch

    from waterseg.models.appearance import AppearanceNet
    from waterseg.models.checkpoint import load_checkpoint
    from waterseg.train.appearance import predict_items

    root = Path(args.root)
    if not root.is_dir():
        sys.exit(f"bench_appearance_fit: {root} not found (the oasis-dev photos)")
    items = load_labelled([("oasis", root)])
    by_id = {it.id: it for it in items}
    results: dict[str, dict] = {}
    for run in [r.strip() for r in args.runs.split(",") if r.strip()]:
        work = Path(args.work) / run
        folds_file = work / "folds.json"
        if not folds_file.is_file():
            print(f"{run}: no {folds_file}, skipped", file=sys.stderr)
            continue
        folds = json.loads(folds_file.read_text())["folds"]
        preds, gts, types = [], [], []
        done_folds = []
        for fdir in sorted(work.glob("fold-*")):
            f = int(fdir.name.split("-")[1])
            if not (fdir / "done.json").is_file():
                continue
            ck = load_checkpoint(fdir / "last.pt")
            cfg = from_dict(AppearanceTrainConfig, json.loads(ck["train_config"]))
            model = AppearanceNet(cfg.model)
            model.load_state_dict(ck["model"])
            train = [by_id[i] for i, k in folds.items() if k != f and i in by_id]
            probs = predict_items(model, train, cfg, use_prior=False, device=torch.device("cpu"))
            preds += [p.argmax(-1).astype(np.uint8) for p in probs]
            gts += [it.labels for it in train]
            types += [it.group for it in train]
            done_folds.append(f)
            print(f"{run} fold {f}: {len(train)} training photos scored", file=sys.stderr)
        if not done_folds:
            continue
        fit = score_predictions(preds, gts, types)
        # the held-out scores of the same folds, frame-weighted (as the report's fold-subset rows)
        heldout = fold_scores(work, {f"fold-{f}" for f in done_folds})["scores"]
        results[run] = {"folds": done_folds, "train_photos": fit, "held_out": heldout}

    print(
        "| run | folds | photos | water IoU day | adverse | night | all | mIoU | obstacle recall | water edge px |"
    )
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    for run, r in results.items():
        for what, s in (("trained on", r["train_photos"]), ("held out", r["held_out"])):
            print(
                f"| {run} | {len(r['folds'])} | {what} | "
                + " | ".join(f"{s[t]['water_iou']:.3f}" for t, _ in TYPES)
                + f" | {s['overall']['miou']:.3f} | {s['overall']['obstacle_recall']:.3f}"
                + f" | {s['overall']['water_edge_px']:.1f} |"
            )
    write_json(args.name, {"runs": results, "root": str(root)})


if __name__ == "__main__":
    main()
