"""Appearance: class-agnostic "segment everything" mask proposers behind one protocol and one registry.

- ``graph``: offline, no weights: Felzenszwalb graph segmentation (or SLIC) + colour region merging.
- ``fastsam``: FastSAM through ultralytics (optional extra ``fastsam``), weights from a local file.
- ``learned``: regions of the learned obstacle / water / sky network (``nn`` extra; shipped weights).

``LearnedSegmenter`` gives that network's per-pixel class probabilities (``predict(image, horizon=None)``).

>>> from waterseg.appearance import create_proposer
>>> proposer = create_proposer("graph", max_width=256)

Layer: building blocks. It imports from its own layer and the ones below (core); never from above
(tests/test_architecture.py's LAYERS).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from waterseg.appearance.base import MaskProposer, Proposals, crop_rows
from waterseg.appearance.fastsam import FastSAMConfig, FastSAMProposer
from waterseg.appearance.graph import GraphProposer, GraphProposerConfig, merge_regions
from waterseg.appearance.learned import LearnedProposer, LearnedProposerConfig, LearnedSegmenter
from waterseg.errors import ConfigError
from waterseg.registry import Registry

__all__ = [
    "PROPOSERS",
    "FastSAMConfig",
    "FastSAMProposer",
    "GraphProposer",
    "GraphProposerConfig",
    "LearnedProposer",
    "LearnedProposerConfig",
    "LearnedSegmenter",
    "MaskProposer",
    "Proposals",
    "create_proposer",
    "crop_rows",
    "merge_regions",
]

#: name -> (config class, proposer class)
PROPOSERS: Registry[tuple[type, Callable[[Any], MaskProposer]]] = Registry(
    "proposer",
    {
        "graph": (GraphProposerConfig, GraphProposer),
        "fastsam": (FastSAMConfig, FastSAMProposer),
        "learned": (LearnedProposerConfig, LearnedProposer),
    },
)


def create_proposer(name: str, config: Any = None, **overrides: Any) -> MaskProposer:
    """Build the proposer ``name`` from its config (or its defaults) with keyword overrides."""
    config_cls, proposer_cls = PROPOSERS.lookup(name)
    cfg = config if config is not None else config_cls()
    if not isinstance(cfg, config_cls):
        raise ConfigError(f"proposer {name!r} takes a {config_cls.__name__}, got {type(cfg).__name__}")
    try:
        cfg = dataclasses.replace(cfg, **overrides)  # type: ignore[type-var]
    except TypeError as exc:
        raise ConfigError(f"proposer {name!r}: {exc}") from None
    return proposer_cls(cfg)
