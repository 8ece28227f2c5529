"""Grouped k-fold cross-validation of the appearance network, a protocol that cannot flatter.

Near-duplicate frames never straddle folds: frames are grouped by union-find over (a) consecutive frames of
one type (file numbers at most ``max_gap`` apart) that also look alike, and (b) any two frames, across types,
whose thumbnails are nearly the same (the same scene in other weather). Groups go to folds greedily, largest
first, balancing each type's frames across folds. The groups and folds are written with the results.

Each fold trains in ``out/fold-K`` (resumable: a finished fold is kept, an interrupted one continues from its
``last.pt``), and is scored on its held-out frames at their own resolution: water IoU (mean per image),
mIoU over obstacle / water / sky (pooled over the frames), obstacle recall, and the water-edge error in px
(mean over columns of |predicted - true top of the water connected to the bottom|), per type and overall.
"""

from __future__ import annotations

import dataclasses
import json
import re
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from waterseg.config import to_dict
from waterseg.io import atomic_write_text, dumps_json
from waterseg.metrics import confusion_matrix, iou_per_class, water_iou, water_top_error

__all__ = ["assign_folds", "near_duplicate_groups", "score_predictions", "thumbnail"]


def thumbnail(image: np.ndarray, size: tuple[int, int] = (32, 24)) -> np.ndarray:
    """A small, contrast-normalised colour thumbnail (a near-duplicate descriptor)."""
    t = cv2.resize(image, size, interpolation=cv2.INTER_AREA).astype(np.float32)
    t = np.asarray(cv2.GaussianBlur(t, (3, 3), 0), np.float32)
    return ((t - t.mean()) / (t.std() + 1e-6)).ravel()


def near_duplicate_groups(
    images: Sequence[np.ndarray],
    ids: Sequence[str],
    types: Sequence[str],
    *,
    max_gap: int = 3,
    consecutive_threshold: float = 0.5,
    duplicate_threshold: float = 0.3,
) -> list[int]:
    """A group id per frame (see the module docstring); distances are mean absolute differences of
    :func:`thumbnail` descriptors."""
    n = len(images)
    desc = np.stack([thumbnail(im) for im in images]) if n else np.zeros((0, 1))
    parent = list(range(n))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    def union(i: int, j: int) -> None:
        a, b = find(i), find(j)
        if a != b:
            parent[max(a, b)] = min(a, b)

    nums = [_number(i) for i in ids]
    for i in range(n):
        d = np.abs(desc - desc[i]).mean(axis=1)
        for j in range(i + 1, n):
            same_run = (
                types[i] == types[j]
                and nums[i] is not None
                and nums[j] is not None
                and abs(nums[i] - nums[j]) <= max_gap  # type: ignore[operator]
            )
            if (same_run and d[j] < consecutive_threshold) or d[j] < duplicate_threshold:
                union(i, j)
    roots: dict[int, int] = {}
    return [roots.setdefault(find(i), len(roots)) for i in range(n)]


def _number(frame_id: str) -> int | None:
    m = re.search(r"(\d+)\D*$", frame_id)
    return int(m.group(1)) if m else None


def assign_folds(groups: Sequence[int], types: Sequence[str], k: int = 5) -> list[int]:
    """A fold per frame: whole groups, largest first, each to the fold with the fewest frames of the
    group's main type (then the fewest frames)."""
    members: dict[int, list[int]] = defaultdict(list)
    for i, g in enumerate(groups):
        members[g].append(i)
    per_type = np.zeros((k, len(set(types)) or 1), np.int64)
    type_ix = {t: j for j, t in enumerate(sorted(set(types)))}
    total = np.zeros(k, np.int64)
    fold = [0] * len(groups)
    for _g, idx in sorted(members.items(), key=lambda kv: (-len(kv[1]), kv[0])):
        main = max({types[i] for i in idx}, key=lambda t: sum(types[i] == t for i in idx))
        col = type_ix[main]
        f = int(np.lexsort((total, per_type[:, col]))[0])
        for i in idx:
            fold[i] = f
            per_type[f, type_ix[types[i]]] += 1
        total[f] += len(idx)
    return fold


def score_predictions(
    preds: Sequence[np.ndarray], gts: Sequence[np.ndarray], types: Sequence[str]
) -> dict[str, dict[str, float]]:
    """Per type and "overall": water IoU (mean per image), mIoU (pooled), IoU per class, obstacle recall
    (pooled), water-edge error in px (mean per image), frames; and LaRS' semantic track (pooled,
    :mod:`waterseg.metrics.lars`, the proxy instances: these photos have none): its mIoU, dynamic-obstacle
    F1 with precision, recall and TP / FP / FN, water-edge accuracy and Q (percentages)."""
    from waterseg.metrics.lars import LarsCounts

    by: dict[str, list[int]] = defaultdict(list)
    for i, t in enumerate(types):
        by[t].append(i)
        by["overall"].append(i)
    out: dict[str, dict[str, float]] = {}
    for t, idx in sorted(by.items()):
        conf = np.zeros((3, 4), np.int64)
        wiou, edge = [], []
        lars = LarsCounts()
        for i in idx:
            p, g = preds[i], gts[i]
            lars.update(p, g)
            conf += confusion_matrix(p, g, 3)
            wiou.append(water_iou(p, g))
            e = water_top_error(p, g)
            if np.isfinite(e):
                edge.append(e)
        ious = iou_per_class(conf)
        obst = conf[0, :3].sum()
        out[t] = {
            "frames": float(len(idx)),
            "water_iou": float(np.mean(wiou)),
            "miou": float(np.nanmean(ious)),
            "iou_obstacle": float(ious[0]),
            "iou_water": float(ious[1]),
            "iou_sky": float(ious[2]),
            "obstacle_recall": float(conf[0, 0] / obst) if obst else float("nan"),
            "water_edge_px": float(np.mean(edge)) if edge else float("nan"),
        }
        ls = lars.summary()
        out[t].update(
            {
                "lars_miou": float(ls["miou"]) if ls["miou"] is not None else float("nan"),
                "f1": float(ls["f1"]),
                "precision": float(ls["precision"]),
                "recall": float(ls["recall"]),
                "tp": float(ls["tp"]),
                "fp": float(ls["fp"]),
                "fn": float(ls["fn"]),
                "we_acc": float(ls["we_acc"]) if ls["we_acc"] is not None else float("nan"),
                "q": float(ls["q"]) if ls["q"] is not None else float("nan"),
            }
        )
    return out


def _fold_finished(last: Path, epochs: int) -> bool:
    """Whether a fold's ``last.pt`` has all ``epochs`` trained."""
    from waterseg.models.checkpoint import load_checkpoint

    return last.is_file() and int(load_checkpoint(last)["epoch"]) + 1 >= epochs


def _train_fold(
    cfg: Any,
    fold: int,
    train: list[Any],
    fdir: Path,
    init_from: str | Path | None,
    **kw: Any,
) -> None:
    """Train (or resume, or leave as it is when finished) fold ``fold`` on ``train`` in ``fdir``; with
    ``init_from``, fine-tuning from that earlier cross-validation's fold."""
    from waterseg.train.appearance import train_appearance

    last = fdir / "last.pt"
    fold_cfg = cfg
    if init_from is not None:
        start = Path(init_from) / f"fold-{fold}" / "last.pt"
        if not start.is_file():
            raise FileNotFoundError(f"{start}: the first stage of fold {fold} has not been trained")
        fold_cfg = dataclasses.replace(cfg, init_weights=str(start))
    if not _fold_finished(last, cfg.epochs):
        train_appearance(fold_cfg, train, fdir, resume=last.is_file(), **kw)


def _grouped_folds(items: Sequence[Any], k: int, path: Path) -> tuple[list[int], list[int]]:
    """Each frame's near-duplicate group and fold (groups never split across folds), written to ``path``."""
    ids = [it.id for it in items]
    types = [it.group for it in items]
    groups = near_duplicate_groups([it.image for it in items], ids, types)
    folds = assign_folds(groups, types, k)
    atomic_write_text(
        path,
        json.dumps(
            {"groups": dict(zip(ids, groups, strict=True)), "folds": dict(zip(ids, folds, strict=True))},
            indent=1,
        ),
    )
    return groups, folds


def _pooled_scores(
    preds: list[np.ndarray | None], items: Sequence[Any], types: list[str], scored: list[int]
) -> dict[str, Any]:
    """The scores of the held-out predictions of the folds run, pooled."""
    got = [preds[i] for i in scored]
    assert all(p is not None for p in got)
    return score_predictions(got, [items[i].labels for i in scored], [types[i] for i in scored])  # type: ignore[arg-type]


def _predict_fold(cfg: Any, last: Path, test: list[Any], use_prior: bool) -> list[np.ndarray]:
    """A fold's label maps of its held-out frames, from its ``last.pt`` on the CPU."""
    import torch

    from waterseg.models.appearance import AppearanceNet
    from waterseg.models.checkpoint import load_checkpoint
    from waterseg.train.appearance import predict_items

    model = AppearanceNet(cfg.model)
    model.load_state_dict(load_checkpoint(last)["model"])
    probs = predict_items(model, test, cfg, use_prior=use_prior, device=torch.device("cpu"))
    return [p.argmax(-1).astype(np.uint8) for p in probs]


def cross_validate(
    cfg: Any,
    items: Sequence[Any],
    out: str | Path,
    *,
    k: int = 5,
    extra_train: Sequence[Any] = (),
    use_prior: bool = False,
    progress: Callable[[str, int, int, dict[str, float]], None] | None = None,
    log: Callable[[str], None] | None = None,
    only_folds: Sequence[int] | None = None,
    shares: dict[str, float] | None = None,
    equal_groups: Sequence[str] = (),
    init_from: str | Path | None = None,
) -> dict[str, Any]:
    """Grouped ``k``-fold cross-validation of ``cfg`` on ``items`` (LabelledImage; ``extra_train`` frames,
    e.g. simulator frames, join every fold's training set). Resumable; writes ``out/cv.json``.
    ``only_folds``: run and score only these folds (their held-out frames), for a paired comparison of
    two recipes on the same folds when all k would take too long. ``shares`` / ``equal_groups``: every
    fold's training frames drawn in these shares of their sources (:func:`train_appearance`).
    ``init_from``: the folder of an earlier cross-validation on the same frames; each fold fine-tunes from
    that fold's ``last.pt`` (a two-stage recipe, neither stage seeing the fold's held-out photos)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    types = [it.group for it in items]
    groups, folds = _grouped_folds(items, k, out / "folds.json")
    preds: list[np.ndarray | None] = [None] * len(items)
    fold_scores = []
    run_folds = list(range(k)) if only_folds is None else sorted(set(only_folds))
    if any(not 0 <= f < k for f in run_folds):
        raise ValueError(f"only_folds must lie in 0..{k - 1}, got {list(only_folds or [])}")
    for f in run_folds:
        test = [i for i in range(len(items)) if folds[i] == f]
        train = [items[i] for i in range(len(items)) if folds[i] != f]
        fdir = out / f"fold-{f}"
        # the fold's scores; with the labels' horizon as the prior in their own file (scoring the same
        # checkpoint with a prior must not overwrite its scores without one)
        done = fdir / ("done-prior.json" if use_prior else "done.json")
        last = fdir / "last.pt"
        if log and not _fold_finished(last, cfg.epochs):
            log(
                f"fold {f + 1}/{k}: training on {len(train)} + {len(extra_train)} frames, {len(test)} held out"
            )
        _train_fold(
            cfg,
            f,
            [*train, *extra_train],
            fdir,
            init_from,
            progress=progress,
            shares=shares,
            equal_groups=equal_groups,
        )
        fp = _predict_fold(cfg, last, [items[i] for i in test], use_prior)
        for i, p in zip(test, fp, strict=True):
            preds[i] = p
        s = score_predictions(fp, [items[i].labels for i in test], [types[i] for i in test])
        fold_scores.append(s["overall"])
        atomic_write_text(done, dumps_json(s, indent=1))
    scored = [i for i in range(len(items)) if folds[i] in run_folds]
    total = _pooled_scores(preds, items, types, scored)
    result = {
        "k": k,
        "folds_run": run_folds,
        "frames_scored": len(scored),
        "groups": len(set(groups)),
        "use_prior": use_prior,
        "extra_train_frames": len(extra_train),
        "scores": total,
        "folds": fold_scores,
        "config": to_dict(cfg),
    }
    name = "cv" if only_folds is None else f"cv-folds-{'-'.join(map(str, run_folds))}"
    name += "-prior.json" if use_prior else ".json"
    atomic_write_text(out / name, dumps_json(result, indent=1))
    return result
