"""The appearance network's backends and precisions, side by side on real photos, in one run, interleaved.

    python benchmarks/bench_int8.py [--threads 2] [--rounds 3] [--size 512x384]

Rows (the shipped weights in each):
- ``torch fp32``: ``LearnedSegmenter`` (the traced, frozen graph), what auto ran before INT8;
- ``onnxruntime fp32``: the network exported by ``waterseg export onnx``, on onnxruntime: the reference
  the issue of speed measures against;
- ``openvino fp32``: that file on OpenVINO, forced to f32;
- ``onnxruntime int8``: ``export onnx --int8 --quantizer onnxruntime`` (onnxruntime's QDQ quantizer,
  calibrated on the same frames as the shipped INT8 network), on onnxruntime;
- ``openvino int8``: the shipped INT8 network (NNCF), on OpenVINO: auto's choice with the openvino extra.
Frames: the 38 MaSTr1325 val frames (no INT8 network calibrated on them) and the 122 oasis-dev photos, of
which the 61 that calibrated the INT8 networks (every other one; the file's metadata lists them) are also
scored apart from the 61 that did not. Per backend: the median ``predict`` time over
``--rounds`` passes in which the backends take turns frame by frame (resize in and out included), the
speed-up over onnxruntime fp32, water IoU (mean per image) and mIoU (pooled) against the ground truth,
and label agreement with onnxruntime fp32. Prints a table; writes benchmarks/results/int8.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import export_appearance, write_json

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
#: what the shipped INT8 network was calibrated on (scripts/build_int8.sh): the onnxruntime row uses the same
CALIBRATION = "oasis:{root}/oasis-dev"


def _segmenters(size: tuple[int, int], threads: int, work: Path) -> dict[str, object]:
    from waterseg._shipped import shipped_appearance_int8
    from waterseg.appearance.learned import LearnedSegmenter
    from waterseg.appearance.onnx_runtime import OnnxSegmenter
    from waterseg.appearance.openvino_runtime import OpenVinoSegmenter
    from waterseg.export import export_appearance_int8

    fp32 = export_appearance(size)
    ort_int8 = export_appearance_int8(
        work / "ort-int8.onnx",
        [CALIBRATION.format(root=REALDATA)],
        size=size,
        frames=61,
        quantizer="onnxruntime",
    )
    int8 = shipped_appearance_int8()
    segs: dict[str, object] = {
        "torch fp32": LearnedSegmenter(size=size, threads=threads),
        "onnxruntime fp32": OnnxSegmenter(fp32, threads=threads),
        "openvino fp32": OpenVinoSegmenter(fp32, threads=threads, precision="f32"),
        "onnxruntime int8": OnnxSegmenter(ort_int8, threads=threads),
    }
    if int8 is not None and size == (512, 384):
        segs["openvino int8"] = OpenVinoSegmenter(int8, threads=threads)
    return segs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--size", default="512x384")
    ap.add_argument("--limit", type=int, default=0, help="frames per set (0: all)")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    size = tuple(int(v) for v in args.size.split("x"))
    import torch

    torch.set_num_threads(args.threads)
    import onnx

    from waterseg._shipped import shipped_appearance_int8
    from waterseg.metrics import confusion_matrix, iou_per_class, water_iou
    from waterseg.train.appearance import load_labelled

    int8 = shipped_appearance_int8()
    meta = {p.key: p.value for p in onnx.load(str(int8)).metadata_props} if int8 else {}
    calibrated = set(meta.get("calibration_ids", "").split(","))
    oasis = load_labelled([f"oasis:{REALDATA / 'oasis-dev'}"])
    sets = {
        "mastr1325 val": load_labelled([f"mastr1325:{REALDATA / 'mastr1325'}?split=val"]),
        "oasis-dev": oasis,
        "oasis-dev not calibrated on": [it for it in oasis if it.id not in calibrated],
    }
    if args.limit:
        sets = {k: v[: args.limit] for k, v in sets.items()}
    work = Path(tempfile.mkdtemp())
    segs = _segmenters(size, args.threads, work)  # type: ignore[arg-type]
    names = list(segs)
    for seg in segs.values():  # warm-up: graph building and compilation are not per-frame costs
        seg.predict(sets["mastr1325 val"][0].image)  # type: ignore[attr-defined]
    times: dict[str, list[float]] = {n: [] for n in names}
    labels: dict[str, dict[str, list[np.ndarray]]] = {n: {s: [] for s in sets} for n in names}
    held = "oasis-dev not calibrated on"
    for r in range(args.rounds):
        for set_name, items in sets.items():
            if set_name == held:  # its labels are oasis-dev's, picked below
                continue
            for i, it in enumerate(items):
                k = (i + r) % len(names)
                for name in names[k:] + names[:k]:  # each backend first in turn
                    t0 = time.perf_counter()
                    prob = segs[name].predict(it.image)  # type: ignore[attr-defined]
                    times[name].append(time.perf_counter() - t0)
                    if r == 0:
                        labels[name][set_name].append(prob.argmax(-1).astype(np.uint8))
    keep = [i for i, it in enumerate(oasis) if it.id not in calibrated]
    for name in names:
        labels[name][held] = [labels[name]["oasis-dev"][i] for i in keep]
    ref = "onnxruntime fp32"
    ref_ms = 1000 * float(np.median(times[ref]))
    rows = []
    for name in names:
        row: dict[str, object] = {"backend": name, "ms": 1000 * float(np.median(times[name]))}
        row["speedup_vs_onnxruntime_fp32"] = ref_ms / float(row["ms"])  # type: ignore[arg-type]
        for set_name, items in sets.items():
            preds = labels[name][set_name]
            gts = [it.labels for it in items]
            conf = sum(confusion_matrix(p, g, 3) for p, g in zip(preds, gts, strict=True))
            row[set_name] = {
                "water_iou": float(np.mean([water_iou(p, g) for p, g in zip(preds, gts, strict=True)])),
                "miou": float(np.mean(iou_per_class(conf))),
                "agreement": float(
                    np.mean([np.mean(p == q) for p, q in zip(preds, labels[ref][set_name], strict=True)])
                ),
                "frames": len(items),
            }
        rows.append(row)
    print()
    print(
        "| backend | ms / photo | vs onnxruntime fp32 | MaSTr1325 val water IoU / mIoU / agreement "
        "| oasis-dev water IoU / mIoU / agreement | agreement, oasis-dev not calibrated on |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for row in rows:
        m, o, h = row["mastr1325 val"], row["oasis-dev"], row["oasis-dev not calibrated on"]
        print(
            f"| {row['backend']} | {row['ms']:.1f} | {row['speedup_vs_onnxruntime_fp32']:.2f}x "
            f"| {m['water_iou']:.4f} / {m['miou']:.4f} / {100 * m['agreement']:.2f} % "  # type: ignore[index]
            f"| {o['water_iou']:.4f} / {o['miou']:.4f} / {100 * o['agreement']:.2f} % "  # type: ignore[index]
            f"| {100 * h['agreement']:.2f} % ({h['frames']}) |"  # type: ignore[index]
        )
    path = write_json(
        "int8",
        {
            "size": list(size),
            "threads": args.threads,
            "rounds": args.rounds,
            "rows": rows,
        },
    )
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
