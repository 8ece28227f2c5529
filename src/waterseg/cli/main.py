"""The ``waterseg`` command."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from functools import wraps
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from waterseg._version import __version__
from waterseg.errors import WatersegError

app = typer.Typer(
    name="waterseg",
    help="Navigable water, obstacles, horizon and attitude for unmanned surface vessels.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
calib_app = typer.Typer(help="Inspect and convert calibration files.", no_args_is_help=True)
app.add_typer(calib_app, name="calib")
train_app = typer.Typer(
    help="Train the camera + LiDAR networks or the appearance network (needs the nn extra).",
    no_args_is_help=True,
)
app.add_typer(train_app, name="train")
run_app = typer.Typer(
    help="Run a pipeline over a sequence and write masks, logs, pictures.", no_args_is_help=True
)
app.add_typer(run_app, name="run")

console = Console()
err_console = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])


def handle_errors(func: F) -> F:
    """Turn a WatersegError into one clear line on stderr and its exit code."""

    @wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except WatersegError as exc:
            err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
            raise typer.Exit(exc.exit_code) from None

    return wrapper  # type: ignore[return-value]


def _version_callback(value: bool) -> None:
    if value:
        console.print(f"waterseg {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version_callback, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    """waterseg: water segmentation for USVs by fusing 3D geometry with image appearance."""


@app.command()
def info(
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")] = False,
) -> None:
    """Print the version, the installed extras and what each pipeline needs."""
    from waterseg.info import info_dict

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
        pipes.add_row(
            name, ", ".join(p["needs"]), "[green]yes[/]" if p["ready"] else "[red]no[/]", p["description"]
        )
    console.print(pipes)
    missing = sorted(
        {n for p in data["pipelines"].values() for n in p["needs"] if not data["extras"][n]["installed"]}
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
) -> None:
    """Print a calibration file's format and contents as JSON (units: metres)."""
    from waterseg.calibration import detect_format, load

    name = format or detect_format(path)
    calib = load(path, name)
    typer.echo(
        json.dumps({"format": name, "type": type(calib).__name__, "calibration": _describe(calib)}, indent=2)
    )


def _parse_size(size: str) -> tuple[int, int]:
    from waterseg.errors import ConfigError

    try:
        w, h = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size must be WIDTHxHEIGHT (e.g. 640x480), got {size!r}") from None
    return w, h


def _parse_sets(items: list[str] | None) -> dict[str, Any]:
    """``--set key=value`` (dotted keys into nested sections, YAML values) as nested override dicts:
    ``augment.degrade=0.5`` -> {"augment": {"degrade": 0.5}}."""
    import yaml

    from waterseg.errors import ConfigError

    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        parts = key.strip().split(".")
        if not sep or not all(parts):
            raise ConfigError(f"--set wants KEY=VALUE (e.g. augment.degrade=0.5), got {item!r}")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {key}: cannot read the value {raw!r}: {exc}") from None
        if isinstance(value, list):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {key}: {part} is set to a value and a section at once")
        node[parts[-1]] = value
    return out


def _parse_seeds(seeds: str | None) -> list[int] | None:
    from waterseg.errors import ConfigError

    if not seeds:
        return None
    try:
        return [int(v) for v in seeds.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--seeds must be comma-separated integers (e.g. 0,1,2), got {seeds!r}") from None


@app.command()
@handle_errors
def simulate(
    out: Annotated[
        Path, typer.Option("--out", help="Output folder (created; frames are replaced atomically).")
    ],
    preset: Annotated[
        str, typer.Option("--preset", help="Condition preset (see --list-presets).")
    ] = "harbour-day",
    frames: Annotated[int, typer.Option("--frames", min=1, help="Number of frames.")] = 50,
    seed: Annotated[int, typer.Option("--seed", help="Random seed: same seed, same bytes.")] = 0,
    size: Annotated[str, typer.Option("--size", help="Image size WIDTHxHEIGHT.")] = "640x480",
    layout: Annotated[str, typer.Option("--layout", help="waterseg, modd2, mastr or kitti.")] = "waterseg",
    config: Annotated[
        Path | None,
        typer.Option("--config", help="A SimConfig YAML file (e.g. a config.yaml written before)."),
    ] = None,
    jpeg_quality: Annotated[int, typer.Option("--jpeg-quality", min=1, max=100, help="JPEG quality.")] = 95,
    no_lidar: Annotated[bool, typer.Option("--no-lidar", help="Skip the LiDAR scans.")] = False,
) -> None:
    """Simulate a USV sequence with exact ground truth and write it in a dataset layout."""
    import dataclasses

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from waterseg.config import load_yaml
    from waterseg.sim import LAYOUTS, SimConfig, create_config, generate, write_sequence

    if layout not in LAYOUTS:
        from waterseg.errors import ConfigError

        raise ConfigError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
    w, h = _parse_size(size)
    cfg = load_yaml(SimConfig, config) if config is not None else create_config(preset)
    cfg = dataclasses.replace(
        cfg,
        frames=frames,
        seed=seed,
        camera=dataclasses.replace(cfg.camera, width=w, height=h),
        lidar=dataclasses.replace(cfg.lidar, enabled=cfg.lidar.enabled and not no_lidar),
    )
    with Progress(
        TextColumn("[bold]simulate[/] {task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=False,
    ) as bar:
        task = bar.add_task(f"{cfg.preset} {w}x{h} -> {layout}", total=cfg.frames)
        n = write_sequence(
            out, cfg, layout, generate(cfg), jpeg_quality=jpeg_quality, progress=lambda _f: bar.advance(task)
        )
    console.print(
        f"wrote {n} frames ({cfg.preset}, seed {cfg.seed}, {w}x{h}) in the {layout} layout to {out}"
    )


@app.command("eval")
@handle_errors
def eval_cmd(
    dataset: Annotated[
        str,
        typer.Option(
            "--dataset",
            help="mastr1325, oasis, lars, mods, modd2, kitti-road, kitti-object, kitti-raw, sim or folder.",
        ),
    ],
    root: Annotated[Path, typer.Option("--root", help="Dataset root folder.")],
    predictions: Annotated[
        Path, typer.Option("--predictions", help="Folder of prediction PNGs (+ frames.jsonl).")
    ],
    json_out: Annotated[Path | None, typer.Option("--json", help="Write the metrics as JSON here.")] = None,
    skip_bad: Annotated[bool, typer.Option("--skip-bad", help="Report and skip unreadable frames.")] = False,
    skip_first: Annotated[int, typer.Option("--skip-first", help="Initialisation frames per sequence.")] = 0,
    mask_format: Annotated[
        str,
        typer.Option(
            "--mask-format",
            help="Grey predictions are: auto (what the run logged; kitti-road: probabilities), ids or probability.",
        ),
    ] = "auto",
    split: Annotated[
        str | None, typer.Option("--split", help="Dataset split (LaRS val/train, KITTI training).")
    ] = None,
) -> None:
    """Score predictions with the benchmarks' own metrics; prints a table and writes JSON."""
    from rich.progress import Progress

    from waterseg.evaluation import EvalOptions, evaluate
    from waterseg.io import atomic_write_text, dumps_json

    if not predictions.is_dir():
        from waterseg.errors import DataError

        raise DataError("predictions folder not found", predictions)
    opts = {"split": split} if split else {}
    with Progress(console=err_console, transient=True) as bar:
        task = bar.add_task(f"eval {dataset}", total=None)
        result = evaluate(
            dataset,
            root,
            predictions,
            EvalOptions(skip_bad=skip_bad, skip_first=skip_first, mask_format=mask_format),
            progress=lambda _s: bar.advance(task),
            **opts,
        )
    m = result["metrics"]
    table = Table(title=f"waterseg eval: {dataset} ({m['frames_evaluated']} frames)")
    table.add_column("metric")
    table.add_column("value", justify="right")
    seg = m["segmentation"]
    rows = [
        ("mIoU (water IoU per frame, mean over sequences)", m["miou"]),
        ("mIoU dataset-wide (obstacle, water, sky)", seg["miou_dataset"]),
        ("water IoU dataset-wide", seg["iou_dataset"]["water"]),
        ("pixel accuracy dataset-wide", seg["pixel_accuracy_dataset"]),
    ]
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
        rows += [(f"obstacles {k}", m["obstacles"][k]) for k in ("TP", "FP", "FN", "F1")]
    for name, value in rows:
        table.add_row(name, f"{value:.4f}" if isinstance(value, float) else str(value))
    console.print(table)
    if m["frames_missing_prediction"]:
        err_console.print(f"[yellow]warning:[/] {m['frames_missing_prediction']} frames have no prediction")
    if m["frames_skipped"]:
        err_console.print(f"[yellow]warning:[/] skipped {len(m['frames_skipped'])} unreadable frames")
    if json_out is not None:
        atomic_write_text(json_out, dumps_json(result, indent=2))
        console.print(f"wrote {json_out}")


def _progress_bar(description: str, total: int | None) -> Any:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn(f"[bold]{escape(description)}[/]"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
        console=err_console,
        transient=False,
    )


def _epoch_progress(
    bar: Any, epochs: int, epoch_line: Callable[[int, int, dict[str, float]], str] | None
) -> Callable[[str, int, int, dict[str, float]], None]:
    """A training loop's progress callback on ``bar``: batches advance the bar (epoch and loss as its
    status); at each epoch's end ``epoch_line`` (when given) prints one line."""
    task = bar.add_task("", total=None, status="")

    def prog(stage: str, i: int, n: int, info: dict[str, float]) -> None:
        if stage == "train":
            bar.update(
                task,
                completed=i,
                total=n,
                status=f"epoch {int(info['epoch']) + 1}/{epochs} loss {info['loss']:.3f}",
            )
        elif epoch_line is not None:
            bar.console.print(f"epoch {i}/{n}: {epoch_line(i, n, info)}")

    return prog


def _run_with_progress(
    title: str,
    fn: Callable[..., dict[str, Any]],
    out: Path,
    *args: Any,
    **kwargs: Any,
) -> dict[str, Any]:
    """Run ``fn(*args, progress=..., **kwargs)`` (a runner) under a progress bar and print its summary."""
    with _progress_bar(title, None) as bar:
        task = bar.add_task("", total=kwargs.get("max_frames"), status="")

        def step(ref: Any, result: Any) -> None:
            ms = 1000 * result.timings.get("total", 0)
            bar.update(task, advance=1, status=f"{result.status} {ms:.0f} ms")

        summary = fn(*args, progress=step, **kwargs)
    fps = summary["frames_per_second"]
    console.print(
        f"{summary['frames']} frames ({summary['layout']}) -> {out}: "
        + ", ".join(f"{k} {v}" for k, v in summary["statuses"].items())
        + (f"; {fps:.1f} frames/s" if fps else "")
    )
    if summary["frames"] and not summary["frames_succeeded"]:
        first = summary["failed_frames"][0] if summary["failed_frames"] else "?"
        err_console.print(
            f"[bold red]error:[/] every frame failed ({summary['frames']}); see {out / 'frames.jsonl'} "
            f"(first: {escape(str(first))})",
            highlight=False,
            soft_wrap=True,
        )
        raise typer.Exit(1)
    if not summary["frames"]:
        err_console.print("[bold red]error:[/] the input has no frames", highlight=False)
        raise typer.Exit(1)
    if summary["failed_frames"]:
        err_console.print(
            f"[yellow]warning:[/] {len(summary['failed_frames'])} frames failed; see {out / 'frames.jsonl'}"
        )
    return summary


# options shared by the `run` commands
MaskFormatOpt = Annotated[
    str, typer.Option("--mask-format", help="ids (waterseg eval), mods, lars or kitti (road probabilities).")
]
VideoOpt = Annotated[str, typer.Option("--video", help="mp4, gif or none.")]
NoOverlaysOpt = Annotated[bool, typer.Option("--no-overlays", help="Skip overlay pictures (and the video).")]
ResumeOpt = Annotated[bool, typer.Option("--resume", help="Continue an interrupted run in the same --out.")]
OverwriteOpt = Annotated[
    bool, typer.Option("--overwrite", help="Replace an earlier run in --out (removes only its own files).")
]
MaxFramesOpt = Annotated[int | None, typer.Option("--max-frames", min=1, help="Stop after this many frames.")]

# options shared by the training commands (`train cm`, `train appearance`)
SeedOpt = Annotated[int | None, typer.Option("--seed", help="Random seed.")]
TrainDeviceOpt = Annotated[str, typer.Option("--device", help="auto, cpu or cuda.")]
WorkersOpt = Annotated[int, typer.Option("--workers", min=0, help="DataLoader workers.")]
TrainResumeOpt = Annotated[bool, typer.Option("--resume", help="Continue from OUT/last.pt.")]
HalfOpt = Annotated[
    bool, typer.Option("--half", help="Store the exported weights as float16 (half the file size).")
]

# options shared by `train cm` and `ablate`
CMDataOpt = Annotated[
    Path, typer.Option("--data", help="Folder with train/ and val/ (kitti layout with LiDAR labels).")
]
EpochsOpt = Annotated[int | None, typer.Option("--epochs", min=1, help="Override the preset's epochs.")]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        help="Override a training field (of every row), KEY=VALUE, repeatable: augment.degrade=0.5, "
        "model.image_fusion=sum, num_points=4096.",
    ),
]


@run_app.command("stereo")
@handle_errors
def run_stereo_cmd(
    input: Annotated[
        Path, typer.Option("--input", help="Sequence: MODD2 / simulator / left+right folders, or a ROS bag.")
    ],
    out: Annotated[Path, typer.Option("--out", help="Output folder.")],
    calib: Annotated[
        Path | None, typer.Option("--calib", help="Stereo calibration (default: the one in the layout).")
    ] = None,
    preset: Annotated[
        str, typer.Option("--preset", help="Pipeline preset: waterseg, fusedwss-paper, fast.")
    ] = "waterseg",
    config: Annotated[
        Path | None,
        typer.Option("--config", help="A pipeline config YAML (e.g. a config.yaml written before)."),
    ] = None,
    proposer: Annotated[
        str | None, typer.Option("--proposer", help="graph, fastsam or none (overrides the preset).")
    ] = None,
    proposer_weights: Annotated[
        Path | None, typer.Option("--proposer-weights", help="Local FastSAM weights (.pt).")
    ] = None,
    trust_weights: Annotated[
        bool,
        typer.Option(
            "--trust-weights",
            help="Load --proposer-weights without the allowlist check of its pickle (only a file you made).",
        ),
    ] = False,
    rule: Annotated[str | None, typer.Option("--rule", help="Fusion rule: iou, coverage or point.")] = None,
    camera_height: Annotated[
        float | None, typer.Option("--camera-height", help="Nominal camera height above the water (m).")
    ] = None,
    layout: Annotated[str, typer.Option("--layout", help="auto, modd2, sim, stereo-folder or bag.")] = "auto",
    mask_format: MaskFormatOpt = "ids",
    video: VideoOpt = "mp4",
    no_overlays: NoOverlaysOpt = False,
    no_bev: Annotated[bool, typer.Option("--no-bev", help="Skip bird's-eye views.")] = False,
    variants: Annotated[
        bool, typer.Option("--variants", help="Also write RWPS-alone and point-prompt masks.")
    ] = False,
    resume: ResumeOpt = False,
    overwrite: OverwriteOpt = False,
    max_frames: MaxFramesOpt = None,
    left_topic: Annotated[str | None, typer.Option("--left-topic", help="Bag: left image topic.")] = None,
    right_topic: Annotated[str | None, typer.Option("--right-topic", help="Bag: right image topic.")] = None,
) -> None:
    """FusedWSS over a stereo sequence: masks, per-frame log, overlays, video, bird's-eye views, summary."""
    import dataclasses

    from waterseg.config import load_yaml
    from waterseg.runner import run_stereo
    from waterseg.stereo import StereoPipelineConfig, create_pipeline_config

    cfg = load_yaml(StereoPipelineConfig, config) if config is not None else create_pipeline_config(preset)
    if proposer is not None:
        cfg = dataclasses.replace(cfg, proposer=proposer)  # type: ignore[arg-type]
    if proposer_weights is not None:
        cfg = dataclasses.replace(
            cfg, fastsam=dataclasses.replace(cfg.fastsam, weights=str(proposer_weights))
        )
    if trust_weights:
        cfg = dataclasses.replace(cfg, fastsam=dataclasses.replace(cfg.fastsam, trust_weights=True))
    if rule is not None:
        cfg = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, rule=rule))  # type: ignore[arg-type]
    if camera_height is not None:
        cfg = dataclasses.replace(cfg, rwps=dataclasses.replace(cfg.rwps, nominal_height=camera_height))
    _run_with_progress(
        "run stereo",
        run_stereo,
        out,
        input,
        out,
        cfg,
        layout=layout,
        calib=calib,
        topics={"left": left_topic, "right": right_topic},
        mask_format=mask_format,
        overlays=not no_overlays,
        bev=not no_bev,
        video="none" if no_overlays else video,
        variants=variants,
        resume=resume,
        overwrite=overwrite,
        max_frames=max_frames,
    )


@run_app.command("lidar")
@handle_errors
def run_lidar_cmd(
    input: Annotated[
        Path,
        typer.Option(
            "--input", help="KITTI object / raw layout (or the simulator's kitti layout), or a ROS bag."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", help="Output folder.")],
    checkpoint: Annotated[
        Path, typer.Option("--checkpoint", help="A checkpoint from `waterseg train cm` (or an export).")
    ],
    calib: Annotated[
        Path | None, typer.Option("--calib", help="LiDAR-to-camera calibration (default: the layout's).")
    ] = None,
    layout: Annotated[str, typer.Option("--layout", help="auto, kitti-object, kitti-raw or bag.")] = "auto",
    device: Annotated[str, typer.Option("--device", help="cpu, cuda, cuda:0, ...")] = "cpu",
    mask_format: MaskFormatOpt = "ids",
    video: VideoOpt = "mp4",
    no_overlays: NoOverlaysOpt = False,
    resume: ResumeOpt = False,
    overwrite: OverwriteOpt = False,
    max_frames: MaxFramesOpt = None,
    image_topic: Annotated[str | None, typer.Option("--image-topic", help="Bag: image topic.")] = None,
    points_topic: Annotated[
        str | None, typer.Option("--points-topic", help="Bag: PointCloud2 topic.")
    ] = None,
) -> None:
    """The camera + LiDAR network over a sequence: masks, per-frame log, overlays, video, summary."""
    from waterseg.runner import run_lidar

    _run_with_progress(
        "run lidar",
        run_lidar,
        out,
        input,
        out,
        checkpoint,
        layout=layout,
        calib=calib,
        device=device,
        topics={"left": image_topic, "points": points_topic},
        mask_format=mask_format,
        overlays=not no_overlays,
        video="none" if no_overlays else video,
        resume=resume,
        overwrite=overwrite,
        max_frames=max_frames,
    )


@run_app.command("mono")
@handle_errors
def run_mono_cmd(
    input: Annotated[
        Path,
        typer.Option("--input", help="An image, a folder of images (recursive), a video file or a ROS bag."),
    ],
    out: Annotated[Path, typer.Option("--out", help="Output folder.")],
    weights: Annotated[
        Path | None,
        typer.Option("--weights", help="Appearance checkpoint (default: the weights waterseg ships)."),
    ] = None,
    topic: Annotated[str | None, typer.Option("--topic", help="Bag: the image topic.")] = None,
    imu: Annotated[
        Path | None,
        typer.Option("--imu", help="Folder of IMU horizon masks by image stem (non-zero below the horizon)."),
    ] = None,
    size: Annotated[
        str | None, typer.Option("--size", help="WIDTHxHEIGHT the network runs at (multiples of 32).")
    ] = None,
    smoothing: Annotated[
        float | None,
        typer.Option(
            "--smoothing", min=0.0, max=1.0, help="Weight of the new frame (1: no temporal smoothing)."
        ),
    ] = None,
    device: Annotated[str, typer.Option("--device", help="cpu, cuda, cuda:0, ...")] = "cpu",
    mask_format: MaskFormatOpt = "ids",
    video: VideoOpt = "mp4",
    no_overlays: NoOverlaysOpt = False,
    resume: ResumeOpt = False,
    overwrite: OverwriteOpt = False,
    max_frames: MaxFramesOpt = None,
) -> None:
    """The learned obstacle / water / sky network on a single camera: masks, water probability, overlays,
    horizon, obstacles, per-frame log, video, summary."""
    import dataclasses

    from waterseg.pipelines.mono import MonoPipelineConfig
    from waterseg.runner import run_mono

    cfg = MonoPipelineConfig(weights=str(weights) if weights is not None else None, device=device)
    if size is not None:
        cfg = dataclasses.replace(cfg, size=_parse_size(size))
    if smoothing is not None:
        cfg = dataclasses.replace(cfg, smoothing=smoothing)
    _run_with_progress(
        "run mono",
        run_mono,
        out,
        input,
        out,
        cfg,
        topic=topic,
        imu=imu,
        mask_format=mask_format,
        overlays=not no_overlays,
        video="none" if no_overlays else video,
        resume=resume,
        overwrite=overwrite,
        max_frames=max_frames,
    )


@train_app.command("cm")
@handle_errors
def train_cm_cmd(
    data: CMDataOpt,
    out: Annotated[Path, typer.Option("--out", help="Output folder (checkpoints, log.jsonl).")],
    preset: Annotated[str, typer.Option("--preset", help="cmws-paper, cpu-small or cpu-tiny.")] = "cpu-small",
    arch: Annotated[
        str | None,
        typer.Option("--arch", help="cm-unet, cm-fcn, cm-deeplabv3plus, unet, fcn, deeplabv3plus, ..."),
    ] = None,
    epochs: EpochsOpt = None,
    batch_size: Annotated[
        int | None, typer.Option("--batch-size", min=1, help="Override the batch size.")
    ] = None,
    lr: Annotated[float | None, typer.Option("--lr", help="Override the learning rate.")] = None,
    seed: SeedOpt = None,
    device: TrainDeviceOpt = "auto",
    workers: WorkersOpt = 0,
    resume: TrainResumeOpt = False,
    export: Annotated[
        Path | None, typer.Option("--export", help="Also write the best model, weights only, here.")
    ] = None,
    half: HalfOpt = False,
    sets: SetOpt = None,
) -> None:
    """Train a CM network (or its image-only twin). Under torchrun it trains distributed (gloo / nccl)."""
    from waterseg.train import create_train_config, load_model, save_model, train

    over: dict[str, Any] = {**_parse_sets(sets), "device": device, "workers": workers}
    for k, v in (("epochs", epochs), ("batch_size", batch_size), ("lr", lr), ("seed", seed)):
        if v is not None:
            over[k] = v
    cfg = create_train_config(preset, arch, **over)
    with _progress_bar("train cm", None) as bar:
        prog = _epoch_progress(
            bar, cfg.epochs, lambda i, n, info: f"val MaxF (refined 2D) {info['MaxF']:.2f}"
        )
        rec = train(cfg, data, out, resume=resume, progress=prog)
    if export is not None and (out / "best.pt").is_file():
        model, meta = load_model(out / "best.pt")
        save_model(
            model,
            export,
            {"train_config": {"size": list(cfg.size), "num_points": cfg.num_points}, **meta},
            half=half,
        )
        console.print(f"exported {export}")
    val = rec.get("val", {})
    if val:
        console.print("val: " + ", ".join(f"{k} MaxF {v['MaxF']:.2f}" for k, v in val.items()))
    console.print(f"checkpoints in {out}")


@train_app.command("appearance")
@handle_errors
def train_appearance_cmd(
    data: Annotated[
        list[str],
        typer.Option(
            "--data",
            help="Labelled data as LAYOUT:PATH, repeatable (layouts: oasis, mastr1325, lars, folder, sim).",
        ),
    ],
    out: Annotated[Path, typer.Option("--out", help="Output folder (checkpoints, log.jsonl).")],
    preset: Annotated[
        str, typer.Option("--preset", help="Training preset: cpu, baseline, paper, tiny.")
    ] = "cpu",
    config: Annotated[
        Path | None,
        typer.Option("--config", help="A training config YAML (e.g. a train_config written before)."),
    ] = None,
    val: Annotated[
        list[str] | None, typer.Option("--val", help="Validation data as LAYOUT:PATH (best.pt by water IoU).")
    ] = None,
    epochs: EpochsOpt = None,
    sim_frames: Annotated[
        int | None, typer.Option("--sim-frames", min=0, help="Simulator frames rendered and mixed in.")
    ] = None,
    seed: SeedOpt = None,
    device: TrainDeviceOpt = "auto",
    workers: WorkersOpt = 0,
    resume: TrainResumeOpt = False,
    export: Annotated[
        Path | None, typer.Option("--export", help="Also write the final model, weights only, here.")
    ] = None,
    half: HalfOpt = False,
    sets: SetOpt = None,
) -> None:
    """Train the obstacle / water / sky network on real photos (+ simulator frames) from the ImageNet start."""
    from waterseg.config import load_yaml
    from waterseg.train.appearance import (
        AppearanceTrainConfig,
        create_appearance_config,
        export_appearance,
        load_labelled,
        render_sim_frames,
        resolve_device,
        train_appearance,
    )

    over: dict[str, Any] = {**_parse_sets(sets), "device": device, "workers": workers}
    for k, v in (("epochs", epochs), ("seed", seed), ("sim_frames", sim_frames)):
        if v is not None:
            over[k] = v
    base = load_yaml(AppearanceTrainConfig, config) if config is not None else None
    cfg = create_appearance_config(preset, base, **over)
    resolve_device(cfg.device)
    items = load_labelled(data)
    val_items = load_labelled(val) if val else None
    if cfg.sim_frames:
        console.print(f"rendering {cfg.sim_frames} simulator frames")
        items = [*items, *render_sim_frames(cfg.sim_frames, (512, 384), cfg.sim_seed)]
    console.print(
        f"training on {len(items)} frames" + (f", validating on {len(val_items)}" if val_items else "")
    )
    with _progress_bar("train appearance", None) as bar:
        prog = _epoch_progress(
            bar,
            cfg.epochs,
            (lambda i, n, info: f"val water IoU {info['water_iou']:.4f}") if val_items else None,
        )
        train_appearance(cfg, items, out, val_items=val_items, resume=resume, progress=prog)
    if export is not None:
        src = out / ("best.pt" if val_items and (out / "best.pt").is_file() else "last.pt")
        export_appearance(src, export, half=half, data=data)
        console.print(f"exported {export}")
    console.print(f"checkpoints in {out}")


@app.command()
@handle_errors
def ablate(
    table: Annotated[
        int,
        typer.Option(
            "--table", help="1: 2D networks, 2: modules, 3: image-wise fusion, 4: prediction fusion."
        ),
    ],
    data: CMDataOpt,
    out: Annotated[Path, typer.Option("--out", help="Output folder (one training run per row).")] = Path(
        "ablations"
    ),
    preset: Annotated[str, typer.Option("--preset", help="Training preset of every row.")] = "cpu-small",
    epochs: EpochsOpt = None,
    device: TrainDeviceOpt = "auto",
    seeds: Annotated[
        str | None,
        typer.Option("--seeds", help="Train every row once per seed (0,1,2) and report mean ± std."),
    ] = None,
    sets: SetOpt = None,
) -> None:
    """Run one of the CM paper's experiment grids and write its table (markdown + JSON)."""
    from waterseg.train.ablate import ablate as run_ablation

    over: dict[str, Any] = {**_parse_sets(sets), "device": device}
    if epochs is not None:
        over["epochs"] = epochs
    res = run_ablation(
        table, data, out, preset, progress=lambda s: err_console.print(s), seeds=_parse_seeds(seeds), **over
    )
    typer.echo(res["markdown"])
    console.print(f"wrote {out / f'table{table}'}")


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

    w, h = _parse_size(size)
    with _progress_bar("demo", None) as bar:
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


def _click_modules() -> list[Any]:
    """The click exception modules in use: typer >= 0.16 vendors its own click as ``typer._click``."""
    import importlib

    mods = []
    for name in ("typer._click.exceptions", "typer.exceptions", "click.exceptions"):
        try:
            mods.append(importlib.import_module(name))
        except ImportError:
            continue
    return mods


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script. Exit codes: 0 ok, 1 a failed run (no frame succeeded), 2 usage,
    3 data, 4 calibration, 5 a missing extra, 130 interrupted; errors are one line on stderr."""
    try:
        rc = app(args=argv, standalone_mode=False)
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except SystemExit as exc:
        return int(exc.code or 0)
    except KeyboardInterrupt:
        err_console.print("interrupted")
        return 130
    except Exception as exc:
        for mod in _click_modules():
            if isinstance(exc, getattr(mod, "Abort", ())):
                err_console.print("aborted")
                return 130
            if isinstance(exc, getattr(mod, "NoArgsIsHelpError", ())):
                ctx = getattr(exc, "ctx", None)
                if ctx is not None:
                    typer.echo(ctx.get_help(), err=True)
                return 2
            if isinstance(exc, getattr(mod, "ClickException", ())):
                exc.show()  # type: ignore[attr-defined]
                return int(getattr(exc, "exit_code", 2) or 2)
        if isinstance(exc, WatersegError):
            err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
            return exc.exit_code
        raise
    return rc if isinstance(rc, int) else 0


if __name__ == "__main__":
    sys.exit(main())
