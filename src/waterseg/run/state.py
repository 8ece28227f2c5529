"""A run's temporal state across a stop, so that ``--resume`` writes the same bytes as a run never stopped:
the state of a :class:`~waterseg.pipelines.Checkpointable` pipeline saved every ``state_every`` frames
(``state/<sequence>.npz``, read back with numpy and ``allow_pickle=False``), and its restoring: the last
state saved and the frames after it replayed, else the sequence replayed from its start."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from waterseg.errors import ConfigError, WatersegError
from waterseg.io import atomic_write_bytes
from waterseg.pipelines import Checkpointable, Pipeline
from waterseg.run.paths import inside
from waterseg.sources import Frame, FrameRef

__all__ = [
    "MAX_STATE_BYTES",
    "camera_frame",
    "load_frame",
    "replay",
    "restore_state",
    "save_state",
    "saved_state",
    "state_path",
]

#: the largest saved state read back (a mono state at 4 MP is about 50 MB)
MAX_STATE_BYTES = 1 << 30


def state_path(out: Path, sequence: str) -> Path:
    return out / "state" / f"{sequence or 'sequence'}.npz"


def save_state(out: Path, ref: FrameRef, state: dict[str, Any]) -> None:
    """The pipeline's state after ``ref``, saved (atomically) for an exact ``--resume``."""
    buf = io.BytesIO()
    np.savez(buf, __after__=np.array(ref.id), **state)
    atomic_write_bytes(state_path(out, ref.sequence), buf.getvalue())


def saved_state(out: Path, sequence: str) -> tuple[str, dict[str, Any]] | None:
    """(the id of the frame after which it was saved, the state) of the sequence's saved state, or None
    (none, or a file that is not one: it is never unpickled)."""
    path = state_path(out, sequence)
    try:
        inside(out, path, name=False)
        if not path.is_file() or path.stat().st_size > MAX_STATE_BYTES:
            return None
        with np.load(path, allow_pickle=False) as data:
            state = {k: np.array(data[k]) for k in data.files}
    except (OSError, ValueError, ConfigError, KeyError):
        return None
    after = state.pop("__after__", None)
    if after is None or after.dtype.kind != "U" or after.shape != ():
        return None
    return str(after), state


def restore_state(
    seg: Pipeline,
    history: list[FrameRef],
    warmup: int | None,
    out: Path,
) -> None:
    """``seg`` given the temporal state a run never stopped would have after ``history`` (the sequence's
    frames so far): from the last state saved (:class:`~waterseg.pipelines.Checkpointable`) and the frames
    after it replayed (:func:`replay`), else by replaying the sequence from its start; ``warmup`` (a number) replays
    only that many frames instead (faster, not exact)."""
    seg.reset()
    if warmup is not None:
        replay(seg, history[-warmup:] if warmup > 0 else [])
        return
    start = 0
    if isinstance(seg, Checkpointable):
        saved = saved_state(out, history[-1].sequence)
        ids = [r.id for r in history]
        if saved is not None and saved[0] in ids:
            try:
                seg.load_state_dict(saved[1])
                start = ids.index(saved[0]) + 1
            except (ValueError, KeyError, TypeError):
                seg.reset()  # a state of another pipeline or config: replayed from the start instead
    replay(seg, history[start:])


def load_frame(ref: FrameRef) -> Frame:
    """A frame read and its camera images made (H, W, 3) uint8 RGB (on the read-ahead thread)."""
    return camera_frame(ref.load(), ref.id)


def camera_frame(frame: Frame, id: str) -> Frame:
    """The frame with its camera images as (H, W, 3) uint8 RGB (:func:`waterseg.io.as_rgb8`: grey, 16-bit
    and RGBA frames are converted); a DataError (the frame unreadable) for anything that is no image."""
    from waterseg.io import as_rgb8

    frame.id = id
    frame.image = as_rgb8(frame.image)
    if frame.right is not None:
        frame.right = as_rgb8(frame.right)
    return frame


def replay(seg: Pipeline, refs: Sequence[FrameRef]) -> None:
    for old in refs:
        try:
            seg.step(camera_frame(old.load(), old.id))
        except (WatersegError, ValueError, OSError):
            continue
