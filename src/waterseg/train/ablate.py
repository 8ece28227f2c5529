"""The CM paper's experiment grids (``waterseg ablate --table N``), trained and scored row by row.

Table 1: image-only vs CM for each 2D network (UNet, FCN, DeepLabV3+).
Table 2: the modules, added one at a time to the image-only UNet: C (3D-to-2D: PointNet++ features
scattered into the image and fused), A (2D-to-3D: image features on the points before PointNet++),
D (refined 2D), E (refined 3D). Rows 2 and 3 differ only in A, the "early 3D module": their 3D MaxF
shows what image features give the point branch.
Table 3: image-wise fusion strategies on CM-UNet (max, sum, concat, conv + CBAM, conv + CEN).
Table 4: prediction fusion strategies on CM-UNet (max, sum, mean, uncertainty-aware).

Each row trains with the same preset, data and seed, is scored on the validation split (2D: MaxF,
AvgPrec, PRE, REC, FPR, FNR, Acc of the refined 2D output; 3D: MaxF, AvgPrec, PRE of the refined 3D
output), and its result is kept in ``<out>/table<N>/<row>/result.json``, so an interrupted grid
continues where it stopped. The table is written as markdown and JSON.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from waterseg.config import to_dict
from waterseg.errors import ConfigError
from waterseg.io import atomic_write_text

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
    **overrides: Any,
) -> dict[str, Any]:
    """Train and score every row of ``table``; returns {"rows": [...], "markdown": str}."""
    from waterseg.train.loop import create_train_config, load_checkpoint, train

    if table not in TABLES:
        raise ConfigError(f"unknown table {table}; choose one of {sorted(TABLES)}")
    out = Path(out) / f"table{table}"
    rows = []
    for name, arch, model_over in TABLES[table]:
        row_dir = out / _slug(name)
        result_path = row_dir / "result.json"
        if result_path.is_file():
            rows.append(json.loads(result_path.read_text()))
            continue
        cfg = create_train_config(preset, arch, model=model_over, **overrides)
        signature = json.dumps(to_dict(cfg), sort_keys=True, default=str)  # the whole run's configuration
        same = _find_same(out.parent, signature)
        if same is not None:  # the same run is a row of another table: reuse it
            row = {**same, "row": name, "reused_from": same.get("row")}
            atomic_write_text(result_path, json.dumps(row, indent=2))
            rows.append(row)
            continue
        if progress:
            progress(f"table {table}: {name}")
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
            "2d": {k: val.get("2d_refined", {}).get(k) for k in _2D_KEYS},
            "3d": {k: val.get("3d_refined", {}).get(k) for k in _3D_KEYS} if "3d_refined" in val else None,
            "3d_unrefined": {k: val.get("3d", {}).get(k) for k in _3D_KEYS} if "3d" in val else None,
            "train_s": wall,
            "train_frames_per_s": last.get("train_frames_per_s"),
            "epochs": cfg.epochs,
            "preset": preset,
            "signature": signature,
        }
        atomic_write_text(result_path, json.dumps(row, indent=2))
        rows.append(row)
    md = _markdown(table, rows)
    atomic_write_text(out / "table.md", md)
    atomic_write_text(out / "table.json", json.dumps({"table": table, "rows": rows}, indent=2))
    return {"rows": rows, "markdown": md}


def _find_same(root: Path, signature: str) -> dict[str, Any] | None:
    for path in sorted(root.glob("table*/*/result.json")):
        try:
            row = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if row.get("signature") == signature and "reused_from" not in row:
            return dict(row)
    return None


def _fmt(v: Any) -> str:
    return "-" if v is None else f"{v:.2f}"


def _markdown(table: int, rows: list[dict[str, Any]]) -> str:
    head = ["row", *(f"2D {k}" for k in _2D_KEYS), *(f"3D {k}" for k in _3D_KEYS)]
    lines = [f"Table {table}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        d3 = r["3d"] or {}
        cells = [r["row"], *(_fmt(r["2d"][k]) for k in _2D_KEYS), *(_fmt(d3.get(k)) for k in _3D_KEYS)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
