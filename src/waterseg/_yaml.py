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

__all__ = [
    "MAX_YAML_BYTES",
    "MAX_YAML_DEPTH",
    "MAX_YAML_VALUES",
    "SAFE_LOADER",
    "YAMLTooLarge",
    "expanded_size",
    "load_bounded",
    "read_yaml_text",
]

#: the largest YAML input read at all (a config or a calibration is a few kB): refused before parsing, so a
#: huge file costs neither the minute nor the gigabyte its parse would
MAX_YAML_BYTES = 1 << 20

#: the most values (scalars, list items, mapping entries) an expanded document may hold
MAX_YAML_VALUES = 1_000_000
#: the deepest nesting a document may have (calibrations and configs nest a few levels)
MAX_YAML_DEPTH = 64

_BASE: type = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _StrictSafeLoader(_BASE):
    """The safe loader (libyaml's when installed), except that a number written with underscores
    ("2_2_8.5", which YAML 1.1 reads as 228.5) stays a string, so a reader refuses it by name, and that a
    mapping holding the same key twice is refused (PyYAML keeps the last silently: a calibration edited by
    hand would lose the value its author meant)."""

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):
            seen: set[str] = set()
            for key_node, _value in node.value:
                if isinstance(key_node, yaml.ScalarNode) and key_node.tag != "tag:yaml.org,2002:merge":
                    if key_node.value in seen:
                        raise yaml.constructor.ConstructorError(
                            "while constructing a mapping",
                            node.start_mark,
                            f"found duplicate key {key_node.value!r}",
                            key_node.start_mark,
                        )
                    seen.add(key_node.value)
        return super().construct_mapping(node, deep=deep)


def _number_or_text(kind: str) -> Any:
    base = yaml.SafeLoader.yaml_constructors[f"tag:yaml.org,2002:{kind}"]

    def construct(loader: Any, node: Any) -> Any:
        if "_" in str(node.value):
            return str(node.value)
        return base(loader, node)

    return construct


for _kind in ("int", "float"):
    _StrictSafeLoader.add_constructor(f"tag:yaml.org,2002:{_kind}", _number_or_text(_kind))

#: the loader every user-given YAML file goes through
SAFE_LOADER: type = _StrictSafeLoader


class YAMLTooLarge(ValueError):
    """The document expands (through aliases) to more values than allowed."""


def expanded_size(obj: Any, limit: int = MAX_YAML_VALUES, max_depth: int = MAX_YAML_DEPTH) -> int:
    """Values of ``obj`` with every shared reference counted each time it appears (an alias expanded),
    computed over the unique objects only; YAMLTooLarge once past ``limit`` values or ``max_depth`` levels
    of nesting (iterative: deep nesting never reaches Python's recursion limit)."""
    memo: dict[int, int] = {}
    stack: list[tuple[Any, bool, int]] = [(obj, False, 0)]
    on_path: set[int] = set()
    containers = (dict, list, tuple, set)
    while stack:
        node, done, depth = stack.pop()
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
                total += memo.get(id(c), 1) if isinstance(c, containers) else 1
                if total > limit:
                    raise YAMLTooLarge(f"the document expands to more than {limit} values (nested aliases?)")
            memo[key] = total
            continue
        if key in memo:
            continue
        if key in on_path:  # a recursive alias: infinite when expanded
            raise YAMLTooLarge("the document refers to itself (a recursive alias)")
        if depth > max_depth:
            raise YAMLTooLarge(f"the document is nested deeper than {max_depth} levels")
        on_path.add(key)
        stack.append((node, True, depth))
        stack.extend(
            (c, False, depth + 1) for c in children if isinstance(c, containers) and id(c) not in memo
        )
    return memo.get(id(obj), 1)


def load_bounded(text: str, loader: type | None = None, limit: int = MAX_YAML_VALUES) -> Any:
    """``yaml.load(text, loader)`` (default: :data:`SAFE_LOADER`), refused with YAMLTooLarge when the result
    expands to more than ``limit`` values. yaml.YAMLError passes through."""
    size = len(text.encode("utf-8", "surrogatepass")) if len(text) * 4 > MAX_YAML_BYTES else len(text)
    if size > MAX_YAML_BYTES:
        raise YAMLTooLarge(
            f"the document is {size} bytes; a YAML input is at most {MAX_YAML_BYTES} bytes (1 MiB)"
        )
    doc = yaml.load(text, Loader=loader or SAFE_LOADER)
    expanded_size(doc, limit)
    return doc


def read_yaml_text(path: Any) -> str:
    """A YAML file's text, with its size checked before it is read (YAMLTooLarge above
    :data:`MAX_YAML_BYTES`); OSError and UnicodeDecodeError pass through."""
    from pathlib import Path

    p = Path(path)
    size = p.stat().st_size
    if size > MAX_YAML_BYTES:
        raise YAMLTooLarge(
            f"the file is {size} bytes; a YAML input is at most {MAX_YAML_BYTES} bytes (1 MiB)"
        )
    return p.read_text(encoding="utf-8")
