"""What the planner outputs' parts cost a frame in ``run mono``'s pipeline, in one process: the mono step
with a camera height and field of view given (the planner outputs on) on real 512x384 photos (oasis-dev, as
``bench_speed.py`` picks them; noise images without ../shared/realdata), and, inside it, the navigator's
update and its parts (the regions, their measurement, free space, the bird's-eye grid, the tracker), each
timed by wrapping the function the navigator calls. Medians over ``--rounds`` passes over the photos.

    python benchmarks/bench_navigation_parts.py [--photos 64] [--rounds 3] [--name navigation_parts]

Prints a table and writes benchmarks/results/NAME.json.
"""

from __future__ import annotations

import argparse
import glob
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine, write_json

import waterseg.navigation.navigator as nav
from waterseg.mono import MonoPipelineConfig, MonoWaterSegmenter
from waterseg.types import Frame

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
#: (what the table calls it, the object holding it, its attribute)
PARTS = (
    ("navigator update", nav.Navigator, "update"),
    ("regions", nav, "obstacle_components"),
    ("measurement", nav, "measure_obstacles"),
    ("free space", nav, "free_space"),
    ("bird's-eye grid", nav, "bev_grid"),
    ("tracker", nav.Tracker, "update"),
)


def _photos(n: int) -> list[np.ndarray]:
    paths = sorted(glob.glob(str(REALDATA / "oasis-dev" / "**" / "*.jpg"), recursive=True))[:n]
    if not paths:
        rng = np.random.default_rng(0)
        return [rng.integers(0, 256, (384, 512, 3), dtype=np.uint8) for _ in range(n)]
    return [cv2.cvtColor(cv2.resize(cv2.imread(p), (512, 384)), cv2.COLOR_BGR2RGB) for p in paths]


def _timed(acc: dict[str, float], name: str, f: Callable[..., Any]) -> Callable[..., Any]:
    def g(*a: Any, **k: Any) -> Any:
        t = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            acc[name] = acc.get(name, 0.0) + time.perf_counter() - t

    return g


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--photos", type=int, default=64)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--name", default="navigation_parts")
    args = ap.parse_args()
    imgs = _photos(args.photos)
    acc: dict[str, float] = {}
    for name, owner, attr in PARTS:
        setattr(owner, attr, _timed(acc, name, getattr(owner, attr)))
    pipe = MonoWaterSegmenter(MonoPipelineConfig(camera_height_m=1.5, hfov_deg=60))
    for im in imgs[:4]:
        pipe.step(Frame(im))
    rounds: dict[str, list[float]] = {}
    for _ in range(args.rounds):
        acc.clear()
        t = time.perf_counter()
        for im in imgs:
            pipe.step(Frame(im))
        rounds.setdefault("mono step", []).append(1000 * (time.perf_counter() - t) / len(imgs))
        for name, *_ in PARTS:
            rounds.setdefault(name, []).append(1000 * acc.get(name, 0.0) / len(imgs))
    pipe.close()
    rows = {k: {"median_ms": float(np.median(v)), "rounds_ms": v} for k, v in rounds.items()}
    print("| part | ms a frame (median of rounds) |\n|---|---:|")
    for k, r in rows.items():
        print(f"| {k} | {r['median_ms']:.2f} |")
    path = write_json(
        args.name, {"machine": machine(), "args": vars(args), "photos": len(imgs), "rows": rows}
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
