"""Peak memory of ``waterseg run mono`` on one photo of rising size: a frame larger than the work size
(4 MP) is processed at about 4 MP and answered at its own size, so memory stays bounded.

Each size runs in a fresh process (``waterseg run mono`` on one synthetic JPEG: sky, a far shore line,
water with texture), and its peak resident memory is read from the child's rusage.

    python benchmarks/bench_mono_memory.py                  # 1 MP to 48 MP
    python benchmarks/bench_mono_memory.py --sizes 8000x6000
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import write_json


def _photo(path: Path, w: int, h: int) -> None:
    rng = np.random.default_rng(0)
    img = np.zeros((h, w, 3), np.uint8)
    horizon = int(h * 0.42)
    img[:horizon] = (220, 200, 170)  # BGR sky
    img[horizon : horizon + h // 40] = (60, 80, 70)  # a far shore
    img[horizon + h // 40 :] = (90, 70, 40)  # water
    noise = rng.integers(0, 25, (h, w, 1), dtype=np.uint8)
    cv2.imwrite(str(path), cv2.add(img, np.repeat(noise, 3, axis=2)), [cv2.IMWRITE_JPEG_QUALITY, 90])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="1280x960,2000x1500,4000x3000,8000x6000")
    args = ap.parse_args()
    rows = []
    for size in args.sizes.split(","):
        w, h = (int(v) for v in size.split("x"))
        with tempfile.TemporaryDirectory() as tmp:
            photo = Path(tmp) / "photo.jpg"
            _photo(photo, w, h)
            cmd = [sys.executable, "-m", "waterseg.cli.main", "run", "mono", "--input", str(photo)]
            cmd += ["--out", str(Path(tmp) / "out"), "--video", "none"]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
            wall = time.perf_counter() - t0
            # each size in its own child: RUSAGE_CHILDREN's maximum is the largest child so far, and the
            # sizes rise, so it is this child's peak
            peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # MiB (Linux: KiB)
            mask = cv2.imread(str(Path(tmp) / "out" / "masks" / "photo.png"), cv2.IMREAD_UNCHANGED)
        rows.append(
            {
                "size": size,
                "megapixels": round(w * h / 1e6, 1),
                "exit": proc.returncode,
                "peak_rss_mib": round(peak),
                "wall_s": round(wall, 1),
                "mask_size": None if mask is None else f"{mask.shape[1]}x{mask.shape[0]}",
            }
        )
        r = rows[-1]
        print(
            f"{r['size']:>10s} {r['megapixels']:6.1f} MP  exit {r['exit']}  peak {r['peak_rss_mib']:6d} MiB  "
            f"{r['wall_s']:5.1f} s  mask {r['mask_size']}",
            flush=True,
        )
    write_json("mono_memory", {"rows": rows})


if __name__ == "__main__":
    main()
