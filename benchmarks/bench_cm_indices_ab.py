"""The CM network's point indices of this checkout against an earlier commit, in one process, alternating:
``cm_neighbourhoods`` of the two versions on the same frame (640x320, 16384 points, the exported
CM-UNet's levels), so a host whose speed drifts slows both alike.

    python benchmarks/bench_cm_indices_ab.py --against REV [--rounds 7] [--calls 20] [--name cm_indices_ab]

``REV``'s ``waterseg/lidar/neighbourhoods.py`` is read with ``git show`` and loaded as its own module (it
imports only numpy, scipy, OpenCV, fpsample and pykdtree). Each round times ``--calls`` calls of each
version (the order alternating by round); a version's number is the median over rounds of its median per
call. Every index array of the two is compared. Prints a table; writes benchmarks/results/NAME.json.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ROOT, cpu_info, random_cm_network, short_revision, write_json

MODULE = "src/waterseg/lidar/neighbourhoods.py"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--against", required=True, help="the earlier commit (any git revision)")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--calls", type=int, default=20)
    ap.add_argument("--name", default="cm_indices_ab", help="results file benchmarks/results/NAME.json")
    args = ap.parse_args()
    rev = short_revision(args.against)
    show = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{MODULE}"], capture_output=True, text=True)
    if show.returncode:
        sys.exit(f"error: {args.against!r} has no {MODULE}")
    from bench_cm import _timing_batch

    import waterseg.lidar.neighbourhoods as now

    with tempfile.TemporaryDirectory() as tmp:
        old_file = Path(tmp) / "neighbourhoods_before.py"
        old_file.write_text(show.stdout)
        spec = importlib.util.spec_from_file_location("neighbourhoods_before", old_file)
        assert spec is not None and spec.loader is not None
        before = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(before)
        _, net, frame = random_cm_network(Path(tmp), _timing_batch())
    call = (frame["points"], frame["pixels"], frame["valid"], net.size, net.levels, net.image_stride)
    call += (net.dilation, net.fps_candidates)
    a, b = before.cm_neighbourhoods(*call), now.cm_neighbourhoods(*call)
    same = all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    ms: dict[str, list[float]] = {"before": [], "now": []}
    versions = (("before", before), ("now", now))
    for r in range(args.rounds):
        for label, mod in versions if r % 2 == 0 else versions[::-1]:
            ts = []
            for _ in range(args.calls):
                t0 = time.perf_counter()
                mod.cm_neighbourhoods(*call)
                ts.append(time.perf_counter() - t0)
            ms[label].append(1000 * float(np.median(ts)))
    print(f"\n| code | indices ms (median over {args.rounds} rounds) | range |")
    print("|---|---:|---|")
    for label, name in (("before", rev), ("now", "this checkout")):
        v = ms[label]
        print(f"| {name} | {np.median(v):.2f} | {min(v):.2f}-{max(v):.2f} |")
    print(f"\nthe same indices: {'yes' if same else 'NO'}")
    write_json(
        args.name, {"args": vars(args) | {"against": rev}, "ms": ms, "same_indices": same, "cpu": cpu_info()}
    )


if __name__ == "__main__":
    main()
