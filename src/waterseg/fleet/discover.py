"""What a fleet is: several sequences, each an input that ``waterseg run <kind>`` reads on its own.

A fleet is given as
- a folder that is not itself a readable input of the pipeline's kind and whose entries are (a folder of
  sim / MODD2 / KITTI layouts, of bags, of videos); or any folder with ``fleet=True`` (``--fleet``), whose
  readable entries are then the sequences (e.g. a folder of image folders for ``run mono``);
- a text file listing one input per line (``#`` comments and blank lines skipped; a relative path is
  relative to the list's folder): any ``.txt`` / ``.list`` file that is no input itself, or any file with
  ``fleet=True``.

Each sequence gets a name (its folder name, a file's name without its suffix), unique in the fleet and
safe as a folder name: ``OUT/<name>/`` holds its run.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from waterseg.errors import ConfigError, DataError

__all__ = ["FLEET_FILES", "FleetEntry", "discover_fleet", "is_fleet", "readable"]

#: the files a fleet writes at its root (no sequence may be named like one)
FLEET_FILES = ("fleet.json", "report.md", "config.yaml", "waterseg-run.json", "waterseg-files.txt")
_LIST_SUFFIXES = (".txt", ".list")
_UNSAFE = re.compile(r"[^A-Za-z0-9._+=@-]+")


@dataclass(frozen=True)
class FleetEntry:
    """One sequence of a fleet: its name (``OUT/<name>/``) and its input path (absolute)."""

    name: str
    input: Path


def readable(path: Path, kind: str, layout: str = "auto") -> bool:
    """Whether ``path`` is an input that a ``kind`` run reads on its own (with ``layout``, or detected). A
    folder for the single-camera pipeline counts only when it holds images (any folder would be one)."""
    from waterseg.sources import SOURCES, Source

    registry: Mapping[str, Source] = SOURCES.get(kind, {})
    if not path.exists():
        return False
    candidates = [registry[layout]] if layout != "auto" and layout in registry else list(registry.values())
    for src in candidates:
        if layout == "auto" and (src.detect is None or not src.detect(path)):
            continue
        if layout != "auto" and src.detect is not None and not src.detect(path):
            continue
        if kind == "mono" and src.name == "folder":
            return _holds_images(path)
        return True
    return False


def _holds_images(folder: Path) -> bool:
    from waterseg.sources.base import IMAGE_FILE

    return any(p.is_file() and IMAGE_FILE.match(p.name) for p in folder.rglob("*"))


def _entries(folder: Path, kind: str, layout: str) -> list[Path]:
    return [
        p
        for p in sorted(folder.iterdir())
        if not p.name.startswith(".") and p.name not in FLEET_FILES and readable(p, kind, layout)
    ]


def _is_list(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in _LIST_SUFFIXES


def is_fleet(path: str | Path, kind: str, layout: str = "auto", fleet: bool = False) -> bool:
    """Whether ``path`` is a fleet for a ``kind`` run (see the module); ``fleet``: the user said so."""
    p = Path(path)
    if fleet:
        return p.exists()
    if readable(p, kind, layout):
        return False
    if _is_list(p):  # a text file of notes is no fleet: at least one line must name an input that exists
        try:
            return any(q.exists() for q in _read_list(p))
        except DataError:
            return False
    return p.is_dir() and bool(_entries(p, kind, layout))


def _read_list(path: Path) -> list[Path]:
    try:
        if path.stat().st_size > 16 * 2**20:
            raise DataError("a fleet list of more than 16 MiB: not a list of inputs", path)
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot read the fleet list ({exc})", path) from None
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        p = Path(line).expanduser()
        out.append(p if p.is_absolute() else path.parent / p)
    if not out:
        raise DataError("the fleet list names no inputs", path)
    return out


def _base_name(p: Path) -> str:
    name = p.name if p.is_dir() or not p.suffix else p.stem
    return _UNSAFE.sub("_", name).strip("._") or "sequence"


def _names(paths: list[Path]) -> list[str]:
    """Unique, folder-safe names: the base name; on a clash, the name with its suffix, then with its
    parents' names before it."""
    names = [_base_name(p) for p in paths]
    for depth in range(0, 8):
        clashes = {n for n in names if names.count(n) > 1 or n in FLEET_FILES}
        if not clashes:
            return names
        for i, p in enumerate(paths):
            if names[i] in clashes:
                parts = [*p.parts[-(depth + 2) : -1], p.name]
                names[i] = _UNSAFE.sub("_", "_".join(parts)).strip("._") or "sequence"
    dup = next(n for n in names if names.count(n) > 1)
    raise ConfigError(f"the fleet names the sequence {dup!r} twice")


def discover_fleet(
    path: str | Path, kind: str, layout: str = "auto", fleet: bool = False
) -> list[FleetEntry]:
    """The sequences of the fleet ``path`` (see the module), by name, in the order given (a folder's:
    sorted). A listed input that does not exist is kept (its sequence fails with its error; the others
    run). ConfigError when ``path`` is no fleet."""
    p = Path(path).expanduser()
    if not p.exists():
        raise DataError("input not found", p)
    if p.is_file() and (fleet or (_is_list(p) and not readable(p, kind, layout))):
        paths = _read_list(p)
    elif p.is_dir():
        paths = _entries(p, kind, layout)
        if not paths:
            raise ConfigError(f"--input {p}: no entry of this folder is an input of the {kind} pipeline")
    else:
        raise ConfigError(f"--input {p} is one input, not a fleet (a folder of inputs or a list of them)")
    absolute = [Path(os.path.normpath(q.absolute())) for q in paths]  # named as given (links not followed)
    return [FleetEntry(n, q) for n, q in zip(_names(absolute), absolute, strict=True)]
