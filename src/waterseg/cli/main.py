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


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    try:
        rc = app(args=argv, standalone_mode=False)
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except SystemExit as exc:  # click's usage errors
        return int(exc.code or 0)
    except Exception as exc:
        import click

        if isinstance(exc, click.exceptions.Abort):
            err_console.print("aborted")
            return 130
        if isinstance(exc, click.ClickException):
            exc.show()
            return exc.exit_code
        raise
    return rc if isinstance(rc, int) else 0


if __name__ == "__main__":
    sys.exit(main())
