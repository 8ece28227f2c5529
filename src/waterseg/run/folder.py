"""The output folder of a run, and the rules that keep a user's files safe in it.

A run owns its folder through a manifest, ``waterseg-run.json``, written atomically before anything
else. The manifest lists every run-level file that the run writes: ``frames.jsonl``, ``config.yaml``,
``summary.json``, the video. It is updated before each new file is written. Each frame's own files are
named in that frame's ``frames.jsonl`` record, under its sinks' keys. The rules:

- ``--out`` must be a new folder, an empty one, or a folder holding a waterseg run (its manifest). A
  folder that holds anything else is refused whatever the flags: waterseg never writes among files
  that are not its own.
- A run folder is continued with ``--resume`` or replaced with ``--overwrite``. ``--overwrite``
  removes exactly the files that the manifest and the frame records name (and the temporaries of
  waterseg's atomic writes next to them), then the folders that this leaves empty. It removes nothing
  else.
- ``--out`` must not be the input, lie inside it, or contain it.
- Every path a run writes or removes goes through :func:`inside`: it lies inside ``--out`` with no
  symbolic link on the way (a link anywhere under a run folder is refused, so nothing is ever written or
  removed through one), and a file there that the run does not own (its manifest, its file log and its
  frame records name what it owns) is never overwritten: the run stops with one line that names it.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from waterseg._version import __version__
from waterseg.errors import ConfigError, DataError, WriteError, os_error
from waterseg.io import atomic_write_text, dumps_json
from waterseg.run.paths import (
    check_records,
    find_links,
    first_missing,
    inside,
    inside_or_none,
    lexical_absolute,
    logged_files,
    refuse_links,
    remove_made,
)

__all__ = [
    "FILE_LOG",
    "MANIFEST",
    "RunFolder",
    "check_apart",
    "check_records",
    "find_links",
    "inside",
    "read_frame_log",
]

MANIFEST = "waterseg-run.json"
#: the append-only list of the files a command writes one by one (``simulate``: every frame's files)
FILE_LOG = "waterseg-files.txt"
#: the temporary files of :func:`waterseg.io.atomic_open` (``.<name>.<random>.tmp``)
_TMP = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$")


def read_frame_log(path: Path) -> list[dict[str, Any]]:
    """The records of a run's frames.jsonl, alike for ``--resume`` and ``waterseg eval``: an unparsable
    last line (an append torn by a kill) is dropped; one anywhere else is corruption, a DataError naming
    the line."""
    if not path.is_file():
        return []
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as exc:
        raise DataError(f"cannot read the frame log ({exc.strerror or exc})", path) from None
    while lines and not lines[-1].strip():
        lines.pop()
    out = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            if n == len(lines):
                break  # the torn last line of an interrupted run
            raise DataError(f"line {n}: invalid JSON ({exc.msg}); the log is corrupt", path) from None
        if not isinstance(rec, dict):
            raise DataError(f"line {n}: not a JSON object", path)
        for key in ("id", "sequence", "stem"):
            if key in rec and not isinstance(rec[key], str):
                raise DataError(f"line {n}: {key!r} must be a string, got {json.dumps(rec[key])}", path)
        out.append(rec)
    return out


def check_apart(out: Path, input: Path | None) -> None:
    """ConfigError when ``out`` is ``input``, lies inside it, or contains it (a run would write into its
    own input, and read its outputs back as frames)."""
    if input is None:
        return
    o, i = out.expanduser().resolve(), input.expanduser().resolve()
    if o == i:
        raise ConfigError(f"--out {out} is the input folder: choose an output folder outside the input")
    if i.is_dir() and i in o.parents:
        raise ConfigError(f"--out {out} lies inside the input {input}: choose an output folder outside it")
    if o in i.parents:
        raise ConfigError(f"--out {out} contains the input {input}: choose an output folder apart from it")


class RunFolder:
    """A run's claim on its output folder (see the module's rules): ``open`` it at the start,
    ``claim(path)`` each run-level file before writing it, ``release()`` when a set-up error leaves
    nothing behind."""

    def __init__(self, out: Path, manifest: dict[str, Any], created: bool, lock: int | None = None) -> None:
        self.out = out
        self.manifest = manifest
        self.created = created  # this run made the manifest (not a resumed one)
        self._log: Any = None
        self._lock = lock  # the folder held for this run (see _lock) until close()
        self.made: Path | None = None  # the first folder on the way to ``out`` that this run made
        self._guard = threading.RLock()  # the sinks write on a thread beside the run's own
        #: the files of the folder this run owns (relative paths): the manifest's and the file log's, and
        #: (``own``) those its frame records name; any other file is never overwritten
        self.owned: set[str] = set(str(f) for f in manifest.get("files", []))
        self.owned.add(MANIFEST)
        if FILE_LOG in self.owned and (out / FILE_LOG).is_file() and not os.path.islink(out / FILE_LOG):
            with contextlib.suppress(OSError, UnicodeDecodeError):
                text = (out / FILE_LOG).read_text(encoding="utf-8")
                self.owned.update(line for line in text.splitlines() if line)

    # -- opening -------------------------------------------------------------------------------------
    @classmethod
    def open(
        cls,
        out: str | Path,
        *,
        command: str,
        input: Path | None = None,
        resume: bool = False,
        overwrite: bool = False,
        frame_keys: Iterable[str] = (),
        fleet: bool = False,
        lock_wait: float = 0.0,
    ) -> RunFolder:
        """Claim ``out`` for a run of ``command``: refuse a folder of other files, continue (``resume``) or
        replace (``overwrite``, only the files the earlier run wrote) an earlier run, create a new one.
        ``fleet``: the folder of a fleet run (:mod:`waterseg.fleet`), whose sequences' runs are folders in
        it (:meth:`claim_run`); a fleet folder is never continued as a single run, nor the other way."""
        out = Path(out)
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out} is a file, not a folder")
        check_apart(out, input)
        made = first_missing(out)  # the folder this run makes (None: it is there already)
        lock = _lock(out, lock_wait) if out.is_dir() else None
        try:
            folder = cls._open(
                out, command, input, resume, overwrite, tuple(frame_keys), fleet, lock, lock_wait
            )
        except BaseException:
            _unlock(lock)
            remove_made(out, made)
            raise
        folder.made = made
        return folder

    @classmethod
    def _open(
        cls,
        out: Path,
        command: str,
        input: Path | None,
        resume: bool,
        overwrite: bool,
        frame_keys: tuple[str, ...],
        fleet: bool,
        lock: int | None,
        lock_wait: float,
    ) -> RunFolder:
        manifest_path = out / MANIFEST
        existing = _read_manifest(manifest_path) if manifest_path.is_file() else None
        if existing is None and out.is_dir() and any(out.iterdir()):
            if (out / "frames.jsonl").is_file():
                raise ConfigError(
                    f"--out {out} holds a run of an older waterseg (no {MANIFEST}), whose files cannot be told "
                    "from yours: remove it yourself or choose a new folder"
                )
            raise ConfigError(
                f"--out {out} is not empty and is not a waterseg run folder: choose a new or empty folder "
                "(waterseg never writes among files that are not its own)"
            )
        if existing is not None and bool(existing.get("fleet")) != fleet:
            what = "a fleet run (several sequences)" if existing.get("fleet") else "a single run"
            hint = "choose a new folder" if resume else "remove it yourself or choose a new folder"
            raise ConfigError(f"--out {out} holds {what} of another kind than this one: {hint}")
        if existing is not None and not resume and not overwrite:
            raise ConfigError(
                f"--out {out} holds an earlier run ({MANIFEST}); pass --resume to continue it or "
                "--overwrite to replace it"
            )
        if existing is not None:
            refuse_links(out)  # before anything is written or removed
        if existing is not None and not resume:
            remove_run(out, existing, frame_keys)
            existing = None
        _probe(out)
        if lock is None:
            lock = _lock(out, lock_wait)
        if existing is not None:
            folder = cls(out, existing, created=False, lock=lock)
            folder.drop_temporaries()
            return folder
        manifest = {
            "waterseg_run": 1,
            "command": command,
            "input": None if input is None else str(input),
            "waterseg_version": __version__,
            "files": [],
        }
        if fleet:
            manifest["fleet"] = True
            manifest["runs"] = []
        folder = cls(out, manifest, created=True, lock=lock)
        folder._save()
        return folder

    # -- claiming files ------------------------------------------------------------------------------
    def own(self, records: Iterable[dict[str, Any]], keys: Iterable[str]) -> None:
        """The files ``records`` (the frame log a resumed run keeps) name under ``keys`` are this run's."""
        keys = tuple(keys)
        with self._guard:
            for rec in records:
                self.owned.update(Path(name).as_posix() for name in logged_files(rec, keys))

    def drop_temporaries(self) -> int:
        """Remove the temporaries that atomic writes of a killed run left beside the run's files (the
        folders of its own files only; ``.<name>.<random>.tmp``); returns how many went."""
        folders = {(self.out / rel).parent for rel in self.owned}
        folders.add(self.out)
        removed = 0
        for folder in folders:
            try:
                inside(self.out, folder, name=False) if folder != self.out else None
                entries = list(os.scandir(folder))
            except (ConfigError, OSError):
                continue
            for entry in entries:
                if _TMP.match(entry.name) and entry.is_file(follow_symlinks=False):
                    with contextlib.suppress(OSError):
                        os.unlink(entry.path)
                        removed += 1
        return removed

    def writable(self, path: str | Path) -> tuple[Path, str, bool]:
        """``path`` checked for writing (:func:`inside`, and no file there that this run does not own: a
        ConfigError naming it); returns the path, its name relative to the folder and whether it is new to
        the run."""
        p = inside(self.out, path, name=False)
        rel = p.relative_to(self.out).as_posix()
        if rel in self.owned:
            return p, rel, False
        if os.path.lexists(p):
            raise ConfigError(
                f"{p} is in the run folder but is not one of the run's files (its manifest and logs do not "
                "name it): waterseg never overwrites a file it did not write; move it away and run again"
            )
        self.owned.add(rel)
        return p, rel, True

    def claim(self, path: str | Path) -> Path:
        """Record ``path`` (inside the folder, :meth:`writable`) in the manifest before it is written;
        returns it."""
        with self._guard:
            p, rel, _ = self.writable(path)
            if rel not in self.manifest["files"]:
                self.manifest["files"] = sorted([*self.manifest["files"], rel])
                self._save()
        return p

    def claim_run(self, name: str) -> Path:
        """Record the run folder ``name`` (a fleet's sequence) in the manifest before it is made; returns
        its path. ``--overwrite`` of the fleet removes that run's own files (and nothing else in it). A
        sequence folder that is a link, or leads out of the fleet's folder, is a ConfigError."""
        path = inside(self.out, name, "a sequence's folder")
        if path.parent != self.out:
            raise ConfigError(f"{name!r} is not a sequence folder's name (one name, no folders in it)")
        runs = self.manifest.setdefault("runs", [])
        with self._guard:
            if name not in runs:
                self.manifest["runs"] = sorted([*runs, name])
                self._save()
        return path

    def record(self, path: str | Path) -> None:
        """``path`` checked (:meth:`writable`) and appended to the folder's file log before it is written:
        for the files a command writes one by one (one line each, flushed; a torn last line names nothing
        that was written), so that ``--overwrite`` removes exactly those. :func:`waterseg.io.record_writes`
        calls it before every atomic write."""
        with self._guard:
            _, rel, new = self.writable(path)
            if not new:
                return
            if self._log is None:
                log_path, _, _ = self.writable(FILE_LOG)
                if FILE_LOG not in self.manifest["files"]:
                    self.manifest["files"] = sorted([*self.manifest["files"], FILE_LOG])
                    self._save()
                self._log = log_path.open("a", encoding="utf-8")
            self._log.write(rel + "\n")
            self._log.flush()

    def close(self) -> None:
        """The run is over: its file log closed, the folder free for the next run."""
        if self._log is not None:
            self._log.close()
            self._log = None
        _unlock(self._lock)
        self._lock = None

    def release(self) -> None:
        """A set-up error before the first frame: remove what this run wrote, leave no run behind."""
        if self._log is not None:
            self._log.close()
            self._log = None
        if self.created:
            remove_run(self.out, self.manifest, ())
        self.close()
        if self.created:
            remove_made(self.out, self.made)

    def _save(self) -> None:
        atomic_write_text(self.out / MANIFEST, dumps_json(self.manifest, indent=2) + "\n")


def _lock(out: Path, wait: float = 0.0) -> int | None:
    """Hold the folder ``out`` for this run: an exclusive lock on the folder itself (``flock``; no file is
    made), so that two runs never write one folder at once: say a ``--resume`` started while the run it
    continues is still ending, or a fleet's worker whose driver was killed finishing its frame. The lock
    goes with the process, however it ends. A folder held by another run waits ``wait`` seconds, then is a
    ConfigError. None where the platform has no ``flock`` (Windows)."""
    try:
        import fcntl
    except ImportError:
        return None
    try:
        fd = os.open(out, os.O_RDONLY)
    except OSError:
        return None  # a folder that cannot be opened: the write probe says why
    deadline = time.monotonic() + wait
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return fd
        except BlockingIOError:
            if time.monotonic() >= deadline:
                os.close(fd)
                raise ConfigError(
                    f"--out {out} is being written by another waterseg run right now: wait for it to end "
                    "(or stop it), then run again"
                ) from None
            time.sleep(0.2)
        except OSError:  # a filesystem without locks: run unguarded, as before
            os.close(fd)
            return None


def _unlock(fd: int | None) -> None:
    if fd is not None:
        with contextlib.suppress(OSError):
            os.close(fd)  # closing the descriptor releases its flock


def _probe(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".waterseg-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        err = os_error(exc, "cannot write the output folder")
        raise WriteError(str(err).removeprefix(f"{exc.filename}: "), out, exc.errno) from None


def _read_manifest(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"not a readable waterseg run manifest ({exc})", path) from None
    if not isinstance(data, dict) or data.get("waterseg_run") != 1 or not isinstance(data.get("files"), list):
        raise DataError("not a waterseg run manifest", path)
    return data


def remove_run(out: Path, manifest: dict[str, Any], frame_keys: tuple[str, ...]) -> int:
    """Remove exactly the files of the run in ``out``: the manifest's, those its frame records name under
    ``frame_keys``, the temporaries of atomic writes beside them, then the folders left empty; returns how
    many files went. Never follows a path out of ``out``."""
    removed = 0
    for run in manifest.get("runs", []):  # a fleet's sequence runs, each by its own manifest
        sub = inside_or_none(out, str(run))
        if sub is not None and sub.parent == out and (sub / MANIFEST).is_file():
            try:
                inner = _read_manifest(sub / MANIFEST)
            except DataError:
                continue  # not a run's manifest: its folder is not ours to empty
            removed += remove_run(sub, inner, frame_keys)
            with contextlib.suppress(OSError):
                sub.rmdir()  # only when it is empty now
    names = {str(f) for f in manifest.get("files", [])}
    log = inside_or_none(out, FILE_LOG)
    if FILE_LOG in names and log is not None and log.is_file():
        names.update(line for line in log.read_text(encoding="utf-8", errors="replace").splitlines() if line)
    frames = inside_or_none(out, "frames.jsonl")
    if "frames.jsonl" in names and frames is not None:
        for rec in read_frame_log(frames):
            names.update(logged_files(rec, frame_keys))
    names.add(MANIFEST)
    folders: set[Path] = set()
    for rel in sorted(names):
        p = inside_or_none(out, rel)
        if p is None:
            continue  # a name leading out of the folder, or through a link, is never followed
        folders.add(p.parent)
        if p.is_file():
            p.unlink()
            removed += 1
    for folder in folders:
        if folder.is_dir() and not folder.is_symlink():
            for tmp in folder.iterdir():
                if _TMP.match(tmp.name) and tmp.is_file() and not tmp.is_symlink():
                    tmp.unlink()
    for folder in sorted(folders, key=lambda f: len(f.parts), reverse=True):  # deepest first
        folder = lexical_absolute(folder)
        root = lexical_absolute(out)
        while folder != root and root in folder.parents:
            try:
                folder.rmdir()  # only when empty
            except OSError:
                break
            folder = folder.parent
    return removed
