"""The data and scoring commands: ``info``, ``calib show``, ``simulate``, ``presets``, ``eval`` and ``demo``
(``export`` and ``convert``: :mod:`waterseg.cli.export`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from waterseg.cli._common import (
    app,
    calib_app,
    choices,
    console,
    err_console,
    handle_errors,
    parse_size,
    progress_bar,
)
from waterseg.cli.fleet import (
    AddressOpt,
    EngineOpt,
    WorkerCpusOpt,
    WorkersCountOpt,
    engine_options,
    eval_fleet,
    simulate_fleet,
)
from waterseg.data import DATASETS
from waterseg.sim.config import PRESETS as SIM_PRESETS
from waterseg.sim.layouts import LAYOUTS as SIM_LAYOUTS

__all__ = [
    "calib_show",
    "demo",
    "eval_cmd",
    "info",
    "list_presets",
    "simulate",
]


@app.command()
def info(
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")] = False,
) -> None:
    """Print the version, the installed extras and what each pipeline needs."""
    from waterseg.info import has_extra, info_dict

    data = info_dict()
    if as_json:
        typer.echo(json.dumps(data, indent=2))
        return
    console.print(f"[bold]waterseg[/] {data['version']}  (Python {data['python']}, {data['platform']})")
    extras = Table(title="Extras", show_lines=False)
    extras.add_column("extra")
    extras.add_column("installed")
    extras.add_column("packages")
    for name, e in data["extras"].items():
        pkgs = ", ".join(f"{d} {v or '-'}" for d, v in e["versions"].items())
        extras.add_row(name, "[green]yes[/]" if e["installed"] else "[red]no[/]", pkgs)
    console.print(extras)
    pipes = Table(title="Pipelines")
    pipes.add_column("pipeline")
    pipes.add_column("needs")
    pipes.add_column("deps installed")
    pipes.add_column("what it does")
    for name, p in data["pipelines"].items():
        needs = ", ".join(n.replace("|", " or ") for n in p["needs"])
        pipes.add_row(name, needs, "[green]yes[/]" if p["ready"] else "[red]no[/]", p["description"])
    console.print(pipes)
    for backend, found in data["accelerators"].items():
        console.print(f"{backend}: {', '.join(found)}")
    for pipe, d in data["defaults"].items():
        console.print(f"{pipe} default preset: [bold]{d['preset']}[/] ({escape(d['why'])})")
    ab = data["appearance_backend"]
    console.print(f"appearance network runs on: [bold]{ab['backend']}[/] ({escape(ab['why'])})")
    if "frames_at_once_in_a_run" in ab:
        console.print(f"  in a run of frames (run mono): {ab['frames_at_once_in_a_run']} frames at once")
    pi = data["point_indices"]
    console.print(f"CM point indices (onnxruntime): FPS by {pi['fps']}, neighbours by {pi['knn']}")
    for what, why in data["broken_plugins"].items():
        err_console.print(f"[yellow]warning:[/] the plugin {escape(what)} could not be loaded: {escape(why)}")
    have = {name for name, e in data["extras"].items() if e["installed"]}
    missing = sorted(
        {n.split("|")[0] for p in data["pipelines"].values() for n in p["needs"] if not has_extra(n, have)}
    )
    if missing:
        hint = escape(f"pip install -c constraints.txt 'waterseg[{','.join(missing)}]'")
        console.print(f"Install more with: {hint}")


def _describe(obj: Any) -> Any:
    import dataclasses

    import numpy as np

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out: dict[str, Any] = {}
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            out[f.name] = _describe(v)
        return out
    if isinstance(obj, np.ndarray):
        return obj.round(10).tolist()
    if isinstance(obj, dict):
        return {str(k): _describe(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    return obj


@calib_app.command("show")
@handle_errors
def calib_show(
    path: Annotated[Path, typer.Argument(help="Calibration file (format detected from its content).")],
    format: Annotated[str | None, typer.Option("--format", help="Override format detection.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="The full contents as JSON instead.")] = False,
) -> None:
    """A calibration file's format and a summary: image size, focal length, baseline, LiDAR-to-camera
    translation and rotation (units: metres, pixels, degrees); the full contents with --json."""
    from waterseg.calibration import detect_format, load
    from waterseg.calibration.summary import summary_lines

    name = format or detect_format(path)
    calib = load(path, name)
    if as_json:
        doc = {"format": name, "type": type(calib).__name__, "calibration": _describe(calib)}
        typer.echo(json.dumps(doc, indent=2))
        return
    typer.echo(f"{path}: {name} ({type(calib).__name__})")
    for line in summary_lines(calib):
        typer.echo(f"  {line}")
    typer.echo("  (all values: waterseg calib show --json FILE)")


@app.command()
@handle_errors
def simulate(
    out: Annotated[
        Path,
        typer.Option("--out", help="Output folder: new, empty, or a dataset simulated before (--overwrite)."),
    ],
    preset: Annotated[
        str,
        typer.Option(
            "--preset", help=f"Condition preset (`waterseg presets` describes them): {choices(SIM_PRESETS)}."
        ),
    ] = "harbour-day",
    frames: Annotated[int, typer.Option("--frames", min=1, help="Number of frames.")] = 50,
    seed: Annotated[int, typer.Option("--seed", help="Random seed: same seed, same bytes.")] = 0,
    size: Annotated[str, typer.Option("--size", help="Image size WIDTHxHEIGHT.")] = "640x480",
    layout: Annotated[str, typer.Option("--layout", help=choices(SIM_LAYOUTS) + ".")] = "waterseg",
    config: Annotated[
        Path | None,
        typer.Option("--config", help="A SimConfig YAML file (e.g. a config.yaml written before)."),
    ] = None,
    jpeg_quality: Annotated[int, typer.Option("--jpeg-quality", min=1, max=100, help="JPEG quality.")] = 95,
    no_lidar: Annotated[bool, typer.Option("--no-lidar", help="Skip the LiDAR scans.")] = False,
    overwrite: Annotated[
        bool,
        typer.Option("--overwrite", help="Replace a dataset simulated before in --out (only its own files)."),
    ] = False,
    seeds: Annotated[
        str | None,
        typer.Option(
            "--seeds",
            help="Many sequences, one per seed (1000-1999, or 1,2,5-7): OUT/seed-<n>/ each, as --seed n "
            "writes it, with fleet.json; sharded across the --engine's workers.",
        ),
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="With --seeds: keep the seeds written before, write the rest.")
    ] = False,
    engine: EngineOpt = "local",
    address: AddressOpt = None,
    workers: WorkersCountOpt = None,
    worker_cpus: WorkerCpusOpt = None,
) -> None:
    """Simulate a USV sequence with exact ground truth and write it in a dataset layout."""
    import dataclasses

    from waterseg.config import load_yaml
    from waterseg.errors import ConfigError
    from waterseg.fleet.simulate import parse_seed_range
    from waterseg.sim import LAYOUTS, SimConfig, create_config

    if layout not in LAYOUTS:
        raise ConfigError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
    eng = engine_options(
        {"engine": engine, "address": address, "workers": workers, "worker_cpus": worker_cpus}
    )
    if seeds is None and (eng.engine != "local" or resume):
        raise ConfigError(
            "--engine and --resume go with --seeds (many sequences); one --seed is one sequence"
        )
    seed_list = parse_seed_range(seeds) if seeds is not None else None
    w, h = parse_size(size)
    cfg = load_yaml(SimConfig, config) if config is not None else create_config(preset)
    cfg = dataclasses.replace(
        cfg,
        frames=frames,
        seed=seed,
        camera=dataclasses.replace(cfg.camera, width=w, height=h),
        lidar=dataclasses.replace(cfg.lidar, enabled=cfg.lidar.enabled and not no_lidar),
    )
    if seed_list is not None:
        simulate_fleet(out, cfg, seed_list, layout, jpeg_quality, eng, resume, overwrite)
        return
    _simulate_one(out, cfg, layout, jpeg_quality, overwrite)


def _simulate_one(out: Path, cfg: Any, layout: str, jpeg_quality: int, overwrite: bool) -> None:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from waterseg.fleet.simulate import simulate_one

    w, h = cfg.camera.width, cfg.camera.height
    with Progress(
        TextColumn("[bold]simulate[/] {task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=False,
    ) as bar:
        task = bar.add_task(f"{cfg.preset} {w}x{h} -> {layout}", total=cfg.frames)
        # the dataset's folder is its own: a folder of other files is refused, one holding another dataset
        # needs --overwrite (which removes exactly that dataset's files and temporaries)
        n = simulate_one(
            out,
            cfg,
            layout,
            jpeg_quality=jpeg_quality,
            overwrite=overwrite,
            progress=lambda _f: bar.advance(task),
        )
    console.print(
        f"wrote {n} frames ({cfg.preset}, seed {cfg.seed}, {w}x{h}) in the {layout} layout to {out}"
    )


_EvalDatasetOpt = Annotated[str, typer.Option("--dataset", help=choices(DATASETS) + ".")]
_EvalPredictionsOpt = Annotated[
    Path, typer.Option("--predictions", help="Folder of prediction PNGs (+ frames.jsonl).")
]
_EvalRootOpt = Annotated[
    Path | None,
    typer.Option(
        "--root",
        help="Dataset root folder (a fleet run's predictions: default each sequence's input it recorded).",
    ),
]
_EvalJsonOpt = Annotated[Path | None, typer.Option("--json", help="Write the metrics as JSON here.")]
_SkipBadOpt = Annotated[bool, typer.Option("--skip-bad", help="Report and skip unreadable frames.")]
_AllowMissingOpt = Annotated[
    bool,
    typer.Option(
        "--allow-missing",
        help="Score the frames that have a prediction when some have none (else an error, exit 3).",
    ),
]
_SkipFirstOpt = Annotated[int, typer.Option("--skip-first", help="Initialisation frames per sequence.")]
_EvalMaskFormatOpt = Annotated[
    str,
    typer.Option(
        "--mask-format",
        help="Grey predictions are: auto (what the run logged; kitti-road: probabilities), ids or probability.",
    ),
]
_SplitOpt = Annotated[
    str | None, typer.Option("--split", help="Dataset split (LaRS val/train, KITTI training).")
]


@app.command("eval")
@handle_errors
def eval_cmd(
    dataset: _EvalDatasetOpt,
    predictions: _EvalPredictionsOpt,
    root: _EvalRootOpt = None,
    json_out: _EvalJsonOpt = None,
    skip_bad: _SkipBadOpt = False,
    allow_missing: _AllowMissingOpt = False,
    skip_first: _SkipFirstOpt = 0,
    mask_format: _EvalMaskFormatOpt = "auto",
    split: _SplitOpt = None,
    engine: EngineOpt = "local",
    address: AddressOpt = None,
    workers: WorkersCountOpt = None,
    worker_cpus: WorkerCpusOpt = None,
) -> None:
    """Score predictions with the benchmarks' own metrics; prints a table and writes JSON. A fleet run's
    predictions (its fleet.json) are scored sequence by sequence, on the --engine's workers."""
    from rich.progress import Progress

    from waterseg.errors import ConfigError, DataError
    from waterseg.evaluation import EvalOptions, evaluate
    from waterseg.io import atomic_write_text, dumps_json

    if not predictions.is_dir():
        raise DataError("predictions folder not found", predictions)
    opts = {"split": split} if split else {}
    eval_options = EvalOptions(
        skip_bad=skip_bad, skip_first=skip_first, mask_format=mask_format, allow_missing=allow_missing
    )
    eng = engine_options(
        {"engine": engine, "address": address, "workers": workers, "worker_cpus": worker_cpus}
    )
    if (predictions / "fleet.json").is_file():
        eval_fleet(dataset, predictions, eval_options, root, eng, json_out, opts)
        return
    if eng.engine != "local":
        raise ConfigError("--engine scores a fleet run's sequences; --predictions is one run")
    if root is None:
        raise ConfigError("--root is required (the dataset's folder)")
    with Progress(console=err_console, transient=True) as bar:
        task = bar.add_task(f"eval {dataset}", total=None)
        result = evaluate(
            dataset,
            root,
            predictions,
            eval_options,
            progress=lambda _s: bar.advance(task),
            **opts,
        )
    _print_eval(dataset, result["metrics"])
    if json_out is not None:
        atomic_write_text(json_out, dumps_json(result, indent=2))
        console.print(f"wrote {json_out}")


def _print_eval(dataset: str, m: dict[str, Any]) -> None:
    """``waterseg eval``'s table and its notes (instances, missing and skipped frames)."""
    table = Table(
        title=f"waterseg eval: {dataset}, scored {m['frames_evaluated']} of {m['frames_total']} frames"
    )
    table.add_column("metric")
    table.add_column("value", justify="right")
    for name, value in _eval_rows(m):
        table.add_row(name, f"{value:.4f}" if isinstance(value, float) else str(value))
    console.print(table)
    if "lars" in m:
        inst = ", ".join(f"{k}: {v} frames" for k, v in m["lars"]["instances"].items())
        proxy = (
            " (proxy: obstacle blobs on the water; the dataset has no instances)" if "proxy" in inst else ""
        )
        console.print(f"LaRS dynamic obstacles from {inst}{proxy}")
    console.print(f"scored {m['frames_evaluated']} of {m['frames_total']} frames")
    if m["frames_missing_prediction"]:
        err_console.print(
            f"[yellow]warning:[/] {m['frames_missing_prediction']} frames have no prediction and are not "
            "scored (--allow-missing)"
        )
    if m["frames_skipped"]:
        err_console.print(f"[yellow]warning:[/] skipped {len(m['frames_skipped'])} unreadable frames")


def _eval_rows(m: dict[str, Any]) -> list[tuple[str, Any]]:
    """``waterseg eval``'s table: LaRS' semantic track for maritime datasets, KITTI road's for roads, then
    what the dataset adds (points, horizon, MODS water edge and obstacles, attitude)."""
    seg = m["segmentation"]
    rows: list[tuple[str, Any]] = []
    if "lars" in m:
        lars = m["lars"]
        rows += [
            ("mIoU (obstacle, water, sky; LaRS, %)", lars["miou"]),
            ("water IoU (%)", lars["water_iou"]),
            ("dynamic obstacles F1 (%)", lars["f1"]),
            ("  precision / recall (%)", f"{lars['precision']:.2f} / {lars['recall']:.2f}"),
            ("  TP / FP / FN", f"{lars['tp']} / {lars['fp']} / {lars['fn']}"),
            ("water-edge accuracy (%)", lars["we_acc"] if lars["we_acc"] is not None else "-"),
            ("Q = mIoU x F1 / 100", lars["q"] if lars["q"] is not None else "-"),
        ]
    if "calibration" in m:
        rows.append(("water probability ECE (15 bins)", m["calibration"]["ece"]))
    rows += [
        ("water IoU per frame, mean over sequences (FusedWSS mIoU)", m["water_miou_by_sequence"]),
        ("pixel accuracy dataset-wide", seg["pixel_accuracy_dataset"]),
    ]
    if "road" in m:
        rows.insert(0, ("mIoU dataset-wide (obstacle, water, sky)", seg["miou_dataset"]))
        rows += [
            (f"road {k} (%)", v)
            for k, v in m["road"].items()
            if k in ("MaxF", "AvgPrec", "PRE", "REC", "FPR", "FNR", "Acc")
        ]
    if "road_points" in m:
        rows += [(f"points {k} (%)", m["road_points"][k]) for k in ("MaxF", "AvgPrec", "PRE")]
    if "horizon_rmsd" in m:
        rows.append(("horizon RMSD (px, mean per frame)", m["horizon_rmsd"]))
    if "water_edge" in m:
        rows.append(("water edge mean error (px)", m["water_edge"]["edge_mean_px"]))
        rows.append(("water edge detected share", m["water_edge"]["edge_detected"]))
        rows += [(f"MODS obstacle boxes {k}", m["obstacles"][k]) for k in ("TP", "FP", "FN", "F1")]
        if "obstacles_danger_zone" in m:
            zone = m["obstacles_danger_zone"]
            rows += [(f"MODS boxes in the danger zone {k}", zone[k]) for k in ("TP", "FP", "FN", "F1")]
    for key, label in (
        ("roll_deg", "roll error (deg)"),
        ("pitch_deg", "pitch error (deg)"),
        ("height_m", "camera height error (m)"),
    ):
        if key in m.get("attitude", {}):
            rows.append(
                (
                    f"{label}, median / p95",
                    f"{m['attitude'][key]['median']:.3f} / {m['attitude'][key]['p95']:.3f}",
                )
            )
    return rows


@app.command()
@handle_errors
def demo(
    out: Annotated[
        Path, typer.Option("--out", help="Output folder for the data, results and report.")
    ] = Path("waterseg-demo"),
    frames: Annotated[int, typer.Option("--frames", min=10, help="Frames to simulate.")] = 48,
    size: Annotated[str, typer.Option("--size", help="Image size WIDTHxHEIGHT.")] = "640x480",
    seed: Annotated[int, typer.Option("--seed", help="Random seed of the scene.")] = 3,
    report_format: Annotated[str, typer.Option("--format", help="html or md.")] = "html",
) -> None:
    """Simulate a short harbour sequence with a calm-mirror stretch, run RWPS alone, the point-prompt baseline
    and FusedWSS on it, score them, and write a self-contained report."""
    from waterseg.demo import run_demo

    w, h = parse_size(size)
    with progress_bar("demo", None) as bar:
        task = bar.add_task("", total=None, status="")
        result = run_demo(
            out,
            frames=frames,
            size=(w, h),
            seed=seed,
            report_format=report_format,
            progress=lambda stage, i, n: bar.update(task, completed=i, total=n, status=stage),
        )
    table = Table(
        title=f"waterseg demo: {frames} simulated frames, calm-mirror stretch {result['calm_span']}"
    )
    for col in ("method", "water mIoU", "mIoU calm", "horizon RMSD (px, mean per frame)"):
        table.add_column(col, justify="right" if col != "method" else "left")
    for name, m in result["methods"].items():
        hz = m["horizon_rmsd"]
        table.add_row(name, f"{m['miou']:.3f}", f"{m['miou_calm']:.3f}", "-" if hz != hz else f"{hz:.2f}")
    console.print(table)
    from waterseg.demo import lidar_summary_text

    console.print(lidar_summary_text(result), highlight=False, markup=False)
    console.print(f"stereo pipeline {result['fps']:.1f} frames/s on this machine; report: {result['report']}")


@app.command("presets")
def list_presets() -> None:
    """List the simulator's condition presets."""
    from waterseg.sim import PRESETS

    table = Table(title="Simulator presets")
    table.add_column("preset")
    table.add_column("scene")
    table.add_column("waves (RMS slope)")
    table.add_column("notes")
    for name, (scene, cond) in PRESETS.items():
        notes = []
        if cond.fog_visibility:
            notes.append(f"fog {cond.fog_visibility:g} m")
        if cond.rain:
            notes.append(f"rain {cond.rain:g}")
        if cond.night:
            notes.append("night")
        if cond.exposure != 1:
            notes.append(f"exposure x{cond.exposure:g}")
        if cond.glitter > 1:
            notes.append("sun glitter")
        table.add_row(name, scene.kind, f"{cond.wave_slope:g}", ", ".join(notes))
    console.print(table)
