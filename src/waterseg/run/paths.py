"""The one rule for every path a run writes or removes (:func:`inside`): it lies inside the run's folder,
with no symbolic link on the way; and the helpers that apply it to a folder (links in it, the paths a frame
log names, the folders a failed set-up made)."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from waterseg.errors import ConfigError

__all__ = [
    "check_records",
    "find_links",
    "first_missing",
    "inside",
    "inside_or_none",
    "lexical_absolute",
    "logged_files",
    "refuse_links",
    "remove_made",
]


def lexical_absolute(path: Path) -> Path:
    """``path`` absolute and normalised lexically (``..`` folded, no link followed)."""
    return Path(os.path.abspath(path))


def inside(out: str | Path, path: str | Path, what: str = "", *, name: bool = True) -> Path:
    """The one rule for every path a run writes or removes: ``path`` lies inside ``out`` and no part of it
    below ``out`` is a symbolic link; returns it as ``out / rel``. A ConfigError naming the path otherwise
    (``what`` says where it came from: a record, a config key). ``name``: a relative ``path`` is a name
    relative to ``out`` (as records and manifests hold them); else it is a path from the working folder
    (as the sinks build them, ``out / ...``), or a name when it does not lie under ``out`` so."""
    out = Path(out)
    p = Path(path)
    src = f" ({what})" if what else ""
    rel: Path | None = None
    bases = [lexical_absolute(out)] + ([out.resolve()] if out.is_absolute() or p.is_absolute() else [])
    candidates = [p] if p.is_absolute() else [] if name else [lexical_absolute(p)]
    if not p.is_absolute():
        candidates.append(lexical_absolute(out / p))
    for cand in candidates:
        for base in bases:
            try:
                rel = lexical_absolute(cand).relative_to(base)
                break
            except ValueError:
                continue
        if rel is not None:
            break
    if rel is None or not rel.parts:
        raise ConfigError(f"{path}{src} lies outside the run folder {out}: waterseg writes only inside --out")
    cur = out
    for part in rel.parts:
        cur = cur / part
        if os.path.islink(cur):
            raise ConfigError(
                f"{cur} is a symbolic link inside the run folder: waterseg never writes through a link "
                "(it could lead out of --out); remove the link and run again"
            )
    return out / rel


def find_links(root: Path, limit: int = 1) -> list[Path]:
    """Symbolic links under ``root`` (none followed), at most ``limit`` of them."""
    found: list[Path] = []
    stack = [root]
    while stack and len(found) < limit:
        try:
            with os.scandir(stack.pop()) as it:
                for entry in it:
                    if entry.is_symlink():
                        found.append(Path(entry.path))
                        if len(found) >= limit:
                            break
                    elif entry.is_dir(follow_symlinks=False):
                        stack.append(Path(entry.path))
        except OSError:
            continue
    return found


def refuse_links(out: Path) -> None:
    links = find_links(out)
    if links:
        raise ConfigError(
            f"{links[0]} is a symbolic link inside the run folder {out}: waterseg never writes or removes "
            "through a link (it could lead out of --out); remove it and run again"
        )


def check_records(out: Path, records: Iterable[dict[str, Any]], keys: Iterable[str], log: Path) -> None:
    """Every file the frame records name under ``keys`` lies inside ``out`` with no link on the way (a
    ConfigError naming the log, the frame and the path otherwise: the log was edited, not written by a
    run): ``--resume`` and ``waterseg eval`` trust no path that leads out of the run folder."""
    keys = tuple(keys)
    for rec in records:
        for name in logged_files(rec, keys):
            try:
                inside(out, name)
            except ConfigError:
                raise ConfigError(
                    f"{log}: frame {rec.get('id')!r} names {name!r}, which is not a file inside the run "
                    "folder; this log was not written by waterseg as it is: start again with --overwrite "
                    "or a new folder"
                ) from None


def logged_files(rec: dict[str, Any], keys: Iterable[str]) -> Iterator[str]:
    """The files a frames.jsonl record names under ``keys`` (a path, or a ``{name: path}`` map)."""
    for key in keys:
        value = rec.get(key)
        if isinstance(value, str) and value:
            yield value
        elif isinstance(value, dict):
            yield from (str(v) for v in value.values() if isinstance(v, str) and v)


def inside_or_none(out: Path, rel: str) -> Path | None:
    try:
        return inside(out, rel)
    except ConfigError:
        return None


def first_missing(out: Path) -> Path | None:
    """The highest folder on the way to ``out`` that does not exist yet (None: ``out`` exists)."""
    missing = None
    p = lexical_absolute(out)
    while not os.path.lexists(p):
        missing = p
        if p.parent == p:
            break
        p = p.parent
    return missing


def remove_made(out: Path, made: Path | None) -> None:
    """Remove the folders from ``out`` up to ``made`` that a failed set-up made, where they are empty."""
    if made is None:
        return
    p = lexical_absolute(out)
    while True:
        try:
            p.rmdir()
        except OSError:
            return
        if p == made or p.parent == p:
            return
        p = p.parent
