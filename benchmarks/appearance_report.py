"""The appearance network's tables for docs/benchmarks.md, as markdown, from the results the other scripts
wrote (nothing is recomputed):

    python benchmarks/appearance_report.py

- benchmarks/results/appearance_cv.json, appearance_cv_nobal.json, appearance_cv_baseline.json, appearance_cv_512.json,
  appearance_cv_512_50ep.json,
  appearance_cv_sim.json,
  appearance_cv_short.json (bench_appearance_cv.py): the grouped 5-fold cross-validation per type, with the
  folds each run finished (simulator-only, and real + simulator on fewer folds);
- benchmarks/results/appearance_realdata.json (bench_appearance_realdata.py): the graph proposer's rows;
- benchmarks/results/appearance_speed.json (bench_appearance_speed.py): CPU speed and peak memory.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS

TYPES = (("type1", "day"), ("type2", "adverse"), ("type3", "night"), ("overall", "all"))
#: the runs' names as the table shows them (the work folders keep the names they were run under)
LABELS = {
    "cpu-512-50ep-lite1": "cpu trained at 512x384, 50 epochs, EfficientNet-Lite1",
    "cpu-512-50ep": "cpu trained at 512x384, 50 epochs",
    "cpu-512+sim": "cpu trained at 512x384 + 100 simulator frames",
    "cpu-512": "cpu trained at 512x384",
    "cpu-nobal": "cpu (the recipe now: CE + focal, batch 8)",
    "cpu+sim": "cpu before + 100 simulator frames",
    "cpu": "cpu before (class-balanced CE + focal, batch 4)",
}


def _label(run: str) -> str:
    for k, v in LABELS.items():
        if run == k or run.startswith(k + " "):  # "cpu" names no "cpu-..." or "cpu+sim" run
            return v + run[len(k) :]
    return run


def _f(x: object, d: int = 3) -> str:
    return "-" if x is None else f"{x:.{d}f}"  # type: ignore[str-format]


def fold_scores(work: Path, only: set[str] | None = None) -> dict:
    """Scores over the finished folds: per-image means weighted by each fold's frames (exact for water IoU,
    obstacle recall and the edge error up to pooling; mIoU is the frame-weighted mean of the folds')."""
    done = [
        json.loads(p.read_text())
        for p in sorted(work.glob("fold-*/done.json"))
        if only is None or p.parent.name in only
    ]
    scores: dict[str, dict[str, float | None]] = {}
    for t, _ in TYPES:
        rows = [d[t] for d in done if t in d]
        n = sum(r["frames"] for r in rows)
        scores[t] = {
            k: (sum(r[k] * r["frames"] for r in rows if r.get(k) is not None) / n if n else None)
            for k in ("water_iou", "miou", "obstacle_recall", "water_edge_px")
        }
    return {"scores": scores, "folds": [d["overall"] for d in done]}


def main() -> None:
    runs: dict[str, dict] = {}
    for name, prefix in (
        ("appearance_cv", ""),
        ("appearance_cv_nobal", ""),  # the recipe without class weights, batch 8 (the cpu preset now)
        ("appearance_cv_baseline", ""),
        ("appearance_cv_512", ""),  # the recipe trained at 512x384
        ("appearance_cv_512_50ep", ""),  # the same, twice the epochs
        ("appearance_cv_sim", ""),  # sim-only, and real + sim on fewer folds
        (
            "appearance_cv_short",
            "8 epochs, class-balanced: ",
        ),  # a paired real vs real + sim comparison, short schedule
    ):
        p = RESULTS / f"{name}.json"
        if p.is_file():
            runs.update({prefix + k: v for k, v in json.loads(p.read_text())["runs"].items()})
    works = {  # runs with at least one finished fold
        w.parent.name: w.parent
        for w in sorted((RESULTS / "appearance_cv").glob("*/folds.json"))
        if any(w.parent.glob("fold-*/done.json"))
    }
    for run, work in works.items():
        if run not in runs:  # an unfinished cross-validation: the folds it finished, frame-weighted
            finished = {p.parent.name for p in work.glob("fold-*/done.json")}
            runs[f"{run} ({len(finished)} of 5 folds)"] = fold_scores(work)
            for other, owork in works.items():  # the others on the same folds, for a paired comparison
                theirs = {p.parent.name for p in owork.glob("fold-*/done.json")}
                if other != run and finished <= theirs:
                    runs[f"{other} (on {run}'s {len(finished)} folds)"] = fold_scores(owork, finished)
    # a fold-subset row only means something beside the other recipe on the same folds
    suffix = {k: k[k.index(" (folds") :] for k in runs if " (folds" in k}
    runs = {
        k: v for k, v in runs.items() if k not in suffix or sum(x == suffix[k] for x in suffix.values()) > 1
    }
    print(
        "| method | folds | water IoU day | adverse | night | all | mIoU all | obstacle recall | water edge px (day / adv / night) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for run, r in runs.items():
        s = r["scores"]
        folds = len(r.get("folds", [])) or r.get("k") or "- (trains on none)"
        edge = " / ".join(_f(s.get(t, {}).get("water_edge_px"), 1) for t, _ in TYPES[:3])
        print(
            f"| learned: {_label(run)} | {folds} | "
            + " | ".join(_f(s.get(t, {}).get("water_iou")) for t, _ in TYPES)
            + f" | {_f(s['overall'].get('miou'))} | {_f(s['overall'].get('obstacle_recall'))} | {edge} |"
        )
    g = RESULTS / "appearance_realdata.json"
    if g.is_file():
        table = json.loads(g.read_text())["water_iou_mean"]
        for k, row in table.items():
            print(
                f"| graph proposer: {k} | - | "
                + " | ".join(_f(row.get(t if t != "overall" else "all")) for t, _ in TYPES)
                + " | - | - | - |"
            )
    sp = RESULTS / "appearance_speed.json"
    if sp.is_file():
        d = json.loads(sp.read_text())
        print(
            f"\n| method ({d['size'][0]}x{d['size'][1]}, {d['threads']} threads) | mean ms | median ms | p90 ms | peak RSS MB |"
        )
        print("|---|---:|---:|---:|---:|")
        for m, r in d["methods"].items():
            print(
                f"| {m} | {r['mean_ms']:.1f} | {r['median_ms']:.1f} | {r['p90_ms']:.1f} | {r['peak_rss_mb']:.0f} |"
            )


if __name__ == "__main__":
    main()
