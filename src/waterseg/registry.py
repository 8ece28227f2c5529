"""One registry type for every extension point: :class:`Registry`.

A registry holds named things of one kind (pipelines, sensor roles, sinks, mask proposers, fusion rules,
dataset layouts, calibration formats, ...). It reads like a dict (``name in R``, ``R[name]``, ``list(R)``),
registers with :meth:`Registry.register` (or as a decorator, :meth:`Registry.add`), looks a name up with
:meth:`Registry.lookup`, whose error is the same everywhere (``unknown proposer 'x'; choose one of graph,
fastsam, learned``), and fills itself on first use from

- ``lazy``: modules that register their entries when imported (the built-in ones, kept out of import time);
- ``entry_points``: a packaging entry-point group (``[project.entry-points."waterseg.pipelines"]`` in a
  plugin's pyproject.toml): each entry point's object is registered under the entry point's name, so a
  package outside waterseg adds a pipeline or a sensor without editing it. A plugin that fails to load is
  reported in :attr:`Registry.broken` (and by ``waterseg info``), never breaks waterseg itself.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Iterator, MutableMapping
from typing import Generic, TypeVar

from waterseg.errors import ConfigError

__all__ = ["Registry"]

T = TypeVar("T")


class Registry(MutableMapping[str, T], Generic[T]):
    """Named ``T`` s: ``what`` names the kind in messages ("proposer", "sensor role")."""

    def __init__(
        self,
        what: str,
        items: dict[str, T] | None = None,
        *,
        lazy: Iterable[str] = (),
        entry_points: str | None = None,
        check: Callable[[str, T], None] | None = None,
    ) -> None:
        self.what = what
        self._items: dict[str, T] = {}
        self._lazy = tuple(lazy)
        self._group = entry_points
        self._loaded = not self._lazy and entry_points is None
        self._check = check
        #: entry point name -> why it could not be loaded
        self.broken: dict[str, str] = {}
        for name, item in (items or {}).items():
            self.register(name, item)

    # -- filling -------------------------------------------------------------------------------------
    def _load(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        for module in self._lazy:
            importlib.import_module(module)
        if self._group is not None:
            self._load_entry_points(self._group)

    def _load_entry_points(self, group: str) -> None:
        from importlib.metadata import entry_points

        for ep in entry_points(group=group):
            if ep.name in self._items:
                continue  # a built-in (or one registered in code) wins over a plugin of the same name
            try:
                self.register(ep.name, ep.load())
            except Exception as exc:  # a broken plugin is reported, never fatal
                self.broken[ep.name] = f"{ep.value}: {type(exc).__name__}: {exc}"

    def register(self, name: str, item: T, *, replace: bool = False) -> T:
        """Add ``item`` as ``name``; a second one of the same name is refused (a ValueError) unless
        ``replace`` or it is the same object."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"a {self.what} needs a name, got {name!r}")
        old = self._items.get(name)
        if old is not None and old is not item and old != item and not replace:
            raise ValueError(f"a {self.what} named {name!r} is registered already")
        if self._check is not None:
            self._check(name, item)
        self._items[name] = item
        return item

    def add(self, name: str, *, replace: bool = False) -> Callable[[T], T]:
        """Decorator: register the decorated object as ``name``."""

        def deco(item: T) -> T:
            return self.register(name, item, replace=replace)

        return deco

    def unregister(self, name: str) -> None:
        """Remove ``name`` (a test's entry, a plugin unloaded); no error when it is not there."""
        self._items.pop(name, None)

    # -- looking up ----------------------------------------------------------------------------------
    def lookup(self, name: str) -> T:
        """The entry named ``name``; a ConfigError listing the choices otherwise."""
        self._load()
        try:
            return self._items[name]
        except KeyError:
            raise ConfigError(
                f"unknown {self.what} {name!r}; choose one of {', '.join(self._items)}"
            ) from None

    def names(self) -> tuple[str, ...]:
        self._load()
        return tuple(self._items)

    # -- the mapping ---------------------------------------------------------------------------------
    def __getitem__(self, name: str) -> T:
        self._load()
        return self._items[name]

    def __setitem__(self, name: str, item: T) -> None:
        self.register(name, item, replace=True)

    def __delitem__(self, name: str) -> None:
        del self._items[name]

    def __iter__(self) -> Iterator[str]:
        self._load()
        return iter(self._items)

    def __len__(self) -> int:
        self._load()
        return len(self._items)

    def __contains__(self, name: object) -> bool:
        self._load()
        return name in self._items

    def __repr__(self) -> str:
        return f"Registry({self.what!r}: {', '.join(self._items)})"
