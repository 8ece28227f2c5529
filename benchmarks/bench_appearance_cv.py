"""Grouped 5-fold cross-validation of the learned appearance network on ../shared/realdata/oasis-dev.

    python benchmarks/bench_appearance_cv.py --runs cpu,baseline [--folds 5] [--work benchmarks/results/appearance_cv]

Each run is a training preset (``waterseg.train.appearance.APPEARANCE_PRESETS``) optionally with ``+sim``
(simulator frames join every fold's training set) or ``sim-only`` (simulator frames only, scored on all of
oasis-dev). Folds are resumable: an interrupted command continues where it stopped, finished folds are kept.
Near-duplicate groups and folds are written to ``<work>/<run>/folds.json``. Prints a table (per type: day,
adverse, night, overall) and writes benchmarks/results/appearance_cv.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, write_json

from waterseg.config import parse_sets
from waterseg.train.appearance import create_appearance_config, load_labelled, render_sim_frames
from waterseg.train.appearance_cv import cross_validate, score_predictions

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "oasis-dev"
TYPES = {"type1": "day", "type2": "adverse", "type3": "night", "overall": "overall"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, default=ROOT)
    ap.add_argument("--runs", default="cpu,baseline", help="comma list of PRESET, PRESET+sim, sim-only")
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument(
        "--only-folds",
        default=None,
        help="comma list of fold indices (0-based) to run and score, e.g. 0,1 (a paired comparison on fewer folds)",
    )
    ap.add_argument("--epochs", type=int, default=None)
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override the runs' training config (as `waterseg train appearance --set`), e.g. balance=false",
    )
    ap.add_argument(
        "--label",
        default=None,
        help="the runs' names in the table and their work folders, one per run, comma list (default: RUN, with "
        "--set RUN[KEY=VALUE,...])",
    )
    ap.add_argument("--sim-frames", type=int, default=200)
    ap.add_argument("--prior", action="store_true", help="also score with the labels' horizon as the prior")
    ap.add_argument("--work", type=Path, default=RESULTS / "appearance_cv")
    ap.add_argument("--name", default="appearance_cv")
    args = ap.parse_args()
    if not args.root.is_dir():
        sys.exit(f"{args.root} not found (it lives in ../shared/realdata beside the repository)")
    items = load_labelled([("oasis", args.root)])
    out_path = RESULTS / f"{args.name}.json"
    results = json.loads(out_path.read_text())["runs"] if out_path.is_file() else {}
    sim_cache = None
    only = [int(v) for v in args.only_folds.split(",")] if args.only_folds else None
    suffix = f" (folds {','.join(str(f + 1) for f in only)} of {args.folds})" if only else ""
    kinds = args.runs.split(",")
    labels = args.label.split(",") if args.label else [None] * len(kinds)
    if len(labels) != len(kinds):
        sys.exit(f"--label needs one name per run ({len(kinds)}), got {args.label!r}")
    for kind, label in zip(kinds, labels, strict=True):
        preset = kind.replace("+sim", "").replace("sim-only", "cpu")
        cfg = create_appearance_config(preset, **parse_sets(args.set))
        run = label or (f"{kind}[{','.join(args.set)}]" if args.set else kind)
        if args.epochs:
            cfg = dataclasses.replace(cfg, epochs=args.epochs)
        extra = []
        if "sim" in kind:
            if sim_cache is None:
                sim_cache = render_sim_frames(args.sim_frames, (512, 384), seed=cfg.sim_seed)
            extra = sim_cache
        t0 = time.perf_counter()
        if kind == "sim-only":
            import torch

            from waterseg.models.appearance import AppearanceNet
            from waterseg.models.checkpoint import load_checkpoint
            from waterseg.train.appearance import predict_items, train_appearance

            wdir = args.work / run
            last = wdir / "last.pt"
            if not (last.is_file() and int(load_checkpoint(last)["epoch"]) + 1 >= cfg.epochs):
                train_appearance(cfg, extra, wdir, resume=last.is_file())
            model = AppearanceNet(cfg.model)
            model.load_state_dict(load_checkpoint(last)["model"])
            probs = predict_items(model, items, cfg, device=torch.device("cpu"))
            scores = score_predictions(
                [p.argmax(-1) for p in probs], [it.labels for it in items], [it.group for it in items]
            )
            res = {"scores": scores, "k": 0}
        else:
            res = cross_validate(
                cfg,
                items,
                args.work / run,
                k=args.folds,
                extra_train=extra,
                log=lambda m: print(m, flush=True),
                only_folds=only,
            )
            if args.prior and cfg.model.prior:
                pres = cross_validate(
                    cfg, items, args.work / run, k=args.folds, extra_train=extra, use_prior=True
                )
                results[f"{run} (labels' horizon as prior)"] = {"scores": pres["scores"], "k": args.folds}
        res["wall_s"] = time.perf_counter() - t0
        if not only:  # every fold is in: the partial rows of the same run are superseded
            results = {k: v for k, v in results.items() if not k.startswith(f"{run} (folds ")}
        results[run + ("" if kind == "sim-only" else suffix)] = {
            k: v for k, v in res.items() if k != "config"
        } | {"config": res.get("config")}
        write_json(args.name, {"root": str(args.root), "runs": _clean(results)})
    print(f"{'run':34s} {'type':8s} {'water IoU':>9s} {'mIoU':>6s} {'obst rec':>8s} {'edge px':>7s}")
    for run, r in results.items():
        for t, s in r["scores"].items():
            print(
                f"{run:34s} {TYPES.get(t, t):8s} {s['water_iou']:9.4f} {s['miou']:6.4f} "
                f"{_f(s['obstacle_recall']):>8s} {_f(s['water_edge_px'], 2):>7s}"
            )


def _f(x: object, digits: int = 4) -> str:
    return "-" if x is None or x != x else f"{x:.{digits}f}"  # type: ignore[operator]


def _clean(x: object) -> object:
    """NaN -> None (JSON null), recursively."""
    if isinstance(x, float) and x != x:
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    return x


if __name__ == "__main__":
    main()
