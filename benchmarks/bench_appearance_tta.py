"""Inference size and mirror-image averaging (test-time augmentation) on the held-out oasis-dev photos.

    python benchmarks/bench_appearance_tta.py --run cpu [--sizes 384x288,512x384]

Takes the fold checkpoints a cross-validation run left (``bench_appearance_cv.py``, in
``benchmarks/results/appearance_cv/<run>/fold-*/last.pt``) and scores each on its own held-out photos
through ``waterseg.appearance.create_segmenter`` (the path `run mono` takes), at each inference size, with
and without ``tta`` (the mean with the mirror image's output, :class:`~waterseg.appearance.learned.
FlipAveraged`). No training: the folds must exist. Prints a table and writes
benchmarks/results/appearance_tta.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, write_json

from waterseg.appearance.learned import create_segmenter
from waterseg.train.appearance import load_labelled
from waterseg.train.appearance_cv import score_predictions

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "oasis-dev"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, default=ROOT)
    ap.add_argument("--run", default="cpu", help="a cross-validation run under --work")
    ap.add_argument("--work", type=Path, default=RESULTS / "appearance_cv")
    ap.add_argument("--sizes", default="384x288,512x384", help="inference sizes WxH (multiples of 32)")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--name", default="appearance_tta")
    args = ap.parse_args()
    if not args.root.is_dir():
        sys.exit(f"{args.root} not found (it lives in ../shared/realdata beside the repository)")
    wdir = args.work / args.run
    if not (wdir / "folds.json").is_file():
        sys.exit(f"{wdir}/folds.json not found: run bench_appearance_cv.py --runs {args.run} first")
    folds = json.loads((wdir / "folds.json").read_text())["folds"]
    ckpts = sorted(wdir.glob("fold-*/last.pt"))
    if not ckpts:
        sys.exit(f"no fold checkpoints in {wdir}")
    items = load_labelled([("oasis", args.root)])
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    preds: dict[str, list[np.ndarray]] = {}
    ms: dict[str, list[float]] = {}
    scored = []
    for ck in ckpts:
        f = int(ck.parent.name.split("-")[1])
        test = [it for it in items if folds[it.id] == f]
        scored += test
        for size in sizes:
            for tta in (False, True):
                key = f"{size[0]}x{size[1]}" + (" + mirror" if tta else "")
                seg = create_segmenter(ck, size=size, threads=args.threads, tta=tta)  # type: ignore[arg-type]
                seg.predict(test[0].image)  # builds the optimised graph outside the timing
                for it in test:
                    t0 = time.perf_counter()
                    p = seg.predict(it.image)
                    ms.setdefault(key, []).append(1000 * (time.perf_counter() - t0))
                    preds.setdefault(key, []).append(p.argmax(axis=2).astype(np.uint8))
        print(f"{ck.parent.name}: {len(test)} photos", flush=True)
    gts, types = [it.labels for it in scored], [it.group for it in scored]
    rows = {}
    print(
        f"{'inference':22s} {'day':>6s} {'adv':>6s} {'night':>6s} {'all':>6s} {'mIoU':>6s} {'obst':>6s} {'edge':>6s} {'ms':>6s}"
    )
    for key, p in preds.items():
        s = score_predictions(p, gts, types)
        rows[key] = {"scores": s, "median_ms": float(np.median(ms[key]))}
        o = s["overall"]
        print(
            f"{key:22s} {s['type1']['water_iou']:6.4f} {s['type2']['water_iou']:6.4f} "
            f"{s['type3']['water_iou']:6.4f} {o['water_iou']:6.4f} {o['miou']:6.4f} "
            f"{o['obstacle_recall']:6.3f} {o['water_edge_px']:6.2f} {rows[key]['median_ms']:6.1f}"
        )
    write_json(args.name, {"root": str(args.root), "run": args.run, "folds": len(ckpts), "rows": rows})


if __name__ == "__main__":
    main()
