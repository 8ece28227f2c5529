"""What a sink is, and the registry of sinks.

A sink receives every processed frame of a run (``write``) and the run's end (``finish``). It writes its
files under the run's output folder (atomically, through :mod:`waterseg.io`) and records their paths,
relative to the output folder, in the frame's frames.jsonl record under its ``keys``: that is how
``--resume`` checks them and ``--overwrite`` removes exactly them. A new output format is one
:class:`Sink` subclass plus :func:`register_sink`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from waterseg.registry import Registry
from waterseg.results import FrameResult
from waterseg.sources.base import Frame, FrameRef

__all__ = ["SINKS", "RunContext", "Sink", "create_sink", "register_sink", "sink_names"]


@dataclass(frozen=True)
class RunContext:
    """What every sink knows of the run: the output folder, the mask format and method name (MODS), and
    the sub-folder masks go to (``run mono``: ``masks``)."""

    out: Path
    mask_format: str = "ids"
    method: str = "waterseg"
    mask_dir: str = ""
    input: Path | None = None
    layout: str = ""
    overwrite: bool = False  # the run may replace outputs it finds (``--overwrite``)
    #: the run's claim on ``out`` (:class:`waterseg.run.folder.RunFolder`): a sink that writes a run-level
    #: file inside ``out`` calls ``claim(path)`` before writing it, so that the manifest names it
    folder: Any = None

    def claim(self, path: Path) -> Path:
        """``path`` recorded in the run's manifest (when the run has one) before it is written."""
        return self.folder.claim(path) if self.folder is not None else path


class Sink:
    """Base class of the run's outputs. ``name``: the registry name; ``keys``: the frames.jsonl keys whose
    values are the paths (or ``{name: path}`` maps) of the files this sink wrote for a frame."""

    name: ClassVar[str] = ""
    keys: ClassVar[tuple[str, ...]] = ()
    #: the optional results (:data:`waterseg.results.OPTIONAL_OUTPUTS`) it reads: a run computes one only
    #: where one of its sinks names it, and leaves it None otherwise (a sink reading ``result.bev`` names
    #: "bev")
    reads: ClassVar[frozenset[str]] = frozenset()
    #: a failure of it ends the run (the masks, which --resume and eval read); another sink's failure is
    #: noted in the frame's ``output_errors`` and the run goes on
    essential: ClassVar[bool] = False

    def start(self, ctx: RunContext) -> None:
        """Called once before the first frame."""

    def write(
        self, ctx: RunContext, ref: FrameRef, frame: Frame, result: FrameResult, rec: dict[str, Any]
    ) -> None:
        """One processed frame: write files, add their relative paths to ``rec``."""

    def finish(self, ctx: RunContext, records: list[dict[str, Any]], summary: dict[str, Any]) -> None:
        """The run's end: every record (kept and new, in order); may add keys to ``summary``."""

    def abort(self, ctx: RunContext) -> None:
        """The run ended early (an interrupt, a set-up error): keep what was written so far, whole."""


S = TypeVar("S", bound=type[Sink])

#: name -> Sink class, in registration order
SINKS: Registry[type[Sink]] = Registry("output", entry_points="waterseg.sinks")


def register_sink(cls: S) -> S:
    """Class decorator: register a :class:`Sink` subclass under its ``name``."""
    if not cls.name:
        raise ValueError(f"{cls.__name__} has no name")
    SINKS[cls.name] = cls
    return cls


def sink_names() -> tuple[str, ...]:
    return tuple(SINKS)


def create_sink(name: str, **options: Any) -> Sink:
    """The registered sink ``name`` built with ``options``."""
    cls: Callable[..., Sink] = SINKS.lookup(name)
    return cls(**options)
