"""The fleet options every ``run`` command has (and ``simulate``): ``--fleet``, ``--engine``,
``--address``, ``--workers``, ``--worker-cpus``, and a fleet's progress: one bar for its sequences and
one for its frames, a line per sequence as it ends, the exit code of the whole."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape

from waterseg.cli._common import choices, console, err_console, progress_bar
from waterseg.errors import EXIT_PARTIAL
from waterseg.fleet.engines import ENGINES, EngineOptions

__all__ = [
    "AddressOpt",
    "EngineOpt",
    "FleetOpt",
    "WorkerCpusOpt",
    "WorkersCountOpt",
    "engine_options",
    "eval_fleet",
    "fleet_exit",
    "fleet_progress",
    "run_fleet_with_progress",
    "simulate_fleet",
]

FleetOpt = Annotated[
    bool,
    typer.Option(
        "--fleet",
        help="The input is a fleet: each readable entry of the folder (or each path listed in the file) is "
        "a sequence, its run in OUT/<name>/ (a folder that is no input itself is a fleet without it).",
    ),
]
EngineOpt = Annotated[
    str,
    typer.Option(
        "--engine",
        help=f"Where a fleet's sequences run: {choices(ENGINES)} (local: here, one after another; ray: "
        "on a Ray cluster, ray extra).",
    ),
]
AddressOpt = Annotated[
    str | None,
    typer.Option(
        "--address",
        help="Ray cluster: auto (the one `ray start` runs here), ray://HOST:PORT (Ray Client); default: a "
        "cluster on this machine for this run.",
    ),
]
WorkersCountOpt = Annotated[
    int | None,
    typer.Option("--workers", min=1, help="Ray workers (default: the cluster's CPUs / --worker-cpus)."),
]
WorkerCpusOpt = Annotated[
    float | None,
    typer.Option("--worker-cpus", min=0.01, help="CPUs (and threads) per Ray worker (default: shared out)."),
]


def engine_options(kw: dict[str, Any]) -> EngineOptions:
    return EngineOptions(
        engine=kw.get("engine") or "local",
        address=kw.get("address"),
        workers=kw.get("workers"),
        worker_cpus=kw.get("worker_cpus"),
    )


class fleet_progress:
    """A fleet's progress: sequences and frames as bars, a line per ended sequence."""

    def __init__(self, title: str, sequences: int | None) -> None:
        self.title, self.sequences = title, sequences
        self.totals: dict[str, int] = {}

    def __enter__(self) -> fleet_progress:
        self.bar = progress_bar(self.title, None).__enter__()
        self.seq_task = self.bar.add_task("", total=self.sequences, status="sequences")
        self.frame_task = self.bar.add_task("", total=None, status="frames")
        return self

    def __exit__(self, *exc: Any) -> None:
        self.bar.__exit__(*exc)

    def event(self, e: dict[str, Any]) -> None:
        kind = e.get("kind")
        if kind == "frame":
            if e.get("total") and e.get("name") not in self.totals:
                self.totals[str(e["name"])] = int(e["total"])
                self.bar.update(self.frame_task, total=sum(self.totals.values()))
            self.bar.update(self.frame_task, advance=1, status=f"frames ({escape(str(e.get('name')))})")
        elif kind == "retry":
            self.bar.console.print(
                f"[yellow]{escape(str(e['name']))}: its worker died ({escape(str(e.get('error')))}); "
                f"running it again (attempt {int(e['attempt']) + 1}), from where it got to[/]",
                highlight=False,
                soft_wrap=True,
            )

    def ended(self, r: dict[str, Any], what: str = "frames") -> None:
        self.bar.update(self.seq_task, advance=1)
        colour = {"done": "green", "partial": "yellow"}.get(str(r.get("status")), "red")
        worker = r.get("worker", {}).get("name", "") if isinstance(r.get("worker"), dict) else ""
        detail = (
            f"{r.get('frames', 0)} {what}, {r.get('failures', 0)} failed"
            if "frames" in r
            else escape(str(r.get("error", "")))
        )
        if r.get("error") and "frames" in r:
            detail += f" ({escape(str(r['error']))})"
        fps = r.get("frames_per_second")
        self.bar.console.print(
            f"{escape(str(r['name']))}: [{colour}]{r.get('status')}[/], {detail}"
            + (f", {fps:.1f} frames/s" if fps else "")
            + (f" on {worker}" if worker else ""),
            highlight=False,
            soft_wrap=True,
        )


def _workers(n: Any) -> str:
    return f"{n} worker" + ("" if n == 1 else "s")


def fleet_exit(report: dict[str, Any], out: Path, what: str = "sequences") -> None:
    """Print the fleet's line; exit 1 when nothing succeeded, EXIT_PARTIAL when some failed."""
    statuses = ", ".join(f"{k} {v}" for k, v in report["sequence_statuses"].items())
    fps = report.get("frames_per_second_this_run")
    console.print(
        f"{report['sequences_total']} {what} ({report['engine']}, {_workers(report.get('workers'))}) -> {out}: "
        f"{statuses}; {report['frames']} frames" + (f", {fps:.1f} frames/s" if fps else "")
    )
    if report["status"] == "failed":
        err_console.print(
            f"[bold red]error:[/] every sequence failed; see {escape(str(out / 'fleet.json'))}",
            highlight=False,
        )
        raise typer.Exit(1)
    if report["status"] != "done":
        err_console.print(
            f"[yellow]warning:[/] not every sequence is done ({statuses}); fleet.json says which and why",
            highlight=False,
        )
        raise typer.Exit(EXIT_PARTIAL)


def run_fleet_with_progress(
    spec: Any,
    options: Any,
    out: Path,
    cfg: Any,
    engine: EngineOptions,
    *,
    fleet: bool,
) -> dict[str, Any]:
    from waterseg.fleet import discover_fleet, run_fleet

    entries = discover_fleet(Path(options.input), spec.source, options.layout, fleet)
    with fleet_progress(f"run {spec.name} (fleet, {engine.engine})", len(entries)) as prog:
        report = run_fleet(
            spec,
            options,
            out,
            cfg,
            engine=engine,
            entries=entries,
            on_event=prog.event,
            on_done=prog.ended,
        )
    fleet_exit(report, out)
    return report


def simulate_fleet(
    out: Path,
    cfg: Any,
    seeds: list[int],
    layout: str,
    jpeg_quality: int,
    engine: EngineOptions,
    resume: bool,
    overwrite: bool,
) -> None:
    """``waterseg simulate --seeds``: one sequence per seed on the engine, under the fleet's progress."""
    from waterseg.fleet.simulate import simulate_seeds

    with fleet_progress(f"simulate {len(seeds)} seeds ({engine.engine})", len(seeds)) as prog:
        report = simulate_seeds(
            out,
            cfg,
            seeds,
            layout,
            jpeg_quality=jpeg_quality,
            engine=engine,
            resume=resume,
            overwrite=overwrite,
            on_event=prog.event,
            on_done=prog.ended,
        )
    fleet_exit(report, out, "seeds")


def eval_fleet(
    dataset: str,
    predictions: Path,
    options: Any,
    root: Path | None,
    engine: Any,
    json_out: Path | None,
    dataset_options: dict[str, Any],
) -> None:
    """``waterseg eval`` of a fleet run: its sequences scored on the engine, a table, the exit code."""
    from rich.table import Table

    from waterseg.fleet.evaluate import evaluate_fleet
    from waterseg.fleet.run import read_fleet
    from waterseg.io import atomic_write_text, dumps_json

    known = read_fleet(predictions) or {}
    with fleet_progress(f"eval {dataset} (fleet, {engine.engine})", len(known.get("sequences", []))) as prog:
        result = evaluate_fleet(
            dataset,
            predictions,
            options,
            root=root,
            engine=engine,
            on_event=prog.event,
            on_done=lambda r: prog.ended(r, "frames scored"),
            **dataset_options,
        )
    table = Table(title=f"waterseg eval: {dataset}, fleet of {result['sequences_total']} sequences")
    for col in ("sequence", "frames", "water mIoU", "water IoU", "obstacle F1 (%)", "note"):
        table.add_column(col, justify="left" if col in ("sequence", "note") else "right")

    def num(v: Any, fmt: str = ".4f") -> str:
        return format(v, fmt) if v is not None else ""

    for r in result["sequences"]:
        ok = r.get("status") == "done"
        table.add_row(
            r["name"],
            str(r.get("frames", "")) if ok else "",
            num(r.get("water_miou_by_sequence")) if ok else "",
            num(r.get("water_iou")) if ok else "",
            num(r.get("lars_f1"), ".2f") if ok else "",
            "" if ok else escape(str(r.get("error", ""))),
        )
    if result["water_miou_by_sequence"] is not None:
        table.add_row(
            "fleet (mean; F1 pooled)",
            str(result["frames_evaluated"]),
            num(result["water_miou_by_sequence"]),
            num(result["water_iou"]),
            num(result.get("lars", {}).get("f1"), ".2f"),
            "",
        )
    console.print(table)
    if json_out is not None:
        atomic_write_text(json_out, dumps_json(result, indent=2))
        console.print(f"wrote {json_out}")
    if not result["sequences_scored"]:
        err_console.print("[bold red]error:[/] no sequence could be scored", highlight=False)
        raise typer.Exit(1)
    if result["sequences_scored"] < result["sequences_total"]:
        from waterseg.errors import EXIT_PARTIAL

        err_console.print(
            "[yellow]warning:[/] some sequences could not be scored (see the table)", highlight=False
        )
        raise typer.Exit(EXIT_PARTIAL)
