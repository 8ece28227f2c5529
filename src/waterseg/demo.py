"""``waterseg demo``: the whole stereo pipeline on a simulated harbour sequence with a calm-mirror stretch,
scored against the simulator's exact ground truth, with a self-contained report.

Steps: simulate (the simulator's layout, LiDAR off) -> a stereo run (``waterseg.run.run``) with the RWPS-alone and
point-prompt variants -> with the nn extra, a second stereo run with the ``fused`` preset (the learned
appearance network judging the segments with the plane) -> ``waterseg.evaluation.evaluate`` of the runs
and of each variant (every number in the report is eval's, per frame and overall) -> report.html (pictures embedded) or report.md (pictures
beside it), built with :mod:`waterseg.viz.report`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from waterseg._version import __version__
from waterseg.classes import Label
from waterseg.data.predictions import read_prediction
from waterseg.errors import ConfigError
from waterseg.io import atomic_write_text, dumps_json, read_image, write_image
from waterseg.viz.report import Report, method_panel, series_chart

__all__ = ["lidar_summary_text", "run_demo"]

METHODS = {"RWPS alone": "rwps", "point prompt": "point", "FusedWSS": "fused"}
#: the row of the ``fused`` preset (nn extra): FusedWSS with the learned appearance network
LEARNED = "FusedWSS + learned appearance"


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

    if report_format not in ("html", "md"):
        raise ConfigError(f"--format must be html or md, got {report_format!r}")
    if frames < 10:
        raise ConfigError("the demo needs at least 10 frames")
    out = Path(out)
    calm = (frames // 3, 2 * frames // 3)
    data, height = _simulate(out, frames, size, seed, calm, progress)
    summary, scored, roots = _stereo_part(data, out / "run", height, frames, progress)
    learned = _learned_part(data, out, height, frames, progress)
    fused_summary = learned.pop("summary", None)
    if "evaluation" in learned:
        scored[LEARNED] = learned.pop("evaluation")
        roots[LEARNED] = out / "run-fused"
    per_frame = {name: ev["metrics"]["per_frame"] for name, ev in scored.items()}
    per = {name: [f["water_iou"] for f in frames_] for name, frames_ in per_frame.items()}
    index = np.array([f["index"] for f in per_frame["FusedWSS"]])
    m = scored["FusedWSS"]["metrics"]
    ds = open_dataset("sim", data)
    panels: dict[str, np.ndarray] = {}
    pick = {"normal": calm[0] // 2, "calm": (calm[0] + calm[1]) // 2}
    for tag, idx in pick.items():
        k = int(np.flatnonzero(index == idx)[0])
        sample = ds[k]
        assert sample.labels is not None
        masks = {}
        for name in scored:
            f = per_frame[name][k]
            labels, _ = read_prediction(roots[name] / f["prediction"])
            masks[name] = (labels == Label.WATER, float(f["water_iou"]))
        panels[tag] = method_panel(sample.image, masks, sample.labels)
    result: dict[str, Any] = {
        "waterseg_version": __version__,
        "frames": frames,
        "size": f"{size[0]}x{size[1]}",
        "seed": seed,
        "calm_span": list(calm),
        "methods": _methods(scored, per, (index >= calm[0]) & (index < calm[1])),
        "attitude": m.get("attitude"),
        "fps": summary["frames_per_second"] or float("nan"),
        "mean_stage_ms": summary["mean_stage_ms"],
        "statuses": summary["statuses"],
        "learned_appearance": learned
        | (
            {"fps": fused_summary["frames_per_second"], "statuses": fused_summary["statuses"]}
            if fused_summary
            else {}
        ),
        "evaluation": {k: v for k, v in m.items() if k != "per_frame"},
        "per_frame_iou": per,
    }
    if progress:
        progress("camera + LiDAR", 0, 1)
    lidar = _lidar_part(out, seed)
    result["lidar"] = {k: v for k, v in lidar.items() if k != "picture"}
    pictures = {
        "iou_per_frame": series_chart({k: per[k] for k in scored}, calm, "calm"),
        **{f"frame_{k}": v for k, v in panels.items()},
    }
    bev_files = sorted((out / "run" / "bev").rglob("*.png"))
    if bev_files:
        pictures["birds_eye_view"] = read_image(bev_files[len(bev_files) // 4])
    if "picture" in lidar:
        pictures["lidar_frame"] = lidar["picture"]
    result["report"] = str(_write_report(out, report_format, result, pictures, summary))
    atomic_write_text(out / "demo.json", dumps_json(result, indent=2))
    return result


def _simulate(
    out: Path,
    frames: int,
    size: tuple[int, int],
    seed: int,
    calm: tuple[int, int],
    progress: Callable[[str, int, int], None] | None,
) -> tuple[Path, float]:
    """The demo's harbour sequence (calm over ``calm``, no LiDAR) written under ``out/data``: (its folder,
    the camera's height above the water)."""
    from waterseg.sim import create_config, generate, write_sequence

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
    return data, sim_cfg.camera.height_above_water


def _stereo_part(
    data: Path, run_dir: Path, height: float, frames: int, progress: Callable[[str, int, int], None] | None
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Path]]:
    """FusedWSS over the sequence (with its variant masks), scored: (the run's summary, each method's
    evaluation, each method's prediction folder)."""
    from waterseg.evaluation import EvalOptions, evaluate
    from waterseg.run import run, run_options
    from waterseg.stereo import create_pipeline_config

    pipe_cfg = create_pipeline_config("waterseg", rwps={"nominal_height": height})
    done = [0]

    def run_step(_ref: Any, _res: Any) -> None:
        done[0] += 1
        if progress:
            progress("segmenting", done[0], frames)

    summary = run(
        "stereo",
        run_options("stereo", input=str(data), variants=True, video="mp4", overwrite=True),
        run_dir,
        pipe_cfg,
        progress=run_step,
    )
    if progress:
        progress("scoring", frames, frames)
    # every number comes from waterseg.evaluation (what `waterseg eval --dataset sim` reports), per method:
    # the FusedWSS run and its RWPS-alone / point-prompt variant masks
    scored = {"FusedWSS": evaluate("sim", data, run_dir)}
    for name in ("RWPS alone", "point prompt"):  # a frame that failed has no variant masks: scored without it
        scored[name] = evaluate(
            "sim", data, run_dir / "variants" / METHODS[name], EvalOptions(allow_missing=True)
        )
    roots = {
        name: run_dir if name == "FusedWSS" else run_dir / "variants" / METHODS[name] for name in METHODS
    }
    return summary, scored, roots


def _methods(scored: dict[str, Any], per: dict[str, list[float]], in_calm: np.ndarray) -> dict[str, Any]:
    """Each method's numbers for the report: LaRS' semantic track, mIoU (in and outside the calm span),
    obstacle IoU, water edge and horizon."""
    hz_rmsd = float(
        scored["FusedWSS"]["metrics"].get("horizon_rmsd", float("nan"))
    )  # waterseg.metrics.horizon
    methods = {}
    for name in scored:
        v = np.asarray(per[name])
        sm = scored[name]["metrics"]
        obstacle = sm["segmentation"]["iou_dataset"].get("obstacle", float("nan"))
        lars = sm.get("lars", {})
        methods[name] = {
            # LaRS' semantic track on the simulator's exact instances (boats, buoys, debris on the water)
            "lars": {
                k: lars.get(k)
                for k in ("miou", "f1", "precision", "recall", "tp", "fp", "fn", "we_acc", "q", "instances")
            },
            "water_edge_px": sm.get("water_edge", {}).get("edge_mean_px"),
            "miou": float(v.mean()),
            "miou_calm": float(v[in_calm].mean()),
            "miou_outside_calm": float(v[~in_calm].mean()),
            "obstacle_iou": float(obstacle),
            # the point-prompt baseline is appearance alone: it has no plane, so no horizon of its own
            "horizon_rmsd": (
                float("nan")
                if name == "point prompt"
                else float(sm.get("horizon_rmsd", float("nan")))
                if name == LEARNED
                else hz_rmsd
            ),
        }
    return methods


def _write_report(
    out: Path,
    report_format: str,
    result: dict[str, Any],
    pictures: dict[str, np.ndarray],
    summary: dict[str, Any],
) -> Path:
    """``out/report.html`` (pictures inline) or ``report.md`` (pictures in ``report_files/``)."""
    report = out / f"report.{report_format}"
    page = _report(result, pictures, summary)
    page.base = out
    page.videos = {"The run's overlays as a video (H.264, run/video.mp4).": out / "run" / "video.mp4"}
    if report_format == "html":
        atomic_write_text(report, page.html())
    else:
        for name, img in pictures.items():
            write_image(out / "report_files" / f"{name}.png", img)
        atomic_write_text(report, page.markdown("report_files"))
    return report


#: the camera + LiDAR checkpoint shipped with waterseg (trained by waterseg on simulator data: docs/benchmarks.md)
SHIPPED_CM = Path(__file__).resolve().parent / "weights" / "cm-unet-sim.pt"  # = lidar.SHIPPED_CHECKPOINT


def _learned_part(
    data: Path,
    out: Path,
    height: float,
    frames: int,
    progress: Callable[[str, int, int], None] | None,
) -> dict[str, Any]:
    """The ``fused`` stereo preset (graph segments judged by the plane and the learned appearance network)
    on the demo's sequence, scored by eval; {"skipped": why} without the nn extra."""
    from waterseg.evaluation import evaluate
    from waterseg.run import run, run_options
    from waterseg.stereo import create_pipeline_config, default_preset

    preset, why = default_preset()  # what `run stereo` finds: the fused preset only with the nn extra
    if preset != "fused":
        return {
            "skipped": f"the learned appearance network needs the nn extra ({why}): "
            "pip install -c constraints.txt '.[nn]'"
        }

    cfg = create_pipeline_config("fused", rwps={"nominal_height": height})
    done = [0]

    def step(_ref: Any, _res: Any) -> None:
        done[0] += 1
        if progress:
            progress("segmenting (learned appearance)", done[0], frames)

    run_dir = out / "run-fused"
    summary = run(
        "stereo",
        run_options("stereo", input=str(data), variants=False, video="none"),
        run_dir,
        cfg,
        progress=step,
        overwrite=True,
    )
    return {"preset": "fused", "evaluation": evaluate("sim", data, run_dir), "summary": summary}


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
    from waterseg.lidar.coverage import LIDAR_MODELS
    from waterseg.lidar.pipeline import LidarPipelineConfig
    from waterseg.run import run, run_options
    from waterseg.sim import create_config, generate, write_sequence

    cfg = create_config("fog", frames=frames, seed=seed + 7)
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=640, height=320))
    data = out / "data" / "lidar-fog"
    write_sequence(data, cfg, "kitti", generate(cfg))
    run_dir = out / "run-lidar"
    summary = run(
        "lidar",
        run_options("lidar", input=str(data), video="none"),
        run_dir,
        # the simulator's LiDAR: its scan pattern is known (a region its beams cross that gave none back is
        # water to the planner outputs)
        LidarPipelineConfig(checkpoint=str(SHIPPED_CM), coverage=LIDAR_MODELS["waterseg-sim"]),
        overwrite=True,
    )
    ev = evaluate("kitti-object", data, run_dir)["metrics"]
    over = sorted((run_dir / "overlays").rglob("*.jpg"))
    res: dict[str, Any] = {
        "frames": frames,
        "preset": "fog",
        "checkpoint": SHIPPED_CM.name,
        "miou": ev["water_miou_by_sequence"],
        "maxf_2d": ev["road"]["MaxF"],
        "maxf_points": ev.get("road_points", {}).get("MaxF"),
        "fps": summary["frames_per_second"],
    }
    if over:
        res["picture"] = read_image(over[len(over) // 2])
    return res


def _fmt(v: Any, digits: int = 3) -> str:
    return "-" if v is None or not math.isfinite(float(v)) else f"{float(v):.{digits}f}"


def _count(v: Any) -> str:
    return "-" if v is None else str(int(v))


def _rows(result: dict[str, Any]) -> list[tuple[str, ...]]:
    rows: list[tuple[str, ...]] = []
    for name, m in result["methods"].items():
        lars = m.get("lars", {})
        rows.append(
            (
                name,
                _fmt(m["miou"]),
                _fmt(m["miou_outside_calm"]),
                _fmt(m["miou_calm"]),
                _fmt(lars.get("miou"), 1),
                " / ".join(_count(lars.get(k)) for k in ("tp", "fp", "fn")),
                _fmt(lars.get("f1"), 1),
                _fmt(lars.get("we_acc"), 1),
                _fmt(lars.get("q"), 1),
                _fmt(m["horizon_rmsd"], 2),
            )
        )
    return rows


_HEAD = (
    "method",
    "water mIoU",
    "mIoU outside calm",
    "mIoU in calm stretch",
    "LaRS mIoU (%)",
    "obstacles on the water TP / FP / FN",
    "obstacle F1 (%)",
    "water-edge accuracy (%)",
    "Q",
    "horizon RMSD (px, mean per frame)",
)
_CAPTIONS = {
    "iou_per_frame": "Water IoU per frame; the shaded band is the calm-mirror stretch, where stereo matches "
    "reflections and the plane mask collapses.",
    "frame_normal": "A frame with wind ripples: water in the display palette's water colour, errors red.",
    "frame_calm": "A calm-mirror frame: the plane mask fails; FusedWSS falls back to the appearance segments "
    "(with the nn extra, the learned appearance network judges them too).",
    "birds_eye_view": "Bird's-eye view of navigable water from the plane (10 m rings; grey: outside the view).",
    "lidar_frame": "Camera + LiDAR network (CM-UNet, the checkpoint shipped with waterseg) on a foggy frame.",
}


def lidar_summary_text(result: dict[str, Any]) -> str:
    """One sentence on the demo's camera + LiDAR part (or why it was skipped)."""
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


def _attitude_text(result: dict[str, Any]) -> str:
    att = result.get("attitude")
    if not att:
        return ""
    return (
        f"Attitude from the water plane against the simulator's truth (median absolute error): roll "
        f"{_fmt(att['roll_deg']['median'])} deg, pitch {_fmt(att['pitch_deg']['median'])} deg, camera height "
        f"{_fmt(att['height_m']['median'])} m."
    )


def _intro(result: dict[str, Any], summary: dict[str, Any]) -> str:
    ms = summary["mean_stage_ms"]
    stages = ", ".join(
        f"{k} {v:.0f} ms"
        for k, v in ms.items()
        if k in ("disparity", "rwps", "proposals", "fusion", "outputs")
    )
    learned = result.get("learned_appearance", {})
    extra = (
        f" Row '{LEARNED}': pipeline preset 'fused' (the same segments judged by the plane and by the learned "
        f"obstacle / water / sky network shipped with the nn extra), {learned['fps']:.1f} frames/s."
        if "fps" in learned
        else f" Row '{LEARNED}' skipped ({learned['skipped']})."
        if "skipped" in learned
        else ""
    )
    return (
        f"waterseg {result['waterseg_version']}. "
        f"{result['frames']} simulated harbour frames at {result['size']} (seed {result['seed']}), mirror-calm water "
        f"in frames {result['calm_span'][0]}-{result['calm_span'][1] - 1}. Pipeline preset 'waterseg' (offline graph "
        f"proposer, coverage rule). {result['fps']:.1f} frames/s on this machine ({stages}). "
        f"Statuses: {', '.join(f'{k} {v}' for k, v in result['statuses'].items())}.{extra}"
    )


def _report(result: dict[str, Any], pictures: dict[str, np.ndarray], summary: dict[str, Any]) -> Report:
    scored = (
        "Every number is waterseg eval's on the run's outputs (waterseg eval --dataset sim: water mIoU "
        f"{result['evaluation']['water_miou_by_sequence']:.4f}): water IoU per frame, mean over the sequence; "
        "then LaRS' semantic track with the simulator's exact instances (the boats, buoys and debris on the "
        "water are the dynamic obstacles, the shore and quays static): mIoU over obstacle, water and sky; "
        "a boat is found when predicted obstacle covers more than 70 % of it (its mask grown by 3 px); every "
        "obstacle blob on open water (the water shrunk by 10 px) is a false one; F1 from those; the "
        "accuracy in the band where shore meets water; Q = mIoU x F1 / 100. Horizon RMSD against the true "
        "horizon every 8 columns, mean per frame."
    )
    return Report(
        "waterseg demo",
        paragraphs=[_intro(result, summary)],
        tables=[(_HEAD, _rows(result))],  # type: ignore[list-item]
        pictures=pictures,
        captions=_CAPTIONS,
        notes=[p for p in (scored, _attitude_text(result), lidar_summary_text(result)) if p]
        + [
            "Outputs: run/ (masks, frames.jsonl, overlays, bird's-eye views, video.mp4, summary.json), data/ "
            "(the simulated sequence), demo.json."
        ],
    )
