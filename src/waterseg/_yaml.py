"""Bounded, safe YAML loading for files a user hands in (calibrations, configs).

PyYAML's safe loader builds an alias as a shared reference, so a few hundred bytes of nested aliases
("billion laughs") describe a structure with billions of values: harmless until something walks or prints
it, which then hangs. Here the document is loaded with the C safe loader when PyYAML has one (the pure
Python one otherwise), and its *expanded* size, counted over the shared references without expanding them,
must stay under a bound before anyone looks at it.
"""

from __future__ import annotations

from typing import Any

import yaml

__all__ = ["MAX_YAML_VALUES", "SAFE_LOADER", "YAMLTooLarge", "expanded_size", "load_bounded"]

#: the most values (scalars, list items, mapping entries) an expanded document may hold
MAX_YAML_VALUES = 1_000_000

#: the fastest safe loader PyYAML offers here (libyaml's when installed)
SAFE_LOADER: type = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class YAMLTooLarge(ValueError):
    """The document expands (through aliases) to more values than allowed."""


def expanded_size(obj: Any, limit: int = MAX_YAML_VALUES) -> int:
    """Values of ``obj`` with every shared reference counted each time it appears (an alias expanded),
    computed over the unique objects only; stops with YAMLTooLarge once past ``limit``."""
    memo: dict[int, int] = {}
    # iterative post-order over the DAG (deep nesting must not hit the recursion limit)
    stack: list[tuple[Any, bool]] = [(obj, False)]
    on_path: set[int] = set()
    while stack:
        node, done = stack.pop()
        key = id(node)
        if isinstance(node, dict):
            children: list[Any] = [*node.keys(), *node.values()]
        elif isinstance(node, list | tuple | set):
            children = list(node)
        else:
            continue
        if done:
            on_path.discard(key)
            total = 1
            for c in children:
                total += memo.get(id(c), 1) if isinstance(c, dict | list | tuple | set) else 1
                if total > limit:
                    raise YAMLTooLarge(f"the document expands to more than {limit} values (nested aliases?)")
            memo[key] = total
            continue
        if key in memo:
            continue
        if key in on_path:  # a recursive alias: infinite when expanded
            raise YAMLTooLarge("the document refers to itself (a recursive alias)")
        on_path.add(key)
        stack.append((node, True))
        stack.extend(
            (c, False) for c in children if isinstance(c, dict | list | tuple | set) and id(c) not in memo
        )
    return memo.get(id(obj), 1)


def load_bounded(text: str, loader: type | None = None, limit: int = MAX_YAML_VALUES) -> Any:
    """``yaml.load(text, loader)`` (default: :data:`SAFE_LOADER`), refused with YAMLTooLarge when the result
    expands to more than ``limit`` values. yaml.YAMLError passes through."""
    doc = yaml.load(text, Loader=loader or SAFE_LOADER)
    expanded_size(doc, limit)
    return doc
