"""``waterseg demo``: the whole stereo pipeline on a simulated harbour sequence with a calm-mirror stretch,
scored against the simulator's exact ground truth, with a self-contained report.

Steps: simulate (the simulator's layout, LiDAR off) -> ``run_stereo`` with the RWPS-alone and
point-prompt variants -> ``waterseg.evaluation.evaluate`` and per-frame IoU -> report.html (pictures
embedded) or report.md (pictures beside it).
"""

from __future__ import annotations

import base64
import dataclasses
import html
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from waterseg._version import __version__
from waterseg.classes import Label
from waterseg.errors import ConfigError
from waterseg.io import atomic_write_text, dumps_json, read_image, write_image

__all__ = ["run_demo"]

METHODS = {"RWPS alone": "rwps", "point prompt": "point", "FusedWSS": "fused"}


def _iou(pred: np.ndarray, gt: np.ndarray) -> float:
    from waterseg.metrics import binary_iou

    return binary_iou(pred, gt == Label.WATER, gt != Label.IGNORE)


def _chart(
    series: dict[str, list[float]], calm: tuple[int, int], size: tuple[int, int] = (720, 260)
) -> np.ndarray:
    """Per-frame IoU lines, the calm stretch shaded (drawn with OpenCV, no plotting library)."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    x0, x1, y0, y1 = 50, w - 150, 15, h - 30
    n = max(len(next(iter(series.values()))), 2)

    def px(i: float, v: float) -> tuple[int, int]:
        return round(x0 + (x1 - x0) * i / (n - 1)), round(y1 - (y1 - y0) * v)

    cv2.rectangle(
        img, (px(calm[0], 0)[0], y0), (px(max(calm[1] - 1, calm[0]), 0)[0], y1), (225, 235, 250), -1
    )
    for v in (0.0, 0.25, 0.5, 0.75, 1.0):
        y = px(0, v)[1]
        cv2.line(img, (x0, y), (x1, y), (220, 220, 220), 1)
        cv2.putText(img, f"{v:.2f}", (5, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (80, 80, 80), 1, cv2.LINE_AA)
    colors = [(200, 60, 60), (60, 160, 60), (40, 90, 220)]
    for k, (name, vals) in enumerate(series.items()):
        pts = np.array([px(i, v if math.isfinite(v) else 0.0) for i, v in enumerate(vals)], np.int32)
        cv2.polylines(img, [pts], False, colors[k % 3], 2, cv2.LINE_AA)
        cv2.putText(
            img,
            name,
            (x1 + 10, y0 + 20 + 22 * k),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5,
            colors[k % 3],
            1,
            cv2.LINE_AA,
        )
    cv2.putText(img, "frame", (x1 - 40, h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (80, 80, 80), 1, cv2.LINE_AA)
    cv2.putText(
        img,
        "calm",
        (px(calm[0], 0)[0] + 3, y0 + 14),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.4,
        (90, 90, 160),
        1,
        cv2.LINE_AA,
    )
    return img


def _panel(image: np.ndarray, masks: dict[str, np.ndarray], gt: np.ndarray) -> np.ndarray:
    """[input | each method's water over the image, with its IoU]."""
    from waterseg.viz import contact_sheet, label_text

    tiles = [label_text(image, "input")]
    for name, m in masks.items():
        over = image.astype(np.float32)
        over[m] = 0.55 * over[m] + 0.45 * np.array([40, 110, 255], np.float32)
        wrong = m != (gt == Label.WATER)
        over[wrong & (gt != Label.IGNORE)] = 0.5 * over[wrong & (gt != Label.IGNORE)] + 0.5 * np.array(
            [255, 40, 40]
        )
        tiles.append(label_text(over.astype(np.uint8), f"{name}: IoU {_iou(m, gt):.3f}"))
    half = [cv2.resize(t, (t.shape[1] // 2, t.shape[0] // 2), interpolation=cv2.INTER_AREA) for t in tiles]
    return contact_sheet([half[:2], half[2:]])


def _png_b64(img: np.ndarray) -> str:
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]))
    assert ok
    return base64.b64encode(buf.tobytes()).decode("ascii")


def run_demo(
    out: str | Path,
    frames: int = 48,
    size: tuple[int, int] = (640, 480),
    seed: int = 3,
    report_format: str = "html",
    progress: Callable[[str, int, int], None] | None = None,
) -> dict[str, Any]:
    """Simulate, run, score, report. Returns the metrics (also written to ``out/demo.json``)."""
    from waterseg.data import open_dataset
    from waterseg.evaluation import evaluate
    from waterseg.runner import run_stereo
    from waterseg.sim import create_config, generate, write_sequence
    from waterseg.stereo import create_pipeline_config

    if report_format not in ("html", "md"):
        raise ConfigError(f"--format must be html or md, got {report_format!r}")
    if frames < 10:
        raise ConfigError("the demo needs at least 10 frames")
    out = Path(out)
    calm = (frames // 3, 2 * frames // 3)
    sim_cfg = create_config("harbour-day", frames=frames, seed=seed)
    sim_cfg = dataclasses.replace(
        sim_cfg,
        condition=dataclasses.replace(sim_cfg.condition, calm_spans=(calm,)),
        lidar=dataclasses.replace(sim_cfg.lidar, enabled=False),
        camera=dataclasses.replace(sim_cfg.camera, width=size[0], height=size[1]),
    )
    data = out / "data" / "harbour-calm"
    count = [0]

    def sim_step(_f: Any) -> None:
        count[0] += 1
        if progress:
            progress("simulating", count[0], frames)

    write_sequence(data, sim_cfg, "waterseg", generate(sim_cfg), progress=sim_step)
    pipe_cfg = create_pipeline_config("waterseg", rwps={"nominal_height": sim_cfg.camera.height_above_water})
    run_dir = out / "run"
    done = [0]

    def run_step(_ref: Any, _res: Any) -> None:
        done[0] += 1
        if progress:
            progress("segmenting", done[0], frames)

    summary = run_stereo(
        data, run_dir, pipe_cfg, variants=True, video="mp4", progress=run_step, overwrite=True
    )
    if progress:
        progress("scoring", frames, frames)
    evaluation = evaluate("sim", data, run_dir)
    ds = open_dataset("sim", data)
    per: dict[str, list[float]] = {k: [] for k in METHODS}
    panels: dict[str, np.ndarray] = {}
    pick = {"normal": calm[0] // 2, "calm": (calm[0] + calm[1]) // 2}
    for sample in ds:
        gt = sample.labels
        assert gt is not None
        masks = {
            "RWPS alone": read_image(run_dir / "variants" / "rwps" / sample.sequence / f"{sample.id}.png")
            == Label.WATER,
            "point prompt": read_image(run_dir / "variants" / "point" / sample.sequence / f"{sample.id}.png")
            == Label.WATER,
            "FusedWSS": read_image(run_dir / sample.sequence / f"{sample.id}.png") == Label.WATER,
        }
        for name, m in masks.items():
            per[name].append(_iou(m, gt))
        for tag, idx in pick.items():
            if sample.index == idx:
                panels[tag] = _panel(sample.image, masks, gt)
    in_calm = np.zeros(frames, bool)
    in_calm[calm[0] : calm[1]] = True
    # the one horizon RMSD (waterseg.metrics.horizon): eval's number on these very outputs
    hz_rmsd = float(evaluation["metrics"].get("horizon_rmsd", float("nan")))
    methods = {}
    for name, vals in per.items():
        v = np.asarray(vals)
        methods[name] = {
            "miou": float(v.mean()),
            "miou_calm": float(v[in_calm[: v.size]].mean()),
            "miou_outside_calm": float(v[~in_calm[: v.size]].mean()),
            # the point-prompt baseline is appearance alone: it has no plane, so no horizon of its own
            "horizon_rmsd": hz_rmsd if name != "point prompt" else float("nan"),
        }
    result: dict[str, Any] = {
        "waterseg_version": __version__,
        "frames": frames,
        "size": f"{size[0]}x{size[1]}",
        "seed": seed,
        "calm_span": list(calm),
        "methods": methods,
        "fps": summary["frames_per_second"] or float("nan"),
        "mean_stage_ms": summary["mean_stage_ms"],
        "statuses": summary["statuses"],
        "evaluation": evaluation["metrics"],
        "per_frame_iou": per,
    }
    if progress:
        progress("camera + LiDAR", 0, 1)
    lidar = _lidar_part(out, seed)
    result["lidar"] = {k: v for k, v in lidar.items() if k != "picture"}
    chart = _chart({k: per[k] for k in METHODS}, calm)
    bev_files = sorted((run_dir / "bev").rglob("*.png"))
    bev = read_image(bev_files[len(bev_files) // 4]) if bev_files else None
    report = out / f"report.{report_format}"
    pictures = {"iou_per_frame": chart, **{f"frame_{k}": v for k, v in panels.items()}}
    if bev is not None:
        pictures["birds_eye_view"] = bev
    if "picture" in lidar:
        pictures["lidar_frame"] = lidar["picture"]
    if report_format == "html":
        atomic_write_text(report, _html(result, pictures, summary))
    else:
        for name, img in pictures.items():
            write_image(out / "report_files" / f"{name}.png", img)
        atomic_write_text(report, _markdown(result, list(pictures), summary))
    result["report"] = str(report)
    atomic_write_text(out / "demo.json", dumps_json(result, indent=2))
    return result


#: the camera + LiDAR checkpoint shipped with waterseg (trained by waterseg on simulator data: docs/benchmarks.md)
SHIPPED_CM = Path(__file__).resolve().parent / "weights" / "cm-unet-sim.pt"


def _lidar_part(out: Path, seed: int, frames: int = 6) -> dict[str, Any]:
    """The camera + LiDAR pipeline on a short simulated foggy sequence with the shipped checkpoint."""
    import importlib.util

    if importlib.util.find_spec("torch") is None:
        return {
            "skipped": "the camera + LiDAR pipeline needs the nn extra: pip install -c constraints.txt '.[nn]'"
        }
    if not SHIPPED_CM.is_file():
        return {"skipped": f"no shipped checkpoint at {SHIPPED_CM}"}
    from waterseg.evaluation import evaluate
    from waterseg.runner import run_lidar
    from waterseg.sim import create_config, generate, write_sequence

    cfg = create_config("fog", frames=frames, seed=seed + 7)
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=640, height=320))
    data = out / "data" / "lidar-fog"
    write_sequence(data, cfg, "kitti", generate(cfg))
    run_dir = out / "run-lidar"
    summary = run_lidar(data, run_dir, SHIPPED_CM, video="none", overwrite=True)
    ev = evaluate("kitti-object", data, run_dir)["metrics"]
    over = sorted((run_dir / "overlays").rglob("*.jpg"))
    res: dict[str, Any] = {
        "frames": frames,
        "preset": "fog",
        "checkpoint": SHIPPED_CM.name,
        "miou": ev["miou"],
        "maxf_2d": ev["road"]["MaxF"],
        "maxf_points": ev.get("road_points", {}).get("MaxF"),
        "fps": summary["frames_per_second"],
    }
    if over:
        res["picture"] = read_image(over[len(over) // 2])
    return res


def _rows(result: dict[str, Any]) -> list[tuple[str, str, str, str, str]]:
    rows = []
    for name, m in result["methods"].items():
        hz = "-" if not math.isfinite(m["horizon_rmsd"]) else f"{m['horizon_rmsd']:.2f}"
        rows.append((name, f"{m['miou']:.3f}", f"{m['miou_outside_calm']:.3f}", f"{m['miou_calm']:.3f}", hz))
    return rows


_HEAD = (
    "method",
    "water mIoU",
    "mIoU outside calm",
    "mIoU in calm stretch",
    "horizon RMSD (px, mean per frame)",
)
_CAPTIONS = {
    "iou_per_frame": "Water IoU per frame; the shaded band is the calm-mirror stretch, where stereo matches "
    "reflections and the plane mask collapses.",
    "frame_normal": "A frame with wind ripples: water blue, errors red.",
    "frame_calm": "A calm-mirror frame: the plane mask fails; FusedWSS falls back to the appearance segments.",
    "birds_eye_view": "Bird's-eye view of navigable water from the plane (10 m rings; grey: outside the view).",
    "lidar_frame": "Camera + LiDAR network (CM-UNet, the checkpoint shipped with waterseg) on a foggy frame.",
}


def _lidar_text(result: dict[str, Any]) -> str:
    lid = result.get("lidar", {})
    if "skipped" in lid:
        return f"Camera + LiDAR pipeline: skipped ({lid['skipped']})."
    mp = lid.get("maxf_points")
    return (
        f"Camera + LiDAR pipeline (CM-UNet, {lid['checkpoint']}) on {lid['frames']} simulated foggy frames: "
        f"water mIoU {lid['miou']:.3f}, KITTI-road MaxF {lid['maxf_2d']:.2f} %"
        + (f", per LiDAR point {mp:.2f} %" if mp is not None else "")
        + f", {lid['fps']:.1f} frames/s."
    )


def _intro(result: dict[str, Any], summary: dict[str, Any]) -> str:
    ms = summary["mean_stage_ms"]
    stages = ", ".join(
        f"{k} {v:.0f} ms"
        for k, v in ms.items()
        if k in ("disparity", "rwps", "proposals", "fusion", "outputs")
    )
    return (
        f"{result['frames']} simulated harbour frames at {result['size']} (seed {result['seed']}), mirror-calm water "
        f"in frames {result['calm_span'][0]}-{result['calm_span'][1] - 1}. Pipeline preset 'waterseg' (offline graph "
        f"proposer, coverage rule). {result['fps']:.1f} frames/s on this machine ({stages}). "
        f"Statuses: {', '.join(f'{k} {v}' for k, v in result['statuses'].items())}."
    )


def _html(result: dict[str, Any], pictures: dict[str, np.ndarray], summary: dict[str, Any]) -> str:
    rows = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in _rows(result))
    head = "".join(f"<th>{html.escape(h)}</th>" for h in _HEAD)
    figs = "".join(
        f'<figure><img alt="{k}" src="data:image/png;base64,{_png_b64(v)}"/><figcaption>'
        f"{html.escape(_CAPTIONS.get(k, k))}</figcaption></figure>"
        for k, v in pictures.items()
    )
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"/><title>waterseg demo</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}}
table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:4px 10px;text-align:right}}
td:first-child{{text-align:left}}img{{max-width:100%}}figure{{margin:1.5em 0}}</style></head>
<body><h1>waterseg demo</h1><p>waterseg {html.escape(result["waterseg_version"])}. {html.escape(_intro(result, summary))}</p>
<table><tr>{head}</tr>{rows}</table>
<p>Scored against the simulator's exact labels (IoU of the water class per frame, mean over the sequence;
horizon against the true horizon every 8 columns). <code>waterseg eval --dataset sim</code> on the same
outputs gives mIoU {result["evaluation"]["miou"]:.4f}.</p>
<p>{html.escape(_lidar_text(result))}</p>
{figs}
<p>Outputs: run/ (masks, frames.jsonl, overlays, bird's-eye views, video.mp4, summary.json), data/ (the simulated sequence), demo.json.</p>
</body></html>
"""


def _markdown(result: dict[str, Any], names: list[str], summary: dict[str, Any]) -> str:
    lines = ["# waterseg demo", "", f"waterseg {result['waterseg_version']}. {_intro(result, summary)}", ""]
    lines.append("| " + " | ".join(_HEAD) + " |")
    lines.append("|" + "---|" * len(_HEAD))
    lines += ["| " + " | ".join(r) + " |" for r in _rows(result)]
    lines += [
        "",
        f"`waterseg eval --dataset sim` on the same outputs: mIoU {result['evaluation']['miou']:.4f}.",
        "",
        _lidar_text(result),
        "",
    ]
    for n in names:
        lines += [f"![{n}](report_files/{n}.png)", "", _CAPTIONS.get(n, n), ""]
    return "\n".join(lines)
