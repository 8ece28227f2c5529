"""``waterseg run <kind> --input FLEET``: every sequence of a fleet through one pipeline, each on one
worker, with a report for the whole.

``OUT/<name>/`` holds each sequence's run exactly as ``waterseg run <kind> --input SEQ --out OUT/<name>``
writes it (masks, frames.jsonl, config.yaml, summary.json, pictures), and the fleet's own files are
- ``fleet.json``: per sequence its input, status (``done``: every frame processed; ``partial``: some
  frames failed; ``failed``: the sequence did not run, or no frame of it succeeded), frames, failures,
  timings, attempts and the worker it ran on; and the fleet's totals;
- ``report.md``: the same as a table, for people;
- ``config.yaml``: the pipeline, run options (its input the fleet) and config:
  ``waterseg run --config OUT/config.yaml --out NEW`` repeats the fleet.

``resume``: the sequences that are ``done`` are kept as they are; every other one continues its own run
from its frames.jsonl (a frame logged there is not done again). ``overwrite`` removes the earlier fleet's
files and its sequences' files, nothing else. A sequence's failure is its own: the fleet goes on, and its
status says ``partial``.
"""

from __future__ import annotations

import dataclasses
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from waterseg._version import __version__
from waterseg.errors import ConfigError, DataError
from waterseg.fleet.discover import FleetEntry, discover_fleet
from waterseg.fleet.engines import EngineOptions, WorkerContext, engine_session, execute
from waterseg.io import atomic_write_text, dumps_json
from waterseg.pipelines import PipelineSpec, get_pipeline
from waterseg.run.folder import MANIFEST, RunFolder
from waterseg.run_config import RunOptions, run_file_text

__all__ = ["FrameHook", "SequenceJob", "fleet_status", "read_fleet", "run_fleet"]

#: called in the worker after each frame a sequence processes: (sequence name, frames.jsonl record,
#: attempt); for monitoring, or to inject faults in tests
FrameHook = Callable[[str, dict[str, Any], int], None]


#: how long a sequence's job waits for its folder while another process still writes it (a worker of a
#: killed driver finishing its frame) before that sequence fails
LOCK_WAIT = 120.0


@dataclass(frozen=True)
class SequenceJob:
    """One sequence's run, to be done on a worker: ``waterseg.run.run`` into ``out`` (continued when the
    folder holds this fleet's earlier, unfinished run of it)."""

    name: str
    pipeline: PipelineSpec
    options: RunOptions
    config: Any
    out: str
    on_frame: FrameHook | None = None

    def __call__(self, ctx: WorkerContext) -> dict[str, Any]:
        from waterseg.run import run

        out = Path(self.out)
        resume = (out / MANIFEST).is_file()  # the fleet's own run of this sequence, from before
        processed = 0

        def progress(ref: Any, result: Any) -> None:
            nonlocal processed
            processed += 1
            ctx.report(kind="frame", name=self.name, status=result.status, total=ref.total)
            if self.on_frame is not None:
                self.on_frame(self.name, {"id": ref.id, "status": result.status}, ctx.attempt)

        t0 = time.perf_counter()
        options = self.options.with_(resume=resume, overwrite=False, lock_wait=LOCK_WAIT)
        summary = run(self.pipeline, options, out, self.config, progress=progress)
        return _record(self.name, summary, time.perf_counter() - t0) | {"resumed": resume}


def _record(name: str, summary: dict[str, Any], wall: float) -> dict[str, Any]:
    frames, ok = int(summary["frames"]), int(summary["frames_succeeded"])
    status = "done" if frames and ok == frames else "partial" if ok else "failed"
    rec: dict[str, Any] = {
        "name": name,
        "status": status,
        "layout": summary.get("layout"),
        "frames": frames,
        "frames_succeeded": ok,
        "failures": frames - ok,
        "failed_frames": list(summary.get("failed_frames", []))[:20],
        "statuses": summary.get("statuses", {}),
        "frames_processed_this_run": summary.get("frames_processed_this_run", 0),
        "wall_s": wall,
        "frames_per_second": summary.get("frames_per_second"),
        "mean_stage_ms": summary.get("mean_stage_ms", {}),
    }
    if not frames:
        rec["error"] = "the input has no frames"
    elif not ok:
        rec["error"] = f"every frame failed (first: {summary['failed_frames'][0]})"
    return rec


def _per_sequence(options: RunOptions, entry: FleetEntry) -> RunOptions:
    """The fleet's run options for one sequence: its input, and its own bag / recording beside the one
    asked for (``results.mcap`` -> ``results-<name>.mcap``)."""

    def beside(path: str | None) -> str | None:
        if path is None:
            return None
        p = Path(path)
        return str(p.with_name(f"{p.stem}-{entry.name}{p.suffix}"))

    return dataclasses.replace(
        options, input=str(entry.input), out_bag=beside(options.out_bag), rerun=beside(options.rerun)
    )


def read_fleet(out: str | Path) -> dict[str, Any] | None:
    """A fleet's fleet.json (None when there is none)."""
    import json

    path = Path(out) / "fleet.json"
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"not a readable fleet report ({exc})", path) from None
    if not isinstance(data, dict) or not isinstance(data.get("sequences"), list):
        raise DataError("not a fleet report (no sequences)", path)
    return data


def fleet_status(records: Sequence[dict[str, Any]]) -> str:
    """The fleet's status from its sequences': done (all done), failed (none ran a frame), else partial."""
    statuses = {r.get("status") for r in records}
    if statuses <= {"done"} and records:
        return "done"
    if records and all(r.get("status") == "failed" for r in records):
        return "failed"
    return "partial"


def run_fleet(
    pipeline: str | PipelineSpec,
    options: RunOptions,
    out: str | Path,
    config: Any = None,
    *,
    engine: EngineOptions | None = None,
    entries: Sequence[FleetEntry] | None = None,
    fleet: bool = False,
    resume: bool | None = None,
    overwrite: bool | None = None,
    on_event: Callable[[dict[str, Any]], None] | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
    on_frame: FrameHook | None = None,
) -> dict[str, Any]:
    """Run every sequence of the fleet ``options.input`` (:func:`~waterseg.fleet.discover_fleet`, or
    ``entries``) through ``pipeline`` on ``engine`` (default: here, one after another); returns the
    fleet report (what fleet.json holds). ``on_done(record)`` as each sequence ends, ``on_event`` for
    the workers' progress events, ``on_frame`` in the worker after each frame (see :data:`FrameHook`).
    ``options.resume`` / ``options.overwrite`` (or ``resume`` / ``overwrite``, when given) act on the
    fleet's folder; each sequence's own run resumes where the fleet's run of it stopped."""
    spec = get_pipeline(pipeline) if isinstance(pipeline, str) else pipeline
    options = options.with_(resume=resume, overwrite=overwrite)
    cfg = config if config is not None else spec.resolve_config()
    engine = engine or EngineOptions()
    fleet_input = Path(options.input).expanduser()
    if entries is None:
        entries = discover_fleet(fleet_input, spec.source, options.layout, fleet)
    if not entries:
        raise ConfigError(f"the fleet {fleet_input} has no sequences")
    out = Path(out).expanduser().absolute()
    for entry in entries:
        if entry.input.exists() and (entry.input == out or entry.input in out.parents):
            raise ConfigError(f"--out {out} lies inside the fleet's sequence {entry.input}: choose another")
    with engine_session(engine):
        return _run_fleet(
            spec,
            options,
            out,
            cfg,
            engine,
            entries,
            fleet_input,
            on_event,
            on_done,
            on_frame,
        )


def _run_fleet(
    spec: PipelineSpec,
    options: RunOptions,
    out: Path,
    cfg: Any,
    engine: EngineOptions,
    entries: Sequence[FleetEntry],
    fleet_input: Path,
    on_event: Callable[[dict[str, Any]], None] | None,
    on_done: Callable[[dict[str, Any]], None] | None,
    on_frame: FrameHook | None,
) -> dict[str, Any]:
    from waterseg.sinks import SINKS

    resume = options.resume
    folder = RunFolder.open(
        out,
        command=f"fleet {spec.name}",
        input=fleet_input,
        resume=resume,
        overwrite=options.overwrite,
        frame_keys=tuple(k for sink in SINKS.values() for k in sink.keys),  # what its sequences' frames wrote
        fleet=True,
    )
    earlier = {r["name"]: r for r in (read_fleet(out) or {}).get("sequences", [])} if resume else {}
    records: dict[str, dict[str, Any]] = {}
    try:
        atomic_write_text(folder.claim("config.yaml"), run_file_text(spec.name, options, cfg))
        jobs = []
        for entry in entries:
            before = earlier.get(entry.name)
            if (
                before is not None
                and before.get("status") == "done"
                and (out / entry.name / "summary.json").is_file()
            ):
                records[entry.name] = before | {"skipped_this_run": True, "frames_processed_this_run": 0}
                continue
            if not entry.input.exists():
                records[entry.name] = {
                    "name": entry.name,
                    "status": "failed",
                    "error": f"input not found: {entry.input}",
                }
                continue
            run_out = folder.claim_run(entry.name)
            jobs.append(
                SequenceJob(entry.name, spec, _per_sequence(options, entry), cfg, str(run_out), on_frame)
            )
        inputs = {e.name: str(e.input) for e in entries}
        return drive(folder, spec.name, list(inputs), inputs, jobs, records, engine, on_event, on_done)
    finally:
        folder.close()


def drive(
    folder: RunFolder,
    what: str,
    names: Sequence[str],
    inputs: dict[str, str],
    jobs: Sequence[Any],
    records: dict[str, dict[str, Any]],
    engine: EngineOptions,
    on_event: Callable[[dict[str, Any]], None] | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run ``jobs`` on ``engine`` and keep the fleet's fleet.json current (every job pending, running,
    then its record as it ends; ``records``: those known before, e.g. kept from an earlier run), then
    write report.md; returns the report. ``names``: every sequence in the report's order."""
    t0 = time.perf_counter()
    facts: dict[str, Any] = {"engine": engine.engine}

    def write_report(final: bool) -> dict[str, Any]:
        report = _report(what, names, records, inputs, folder.out, facts, time.perf_counter() - t0, final)
        atomic_write_text(folder.claim("fleet.json"), dumps_json(report, indent=2) + "\n")
        if final:
            atomic_write_text(folder.claim("report.md"), _markdown(report))
        return report

    for job in jobs:
        records[job.name] = {"name": job.name, "status": "pending"}
    write_report(False)

    def done(job: Any, record: dict[str, Any]) -> None:
        records[job.name] = record
        write_report(False)
        if on_done is not None:
            on_done(record)

    def event(e: dict[str, Any]) -> None:
        if e.get("kind") == "start" and records.get(e["name"], {}).get("status") == "pending":
            records[e["name"]] = {"name": e["name"], "status": "running", "worker": {"name": e.get("worker")}}
        if on_event is not None:
            on_event(e)

    facts.update(execute(jobs, engine, done, event))
    return write_report(True)


def _report(
    pipeline: str,
    names: Sequence[str],
    records: dict[str, dict[str, Any]],
    inputs: dict[str, str],
    out: Path,
    facts: dict[str, Any],
    wall: float,
    final: bool,
) -> dict[str, Any]:
    seqs = [records[n] | {"input": inputs[n]} for n in names if n in records]
    frames = sum(int(r.get("frames", 0)) for r in seqs)
    ok = sum(int(r.get("frames_succeeded", 0)) for r in seqs)
    processed = sum(int(r.get("frames_processed_this_run", 0)) for r in seqs)
    statuses = Counter(str(r.get("status")) for r in seqs)
    frame_statuses: Counter[str] = Counter()
    for r in seqs:
        counts = r.get("statuses")
        if isinstance(counts, dict):
            frame_statuses.update({str(k): int(v) for k, v in counts.items()})
    return {
        "waterseg_version": __version__,
        "pipeline": pipeline,
        "output": str(out),
        "status": fleet_status(seqs) if final else "running",
        "sequences_total": len(seqs),
        "sequence_statuses": dict(sorted(statuses.items())),
        "frames": frames,
        "frames_succeeded": ok,
        "frame_statuses": dict(sorted(frame_statuses.items())),
        "frames_processed_this_run": processed,
        "wall_s_this_run": wall,
        "frames_per_second_this_run": processed / wall if wall > 0 and processed else None,
        **facts,
        "sequences": seqs,
    }


def _markdown(report: dict[str, Any]) -> str:
    lines = [
        f"# Fleet run: {report['pipeline']} pipeline, {report['sequences_total']} sequences ({report['status']})",
        "",
        f"- engine: {report['engine']}, workers: {report.get('workers')}, wall: {report['wall_s_this_run']:.1f} s",
        f"- frames: {report['frames']} ({report['frames_succeeded']} succeeded), this run "
        f"{report['frames_processed_this_run']}"
        + (
            f" at {report['frames_per_second_this_run']:.2f} frames/s"
            if report.get("frames_per_second_this_run")
            else ""
        ),
        "",
        "| sequence | status | frames | failed | frames/s | attempts | worker | note |",
        "|---|---|---:|---:|---:|---:|---|---|",
    ]
    for r in report["sequences"]:
        fps = r.get("frames_per_second")
        worker = (r.get("worker") or {}).get("name", "") if isinstance(r.get("worker"), dict) else ""
        note = r.get("error", "") or ("kept from before" if r.get("skipped_this_run") else "")
        lines.append(
            f"| {r['name']} | {r['status']} | {r.get('frames', 0)} | {r.get('failures', 0)} | "
            f"{'' if fps is None else f'{fps:.2f}'} | {r.get('attempts', '')} | {worker} | {note} |"
        )
    return "\n".join(lines) + "\n"
