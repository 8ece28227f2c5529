"""The single-camera pipeline on real frames it never trained on (../shared/realdata).

    python benchmarks/bench_mono_realdata.py [--weights CHECKPOINT] [--out benchmarks/results/mono_realdata]

- wasr-examples (6 USV frames from another boat, camera and coast; an IMU horizon mask each): the horizon the
  pipeline estimates from its own segmentation (no IMU given) against the IMU horizon, as the mean and the
  largest vertical distance over the image columns (px), and how often shore hides it; the same frames with
  the IMU horizon as the prior.
- mastr1325-samples (3 MaSTr1325 frames, another source, RGB-coded ground truth): water IoU, mIoU,
  obstacle recall and the water-edge error (px), with and without the prior from the labels' horizon.
- wasr-t-sequence (85 consecutive USV frames, no labels): temporal flicker (share of pixels whose label
  changes between consecutive frames) with and without the temporal smoothing, and frames per second.
Overlays of each set are written to --out (git-ignored: pictures of the real data stay out of the repository) for a person to look at. Prints a table; writes
benchmarks/results/mono_realdata.json.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, write_json

from waterseg.appearance.prior import horizon_from_labels
from waterseg.data.core import MASTR_RGB, decode_rgb
from waterseg.io import read_image, write_image
from waterseg.mono import MonoPipelineConfig, MonoWaterSegmenter
from waterseg.sources.mono import imu_horizon_from_mask
from waterseg.train.appearance_cv import score_predictions
from waterseg.viz import render_result

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"


def _hz_error(est, ref, width: int) -> tuple[float, float]:
    us = np.arange(width, dtype=float)
    d = np.abs(np.asarray(est.v_at(us)) - np.asarray(ref.v_at(us)))
    return float(d.mean()), float(d.max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default=None, help="appearance checkpoint (default: the shipped one)")
    ap.add_argument("--out", type=Path, default=RESULTS / "mono_realdata")
    ap.add_argument("--name", default="mono_realdata")
    args = ap.parse_args()
    if not REAL.is_dir():
        sys.exit(f"{REAL} not found (it lives in ../shared/realdata beside the repository)")
    cfg = MonoPipelineConfig(weights=args.weights)
    seg = MonoWaterSegmenter(cfg)
    res: dict[str, object] = {"weights": args.weights or "shipped"}

    # wasr-examples: horizon against the IMU
    ex = REAL / "wasr-examples"
    rows = []
    for img_path in sorted((ex / "images").glob("*.jpg")):
        img = read_image(img_path)
        imu = imu_horizon_from_mask(ex / "imus" / f"{img_path.stem}.png")
        seg.reset()
        r = seg.segment(img, None, img_path.stem)
        write_image(
            args.out / "wasr-examples" / f"{img_path.stem}.jpg", render_result(img, r), jpeg_quality=90
        )
        seg.reset()
        r_imu = seg.segment(img, imu, img_path.stem)
        write_image(
            args.out / "wasr-examples" / f"{img_path.stem}_imu.jpg",
            render_result(img, r_imu),
            jpeg_quality=90,
        )
        row: dict[str, object] = {"frame": img_path.stem, "horizon_stage": r.stages.get("horizon")}
        if r.horizon is not None and imu is not None:
            row["mean_px"], row["max_px"] = _hz_error(r.horizon, imu, img.shape[1])
        agree = float(np.mean(r.labels == r_imu.labels))
        row["labels_same_with_imu_prior"] = agree
        rows.append(row)
    est = [r for r in rows if "mean_px" in r]
    res["wasr_examples"] = {
        "frames": rows,
        "horizon_found": len(est),
        "horizon_mean_px": float(np.mean([r["mean_px"] for r in est])) if est else None,  # type: ignore[misc]
        "horizon_median_of_means_px": float(np.median([r["mean_px"] for r in est])) if est else None,  # type: ignore[misc]
    }

    # mastr1325-samples: scored against its RGB ground truth
    ms = REAL / "mastr1325-samples"
    preds, preds_prior, gts = [], [], []
    for img_path in sorted(ms.glob("Base_*.jpg")):
        img = read_image(img_path)
        gt = decode_rgb(
            read_image(ms / img_path.name.replace("Base_", "Mask_").replace(".jpg", ".png")), MASTR_RGB
        )
        seg.reset()
        r = seg.segment(img, None, img_path.stem)
        write_image(args.out / "mastr1325" / f"{img_path.stem}.jpg", render_result(img, r), jpeg_quality=90)
        seg.reset()
        r2 = seg.segment(img, horizon_from_labels(gt), img_path.stem)
        preds.append(r.labels)
        preds_prior.append(r2.labels)
        gts.append(gt)
    res["mastr1325_samples"] = {
        "no_prior": score_predictions(preds, gts, ["mastr"] * len(gts))["overall"],
        "labels_horizon_prior": score_predictions(preds_prior, gts, ["mastr"] * len(gts))["overall"],
    }

    # wasr-t-sequence: flicker and speed
    seq = sorted((REAL / "wasr-t-sequence").glob("*.jpg"))
    flick: dict[str, float] = {}
    for smoothing in (1.0, cfg.smoothing):
        s = MonoWaterSegmenter(MonoPipelineConfig(weights=args.weights, smoothing=smoothing))
        prev, changes, times = None, [], []
        for k, p in enumerate(seq):
            img = read_image(p)
            t0 = time.perf_counter()
            r = s.segment(img, None, p.stem)
            times.append(time.perf_counter() - t0)
            if prev is not None:
                changes.append(float(np.mean(prev != r.labels)))
            prev = r.labels
            if smoothing != 1.0 and k % 20 == 0:
                write_image(args.out / "wasr-t" / f"{p.stem}.jpg", render_result(img, r), jpeg_quality=90)
        flick[f"smoothing={smoothing}"] = float(np.mean(changes))
        flick[f"fps smoothing={smoothing}"] = 1.0 / float(np.mean(times[3:]))
    res["wasr_t_sequence"] = flick

    print("wasr-examples horizon vs IMU (no IMU given):")
    for r in rows:
        print(
            f"  {r['frame']}: {r['horizon_stage']:20s} "
            + (f"mean {r['mean_px']:.1f} px, max {r['max_px']:.1f} px" if "mean_px" in r else "-")
        )
    for k, v in res["mastr1325_samples"].items():  # type: ignore[attr-defined]
        print(
            f"mastr1325-samples ({k}): water IoU {v['water_iou']:.4f}, mIoU {v['miou']:.4f}, edge {v['water_edge_px']:.1f} px"
        )
    print("wasr-t-sequence:", ", ".join(f"{k} {v:.4f}" for k, v in flick.items()))
    write_json(args.name, res)


if __name__ == "__main__":
    main()
