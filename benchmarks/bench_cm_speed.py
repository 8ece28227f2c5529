"""CPU inference speed of the camera + LiDAR networks on torch and on onnxruntime, side by side in one run.

    python benchmarks/bench_cm_speed.py [--threads 2] [--runs 5] [--preset cpu-small]

Rows:
- every CM architecture (cm-unet, unet, cm-fcn, fcn, cm-deeplabv3plus, deeplabv3plus) of ``--preset``,
  randomly initialised (speed does not depend on the weights), at 320x640 with 16384 points, batch 1:
  ``torch`` is the network's forward (PointNet++'s sampling, kNN and the scatters inside), ``onnx`` the
  same network exported by ``waterseg export onnx`` (the split graph) run by onnxruntime, with the point
  branch's indices from numpy (``waterseg.lidar.neighbourhoods``, timed apart as ``indices``);
- ``shipped cm-unet``: ``LidarCameraWaterSegmenter.step`` end to end (prepare, network, outputs) on the
  real KITTI scans of ../shared/realdata/kitti-object with the checkpoint waterseg ships (320x160, 2048
  points), torch against its ONNX export.
Median of ``--runs`` after 2 warm-ups. Prints a table; writes benchmarks/results/cm_speed.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import random_cm_network

KITTI = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "kitti-object"
ARCHS = ("cm-unet", "unet", "cm-fcn", "fcn", "cm-deeplabv3plus", "deeplabv3plus")


def _median_ms(fn, runs: int) -> tuple[float, float, float]:
    times = []
    for i in range(runs + 2):
        t0 = time.perf_counter()
        fn()
        if i >= 2:
            times.append(time.perf_counter() - t0)
    return 1000 * float(np.median(times)), 1000 * float(np.min(times)), 1000 * float(np.max(times))


def _network_row(arch: str, preset: str, runs: int, work: Path, batch: dict) -> dict:
    import torch

    from waterseg.lidar.neighbourhoods import cm_neighbourhoods

    model, net, frame = random_cm_network(work, batch, preset, arch)

    def run_torch() -> None:
        with torch.no_grad():
            model(batch)

    def indices() -> list:
        if not net.index_inputs:
            return []
        return cm_neighbourhoods(
            frame["points"],
            frame["pixels"],
            frame["valid"],
            net.size,
            net.levels,
            net.image_stride,
            net.dilation,
            net.fps_candidates,
        )

    feed = {"image": frame["image"][None]}
    if net.index_inputs:
        feed |= {k: frame[k][None] for k in ("points", "pixels", "valid")}
        feed |= dict(zip(net.index_inputs, indices(), strict=True))
    feed = {k: v for k, v in feed.items() if k in net.inputs}

    def run_session() -> None:
        net.session.run(net.outputs, feed)

    def run_onnx() -> None:
        idx = indices()
        f = feed | dict(zip(net.index_inputs, idx, strict=True)) if idx else feed
        net.session.run(net.outputs, f)

    t_med, t_min, t_max = _median_ms(run_torch, runs)
    o_med, o_min, o_max = _median_ms(run_onnx, runs)
    s_med, _, _ = _median_ms(run_session, runs)
    i_med = _median_ms(indices, runs)[0] if net.index_inputs else 0.0
    print(
        f"{arch:<18} torch {t_med:7.1f} ms   onnx {o_med:7.1f} ms (session {s_med:.1f} + indices {i_med:.1f})",
        flush=True,
    )
    return {
        "network": arch,
        "size": "640x320",
        "points": 16384,
        "torch_ms": t_med,
        "torch_range_ms": [t_min, t_max],
        "onnx_ms": o_med,
        "onnx_range_ms": [o_min, o_max],
        "onnx_session_ms": s_med,
        "onnx_indices_ms": i_med,
        "onnx_mb": net.path.stat().st_size / 1e6,
    }


def networks(preset: str, runs: int, work: Path) -> list[dict]:
    from bench_cm import _timing_batch

    batch = _timing_batch()
    return [_network_row(arch, preset, runs, work, batch) for arch in ARCHS]


def shipped(runs: int, work: Path) -> list[dict]:
    from waterseg.calibration import load_lidar_camera
    from waterseg.export import export_cm_onnx
    from waterseg.io import read_image
    from waterseg.lidar import SHIPPED_CHECKPOINT, LidarCameraWaterSegmenter

    if not KITTI.is_dir():
        return []
    frames = []
    for img in sorted((KITTI / "image_2").glob("*.png")):
        pts = np.fromfile(KITTI / "velodyne" / f"{img.stem}.bin", np.float32).reshape(-1, 4)
        frames.append((read_image(img), pts, load_lidar_camera(KITTI / "calib" / f"{img.stem}.txt")))
    onnx_path = export_cm_onnx(work / "shipped.onnx")
    rows = []
    for backend, ck in (("torch", SHIPPED_CHECKPOINT), ("onnx", onnx_path)):
        segs = [LidarCameraWaterSegmenter(ck, cal) for _, _, cal in frames]

        def step(segs: list = segs, k: list = [0]) -> None:  # noqa: B006 - the call counter
            i = k[0] % len(frames)
            k[0] += 1
            segs[i].segment(frames[i][0], frames[i][1])

        med, lo, hi = _median_ms(step, max(runs, 6))
        rows.append(
            {
                "network": f"shipped cm-unet ({backend})",
                "size": "320x160",
                "points": 2048,
                "step_ms": med,
                "range_ms": [lo, hi],
            }
        )
        print(
            f"shipped cm-unet {backend:<6} step {med:7.1f} ms ({lo:.0f}-{hi:.0f}) on real KITTI scans",
            flush=True,
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--preset", default="cpu-small")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "cm_speed.json")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    import os

    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    work = Path(tempfile.mkdtemp())
    rows = networks(args.preset, args.runs, work) + shipped(args.runs, work)
    print()
    print("| network | torch ms | onnxruntime ms (session + numpy indices) |")
    print("|---|---:|---:|")
    for r in rows:
        if "torch_ms" in r:
            print(
                f"| {r['network']} | {r['torch_ms']:.1f} | {r['onnx_ms']:.1f} ({r['onnx_session_ms']:.1f} + {r['onnx_indices_ms']:.1f}) |"
            )
        else:
            print(f"| {r['network']} | step {r['step_ms']:.1f} | |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"threads": args.threads, "preset": args.preset, "rows": rows}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
