"""Training data from several sources in chosen shares (``waterseg train appearance --data SPEC``).

A source spec is ``LAYOUT:PATH[@WEIGHT][?KEY=VALUE&...]``:

- ``WEIGHT``: the source's share of every batch (the shares are normalised over the sources that give
  one; a source without a weight gets its share of the rest in proportion to its frames).
- ``split=NAME``: only the frames the layout's split file lists (MaSTr1325: ``splits/NAME.txt``).
- ``aspect=W:H``: restore frames stored at another aspect to this one before any crop. MaSTr1325
  defaults to 4:3, its camera's: a copy stored squashed to 256x256 gets its 4:3 back (341x256).
- ``exclude=ID,ID``: frames kept out by id (e.g. those another benchmark scores).
- ``groups=equal``: each group of the source (OASIs: day / adverse / night) gets an equal part of the
  source's share, whatever its size. Without it, the groups share in proportion to their frames.

Simulator frames join with ``--sim-frames N[@WEIGHT]``.

The :class:`MixSampler` fills every batch to those shares: slot by slot, the source furthest behind its
share is drawn next. So each batch holds each source within one frame of its share. Within a source
the frames are taken in a seeded random order, reshuffled each time it runs out. The order depends only
on (seed, epoch), so a resumed run draws exactly what an uninterrupted one would.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from waterseg.errors import ConfigError, DataError

__all__ = [
    "DEFAULT_ASPECT",
    "DataSource",
    "MixSampler",
    "mix_weights",
    "parse_sim_spec",
    "parse_source",
    "restore_aspect",
]

#: the aspect (W, H) a layout's camera records at, restored when a copy stores it otherwise
DEFAULT_ASPECT: dict[str, tuple[int, int]] = {"mastr1325": (4, 3)}
_KEYS = ("split", "aspect", "exclude", "groups")


@dataclass(frozen=True)
class DataSource:
    """One ``--data`` source (see the module docstring for the spec)."""

    layout: str
    path: str
    weight: float | None = None
    split: str | None = None
    aspect: tuple[int, int] | None = None
    exclude: tuple[str, ...] = ()
    equal_groups: bool = False
    spec: str = ""

    @property
    def name(self) -> str:
        return self.spec or f"{self.layout}:{self.path}"


def _weight(text: str, spec: str) -> float:
    try:
        w = float(text)
    except ValueError:
        raise ConfigError(
            f"data source {spec!r}: the weight after @ must be a number, got {text!r}"
        ) from None
    if not (w > 0 and np.isfinite(w)):
        raise ConfigError(f"data source {spec!r}: the weight must be positive, got {text!r}")
    return w


def parse_source(spec: str) -> DataSource:
    """``LAYOUT:PATH[@WEIGHT][?KEY=VALUE&...]`` -> :class:`DataSource` (ConfigError naming the spec)."""
    if ":" not in spec:
        raise ConfigError(f"data source {spec!r}: expected LAYOUT:PATH (e.g. oasis:data/oasis@0.5)")
    layout, rest = spec.split(":", 1)
    options: dict[str, str] = {}
    if "?" in rest:
        rest, query = rest.rsplit("?", 1)
        for part in filter(None, query.split("&")):
            key, eq, value = part.partition("=")
            if not eq or key not in _KEYS:
                raise ConfigError(
                    f"data source {spec!r}: unknown option {part!r} (options: {', '.join(_KEYS)})"
                )
            options[key] = value
    weight = None
    m = re.fullmatch(r"(.*)@([^@/\\]*)", rest)
    if m:
        rest, weight = m.group(1), _weight(m.group(2), spec)
    if not rest:
        raise ConfigError(f"data source {spec!r}: no path")
    aspect = None
    if "aspect" in options:
        try:
            aw, ah = (int(v) for v in options["aspect"].split(":"))
        except ValueError:
            raise ConfigError(f"data source {spec!r}: aspect must be W:H (e.g. 4:3)") from None
        if aw <= 0 or ah <= 0:
            raise ConfigError(f"data source {spec!r}: aspect must be positive")
        aspect = (aw, ah)
    groups = options.get("groups", "")
    if groups not in ("", "equal", "frames"):
        raise ConfigError(f"data source {spec!r}: groups must be equal or frames, got {groups!r}")
    return DataSource(
        layout=layout,
        path=rest,
        weight=weight,
        split=options.get("split") or None,
        aspect=aspect if aspect is not None else DEFAULT_ASPECT.get(layout),
        exclude=tuple(v for v in options.get("exclude", "").split(",") if v),
        equal_groups=groups == "equal",
        spec=spec,
    )


def parse_sim_spec(spec: str | int) -> tuple[int, float | None]:
    """``N[@WEIGHT]`` -> (frames, weight)."""
    text = str(spec)
    count, _, weight = text.partition("@")
    try:
        n = int(count)
    except ValueError:
        raise ConfigError(f"--sim-frames {text!r}: expected N or N@WEIGHT (e.g. 200@0.1)") from None
    if n < 0:
        raise ConfigError(f"--sim-frames {text!r}: the number of frames must be >= 0")
    return n, (_weight(weight, text) if weight else None)


def split_ids(source: DataSource) -> set[str] | None:
    """The frame ids of the source's split file (None: no split asked for)."""
    if source.split is None:
        return None
    root = Path(source.path)
    path = root / "splits" / f"{source.split}.txt"
    if not path.is_file():
        raise DataError(f"no split file {source.split!r} (expected splits/{source.split}.txt)", root)
    ids = {line.strip() for line in path.read_text(encoding="utf-8").splitlines() if line.strip()}
    if not ids:
        raise DataError("the split file lists no frames", path)
    return ids


def restore_aspect(
    image: np.ndarray, labels: np.ndarray, aspect: tuple[int, int] | None
) -> tuple[np.ndarray, np.ndarray]:
    """Image and labels stretched back to ``aspect`` (W:H) when they are stored at another one (keeping
    their height; nothing changes within 1 %)."""
    if aspect is None:
        return image, labels
    h, w = labels.shape
    want = round(h * aspect[0] / aspect[1])
    if abs(want - w) <= 0.01 * w:
        return image, labels
    img = cv2.resize(image, (want, h), interpolation=cv2.INTER_LINEAR if want > w else cv2.INTER_AREA)
    lab = cv2.resize(labels, (want, h), interpolation=cv2.INTER_NEAREST)
    return np.ascontiguousarray(img), np.ascontiguousarray(lab)


def mix_weights(
    sources: Sequence[tuple[str, float | None, int]],
) -> dict[str, float]:
    """(name, weight or None, frames) of each source -> its share of a batch, summing to one. Sources
    with a weight share in its ratio; those without share what the weights leave (all of it, when no
    source gives one) in proportion to their frames."""
    given = {n: w for n, w, _ in sources if w is not None}
    free = {n: k for n, w, k in sources if w is None}
    total_given = sum(given.values())
    if given and total_given > 1.0 + 1e-9 and free:
        raise ConfigError(
            f"the weights given add up to {total_given:g}, leaving nothing for the sources without one "
            f"({', '.join(free)}): give every source a weight, or weights below 1"
        )
    out: dict[str, float] = {}
    if free:
        rest = 1.0 - total_given if given else 1.0
        n_free = sum(free.values())
        for n, k in free.items():
            out[n] = rest * k / max(n_free, 1)
        out.update(given)
    else:
        out = {n: w / total_given for n, w in given.items()}
    s = sum(out.values())
    return {n: v / s for n, v in out.items()}


class MixSampler:
    """Indices of one epoch, batch by batch in the chosen shares (see the module docstring).

    ``pools``: for each pool (a source, or a group of one), the indices of its frames; ``shares``: each
    pool's share of a batch (normalised here). ``length``: frames drawn per epoch. With ``world`` > 1 each
    rank takes every ``world``-th frame of the same sequence."""

    def __init__(
        self,
        pools: Sequence[Sequence[int]],
        shares: Sequence[float],
        length: int,
        seed: int = 0,
        rank: int = 0,
        world: int = 1,
        parents: Sequence[int] | None = None,
    ) -> None:
        if len(pools) != len(shares) or not pools:
            raise ValueError("one share per pool, and at least one pool")
        keep = [i for i, (p, s) in enumerate(zip(pools, shares, strict=True)) if len(p) and s > 0]
        if not keep:
            raise DataError("no training frames in any source")
        self.pools = [np.asarray(pools[i], np.int64) for i in keep]
        s = np.asarray([shares[i] for i in keep], np.float64)
        self.shares = s / s.sum()
        #: the source each pool belongs to (the groups of one source): sources are filled to their shares
        #: first, then the groups within each source to theirs
        self.parents = np.asarray([parents[i] for i in keep] if parents is not None else range(len(keep)))
        self.length = int(length)
        self.seed = int(seed)
        self.rank, self.world = int(rank), int(world)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def sequence(self) -> np.ndarray:
        """The whole epoch's draw, before sharding across ranks."""
        rng = np.random.default_rng([self.seed, self.epoch, 7919])
        parents = sorted(set(self.parents.tolist()))
        members = [np.flatnonzero(self.parents == p) for p in parents]
        top = np.asarray([self.shares[m].sum() for m in members])
        inner = [self.shares[m] / self.shares[m].sum() for m in members]
        credit = np.zeros(len(parents))
        sub = [np.zeros(len(m)) for m in members]
        which = np.empty(self.length, np.int64)
        for slot in range(self.length):  # the source furthest behind its share, then its group, is next
            credit += top
            j = int(np.argmax(credit))
            credit[j] -= 1.0
            sub[j] += inner[j]
            g = int(np.argmax(sub[j]))
            sub[j][g] -= 1.0
            which[slot] = members[j][g]
        out = np.empty(self.length, np.int64)
        for k, pool in enumerate(self.pools):
            slots = np.flatnonzero(which == k)
            draws: list[np.ndarray] = []
            got = 0
            while got < slots.size:
                perm = pool[rng.permutation(pool.size)]
                draws.append(perm)
                got += perm.size
            out[slots] = np.concatenate(draws)[: slots.size] if draws else []
        return out

    def __iter__(self) -> Iterator[int]:
        seq = self.sequence()
        return iter(int(i) for i in seq[self.rank :: self.world])

    def __len__(self) -> int:
        return len(range(self.rank, self.length, self.world))


def build_pools(
    sources: Sequence[str],
    groups: Sequence[str],
    shares: dict[str, float],
    equal_groups: Sequence[str] = (),
) -> tuple[list[list[int]], list[float], list[int]]:
    """Pools of frame indices, their shares and the source each belongs to, for :class:`MixSampler`, from
    each frame's source and group: one pool per source, or (for a source in ``equal_groups``) one per
    group, each an equal part of it."""
    missing = sorted(set(sources) - set(shares))
    if missing:
        raise ConfigError(f"no share for the source(s) {', '.join(missing)}")
    pools: list[list[int]] = []
    out: list[float] = []
    parents: list[int] = []
    for k, (name, share) in enumerate(shares.items()):
        idx = [i for i, s in enumerate(sources) if s == name]
        if not idx:
            continue
        if name in equal_groups:
            names = sorted({groups[i] for i in idx})
            for g in names:
                pools.append([i for i in idx if groups[i] == g])
                out.append(share / len(names))
                parents.append(k)
        else:
            pools.append(idx)
            out.append(share)
            parents.append(k)
    return pools, out, parents
