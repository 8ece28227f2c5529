"""The appearance network's development protocol: MaSTr1325 + oasis-dev in chosen shares, scored on photos
no run trains on, in hours, not five a fold.

Scored frames:
- grouped oasis-dev folds 0 and 3 (the hardest of the five; the same grouping as bench_appearance_cv.py:
  near-duplicates never straddle folds), each fold's photos held out of its own training;
- MaSTr1325's own val split (38 frames), never in training (the train split is).

Training frames of a fold: the other oasis-dev folds, MaSTr1325's train split (less the three frames of
``mastr1325-samples``, which the appearance gate scores: 0757, 0570, 0483), optionally simulator frames;
drawn in ``--shares`` of every batch (``oasis=0.5,mastr1325=0.4,sim=0.1``), oasis-dev's day / adverse /
night equally with ``--equal-types``. Per type (day / adverse / night) and pooled: water IoU (mean per
image), mIoU (pooled), obstacle recall, water-edge error (px). Beside them, on the same frames: the
shipped weights (trained on every oasis-dev photo: their oasis rows score their own training photos, so
only their MaSTr1325 val row compares fairly) and any other run given with ``--runs``.

Each fold trains in ``--work/RUN/fold-K`` and resumes there (``last.pt`` every epoch): a run longer than a
sitting finishes over two. The learning curve of each fold is its ``log.jsonl``.

    python benchmarks/bench_appearance_dev.py --runs mix --set 'size=[384,288]' --epochs 4 \\
        --epoch-frames 1300 --shares oasis=0.5,mastr1325=0.4,sim=0.1 --sim-frames 200 --equal-types
    python benchmarks/bench_appearance_dev.py --runs baseline --preset baseline ...  # the plain recipe
    python benchmarks/bench_appearance_dev.py --report   # the table of every run so far
    python benchmarks/bench_appearance_dev.py --shipped  # only the shipped weights, no training (a minute)
    python benchmarks/bench_appearance_dev.py --shipped --weights runs/x/best.pt --runs x  # any weights, alike

Every row has LaRS' semantic track beside IoU (``waterseg.metrics.lars``, pooled; these photos have no
instances, so the proxy: obstacle blobs on the water are the dynamic obstacles): its mIoU, dynamic-obstacle
F1 (precision / recall), water-edge accuracy and Q = mIoU x F1 / 100.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, write_json

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
#: MaSTr1325 frames that mastr1325-samples holds too (its README: Base_10, Base_120, Base_50): the gate
#: scores them, so training never sees them
GATE_FRAMES = ("0757", "0570", "0483")
TYPES = {"type1": "day", "type2": "adverse", "type3": "night", "overall": "pooled"}


def _shares(text: str) -> dict[str, float]:
    out = {}
    for part in filter(None, text.split(",")):
        name, _, value = part.partition("=")
        out[name.strip()] = float(value)
    return out


def _score_model(model, items, cfg):
    import torch

    from waterseg.metrics.calibration import CalibrationCounts
    from waterseg.train.appearance import predict_items
    from waterseg.train.appearance_cv import score_predictions

    probs = predict_items(model, items, cfg, device=torch.device("cpu"))
    preds = [p.argmax(-1).astype("uint8") for p in probs]
    scores = score_predictions(preds, [it.labels for it in items], [it.group for it in items])
    calib = CalibrationCounts()  # the water probability's calibration error, all the frames pooled
    for p, it in zip(probs, items, strict=True):
        calib.update(p[..., 1], it.labels == 1, it.labels != 255)
    scores["overall"]["ece"] = calib.summary()["ece"]
    return preds, scores


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--oasis", type=Path, default=REALDATA / "oasis-dev")
    ap.add_argument("--mastr", type=Path, default=REALDATA / "mastr1325")
    ap.add_argument("--runs", default="mix", help="the name of this run (its folder under --work)")
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--set", action="append", default=[], help="KEY=VALUE into the training config")
    ap.add_argument("--epochs", type=int, default=None)
    ap.add_argument("--epoch-frames", type=int, default=None, help="frames drawn per epoch")
    ap.add_argument(
        "--shares", default="oasis=0.5,mastr1325=0.4,sim=0.1", help="'' : every frame once an epoch"
    )
    ap.add_argument("--no-mastr", action="store_true", help="train on oasis-dev (+ simulator) only")
    ap.add_argument(
        "--init-run",
        default=None,
        help="a second stage: each fold fine-tunes from this run's fold-K/last.pt (under --work)",
    )
    ap.add_argument("--equal-types", action="store_true", help="day / adverse / night share oasis equally")
    ap.add_argument("--sim-frames", type=int, default=0)
    ap.add_argument("--folds", default="0,3")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (one process per fold: 1)")
    ap.add_argument("--work", type=Path, default=RESULTS / "appearance_dev")
    ap.add_argument("--name", default="appearance_dev")
    ap.add_argument("--report", action="store_true", help="print the table of the runs recorded so far")
    ap.add_argument(
        "--shipped", action="store_true", help="score only the shipped weights on the protocol's frames"
    )
    ap.add_argument(
        "--weights",
        type=Path,
        default=None,
        help="with --shipped: score this appearance checkpoint (a run's best.pt / last.pt, an export) instead, "
        "recorded under --runs",
    )
    args = ap.parse_args()
    out_path = RESULTS / f"{args.name}.json"
    results = json.loads(out_path.read_text())["runs"] if out_path.is_file() else {}
    if args.report:
        _print(results)
        return
    if args.shipped:
        results["shipped" if args.weights is None else args.runs] = _shipped(args)
        write_json(args.name, {"folds": [int(f) for f in args.folds.split(",")], "runs": _clean(results)})
        _print(results)
        return
    for root in (args.oasis, args.mastr):
        if not root.is_dir():
            sys.exit(f"{root} not found (it lives in ../shared/realdata beside the repository)")
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    from waterseg.appearance import LearnedSegmenter
    from waterseg.config import parse_sets
    from waterseg.models.appearance import AppearanceNet
    from waterseg.models.checkpoint import load_checkpoint
    from waterseg.train.appearance import create_appearance_config, load_labelled, render_sim_frames
    from waterseg.train.appearance_cv import cross_validate

    over = parse_sets(args.set)
    if args.epochs:
        over["epochs"] = args.epochs
    if args.epoch_frames:
        over["epoch_frames"] = args.epoch_frames
    cfg = create_appearance_config(args.preset, **over)
    oasis = load_labelled([f"oasis:{args.oasis}"])
    mastr = load_labelled([f"mastr1325:{args.mastr}?split=train&exclude={','.join(GATE_FRAMES)}"])
    mastr_val = load_labelled([f"mastr1325:{args.mastr}?split=val"])
    for it in oasis:
        it.source = "oasis"
    for it in mastr:
        it.source = "mastr1325"
    for it in mastr_val:
        it.group = "mastr1325-val"
    extra = [] if args.no_mastr else [*mastr]
    if args.sim_frames:
        extra += render_sim_frames(args.sim_frames, (512, 384), seed=cfg.sim_seed)
    shares = _shares(args.shares)
    present = {it.source for it in [*oasis, *extra]}
    shares = {k: v for k, v in shares.items() if k in present}
    folds = [int(f) for f in args.folds.split(",")]
    run = args.runs
    t0 = time.perf_counter()
    res = cross_validate(
        cfg,
        oasis,
        args.work / run,
        k=5,
        extra_train=extra,
        only_folds=folds,
        shares=shares or None,
        equal_groups=["oasis"] if args.equal_types else (),
        init_from=args.work / args.init_run if args.init_run else None,
        log=lambda m: print(m, flush=True),
    )
    # MaSTr1325 val with each fold's network (both trained on its train split), pooled
    preds, gts = [], []
    for f in folds:
        model = AppearanceNet(cfg.model)
        model.load_state_dict(load_checkpoint(args.work / run / f"fold-{f}" / "last.pt")["model"])
        p, _ = _score_model(model, mastr_val, cfg)
        preds += p
        gts += [it.labels for it in mastr_val]
    from waterseg.train.appearance_cv import score_predictions

    mval = score_predictions(preds, gts, ["mastr1325-val"] * len(preds))["overall"]
    results[run] = {
        "oasis_folds": res["scores"],
        "oasis_per_fold": res["folds"],
        "mastr1325_val": mval,
        "train_frames": {"oasis (other folds)": len(oasis) * 4 // 5}
        | ({} if args.no_mastr else {"mastr1325 train": len(mastr)})
        | ({"sim": args.sim_frames} if args.sim_frames else {}),
        "shares": shares,
        "equal_types": args.equal_types,
        "init_run": args.init_run,
        "config": res["config"],
        "wall_s": time.perf_counter() - t0,
    }
    if "shipped" not in results:  # the shipped weights on the same frames
        shipped = LearnedSegmenter(args.weights, optimize=False)
        model = shipped.model
        shipped_cfg = create_appearance_config("cpu", size=shipped.size, model=shipped.config)
        held = [it for it, fold in zip(oasis, _folds(args.work / run), strict=True) if fold in folds]
        _, s_oasis = _score_model(model, held, shipped_cfg)
        _, s_val = _score_model(model, mastr_val, shipped_cfg)
        results["shipped"] = {
            "oasis_folds": s_oasis,
            "mastr1325_val": s_val["overall"],
            "note": "trained on every oasis-dev photo: its oasis rows score its own training photos"
            if args.weights is None
            else f"{args.weights}: its oasis rows score photos it may have trained on",
        }
    write_json(args.name, {"folds": folds, "runs": _clean(results)})
    _print(results)


def _shipped(args: argparse.Namespace) -> dict:
    """The shipped weights on the protocol's frames: MaSTr1325 val (never seen in training) and the
    oasis-dev folds (their own training photos, for reference), grouped as the cross-validation groups them."""
    from waterseg.appearance import LearnedSegmenter
    from waterseg.train.appearance import create_appearance_config, load_labelled
    from waterseg.train.appearance_cv import assign_folds, near_duplicate_groups

    oasis = load_labelled([f"oasis:{args.oasis}"])
    mastr_val = load_labelled([f"mastr1325:{args.mastr}?split=val"])
    for it in mastr_val:
        it.group = "mastr1325-val"
    folds = [int(f) for f in args.folds.split(",")]
    types = [it.group for it in oasis]
    groups = near_duplicate_groups([it.image for it in oasis], [it.id for it in oasis], types)
    held = [it for it, f in zip(oasis, assign_folds(groups, types, 5), strict=True) if f in folds]
    shipped = LearnedSegmenter(args.weights, optimize=False)
    cfg = create_appearance_config("cpu", size=shipped.size, model=shipped.config)
    _, s_oasis = _score_model(shipped.model, held, cfg)
    _, s_val = _score_model(shipped.model, mastr_val, cfg)
    return {
        "oasis_folds": s_oasis,
        "mastr1325_val": s_val["overall"],
        "note": "trained on every oasis-dev photo: its oasis rows score its own training photos"
        if args.weights is None
        else f"{args.weights}: its oasis rows score photos it may have trained on",
    }


def _folds(work: Path) -> list[int]:
    data = json.loads((work / "folds.json").read_text())
    return list(data["folds"].values())


def _f(x: object, digits: int = 4) -> str:
    return "-" if x is None or x != x else f"{x:.{digits}f}"  # type: ignore[operator]


def _print(results: dict) -> None:
    print(
        "| run | frames | water IoU | mIoU | LaRS mIoU | F1 (Pr / Re) | TP / FP / FN | WE acc | Q | ECE |\n"
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"
    )
    for run, r in results.items():
        rows = [(f"oasis {TYPES.get(t, t)}", s) for t, s in sorted(r["oasis_folds"].items())]
        rows.append(("mastr1325 val", r["mastr1325_val"]))
        for name, s in rows:
            if "f1" not in s:  # a run recorded before LaRS' numbers were
                print(f"| {run} | {name} | {_f(s['water_iou'])} | {_f(s['miou'])} | - | - | - | - | - | - |")
                continue
            print(
                f"| {run} | {name} | {_f(s['water_iou'])} | {_f(s['miou'])} | {_f(s['lars_miou'], 1)} | "
                f"{_f(s['f1'], 1)} ({_f(s['precision'], 1)} / {_f(s['recall'], 1)}) | "
                f"{int(s['tp'])} / {int(s['fp'])} / {int(s['fn'])} | {_f(s['we_acc'], 1)} | {_f(s['q'], 1)} | "
                f"{_f(s.get('ece'), 4)} |"
            )


def _clean(x: object) -> object:
    if isinstance(x, float) and x != x:
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_clean(v) for v in x]
    return x


if __name__ == "__main__":
    main()
