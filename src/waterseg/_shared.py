"""Networks shared by the pipelines one worker builds, one after another.

A fleet worker (:mod:`waterseg.fleet`) builds a fresh pipeline for every sequence, so that a sequence's
results never depend on which sequences the worker ran before. What is expensive to build and holds no
temporal state (the appearance network, the CM network: weights read, graphs traced or compiled) is built
once per worker instead: inside :func:`shared_networks`, :func:`shared` returns the object built before
for the same key. Outside it (a single run, a user's own loop) every call builds a new one, as always.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Hashable, Iterator
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "auto_streams",
    "file_key",
    "set_worker_threads",
    "share_for_process",
    "shared",
    "shared_networks",
    "usable_cpus",
    "worker_threads",
]

T = TypeVar("T")
_memo: dict[Hashable, Any] | None = None


@contextlib.contextmanager
def shared_networks() -> Iterator[None]:
    """While active, :func:`shared` builds each network once (nested uses share the outer memo)."""
    global _memo
    outer = _memo
    if outer is None:
        _memo = {}
    try:
        yield
    finally:
        _memo = outer


def share_for_process() -> None:
    """Share networks in this process for the rest of its life (a fleet worker's process is the worker's)."""
    global _memo
    if _memo is None:
        _memo = {}


def file_key(path: str | Path | None) -> Hashable:
    """A weights file's identity for a memo key: its resolved path, size and modification time (a file
    replaced on disk is read again); None stays None (the shipped weights)."""
    if path is None:
        return None
    p = Path(path).expanduser()
    try:
        st = os.stat(p)
    except OSError:
        return (str(p), None)
    return (str(p.resolve()), st.st_size, st.st_mtime_ns)


def shared(key: Hashable, build: Callable[[], T]) -> T:
    """``build()``, or inside :func:`shared_networks` the object built before for ``key``."""
    if _memo is None:
        return build()
    if key not in _memo:
        _memo[key] = build()
    return _memo[key]


_threads: int | None = None


def set_worker_threads(threads: int | None) -> None:
    """The CPU threads this process's networks and OpenCV use (a fleet worker's share of its node), where a
    config leaves them to the runtime (``learned.threads`` None): onnxruntime's and OpenVINO's sessions,
    torch's and OpenCV's pools. None: each runtime's own choice (every core)."""
    global _threads
    _threads = int(threads) if threads else None
    if _threads is None:
        return
    import sys

    import cv2

    cv2.setNumThreads(_threads)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(_threads)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(_threads)


def worker_threads(threads: int | None = None) -> int | None:
    """``threads`` when given, else the worker's share (:func:`set_worker_threads`), else None."""
    return threads if threads else _threads


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity where the OS tells it, else the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def auto_streams() -> int:
    """How many frames at once the appearance network runs in a run of frames where the config leaves it
    to waterseg (OpenVINO's streams): 2 where the process has 2 cores or more and its worker share (a fleet
    worker's) is not one thread, else 1."""
    share = worker_threads()
    return 2 if usable_cpus() >= 2 and (share is None or share >= 2) else 1
