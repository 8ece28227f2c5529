"""``waterseg eval --predictions FLEET_OUT``: score every sequence of a fleet run against its own input,
one job per sequence on the engine, and put the scores together.

Each sequence's predictions ``FLEET_OUT/<name>/`` are scored against its dataset root: the input that
fleet.json records for it, or ``ROOT/<that input's name>`` when ``root`` is given (the fleet's input
folder, moved or mounted elsewhere). The fleet's numbers: ``water_miou_by_sequence`` and ``water_iou`` are
the means over its sequences (FusedWSS' mIoU is the water IoU per frame, mean over sequences: with one
sequence per fleet entry the two agree), ``lars`` LaRS' semantic track with every sequence's counts pooled,
``frames_evaluated`` the sum."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from waterseg._version import __version__
from waterseg.errors import DataError
from waterseg.fleet.engines import EngineOptions, WorkerContext, execute
from waterseg.fleet.run import read_fleet

__all__ = ["EvalJob", "evaluate_fleet"]


@dataclass(frozen=True)
class EvalJob:
    name: str
    dataset: str
    root: str
    predictions: str
    options: Any
    dataset_options: dict[str, Any]

    def __call__(self, ctx: WorkerContext) -> dict[str, Any]:
        from waterseg.evaluation import evaluate

        result = evaluate(
            self.dataset,
            self.root,
            self.predictions,
            self.options,
            progress=lambda _s: ctx.report(kind="frame", name=self.name),
            **self.dataset_options,
        )
        m = result["metrics"]
        return {
            "name": self.name,
            "status": "done",
            "root": self.root,
            "frames": int(m["frames_evaluated"]),
            "water_miou_by_sequence": m.get("water_miou_by_sequence"),
            "water_iou": m["segmentation"]["iou_dataset"]["water"],
            "lars_f1": m["lars"]["f1"] if "lars" in m else None,
            "result": result,
        }


def evaluate_fleet(
    dataset: str,
    predictions: str | Path,
    options: Any,
    *,
    root: str | Path | None = None,
    engine: EngineOptions | None = None,
    on_event: Callable[[dict[str, Any]], None] | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
    **dataset_options: Any,
) -> dict[str, Any]:
    """The scores of a fleet run's sequences and of the whole (see the module)."""
    pred = Path(predictions)
    report = read_fleet(pred)
    if report is None:
        raise DataError("not a fleet run (no fleet.json)", pred)
    jobs = []
    for seq in report["sequences"]:
        if seq.get("status") not in ("done", "partial"):
            continue
        recorded = Path(str(seq.get("input", "")))
        seq_root = Path(root) / recorded.name if root is not None else recorded
        jobs.append(
            EvalJob(seq["name"], dataset, str(seq_root), str(pred / seq["name"]), options, dataset_options)
        )
    if not jobs:
        raise DataError("the fleet has no sequence with predictions (fleet.json: none done or partial)", pred)
    records: dict[str, dict[str, Any]] = {}

    def done(job: Any, record: dict[str, Any]) -> None:
        records[job.name] = record
        if on_done is not None:
            on_done(record)

    facts = execute(jobs, engine or EngineOptions(), done, on_event)
    scored = [records[j.name] for j in jobs if records[j.name].get("status") == "done"]

    def mean(key: str) -> float | None:
        values = [float(r[key]) for r in scored if r.get(key) is not None]
        return float(np.mean(values)) if values else None

    return {
        "waterseg_version": __version__,
        "dataset": dataset,
        "predictions": str(pred),
        "sequences_total": len(jobs),
        "sequences_scored": len(scored),
        "water_miou_by_sequence": mean("water_miou_by_sequence"),
        "water_iou": mean("water_iou"),
        **_pooled_lars(scored),
        "frames_evaluated": sum(int(r.get("frames", 0)) for r in scored),
        **facts,
        "sequences": [records[j.name] for j in jobs],
    }


def _pooled_lars(scored: list[dict[str, Any]]) -> dict[str, Any]:
    """LaRS' semantic track over the whole fleet: the sequences' counts pooled (not a mean of their F1)."""
    from waterseg.metrics.lars import LarsCounts

    counts = [r["result"]["metrics"]["lars"]["counts"] for r in scored if "lars" in r["result"]["metrics"]]
    if not counts:
        return {}
    total = LarsCounts()
    for c in counts:
        total = total.merge(LarsCounts.from_counts(c))
    return {"lars": total.summary()}
