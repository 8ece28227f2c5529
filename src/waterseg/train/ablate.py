"""The CM paper's experiment grids (``waterseg ablate --table N``), trained and scored row by row.

Table 1: image-only vs CM for each 2D network (UNet, FCN, DeepLabV3+).
Table 2: the modules, added one at a time to the image-only UNet: C (3D-to-2D: PointNet++ features
scattered into the image and fused), A (2D-to-3D: image features on the points before PointNet++),
D (refined 2D), E (refined 3D). Rows 2 and 3 differ only in A, the "early 3D module": their 3D MaxF
shows what image features give the point branch.
Table 3: image-wise fusion strategies on CM-UNet (max, sum, concat, conv + CBAM, conv + CEN).
Table 4: prediction fusion strategies on CM-UNet (max, sum, mean, uncertainty-aware).
Table 5 (waterseg's, not the paper's): Table 1's UNet and DeepLabV3+ rows with EfficientNet-Lite0 as the 2D
encoder, started from ImageNet: does the LiDAR's gain change once the image branch starts from real photos?

Each row trains with the same preset, data and seed, is scored on the validation split (2D: MaxF,
AvgPrec, PRE, REC, FPR, FNR, Acc of the refined 2D output; 3D: MaxF, AvgPrec, PRE of the refined 3D
output), and its result is kept in ``<out>/table<N>/<row>/result.json``, so an interrupted grid
continues where it stopped. The table is written as markdown and JSON.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from waterseg.config import from_dict, to_dict
from waterseg.errors import ConfigError
from waterseg.io import atomic_write_text, dumps_json

if TYPE_CHECKING:
    from waterseg.train.loop import TrainConfig

__all__ = ["TABLES", "ablate"]

_CM = {"net2d": "unet"}
TABLES: dict[int, list[tuple[str, str, dict[str, Any]]]] = {
    1: [
        ("UNet", "unet", {}),
        ("CM-UNet", "cm-unet", {}),
        ("FCN", "fcn", {}),
        ("CM-FCN", "cm-fcn", {}),
        ("DeepLabV3+", "deeplabv3plus", {}),
        ("CM-DeepLabV3+", "cm-deeplabv3plus", {}),
    ],
    2: [
        ("2D only", "unet", {}),
        ("+C", "cm-unet", {"image_to_points": False, "refine_2d": False, "refine_3d": False}),
        ("+C +A", "cm-unet", {"refine_2d": False, "refine_3d": False}),
        ("+C +A +D", "cm-unet", {"refine_3d": False}),
        ("+C +A +D +E (CM-UNet)", "cm-unet", {}),
    ],
    3: [(f"fusion {n}", "cm-unet", {"image_fusion": n}) for n in ("max", "sum", "concat", "cbam", "cen")],
    4: [
        (f"prediction {n}", "cm-unet", {"prediction_fusion": n})
        for n in ("max", "sum", "mean", "uncertainty")
    ],
    5: [
        ("UNet (Lite0, ImageNet)", "unet-lite0", {}),
        ("CM-UNet (Lite0, ImageNet)", "cm-unet-lite0", {}),
        ("DeepLabV3+ (Lite0, ImageNet)", "deeplabv3plus-lite0", {}),
        ("CM-DeepLabV3+ (Lite0, ImageNet)", "cm-deeplabv3plus-lite0", {}),
    ],
}

_2D_KEYS = ("MaxF", "AvgPrec", "PRE", "REC", "FPR", "FNR", "Acc")
_3D_KEYS = ("MaxF", "AvgPrec", "PRE")


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def ablate(
    table: int,
    data: str | Path,
    out: str | Path,
    preset: str = "cpu-small",
    progress: Callable[[str], None] | None = None,
    seeds: Sequence[int] | None = None,
    base: Any = None,
    **overrides: Any,
) -> dict[str, Any]:
    """Train and score every row of ``table``; returns {"rows": [...], "markdown": str}. ``base``: a
    TrainConfig every row starts from instead of ``preset`` (``waterseg ablate --config FILE``).

    ``seeds``: train every row once per seed (in ``<row>/seed-<s>/``) and report the mean with the
    standard deviation over seeds (``"2d_std"``, ``"3d_std"``) and every seed's result (``"runs"``); one
    seed or None (the preset's seed) trains in ``<row>/`` as before. ``overrides`` go to every row's
    training config (``model={...}`` is merged under the row's own module switches, which win).
    """
    if table not in TABLES:
        raise ConfigError(f"unknown table {table}; choose one of {sorted(TABLES)}")
    seeds = list(dict.fromkeys(seeds)) if seeds else []
    if any(not isinstance(s, int) or isinstance(s, bool) for s in seeds):
        raise ConfigError(f"seeds must be integers, got {seeds}")
    out = Path(out) / f"table{table}"
    user_model = dict(overrides.pop("model", {}) or {})
    rows = []
    for name, arch, model_over in TABLES[table]:
        row_dir = out / _slug(name)
        model = {**user_model, **model_over}
        if len(seeds) <= 1:
            extra = {"seed": seeds[0]} if seeds else {}
            rows.append(
                _run_row(
                    name, arch, model, data, out, row_dir, preset, progress, {**overrides, **extra}, base
                )
            )
            continue
        runs = [  # each seed's run is kept (and checked against the configuration) in its own folder
            _run_row(
                name,
                arch,
                model,
                data,
                out,
                row_dir / f"seed-{s}",
                preset,
                progress,
                {**overrides, "seed": s},
                base,
            )
            for s in seeds
        ]
        row = _aggregate(runs, seeds)
        atomic_write_text(row_dir / "result.json", dumps_json(row, indent=2))
        rows.append(row)
    md = _markdown(table, rows)
    atomic_write_text(out / "table.md", md)
    atomic_write_text(out / "table.json", dumps_json({"table": table, "rows": rows}, indent=2))
    return {"rows": rows, "markdown": md}


def _run_row(
    name: str,
    arch: str,
    model_over: dict[str, Any],
    data: str | Path,
    table_dir: Path,
    row_dir: Path,
    preset: str,
    progress: Callable[[str], None] | None,
    overrides: dict[str, Any],
    base: Any = None,
) -> dict[str, Any]:
    """One training run of a row (kept in ``row_dir/result.json``; an identical run elsewhere is reused)."""
    from waterseg.train.loop import create_train_config, load_checkpoint, train

    result_path = row_dir / "result.json"
    cfg = create_train_config(preset, arch, base, model=model_over, **overrides)
    signature = json.dumps(to_dict(cfg), sort_keys=True, default=str)  # the whole run's configuration
    if result_path.is_file():
        kept = dict(json.loads(result_path.read_text()))
        if not _same_config(kept.get("signature"), cfg):
            raise ConfigError(
                f"{result_path} holds a run of another configuration (preset, overrides or code defaults "
                "changed); choose another --out or delete that row to retrain it"
            )
        return kept
    same = _find_same(table_dir.parent, cfg)
    if same is not None:  # the same run is a row of another table: reuse it
        row = {**same, "row": name, "reused_from": same.get("row")}
        atomic_write_text(result_path, dumps_json(row, indent=2))
        return row
    if progress:
        progress(f"{table_dir.name}: {name} (seed {cfg.seed})")
    t0 = time.perf_counter()
    last = train(cfg, data, row_dir, resume=(row_dir / "last.pt").is_file())
    wall = time.perf_counter() - t0
    best = row_dir / "best.pt"
    val = last.get("val", {})
    if best.is_file():  # the best epoch was validated while training: its metrics are in its meta
        val = json.loads(load_checkpoint(best)["meta"]).get("val", val)
    row = {
        "row": name,
        "arch": arch,
        "model": model_over,
        "seed": cfg.seed,
        "2d": {k: val.get("2d_refined", {}).get(k) for k in _2D_KEYS},
        "3d": {k: val.get("3d_refined", {}).get(k) for k in _3D_KEYS} if "3d_refined" in val else None,
        "3d_unrefined": {k: val.get("3d", {}).get(k) for k in _3D_KEYS} if "3d" in val else None,
        # the best epoch is chosen on the validation split; the mean of the last three epochs is not
        "last3": _last_epochs(row_dir / "log.jsonl", 3),
        "train_s": wall,
        "train_frames_per_s": last.get("train_frames_per_s"),
        "epochs": cfg.epochs,
        "preset": preset,
        "signature": signature,
    }
    atomic_write_text(result_path, dumps_json(row, indent=2))
    return row


def _last_epochs(log: Path, k: int) -> dict[str, float | None]:
    """Mean validation MaxF of the last ``k`` epochs in a training log (refined 2D, refined and unrefined 3D)."""
    recs = []
    for line in log.read_text().splitlines() if log.is_file() else []:
        try:
            recs.append(json.loads(line).get("val") or {})
        except json.JSONDecodeError:
            continue
    recs = recs[-k:]
    out: dict[str, float | None] = {}
    for name, key in (("2d_MaxF", "2d_refined"), ("3d_MaxF", "3d_refined"), ("3d_unrefined_MaxF", "3d")):
        vals = [r[key]["MaxF"] for r in recs if key in r]
        out[name] = float(np.mean(vals)) if vals else None
    return out


def _aggregate(runs: list[dict[str, Any]], seeds: list[int]) -> dict[str, Any]:
    """Mean and standard deviation (over seeds, ddof 0) of every metric of a row's runs."""
    first = runs[0]
    row: dict[str, Any] = {k: first.get(k) for k in ("row", "arch", "model", "epochs", "preset")}
    row["seeds"] = seeds
    for part, keys in (("2d", _2D_KEYS), ("3d", _3D_KEYS), ("3d_unrefined", _3D_KEYS)):
        if first.get(part) is None:
            row[part] = row[f"{part}_std"] = None
            continue
        mean, std = {}, {}
        for k in keys:
            vals = [r[part][k] for r in runs if r.get(part) and r[part].get(k) is not None]
            mean[k] = float(np.mean(vals)) if vals else None
            std[k] = float(np.std(vals)) if vals else None
        row[part], row[f"{part}_std"] = mean, std
    row["last3"] = {
        k: float(np.mean(vals))
        if (vals := [r["last3"][k] for r in runs if r.get("last3", {}).get(k) is not None])
        else None
        for k in ("2d_MaxF", "3d_MaxF", "3d_unrefined_MaxF")
    }
    for k in ("train_s", "train_frames_per_s"):
        vals = [r[k] for r in runs if r.get(k) is not None]
        row[k] = float(np.mean(vals)) if vals else None
    row["runs"] = [
        {
            "seed": s,
            "2d_MaxF": r["2d"]["MaxF"],
            "3d_MaxF": (r.get("3d") or {}).get("MaxF"),
            "3d_unrefined_MaxF": (r.get("3d_unrefined") or {}).get("MaxF"),
        }
        for s, r in zip(seeds, runs, strict=True)
    ]
    return row


def _same_config(signature: str | None, cfg: TrainConfig) -> bool:
    """Whether a kept run's signature is ``cfg``: read with today's defaults, so a field added to the
    config since (at its default) does not make an identical run look different."""
    from waterseg.train.loop import TrainConfig

    if not signature:
        return False
    try:
        return from_dict(TrainConfig, json.loads(signature)) == cfg
    except (ConfigError, ValueError, TypeError):  # a field removed or renamed since: another config
        return False


def _find_same(root: Path, cfg: TrainConfig) -> dict[str, Any] | None:
    for path in sorted([*root.glob("table*/*/result.json"), *root.glob("table*/*/seed-*/result.json")]):
        try:
            row = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if "reused_from" not in row and "seeds" not in row and _same_config(row.get("signature"), cfg):
            return dict(row)
    return None


def _fmt(v: Any, sd: Any = None) -> str:
    if v is None:
        return "-"
    return f"{v:.2f}" if sd is None else f"{v:.2f} ± {sd:.2f}"


def _markdown(table: int, rows: list[dict[str, Any]]) -> str:
    head = [
        "row",
        *(f"2D {k}" for k in _2D_KEYS),
        *(f"3D {k}" for k in _3D_KEYS),
        "3D MaxF unrefined",
        "2D MaxF last 3",
        "3D MaxF unrefined last 3",
    ]
    seeds = next((r["seeds"] for r in rows if r.get("seeds")), None)
    title = f"Table {table}" + (f" (mean ± std over seeds {', '.join(map(str, seeds))})" if seeds else "")
    lines = [title, "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        d2, s2 = r["2d"], r.get("2d_std") or {}
        d3, s3 = r.get("3d") or {}, r.get("3d_std") or {}
        u3, su3 = r.get("3d_unrefined") or {}, r.get("3d_unrefined_std") or {}
        cells = [
            r["row"],
            *(_fmt(d2.get(k), s2.get(k)) for k in _2D_KEYS),
            *(_fmt(d3.get(k), s3.get(k)) for k in _3D_KEYS),
            _fmt(u3.get("MaxF"), su3.get("MaxF")),
            _fmt((r.get("last3") or {}).get("2d_MaxF")),
            _fmt((r.get("last3") or {}).get("3d_unrefined_MaxF")),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
