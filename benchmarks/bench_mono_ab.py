"""``waterseg run mono`` of this checkout against an earlier commit, end to end, on the same host state:
the two run alternately, each command in its own process, so a host whose speed drifts slows both alike.

    python benchmarks/bench_mono_ab.py --against REV [--photos 128] [--rounds 3] [--name mono_ab]

``REV`` is checked out with ``git worktree`` into a temporary folder (removed at the end) and imported
from there (``PYTHONPATH``). The photos: real 512x384 photos (oasis-dev and MaSTr1325, as
``bench_speed.py`` picks them; noise images without ../shared/realdata) written under ``--photos`` names.
Each round runs, for each commit in turn, the default outputs and ``--no-overlays`` (masks and water
probabilities) on all the photos and on one photo; end to end is what the photos beyond the first add to
the one-photo run's wall in the same round (decode, network, every output written; process start and
network load cancel out). Every mask, water probability and overlay of the two commits is compared byte for
byte. ``--now-set KEY=VALUE`` (repeatable) goes to this checkout's runs only, ``--before-set`` to the
earlier commit's (``--against HEAD --before-set navigation.enabled=false``: a switch off against on, on the
same code). Prints a table; writes
benchmarks/results/NAME.json.
"""

from __future__ import annotations

import argparse
import filecmp
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ROOT, checkout, cpu_info, short_revision, write_json


def _wall(src: Path, inp: Path, out: Path, extra: list[str]) -> float:
    env = {**__import__("os").environ, "PYTHONPATH": str(src)}
    cmd = [sys.executable, "-m", "waterseg.cli.main", "run", "mono", "--input", str(inp), "--out", str(out)]
    t0 = time.perf_counter()
    subprocess.run([*cmd, *extra], env=env, check=True, capture_output=True)
    return time.perf_counter() - t0


def _same_outputs(a: Path, b: Path) -> dict[str, bool]:
    """Per output folder: whether every file of the two runs is the same, byte for byte."""
    out = {}
    for sub in ("masks", "water_prob", "overlays"):
        files = sorted(p.relative_to(a) for p in (a / sub).rglob("*") if p.is_file())
        out[sub] = bool(files) and all(filecmp.cmp(a / f, b / f, shallow=False) for f in files)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--against", required=True, help="the earlier commit (any git revision)")
    ap.add_argument("--photos", type=int, default=128)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--name", default="mono_ab", help="results file benchmarks/results/NAME.json")
    ap.add_argument(
        "--now-set",
        action="append",
        default=[],
        help="KEY=VALUE for this checkout's runs only (--set; e.g. settings the earlier commit lacks)",
    )
    ap.add_argument(
        "--before-set",
        action="append",
        default=[],
        help="KEY=VALUE for the earlier commit's runs only",
    )
    args = ap.parse_args()
    before_extra = [a for kv in args.before_set for a in ("--set", kv)]
    now_extra = [a for kv in args.now_set for a in ("--set", kv)]
    rev = short_revision(args.against)
    from bench_speed import _photos

    from waterseg.io import write_image

    cases = {"every output": [], "masks and probabilities (--no-overlays)": ["--no-overlays"]}
    fps: dict[str, dict[str, list[float]]] = {c: {"before": [], "now": []} for c in cases}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        photos = _photos(32)
        folder = work / "photos"
        folder.mkdir()
        for i in range(args.photos):
            write_image(folder / f"{i:04d}.jpg", photos[i % len(photos)])
        with checkout(rev, work / "before") as before:
            for r in range(args.rounds):
                for case, extra in cases.items():
                    for label, src in (("before", before), ("now", ROOT / "src")):
                        ex = extra + (now_extra if label == "now" else before_extra)
                        many = _wall(src, folder, work / f"{label}-{r}-{len(extra)}", ex)
                        one = _wall(src, folder / "0000.jpg", work / f"{label}-{r}-{len(extra)}-one", ex)
                        fps[case][label].append((args.photos - 1) / (many - one))
                        print(
                            f"round {r + 1} {label:6s} {case}: {fps[case][label][-1]:.1f} frames/s",
                            flush=True,
                        )
            same = _same_outputs(work / "before-0-0", work / "now-0-0")
    print(f"\n| outputs | {rev} frames/s | this checkout frames/s | ratio (median of rounds) |")
    print("|---|---:|---:|---:|")
    rows = {}
    for case in cases:
        b, n = fps[case]["before"], fps[case]["now"]
        ratio = float(np.median(np.array(n) / np.array(b)))
        rows[case] = {"before": b, "now": n, "ratio": ratio}
        print(
            f"| {case} | {np.median(b):.1f} ({min(b):.1f}-{max(b):.1f}) | {np.median(n):.1f} "
            f"({min(n):.1f}-{max(n):.1f}) | {ratio:.2f}x |"
        )
    print("\nthe same, byte for byte: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in same.items()))
    write_json(
        args.name,
        {"args": vars(args) | {"against": rev}, "rows": rows, "same_outputs": same, "cpu": cpu_info()},
    )


if __name__ == "__main__":
    main()
