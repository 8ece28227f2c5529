"""Frames handed to a pipeline ahead of its step (``prefetch``): a :class:`~waterseg.types.Frame`, or the
future of one still being read by the run loop."""

from __future__ import annotations

from concurrent.futures import Future

from waterseg.types import Frame

__all__ = ["frame_of", "same_frame"]


def frame_of(source: Frame | Future[Frame], wait: bool = False) -> Frame | None:
    """The frame itself, or that of a future read (None while it is being read, unless ``wait``, or when
    the read failed: the run loop logs that frame unreadable and never steps it)."""
    if not isinstance(source, Future):
        return source
    if not wait and not source.done():
        return None
    try:
        return source.result()
    except Exception:
        return None


def same_frame(a: Frame | Future[Frame], b: Frame | Future[Frame]) -> bool:
    """The same frame: the same object, or a read's future and the frame it gave."""
    if a is b:
        return True
    fa = frame_of(a)
    return fa is not None and fa is frame_of(b)
