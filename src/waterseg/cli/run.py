"""``waterseg run <pipeline>``: one command per registered pipeline (:data:`waterseg.pipelines.PIPELINES`),
generated from its spec: ``--preset`` / ``--config`` / ``--set`` build its config, its convenience flags are
named keys of the same config, and the run options (:class:`waterseg.run_config.RunOptions`) are the same
for every pipeline. ``waterseg run --config OUT/config.yaml --out NEW`` repeats a run from its own folder.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from waterseg.cli._common import (
    ConfigOpt,
    OverwriteOpt,
    ResumeOpt,
    SetOpt,
    choices,
    handle_errors,
    parse_size,
    run_app,
    run_with_progress,
)
from waterseg.cli.fleet import (
    AddressOpt,
    EngineOpt,
    FleetOpt,
    WorkerCpusOpt,
    WorkersCountOpt,
    engine_options,
    run_fleet_with_progress,
)
from waterseg.errors import ConfigError
from waterseg.fleet.discover import is_fleet
from waterseg.pipelines import PIPELINES, ConfigFlag, PipelineSpec, get_pipeline
from waterseg.run_config import run_flags
from waterseg.sources import source_names

__all__ = ["add_run_command", "remove_run_command", "run_command", "run_from_file"]

_FLAG_TYPES: dict[str, Any] = {
    "str": str | None,
    "float": float | None,
    "int": int | None,
    "path": Path | None,
    "size": str | None,
    "bool": bool,
}


def _option(name: str, annotation: Any, default: Any) -> inspect.Parameter:
    return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=annotation, default=default)


def _flag_help(flag: ConfigFlag) -> str:
    text = flag.help
    if flag.choices:
        text += f": {choices(flag.choices)}"
    return text + "."


def _parameters(spec: PipelineSpec) -> list[inspect.Parameter]:
    """The command's options: the input and output and the config (preset, file, overrides), then
    :func:`_input_parameters` and :func:`_output_parameters`."""
    first = next(iter(spec.presets))
    default_note = (
        " (default: by what is installed; `waterseg info` says which)"
        if spec.default_preset is not None
        else f" (default: {first})"
    )
    params = [
        _option(
            "input",
            Annotated[
                Path | None,
                typer.Option("--input", help=spec.input_help + " (default: the run file's, with --config)"),
            ],
            None,
        ),
        _option("out", Annotated[Path, typer.Option("--out", help="Output folder.")], ...),
        _option(
            "preset",
            Annotated[
                str | None,
                typer.Option("--preset", help=f"Pipeline preset: {choices(spec.presets)}{default_note}."),
            ],
            None,
        ),
        _option("config", ConfigOpt, None),
        _option("sets", SetOpt, None),
    ]
    return params + _input_parameters(spec) + _output_parameters(spec)


def _input_parameters(spec: PipelineSpec) -> list[inspect.Parameter]:
    """The spec's own flags, then where the frames come from: calibration, layout, topics, IMU."""
    params = []
    for flag in spec.flags:
        ann = _FLAG_TYPES[flag.kind]
        params.append(
            _option(
                flag.dest,
                Annotated[ann, typer.Option(flag.flag, help=_flag_help(flag))],
                False if flag.kind == "bool" else None,
            )
        )
    if spec.load_calibration is not None:
        params.append(
            _option(
                "calib",
                Annotated[
                    Path | None,
                    typer.Option(
                        "--calib", help="Calibration file (default: the one in the input's layout)."
                    ),
                ],
                None,
            )
        )
    params.append(
        _option(
            "layout",
            Annotated[
                str | None,
                typer.Option("--layout", help=choices(source_names(spec.source)) + " (default: auto)."),
            ],
            None,
        )
    )
    for role in spec.roles():  # the role table names each input's topic flags
        params.append(
            _option(
                role.dest,
                Annotated[
                    str | None, typer.Option(*role.flags, help=f"Bag: the topic of {role.help or role.name}.")
                ],
                None,
            )
        )
    if "imu" in spec.run_flags:
        params.append(
            _option(
                "imu",
                Annotated[
                    Path | None,
                    typer.Option(
                        "--imu",
                        help="Folder of IMU horizon masks by image stem (non-zero below the horizon).",
                    ),
                ],
                None,
            )
        )
    return params


_RUN_FLAG_TYPES: dict[str, Any] = {
    "str": str | None,
    "int": int | None,
    "float": float | None,
    "path": Path | None,
}


def _output_parameters(spec: PipelineSpec) -> list[inspect.Parameter]:
    """What the run writes and how it treats the output folder: one flag per :class:`RunOptions` field that
    names one (:func:`waterseg.run_config.run_flags`; a field ``shown_by`` a run flag only where the spec
    lists it), then the fleet's."""
    params = []
    for _name, rf in run_flags():
        if rf.shown_by is not None and rf.shown_by not in spec.run_flags:
            continue
        values = rf.choice_values()
        text = rf.help + (f"; {choices(values)}" if values else "") + "."
        if rf.kind == "switch":
            params.append(_option(rf.dest, Annotated[bool, typer.Option(rf.flag, help=text)], False))
            continue
        extra: dict[str, Any] = {} if rf.minimum is None else {"min": rf.minimum}
        tp = _RUN_FLAG_TYPES[rf.kind]
        params.append(_option(rf.dest, Annotated[tp, typer.Option(rf.flag, help=text, **extra)], None))
    return params + _fleet_parameters()


def _run_flag_changes(kw: dict[str, Any]) -> dict[str, Any]:
    """The RunOptions fields the given run flags set (a switch's ``also`` after every flag's own field:
    ``--no-overlays`` means no video whatever ``--video`` says)."""
    changes: dict[str, Any] = {}
    also: dict[str, Any] = {}
    for name, rf in run_flags():
        value = kw.get(rf.dest)
        if value is None or value is False:
            continue
        if rf.kind == "switch":
            changes[name] = rf.value
            also.update(rf.also)
        else:
            changes[name] = str(value) if rf.kind == "path" else value
    return changes | also


def _fleet_parameters() -> list[inspect.Parameter]:
    """Fleets: several sequences in one command, here or on a Ray cluster."""
    return [
        _option("fleet", FleetOpt, False),
        _option("engine", EngineOpt, "local"),
        _option("address", AddressOpt, None),
        _option("workers", WorkersCountOpt, None),
        _option("worker_cpus", WorkerCpusOpt, None),
    ]


def _flag_value(flag: ConfigFlag, value: Any) -> Any:
    if flag.kind == "path":
        return str(value)
    if flag.kind == "size":
        return list(parse_size(str(value)))
    return value


def run_command(spec: PipelineSpec, **kw: Any) -> dict[str, Any]:
    """What ``waterseg run <spec.name>`` does with its parsed options."""
    from waterseg.config import merge_overrides, parse_sets
    from waterseg.run import run_options
    from waterseg.run_config import read_run_file

    overrides: dict[str, Any] = {}
    late: list[tuple[ConfigFlag, Any]] = []
    for flag in spec.flags:
        value = kw.get(flag.dest)
        if value is None or (flag.kind == "bool" and not value):
            continue
        if flag.apply is not None:
            late.append((flag, _flag_value(flag, value)))
            continue
        node = overrides
        parts = flag.key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = _flag_value(flag, value)
    overrides = merge_overrides(overrides, parse_sets(kw.get("sets")))
    config_path: Path | None = kw.get("config")
    if config_path is not None and kw.get("preset") is not None:
        raise ConfigError("--preset and --config name two configs; give one")
    run_file = read_run_file(config_path) if config_path is not None else None
    if run_file is not None:
        cfg = spec.config_from_run(run_file, overrides)
    else:
        cfg = spec.resolve_config(kw.get("preset"), config_path, overrides)
    for flag, value in late:
        assert flag.apply is not None
        cfg = flag.apply(cfg, value)
    base = run_file.options if run_file is not None else run_options(spec)
    topics = dict(base.topics)
    topics.update({r.name: kw[r.dest] for r in spec.roles() if kw.get(r.dest) is not None})
    changes: dict[str, Any] = {
        "input": str(kw["input"]) if kw.get("input") is not None else None,
        "calib": str(kw["calib"]) if kw.get("calib") is not None else None,
        "layout": kw.get("layout"),
        "topics": topics,
        "imu": str(kw["imu"]) if kw.get("imu") is not None else None,
    } | _run_flag_changes(kw)
    options = base.with_(**changes)
    if not options.input:
        raise ConfigError("--input is required (or --config with a run's config.yaml)")
    return _dispatch(spec, options, kw["out"], cfg, kw)


def _dispatch(spec: PipelineSpec, options: Any, out: Path, cfg: Any, kw: dict[str, Any]) -> dict[str, Any]:
    """A fleet (``--fleet``, or an input that is one) to :func:`run_fleet_with_progress`, one sequence to
    the runner under its progress bar."""
    engine = engine_options(kw)
    if kw.get("fleet") or is_fleet(Path(options.input), spec.source, options.layout):
        return run_fleet_with_progress(
            spec,
            options,
            out,
            cfg,
            engine,
            fleet=bool(kw.get("fleet")),
        )
    if engine.engine != "local":
        raise ConfigError(
            f"--engine {engine.engine} runs a fleet, and --input {options.input} is one sequence (run it "
            "without --engine; a folder of sequences or a list of them is a fleet)"
        )
    from waterseg.run import run

    return run_with_progress(
        f"run {spec.name}",
        run,
        out,
        spec,
        options,
        out,
        cfg,
        limit=options.max_frames,
    )


def add_run_command(spec: PipelineSpec, app: typer.Typer = run_app) -> Callable[..., None]:
    """Add ``waterseg run <spec.name>`` to ``app``, its options generated from ``spec`` (done for every
    pipeline in the registry, and for each one registered later)."""
    remove_run_command(spec.name, app)

    def command(**kw: Any) -> None:
        run_command(spec, **kw)

    params = _parameters(spec)
    command.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
    command.__annotations__ = {p.name: p.annotation for p in params} | {"return": None}
    command.__name__ = f"run_{spec.name}_cmd"
    extra = spec.extra.replace("|", " or the ") if spec.extra else None
    command.__doc__ = spec.summary + "." + (f" Needs the {extra} extra." if extra else "")
    wrapped = handle_errors(command)
    wrapped.__signature__ = command.__signature__  # type: ignore[attr-defined]
    app.command(spec.name)(wrapped)
    return wrapped


def remove_run_command(name: str, app: typer.Typer = run_app) -> None:
    app.registered_commands[:] = [c for c in app.registered_commands if c.name != name]


def _on_registry_change(spec: PipelineSpec, added: bool) -> None:
    if added:
        add_run_command(spec)
    else:
        remove_run_command(spec.name)


def run_from_file(config: Path, out: Path, resume: bool = False, overwrite: bool = False) -> dict[str, Any]:
    """``waterseg run --config OUT/config.yaml --out NEW``: the pipeline, options and config of that run."""
    from waterseg.run_config import read_run_file

    run_file = read_run_file(config)
    if run_file is None:
        raise ConfigError(
            f"{config}: not a run's config.yaml (a pipeline config goes with its command: waterseg run "
            f"{'|'.join(PIPELINES)} --config FILE)"
        )
    spec = get_pipeline(run_file.pipeline)
    return run_command(spec, config=config, out=out, resume=resume, overwrite=overwrite)


@run_app.callback(invoke_without_command=True)
def _run_group(
    ctx: typer.Context,
    config: Annotated[
        Path | None,
        typer.Option("--config", help="A run's config.yaml: repeat that run (pipeline, options and config)."),
    ] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Output folder of the repeated run.")] = None,
    resume: ResumeOpt = False,
    overwrite: OverwriteOpt = False,
) -> None:
    """Run a pipeline over a sequence and write masks, logs, pictures; or repeat a run from its config.yaml."""
    if ctx.invoked_subcommand is not None:
        return
    if config is None:
        typer.echo(ctx.get_help())
        raise typer.Exit(2)

    @handle_errors
    def go() -> None:
        if out is None:
            raise ConfigError("--out is required: the folder of the repeated run")
        run_from_file(config, out, resume, overwrite)

    go()


for _spec in PIPELINES.values():
    add_run_command(_spec)
PIPELINES.listeners.append(_on_registry_change)
