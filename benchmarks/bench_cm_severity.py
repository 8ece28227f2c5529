"""How the image-only and the camera + LiDAR networks hold up as the adverse conditions get worse.

    python benchmarks/bench_cm_severity.py [--runs DIR] [--levels 0,1,2,3] [--frames 8] [--name NAME]

Takes the networks Table 1 of ``bench_cm.py`` trained (every seed's best epoch, chosen on the ordinary
validation split) and scores them, without retraining, on the same validation scenes rendered at rising
severity: level 0 is the validation split itself; levels 1-3 keep each sequence's seed (same harbour,
same boats, same motion) and make its condition harsher (denser fog, which also drops LiDAR returns;
a darker, noisier night; stronger over-exposure; stronger sun glitter). Prints the refined-2D MaxF per
level and network (mean ± std over seeds), each CM network's gain over its image-only twin, and the
per-condition split; writes benchmarks/results/cm_severity.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import write_json
from bench_cm import SPLITS

HERE = Path(__file__).resolve().parent
#: condition fields per severity level (level 0: the preset as it is)
SEVERITY: dict[str, list[dict[str, float]]] = {
    "fog": [{}, {"fog_visibility": 120.0}, {"fog_visibility": 70.0}, {"fog_visibility": 40.0}],
    "night": [
        {},
        {"exposure": 0.45, "noise_sigma": 6.0},
        {"exposure": 0.3, "noise_sigma": 7.0},
        {"exposure": 0.2, "noise_sigma": 8.0},
    ],
    "overexposed": [{}, {"exposure": 3.5}, {"exposure": 4.5}, {"exposure": 6.0}],
    "glitter": [
        {},
        {"glitter": 10.0, "sun_intensity": 1.6},
        {"glitter": 15.0, "sun_intensity": 1.9},
        {"glitter": 22.0, "sun_intensity": 2.2},
    ],
}
PAIRS = (("UNet", "CM-UNet"), ("DeepLabV3+", "CM-DeepLabV3+"), ("FCN", "CM-FCN"))


def make_level(root: Path, level: int, frames: int, seed: int) -> Path:
    """The validation split at ``level`` (the seeds bench_cm.py gives its validation sequences)."""
    from waterseg.sim import create_config, generate, write_sequence

    dst = root / f"level{level}"
    for k, preset in enumerate(SPLITS["shift"]["val"]):
        seq = dst / preset
        calib = seq / "training" / "calib"
        if calib.is_dir() and len(list(calib.iterdir())) >= frames:
            continue
        cfg = create_config(preset, frames=frames, seed=seed + 100 + k)
        cond = dataclasses.replace(cfg.condition, **SEVERITY[preset][level])
        cam = dataclasses.replace(cfg.camera, width=640, height=320)
        cfg = dataclasses.replace(cfg, camera=cam, condition=cond)
        write_sequence(seq, cfg, "kitti", generate(cfg))
    return dst


def score(model_path: Path, level_root: Path) -> dict[str, dict[str, float]]:
    """Refined 2D and unrefined / refined 3D MaxF per condition and pooled."""
    from waterseg.train import CMFrames, load_model, model_counts

    model, meta = load_model(model_path)
    tc = meta.get("train_config", {})
    size, n = tuple(tc.get("size", (320, 160))), int(tc.get("num_points", 2048))
    pooled: dict = {}
    out: dict[str, dict[str, float]] = {}
    for seq in sorted(p for p in level_root.iterdir() if p.is_dir()):
        counts = model_counts(model, CMFrames(seq, size=size, num_points=n))
        out[seq.name] = _maxf(counts)
        for k, c in counts.items():
            pooled[k] = pooled[k] + c if k in pooled else c
    out["all"] = _maxf(pooled)
    return out


def _maxf(counts: dict) -> dict[str, float]:
    from waterseg.metrics import road_metrics

    res = {}
    for key, name in (("2d_refined", "2d"), ("3d", "3d_unrefined"), ("3d_refined", "3d")):
        c = counts.get(key)
        if c is not None and c.positives + c.negatives:
            res[name] = road_metrics(c).max_f * 100
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=Path, default=HERE / "results" / "cm_work" / "runs-shift-cpu-small")
    ap.add_argument("--work", type=Path, default=HERE / "results" / "cm_work" / "severity")
    ap.add_argument("--levels", default="0,1,2,3")
    ap.add_argument("--frames", type=int, default=8, help="per condition (bench_cm.py's --val-frames)")
    ap.add_argument("--seed", type=int, default=1, help="bench_cm.py's --seed")
    ap.add_argument("--name", default="cm_severity", help="results file benchmarks/results/NAME.json")
    args = ap.parse_args()
    from waterseg.train.ablate import _slug

    levels = [int(v) for v in args.levels.split(",")]
    table = json.loads((args.runs / "table1" / "table.json").read_text())
    nets = {r["row"]: r for r in table["rows"]}
    results: dict = {"levels": {}, "severity": SEVERITY}
    for level in levels:
        root = make_level(args.work, level, args.frames, args.seed)
        per_net: dict = {}
        for name, row in nets.items():
            seeds = row.get("seeds") or [None]
            runs = []
            for s in seeds:
                d = args.runs / "table1" / _slug(name) / (f"seed-{s}" if s is not None else "")
                runs.append(score(d / "best.pt", root))
            per_net[name] = {"seeds": seeds, "runs": runs}
            print(f"level {level} {name:<15} " + _fmt_runs(runs, "all", "2d"), flush=True)
        results["levels"][level] = per_net
        write_json(args.name, results | {"partial": True})
    _print_tables(results, levels)
    path = write_json(args.name, results)
    print(f"wrote {path}")


def _vals(runs: list[dict], cond: str, key: str) -> list[float]:
    return [r[cond][key] for r in runs if key in r.get(cond, {})]


def _fmt_runs(runs: list[dict], cond: str, key: str) -> str:
    v = _vals(runs, cond, key)
    return "-" if not v else f"{np.mean(v):.2f} ± {np.std(v):.2f}"


def _print_tables(results: dict, levels: list[int]) -> None:
    lv = results["levels"]
    print("\nrefined 2D MaxF %, all four conditions pooled (mean ± std over seeds):\n")
    print("| network | " + " | ".join(f"level {k}" for k in levels) + " |")
    print("|---|" + "---:|" * len(levels))
    for name in lv[levels[0]]:
        print(f"| {name} | " + " | ".join(_fmt_runs(lv[k][name]["runs"], "all", "2d") for k in levels) + " |")
    print("\nCM gain over the image-only twin, refined 2D MaxF points (mean over seeds; per condition):\n")
    conds = ["all", *SPLITS["shift"]["val"]]
    print("| pair | level | " + " | ".join(conds) + " |")
    print("|---|---:|" + "---:|" * len(conds))
    for img, cm in PAIRS:
        if img not in lv[levels[0]] or cm not in lv[levels[0]]:
            continue
        for k in levels:
            cells = []
            for c in conds:
                a, b = _vals(lv[k][img]["runs"], c, "2d"), _vals(lv[k][cm]["runs"], c, "2d")
                cells.append(f"{np.mean(b) - np.mean(a):+.2f}" if a and b else "-")
            print(f"| {cm} vs {img} | {k} | " + " | ".join(cells) + " |")
    print("\nunrefined / refined 3D MaxF % of the CM networks, pooled:\n")
    print("| network | " + " | ".join(f"level {k}" for k in levels) + " |")
    print("|---|" + "---:|" * len(levels))
    for name in lv[levels[0]]:
        if not name.startswith("CM-"):
            continue
        cells = [
            f"{_fmt_runs(lv[k][name]['runs'], 'all', '3d_unrefined')} / {_fmt_runs(lv[k][name]['runs'], 'all', '3d')}"
            for k in levels
        ]
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
