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
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from waterseg._version import __version__
from waterseg.errors import ConfigError, DataError
from waterseg.io import atomic_write_text, dumps_json

__all__ = ["FILE_LOG", "MANIFEST", "RunFolder", "check_apart", "read_frame_log"]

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
        lock = _lock(out, lock_wait) if out.is_dir() else None
        try:
            return cls._open(
                out, command, input, resume, overwrite, tuple(frame_keys), fleet, lock, lock_wait
            )
        except BaseException:
            _unlock(lock)
            raise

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
        if existing is not None and not resume:
            if not overwrite:
                raise ConfigError(
                    f"--out {out} holds an earlier run ({MANIFEST}); pass --resume to continue it or "
                    "--overwrite to replace it"
                )
            remove_run(out, existing, frame_keys)
            existing = None
        _probe(out)
        if lock is None:
            lock = _lock(out, lock_wait)
        if existing is not None:
            return cls(out, existing, created=False, lock=lock)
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
    def claim(self, path: str | Path) -> Path:
        """Record ``path`` (inside the folder) in the manifest before it is written; returns it."""
        rel = self._rel(path)
        if rel is None:
            raise ValueError(f"{path} is not inside the run folder {self.out}")
        if rel not in self.manifest["files"]:
            self.manifest["files"] = sorted([*self.manifest["files"], rel])
            self._save()
        return self.out / rel

    def claim_run(self, name: str) -> Path:
        """Record the run folder ``name`` (a fleet's sequence) in the manifest before it is made; returns
        its path. ``--overwrite`` of the fleet removes that run's own files (and nothing else in it)."""
        runs = self.manifest.setdefault("runs", [])
        if name not in runs:
            self.manifest["runs"] = sorted([*runs, name])
            self._save()
        return self.out / name

    def record(self, path: str | Path) -> None:
        """Append ``path`` (inside the folder) to the folder's file log before it is written: for commands
        that write many files (one line each, flushed; a torn last line names nothing that was written)."""
        rel = self._rel(path)
        if rel is None:
            return  # outside the folder: not the folder's to remove
        if self._log is None:
            self.claim(FILE_LOG)
            self._log = (self.out / FILE_LOG).open("a", encoding="utf-8")
        self._log.write(rel + "\n")
        self._log.flush()

    def close(self) -> None:
        """The run is over: its file log closed, the folder free for the next run."""
        if self._log is not None:
            self._log.close()
            self._log = None
        _unlock(self._lock)
        self._lock = None

    def _rel(self, path: str | Path) -> str | None:
        """``path`` relative to the folder (a path already relative to it stays so); None outside it."""
        p = Path(path)
        for base in (self.out, self.out.resolve()):
            try:
                return p.relative_to(base).as_posix()
            except ValueError:
                continue
        if p.is_absolute():
            try:
                return p.resolve().relative_to(self.out.resolve()).as_posix()
            except ValueError:
                return None
        return p.as_posix()

    def release(self) -> None:
        """A set-up error before the first frame: remove what this run wrote, leave no run behind."""
        if self._log is not None:
            self._log.close()
            self._log = None
        if self.created:
            remove_run(self.out, self.manifest, ())
        self.close()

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
        raise DataError(f"cannot write the output folder ({exc.strerror or exc})", out) from None


def _read_manifest(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"not a readable waterseg run manifest ({exc})", path) from None
    if not isinstance(data, dict) or data.get("waterseg_run") != 1 or not isinstance(data.get("files"), list):
        raise DataError("not a waterseg run manifest", path)
    return data


def logged_files(rec: dict[str, Any], keys: Iterable[str]) -> Iterator[str]:
    """The files a frames.jsonl record names under ``keys`` (a path, or a ``{name: path}`` map)."""
    for key in keys:
        value = rec.get(key)
        if isinstance(value, str) and value:
            yield value
        elif isinstance(value, dict):
            yield from (str(v) for v in value.values() if isinstance(v, str) and v)


def remove_run(out: Path, manifest: dict[str, Any], frame_keys: tuple[str, ...]) -> int:
    """Remove exactly the files of the run in ``out``: the manifest's, those its frame records name under
    ``frame_keys``, the temporaries of atomic writes beside them, then the folders left empty; returns how
    many files went. Never follows a path out of ``out``."""
    root = out.resolve()
    removed = 0
    for run in manifest.get("runs", []):  # a fleet's sequence runs, each by its own manifest
        sub = (out / str(run)).resolve()
        if root in sub.parents and (sub / MANIFEST).is_file():
            try:
                inner = _read_manifest(sub / MANIFEST)
            except DataError:
                continue  # not a run's manifest: its folder is not ours to empty
            removed += remove_run(sub, inner, frame_keys)
            with contextlib.suppress(OSError):
                sub.rmdir()  # only when it is empty now
    names = {str(f) for f in manifest.get("files", [])}
    if FILE_LOG in names and (out / FILE_LOG).is_file():
        names.update(line for line in (out / FILE_LOG).read_text(encoding="utf-8").splitlines() if line)
    if "frames.jsonl" in names:
        for rec in read_frame_log(out / "frames.jsonl"):
            names.update(logged_files(rec, frame_keys))
    names.add(MANIFEST)
    folders: set[Path] = set()
    for rel in sorted(names):
        p = (out / rel).resolve()
        if root not in p.parents:
            continue  # a record naming a path outside the folder is never followed
        folders.add(p.parent)
        if p.is_file() or p.is_symlink():
            p.unlink()
            removed += 1
    for folder in folders:
        if folder.is_dir():
            for tmp in folder.iterdir():
                if _TMP.match(tmp.name) and tmp.is_file():
                    tmp.unlink()
    for folder in sorted(folders, key=lambda f: len(f.parts), reverse=True):  # deepest first
        while folder != root and root in folder.parents:
            try:
                folder.rmdir()  # only when empty
            except OSError:
                break
            folder = folder.parent
    return removed
