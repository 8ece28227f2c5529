"""What every command group of the CLI shares: the typer apps, the consoles, one-line errors, the shared
options, parsing helpers, progress bars, and the config every run / train command is built from
(``--preset``, ``--config``, ``--set``)."""

from __future__ import annotations

from collections.abc import Callable
from functools import wraps
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from waterseg._version import __version__
from waterseg.data.predictions import MASK_FORMATS
from waterseg.errors import EXIT_PARTIAL, WatersegError
from waterseg.viz.video import VIDEO_FORMATS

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
export_app = typer.Typer(
    help="Export networks for deployment (needs the nn and onnx extras).", no_args_is_help=True
)
app.add_typer(export_app, name="export")
convert_app = typer.Typer(
    help="Convert weights you own into files waterseg loads without unpickling.", no_args_is_help=True
)
app.add_typer(convert_app, name="convert")

console = Console()
err_console = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])
T = TypeVar("T")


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
    debug: Annotated[
        bool,
        typer.Option(
            "--debug", help="Show an error's traceback beside its one line (also WATERSEG_DEBUG=1)."
        ),
    ] = False,
) -> None:
    """waterseg: water segmentation for USVs by fusing 3D geometry with image appearance."""


def choices(names: Any) -> str:
    """A help string's list of choices, from a registry (never typed by hand)."""
    return ", ".join(str(n) for n in names)


def parse_size(size: str) -> tuple[int, int]:
    from waterseg.errors import ConfigError

    try:
        w, h = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size must be WIDTHxHEIGHT (e.g. 640x480), got {size!r}") from None
    return w, h


def parse_seeds(seeds: str | None) -> list[int] | None:
    from waterseg.errors import ConfigError

    if not seeds:
        return None
    try:
        return [int(v) for v in seeds.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--seeds must be comma-separated integers (e.g. 0,1,2), got {seeds!r}") from None


def progress_bar(description: str, total: int | None) -> Any:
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


def epoch_progress(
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


def run_with_progress(
    title: str,
    fn: Callable[..., dict[str, Any]],
    out: Path,
    *args: Any,
    limit: int | None = None,
    **kwargs: Any,
) -> dict[str, Any]:
    """Run ``fn(*args, progress=..., **kwargs)`` (a runner) under a progress bar and print its summary;
    ``limit``: the most frames the run processes (the bar's length until the source says)."""
    with progress_bar(title, None) as bar:
        task = bar.add_task("", total=limit, status="")

        def step(ref: Any, result: Any) -> None:
            total = getattr(ref, "total", None)
            if total is not None:  # the source knows how many frames it has
                bar.update(task, total=min(total, limit) if limit else total)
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
        failed = summary["failed_frames"]
        err_console.print(
            f"[yellow]warning:[/] {len(failed)} of {summary['frames']} frames failed (first: "
            f"{escape(str(failed[0]))}); summary.json lists them, see {out / 'frames.jsonl'}",
            highlight=False,
            soft_wrap=True,
        )
        raise typer.Exit(EXIT_PARTIAL)  # some frames failed: scripts must be able to tell
    return summary


# options shared by the `run` commands
MaskFormatOpt = Annotated[
    str,
    typer.Option(
        "--mask-format",
        help=f"{choices(MASK_FORMATS)} (ids: what waterseg eval reads; kitti: road probabilities).",
    ),
]
VideoOpt = Annotated[str, typer.Option("--video", help=choices(VIDEO_FORMATS) + ".")]
NoOverlaysOpt = Annotated[bool, typer.Option("--no-overlays", help="Skip overlay pictures (and the video).")]
ResumeOpt = Annotated[bool, typer.Option("--resume", help="Continue an interrupted run in the same --out.")]
OverwriteOpt = Annotated[
    bool, typer.Option("--overwrite", help="Replace an earlier run in --out (removes only its own files).")
]
OutBagOpt = Annotated[
    Path | None,
    typer.Option(
        "--out-bag",
        help="Also write the results as a ROS 2 bag: FILE.mcap (one MCAP file) or a folder name (a ROS 2 "
        "bag folder); topics under /waterseg (ros extra).",
    ),
]
RerunOpt = Annotated[
    Path | None,
    typer.Option(
        "--rerun", help="Also write a rerun recording FILE.rrd (rerun extra; open with `rerun FILE.rrd`)."
    ),
]
MaxFramesOpt = Annotated[int | None, typer.Option("--max-frames", min=1, help="Stop after this many frames.")]

# options shared by the training commands (`train cm`, `train appearance`)
SeedOpt = Annotated[int | None, typer.Option("--seed", help="Random seed.")]
TrainDeviceOpt = Annotated[str, typer.Option("--device", help="auto, cpu or cuda.")]
WorkersOpt = Annotated[int, typer.Option("--workers", min=0, help="DataLoader workers.")]
TrainResumeOpt = Annotated[bool, typer.Option("--resume", help="Continue from OUT/last.pt.")]
TimeBudgetOpt = Annotated[
    float | None,
    typer.Option(
        "--time-budget",
        min=1.0,
        help="Seconds this run may train: it stops before an epoch that would end past them, and --resume "
        "goes on (time_budget_s).",
    ),
]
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
        help="Override a config field, KEY=VALUE with dotted keys into sections, repeatable "
        "(e.g. rwps.nominal_height=1.2, augment.degrade=0.5).",
    ),
]
PresetOpt = Annotated[str | None, typer.Option("--preset", help="A named preset (see the command's help).")]
ConfigOpt = Annotated[
    Path | None, typer.Option("--config", help="A config YAML (e.g. the config.yaml a run wrote).")
]
