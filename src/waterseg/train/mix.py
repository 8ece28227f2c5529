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

from collections.abc import Iterator, Sequence

import numpy as np

from waterseg.data.spec import (
    DEFAULT_ASPECT,
    DataSource,
    parse_source,
    restore_aspect,
    source_weight,
    split_ids,
)
from waterseg.errors import ConfigError, DataError

__all__ = [
    "DEFAULT_ASPECT",
    "DataSource",
    "MixSampler",
    "mix_weights",
    "parse_sim_spec",
    "parse_source",
    "restore_aspect",
    "split_ids",
]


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
    return n, (source_weight(weight, text) if weight else None)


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
