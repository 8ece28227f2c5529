"""Frozen config dataclasses <-> plain dicts <-> YAML (safe loader only).

Nested dataclasses, tuples, enums, Paths and optional fields round-trip. Unknown keys raise
ConfigError naming them, so a typo in a user's YAML file is never silently ignored.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from waterseg.errors import ConfigError

__all__ = [
    "apply_overrides",
    "dump_yaml",
    "from_dict",
    "load_yaml",
    "merge_overrides",
    "parse_sets",
    "resolve_config",
    "to_dict",
]

T = TypeVar("T")


def to_dict(obj: Any) -> Any:
    """A dataclass (or nested structure) as plain Python values for YAML / JSON."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_dict(v) for k, v in obj.items()}
    if hasattr(obj, "tolist"):  # numpy scalars and arrays
        return obj.tolist()
    return obj


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, where)
            except (ConfigError, TypeError, ValueError) as exc:
                errors.append(str(exc))
        if len(errors) == 1:  # an optional setting (X | None): what X says is wrong with it
            raise ConfigError(errors[0])
        raise ConfigError(f"{where}: {value!r} does not fit {tp}")
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, dict):
            # a config that also reads a short form (an SGBM preset's name) says so with ``from_value``
            if hasattr(tp, "from_value"):
                return tp.from_value(value, where)
            raise ConfigError(f"{where}: expected a mapping for {tp.__name__}, got {type(value).__name__}")
        return from_dict(tp, value, where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(
            _convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin is list:
        return [_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        return {k: _convert(args[1], v, f"{where}.{k}") for k, v in value.items()}
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: must be one of {list(args)}, got {value!r}")
        return value
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            raise ConfigError(f"{where}: must be one of {[m.value for m in tp]}, got {value!r}") from None
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):  # a flag's nan, YAML's .nan / .inf: never a setting
            raise ConfigError(f"{where}: must be a finite number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if tp is Path:
        return Path(value)
    return value


def from_dict(cls: type[T], data: dict[str, Any], where: str = "") -> T:
    """Build dataclass ``cls`` from a dict, converting nested values; unknown keys raise ConfigError."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls} is not a dataclass")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"{where or cls.__name__}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}"
        )
    required = [
        f.name
        for f in dataclasses.fields(cls)
        if f.init and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    missing = [name for name in required if name not in data]
    if missing:
        raise ConfigError(f"{where or cls.__name__}: missing setting(s) {', '.join(missing)}")
    kwargs = {}
    for name, value in data.items():
        kwargs[name] = _convert(hints[name], value, f"{where}.{name}" if where else name)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{where or cls.__name__}: {exc}") from None


def dump_yaml(obj: Any) -> str:
    """YAML text of a dataclass (or plain data)."""
    return yaml.safe_dump(to_dict(obj), sort_keys=False, default_flow_style=None)


def load_yaml(cls: type[T], text_or_path: str | Path) -> T:
    """Dataclass ``cls`` from YAML text or a YAML file (safe loader)."""
    from waterseg._yaml import YAMLTooLarge, load_bounded, read_yaml_text

    if isinstance(text_or_path, Path):
        try:
            text = read_yaml_text(text_or_path)
        except OSError as exc:
            raise ConfigError(f"{text_or_path}: cannot read ({exc.strerror})") from None
        except UnicodeDecodeError:
            raise ConfigError(f"{text_or_path}: not a text file (not UTF-8)") from None
        except YAMLTooLarge as exc:
            raise ConfigError(f"{text_or_path}: {exc}") from None
        where = str(text_or_path)
    else:
        text, where = text_or_path, ""

    try:
        data = load_bounded(text)
    except (YAMLTooLarge, RecursionError) as exc:
        raise ConfigError(f"{where}: {exc or 'nested too deeply'}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(
            f"{where}: invalid YAML: {getattr(exc, 'problem', None) or type(exc).__name__}"
        ) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping at the top level")
    return from_dict(cls, data, "")


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = to_dict(value)
    return out


def merge_overrides(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Two nested override dicts as one (``over`` wins key by key, sections merged)."""
    return _merge(dict(base), over)


def apply_overrides(cfg: T, overrides: Mapping[str, Any] | None, where: str = "") -> T:
    """``cfg`` with nested overrides (``{"rwps": {"nominal_height": 1.2}}``, as ``--set rwps.nominal_height=1.2``
    gives), each value converted and checked as a YAML file's would be; an unknown key is a ConfigError
    naming it."""
    if not overrides:
        return cfg
    return from_dict(type(cfg), _merge(to_dict(cfg), overrides), where)


def resolve_config(
    cls: type[T],
    presets: Mapping[str, T],
    preset: str | None = None,
    config: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    kind: str = "",
) -> T:
    """The config a command runs with: a YAML file (``config``) or a named preset, then ``overrides``.
    Every ``run`` and ``train`` command builds its config here (``--config``, ``--preset``, ``--set``)."""
    if config is not None:
        base = load_yaml(cls, Path(config))
    else:
        name = preset if preset is not None else next(iter(presets))
        if name not in presets:
            what = f"{kind} preset" if kind else "preset"
            raise ConfigError(f"unknown {what} {name!r}; choose one of {', '.join(presets)}")
        base = presets[name]
    return apply_overrides(base, overrides, cls.__name__)


def parse_sets(items: list[str] | None) -> dict[str, Any]:
    """``--set key=value`` (dotted keys into nested sections, YAML values) as nested override dicts:
    ``augment.degrade=0.5`` -> {"augment": {"degrade": 0.5}}."""
    import yaml

    from waterseg.errors import ConfigError

    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        parts = key.strip().split(".")
        if not sep or not all(parts):
            raise ConfigError(f"--set wants KEY=VALUE (e.g. augment.degrade=0.5), got {item!r}")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {key}: cannot read the value {raw!r}: {exc}") from None
        if isinstance(value, list):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {key}: {part} is set to a value and a section at once")
        node[parts[-1]] = value
    return out
