"""The appearance network's backends and precisions, side by side on real photos, in one run, interleaved.

    python benchmarks/bench_int8.py [--threads 2] [--rounds 3] [--size 512x384] [--no-runs] [--name int8]

Rows (the shipped weights in each):
- ``torch fp32``: ``LearnedSegmenter`` (the traced, frozen graph), what auto ran before INT8;
- ``onnxruntime fp32``: the network exported by ``waterseg export onnx``, on onnxruntime: the reference
  the issue of speed measures against;
- ``openvino fp32``: that file on OpenVINO, forced to f32;
- ``onnxruntime int8``: ``export onnx --int8 --quantizer onnxruntime`` (onnxruntime's QDQ quantizer,
  calibrated on the same frames as the shipped INT8 network), on onnxruntime;
- ``openvino int8``: the shipped INT8 network (NNCF), on OpenVINO: auto's choice with the openvino extra.
Then, as a run of frames runs them (``--no-runs`` leaves it out): the photos through each backend as fast as
it goes, one frame at a time on every thread, or two frames side by side on two threads (onnxruntime: two
sessions of one thread each; OpenVINO: one network of two streams, what ``run mono`` runs from its second
frame on), its frames a second over a pass (the median of the rounds, the rows' order rotating), the
speed-up over onnxruntime fp32 one frame at a time, and whether every label is the one that backend gives a
frame alone.
Frames: the 38 MaSTr1325 val frames (no INT8 network calibrated on them) and the 122 oasis-dev photos, of
which the 61 that calibrated the INT8 networks (every other one; the file's metadata lists them) are also
scored apart from the 61 that did not. Per backend: the median ``predict`` time over
``--rounds`` passes in which the backends take turns frame by frame (resize in and out included), the
speed-up over onnxruntime fp32, water IoU (mean per image) and mIoU (pooled) against the ground truth,
and label agreement with onnxruntime fp32. Prints the tables; writes benchmarks/results/NAME.json.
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


def _pass(predicts: list, images: list[np.ndarray]) -> tuple[float, list[np.ndarray]]:
    """(seconds a frame, labels): ``images`` through the ``predicts`` side by side (one thread each, the
    images dealt out in turn), as fast as they go."""
    from concurrent.futures import ThreadPoolExecutor

    out: list[np.ndarray] = [np.empty(0)] * len(images)

    def work(k: int) -> None:
        for i in range(k, len(images), len(predicts)):
            out[i] = predicts[k](images[i]).argmax(-1).astype(np.uint8)

    t0 = time.perf_counter()
    with ThreadPoolExecutor(len(predicts)) as pool:
        list(pool.map(work, range(len(predicts))))
    return (time.perf_counter() - t0) / len(images), out


def _runs(size: tuple[int, int], threads: int, images: list[np.ndarray], rounds: int) -> list[dict]:
    """The backends as a run of frames runs them (see the module's doc)."""
    from waterseg._shipped import shipped_appearance_int8
    from waterseg.appearance.onnx_runtime import OnnxSegmenter
    from waterseg.appearance.openvino_runtime import OpenVinoSegmenter

    fp32, int8 = export_appearance(size), shipped_appearance_int8()
    ort = [OnnxSegmenter(fp32, threads=1) for _ in range(2)]
    cases: dict[str, list] = {
        "onnxruntime fp32, one frame at a time": [OnnxSegmenter(fp32, threads=threads).predict],
        "onnxruntime fp32, two frames side by side (two sessions)": [s.predict for s in ort],
        "openvino fp32, two frames side by side (two streams)": [
            OpenVinoSegmenter(fp32, precision="f32", streams=2).predict
        ]
        * 2,
    }
    if int8 is not None and size == (512, 384):
        cases["openvino int8, one frame at a time"] = [OpenVinoSegmenter(int8, threads=threads).predict]
        cases["openvino int8, two frames side by side (two streams): run mono's default"] = [
            OpenVinoSegmenter(int8, streams=2).predict
        ] * 2
    alone = {"onnxruntime": cases["onnxruntime fp32, one frame at a time"][0]}
    if int8 is not None and size == (512, 384):
        alone["openvino int8"] = cases["openvino int8, one frame at a time"][0]
    alone["openvino fp32"] = OpenVinoSegmenter(fp32, precision="f32", threads=threads).predict
    names = list(cases)
    for fns in cases.values():  # warm-up
        _pass(fns, images[:4])
    secs: dict[str, list[float]] = {n: [] for n in names}
    same: dict[str, bool] = {}
    for r in range(rounds):
        k = r % len(names)
        for name in names[k:] + names[:k]:
            t, labels = _pass(cases[name], images)
            secs[name].append(t)
            if r == 0:
                key = next(a for a in alone if name.startswith(a))
                ref = [alone[key](img).argmax(-1).astype(np.uint8) for img in images]
                same[name] = all(np.array_equal(a, b) for a, b in zip(labels, ref, strict=True))
    base = float(np.median(secs[names[0]]))
    return [
        {
            "case": n,
            "ms_per_frame": 1000 * float(np.median(secs[n])),
            "frames_per_s": 1 / float(np.median(secs[n])),
            "speedup_vs_onnxruntime_fp32": base / float(np.median(secs[n])),
            "same_labels_as_alone": same[n],
        }
        for n in names
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--size", default="512x384")
    ap.add_argument("--limit", type=int, default=0, help="frames per set (0: all)")
    ap.add_argument("--no-runs", action="store_true", help="leave out the table of runs of frames")
    ap.add_argument("--name", default="int8", help="results file benchmarks/results/NAME.json")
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
    runs = []
    if not args.no_runs:
        images = [it.image for items in (sets["mastr1325 val"], sets["oasis-dev"]) for it in items]
        runs = _runs(size, args.threads, images, args.rounds)  # type: ignore[arg-type]
        print()
        print(
            "| as a run of frames | ms / frame | frames/s | vs onnxruntime fp32, one at a time | same labels |"
        )
        print("|---|---:|---:|---:|---|")
        for run in runs:
            print(
                f"| {run['case']} | {run['ms_per_frame']:.1f} | {run['frames_per_s']:.1f} "
                f"| {run['speedup_vs_onnxruntime_fp32']:.2f}x | {'yes' if run['same_labels_as_alone'] else 'no'} |"
            )
    path = write_json(
        args.name,
        {
            "size": list(size),
            "threads": args.threads,
            "rounds": args.rounds,
            "rows": rows,
            "runs": runs,
        },
    )
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
