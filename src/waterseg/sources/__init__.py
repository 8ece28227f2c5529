"""Sources: registered readers that turn an input into typed frames of one source kind.

- ``stereo``: ``modd2``, ``sim``, ``stereo-folder``, ``bag`` (:mod:`waterseg.sources.stereo`);
- ``lidar``: ``kitti-object``, ``kitti-raw``, ``bag`` (:mod:`waterseg.sources.lidar`);
- ``mono``: ``image``, ``folder``, ``video``, ``bag`` (:mod:`waterseg.sources.mono`).

A new source is one function ``open(path, options) -> Iterator[FrameRef]`` decorated with
:func:`register_source` (kind, name, ``detect``); ``waterseg run <kind> --layout <name>`` and
auto-detection use it from then on.

Layer: inputs and results. It imports from its own layer and the ones below (core, building blocks); never
from above (tests/test_architecture.py's LAYERS).
"""

import waterseg.sources.lidar
import waterseg.sources.mono
import waterseg.sources.stereo  # noqa: F401 - the built-in sources register themselves
from waterseg.sources.base import (
    SOURCES,
    Frame,
    FrameRef,
    Source,
    SourceOptions,
    open_source,
    register_source,
    source_names,
)

__all__ = [
    "SOURCES",
    "Frame",
    "FrameRef",
    "Source",
    "SourceOptions",
    "open_source",
    "register_source",
    "source_names",
]
