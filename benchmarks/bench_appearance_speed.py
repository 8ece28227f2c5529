"""CPU inference speed and peak memory of the appearance network, side by side with its peers, in one run.

    python benchmarks/bench_appearance_speed.py [--threads 2] [--frames 30] [--size 512x384]

Methods (each in its own subprocess, so each peak resident memory is its own):
- ``learned``: waterseg's appearance network (EfficientNet-Lite0 + FPN, the shipped weights when present,
  else the same architecture with random weights) through ``LearnedSegmenter.predict`` (resize, network,
  softmax, resize back), on the CPU the traced, frozen graph (the default);
- ``learned-eager``: the same with the plain torch module (``optimize=False``);
- ``learned-lite1``: ``learned`` (the frozen graph) with the larger EfficientNet-Lite1 encoder (random
  weights: no Lite1 network is shipped), what a Lite1 network would cost as ``run mono`` runs it;
- ``learned-onnx``: the same network exported by ``waterseg export onnx`` at that size, run by
  onnxruntime (CPU provider, ``threads`` intra-op threads) through ``OnnxSegmenter.predict`` (the same
  resizing around it; exported in another process, so this one never imports torch);
- ``learned-net``: the network's forward pass alone at that size;
- ``learned-net-lite1`` / ``learned-net-lite2``: the same forward pass with the larger EfficientNet-Lite1 /
  Lite2 encoders (random weights; `--set model.encoder=efficientnet_lite1` in training);
- ``smp-unet-resnet18``: segmentation_models_pytorch's Unet with a ResNet-18 encoder, 3 classes, forward
  only (random weights: speed does not depend on them);
- ``graph``: the offline graph proposer (no torch), on the whole image.
Input: the real USV frames of ../shared/realdata/wasr-t-sequence when present (else random images),
resized to the size. Prints a table; writes benchmarks/results/appearance_speed.json.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import export_appearance

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "wasr-t-sequence"
METHODS = (
    "learned",
    "learned-eager",
    "learned-lite1",
    "learned-onnx",
    "learned-net",
    "learned-net-lite1",
    "learned-net-lite2",
    "smp-unet-resnet18",
    "graph",
)

#: the forward-pass methods' encoders
NET_ENCODERS = {
    "learned-net": "efficientnet_lite0",
    "learned-net-lite1": "efficientnet_lite1",
    "learned-net-lite2": "efficientnet_lite2",
}


def _frames(n: int, size: tuple[int, int]) -> list[np.ndarray]:
    import cv2

    files = sorted(ROOT.glob("*.jpg"))[:n] if ROOT.is_dir() else []
    if files:
        return [cv2.resize(cv2.imread(str(f))[..., ::-1], size, interpolation=cv2.INTER_AREA) for f in files]
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8) for _ in range(n)]


def _one(method: str, frames: list[np.ndarray], threads: int, warmup: int) -> dict[str, float]:
    fn = None
    if method not in ("graph", "learned-onnx"):
        import torch

        torch.set_num_threads(threads)
    if method == "learned-onnx":
        from waterseg.appearance.onnx_runtime import OnnxSegmenter

        h, w = frames[0].shape[:2]
        path = export_appearance((w, h))
        oseg = OnnxSegmenter(path, threads=threads)

        def fn(img: np.ndarray) -> None:
            oseg.predict(img)

    elif method in ("learned", "learned-eager", "learned-lite1"):
        import tempfile

        from waterseg.appearance.learned import LearnedSegmenter
        from waterseg.errors import DataError
        from waterseg.models.appearance import AppearanceNet, AppearanceNetConfig, save_appearance

        h, w = frames[0].shape[:2]
        optimize = method != "learned-eager"

        def random_weights(encoder: str) -> Path:
            tmp = Path(tempfile.mkdtemp()) / "random.pt"
            save_appearance(AppearanceNet(AppearanceNetConfig(encoder=encoder, decoder_channels=64)), tmp)
            return tmp

        if method == "learned-lite1":
            seg = LearnedSegmenter(random_weights("efficientnet_lite1"), size=(w, h), optimize=True)
        else:
            try:
                seg = LearnedSegmenter(size=(w, h), optimize=optimize)
            except DataError:  # no shipped weights in this tree: the same network, random weights
                seg = LearnedSegmenter(random_weights("efficientnet_lite0"), size=(w, h), optimize=optimize)

        def fn(img: np.ndarray) -> None:
            seg.predict(img)

    elif method in NET_ENCODERS or method == "smp-unet-resnet18":
        import torch

        if method in NET_ENCODERS:
            from waterseg.models.appearance import AppearanceNet, AppearanceNetConfig

            cfg = AppearanceNetConfig(encoder=NET_ENCODERS[method], decoder_channels=64)
            net: torch.nn.Module = AppearanceNet(cfg).eval()

            def forward(x: torch.Tensor) -> None:
                net({"image": x})

        else:
            import segmentation_models_pytorch as smp

            net = smp.Unet("resnet18", encoder_weights=None, classes=3).eval()

            def forward(x: torch.Tensor) -> None:
                net(x)

        def fn(img: np.ndarray) -> None:
            x = torch.from_numpy(img.transpose(2, 0, 1).astype(np.float32) / 255.0)[None]
            with torch.inference_mode():
                forward(x)

    else:
        from waterseg.appearance import GraphProposer

        prop = GraphProposer()

        def fn(img: np.ndarray) -> None:
            prop.propose(img)

    assert fn is not None
    for img in frames[:warmup]:
        fn(img)
    times = []
    for img in frames:
        t0 = time.perf_counter()
        fn(img)
        times.append(time.perf_counter() - t0)
    ms = np.asarray(times) * 1000
    return {
        "mean_ms": float(ms.mean()),
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
        "min_ms": float(ms.min()),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--size", default="512x384")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument(
        "--name", default="appearance_speed", help="results file name (benchmarks/results/NAME.json)"
    )
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.lower().split("x"))
    if args.one:
        res = _one(args.one, _frames(args.frames, (w, h)), args.threads, args.warmup)
        print(json.dumps(res))
        return
    from _common import write_json

    rows = {}
    for m in args.methods.split(","):
        cmd = [
            sys.executable,
            __file__,
            "--one",
            m,
            "--threads",
            str(args.threads),
            "--frames",
            str(args.frames),
        ]
        cmd += ["--size", args.size, "--warmup", str(args.warmup)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
        rows[m] = json.loads(out)
    print(
        f"{'method':20s} {'mean ms':>8s} {'median':>8s} {'p90':>8s} {'peak RSS MB':>12s}   ({args.size}, {args.threads} threads)"
    )
    for m, r in rows.items():
        print(
            f"{m:20s} {r['mean_ms']:8.1f} {r['median_ms']:8.1f} {r['p90_ms']:8.1f} {r['peak_rss_mb']:12.0f}"
        )
    write_json(
        args.name,
        {
            "size": [w, h],
            "threads": args.threads,
            "frames": args.frames,
            "real_frames": ROOT.is_dir(),
            "methods": rows,
        },
    )


if __name__ == "__main__":
    main()
