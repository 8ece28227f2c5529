"""What every source yields, and the registry of sources.

A source turns one kind of input (a dataset layout, a folder, a video, a ROS bag) into
:class:`FrameRef` s of one source kind: what its frames hold (``mono``: one camera image; ``stereo``: a
left and a right image; ``lidar``: an image and a LiDAR cloud; a pipeline names the kind it reads in its
spec's ``source``, and a new kind is whatever name a new source registers under); ``FrameRef.load()``
reads the frame into a typed :class:`Frame`. Sources register themselves with :func:`register_source`; a new
one is one function plus that decorator, and ``--layout`` / auto-detection pick it up at once.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from waterseg.errors import ConfigError, DataError
from waterseg.registry import Registry
from waterseg.types import Frame, HorizonLine

__all__ = [
    "BAG_SUFFIXES",
    "IMAGE_FILE",
    "SOURCES",
    "Frame",
    "FrameRef",
    "Source",
    "SourceOptions",
    "is_bag",
    "open_source",
    "register_source",
    "source_names",
]

IMAGE_FILE = re.compile(r".*\.(png|jpg|jpeg|bmp|tif|tiff)$", re.IGNORECASE)
BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def is_bag(path: Path) -> bool:
    """A ROS 1 bag or MCAP / SQLite file, or a ROS 2 bag folder."""
    return (path.is_file() and path.suffix.lower() in BAG_SUFFIXES) or (path / "metadata.yaml").is_file()


@dataclass
class FrameRef:
    """One frame of a source, not read yet: its names (``id`` unique in the run; ``sequence`` and ``stem``
    name its output files) and ``load()``, which reads it (raises DataError for a bad file)."""

    id: str
    sequence: str
    stem: str
    index: int
    load: Callable[[], Frame]
    kitti_name: str | None = None  # <cat>_road_<id>, for the KITTI-road mask format
    total: int | None = None  # the source's number of frames, when it is known (progress bars)
    #: when the frame was taken, ns since the epoch or since the recording's start (bags: the header stamp;
    #: videos: index / fps); None for image files, which carry no time (sinks then use index x 0.1 s)
    stamp_ns: int | None = None


@dataclass(frozen=True)
class SourceOptions:
    """What a user may hand every source: a calibration that overrides the input's own (already loaded),
    bag topics by sensor role (:data:`waterseg.roles.ROLES`: ``image``, ``left``, ``right``, ``left_info``,
    ``right_info``, ``points``, ...), (mono) a lookup from an image stem to its IMU horizon, and
    ``camera``: the role of the pipeline's camera image (a single-camera source reads that role's topic:
    ``image``, or a thermal pipeline's ``thermal``)."""

    calibration: Any = None
    topics: dict[str, str | None] = field(default_factory=dict)
    horizon_of: Callable[[str], HorizonLine | None] | None = None
    camera: str = "image"


@dataclass(frozen=True)
class Source:
    """A registered source: ``open(path, options)`` yields the frames; ``detect(path)`` says whether an
    input looks like this source (auto-detection tries the sources of a kind in registration order);
    ``count(path)`` is the number of frames when it is cheap to know."""

    kind: str
    name: str
    open: Callable[[Path, SourceOptions], Iterator[FrameRef]]
    detect: Callable[[Path], bool] | None = None
    describe: str = ""
    count: Callable[[Path], int | None] | None = None


#: source kind -> its layouts (a Registry: name -> Source, in registration order); a kind exists once a
#: source registers under it
SOURCES: dict[str, Registry[Source]] = {}


def register_source(
    kind: str,
    name: str,
    *,
    detect: Callable[[Path], bool] | None = None,
    describe: str = "",
    count: Callable[[Path], int | None] | None = None,
) -> Callable[[Callable[[Path, SourceOptions], Iterator[FrameRef]]], Callable[..., Iterator[FrameRef]]]:
    """Decorator: register ``open(path, options) -> Iterator[FrameRef]`` as source ``name`` of ``kind`` (a
    new kind starts with its first source)."""
    if not kind.isidentifier() or not name or name == "auto":
        raise ValueError(
            f"a source needs a kind that is a name and a name other than 'auto', got {kind!r}/{name!r}"
        )

    def deco(
        fn: Callable[[Path, SourceOptions], Iterator[FrameRef]],
    ) -> Callable[[Path, SourceOptions], Iterator[FrameRef]]:
        layouts = SOURCES.setdefault(kind, Registry(f"{kind} layout"))
        layouts.register(name, Source(kind, name, fn, detect, describe, count), replace=True)
        return fn

    return deco


def source_names(kind: str, auto: bool = True) -> tuple[str, ...]:
    """The ``--layout`` choices of a source kind (with "auto" first)."""
    return (("auto",) if auto else ()) + tuple(SOURCES.get(kind, {}))


def open_source(
    kind: str, path: str | Path, layout: str = "auto", options: SourceOptions | None = None
) -> tuple[Source, Iterator[FrameRef]]:
    """The source of ``kind`` named ``layout`` (or detected) and its frames."""
    path = Path(path)
    registry = SOURCES.get(kind)
    if not registry:
        raise ConfigError(f"no source reads {kind!r} inputs; the source kinds are {', '.join(SOURCES)}")
    if layout == "auto":
        if not path.exists():
            raise DataError("input not found", path)
        found = next((s for s in registry.values() if s.detect is not None and s.detect(path)), None)
        if found is None:
            expected = "; ".join(s.describe for s in registry.values() if s.describe)
            raise DataError(f"cannot tell the input's layout (expected {expected}); pass --layout", path)
        layout = found.name
    elif layout not in registry:
        raise ConfigError(f"unknown layout {layout!r}; choose one of {', '.join(source_names(kind))}")
    source = registry[layout]
    if not path.exists():
        raise DataError("input not found", path)
    return source, source.open(path, options or SourceOptions())
