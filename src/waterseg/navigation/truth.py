"""The planner outputs' ground truth on a simulated frame, and their scores against it: obstacle ranges
from the exact depths, free space from the exact labels and plane, track identities from the exact
instances. What ``benchmarks/bench_planner.py`` measures (and the tests check on hand-made cases)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from waterseg.classes import Label
from waterseg.fusion.outputs import Obstacle
from waterseg.navigation.frames import to_water
from waterseg.navigation.free_space import FreeSpace
from waterseg.types import Plane

__all__ = ["IdentityCounter", "RangeBands", "free_space_errors", "instance_ranges", "match_obstacles"]

#: the range bands (m) range errors are reported in
BANDS = ((0.0, 15.0), (15.0, 50.0), (50.0, float("inf")))


def instance_ranges(
    instances: np.ndarray, depth: np.ndarray, K: np.ndarray, plane: Plane, ids: Sequence[int], min_area: int
) -> dict[int, float]:
    """id -> the median horizontal range (m) of the instance's visible surface, for the ``ids`` with at
    least ``min_area`` visible pixels (the truth of a measured obstacle's ``distance_m``)."""
    out = {}
    for i in ids:
        vs, us = np.nonzero(instances == i)
        if vs.size < min_area:
            continue
        z = depth[vs, us].astype(np.float64)
        ok = np.isfinite(z)
        if not ok.any():
            continue
        rays = np.stack([us[ok], vs[ok], np.ones(ok.sum())], -1) @ np.linalg.inv(K).T
        w = to_water(rays * z[ok, None], plane)
        out[int(i)] = float(np.median(np.hypot(w[:, 0], w[:, 1])))
    return out


def match_obstacles(
    obstacles: Sequence[Obstacle], labels: np.ndarray, instances: np.ndarray, truth_ids: Sequence[int]
) -> dict[int, int]:
    """obstacle id -> the true instance most of its box's obstacle pixels show (of ``truth_ids``), where
    that instance covers at least a third of them and at least a third of its own visible pixels lie in
    the box."""
    truth = np.asarray(list(truth_ids), np.int64)
    out = {}
    for o in obstacles:
        x0, y0, x1, y1 = o.box
        win = instances[y0 : y1 + 1, x0 : x1 + 1]
        mine = labels[y0 : y1 + 1, x0 : x1 + 1] == Label.OBSTACLE
        ids = win[mine & np.isin(win, truth)]
        if not ids.size:
            continue
        vals, counts = np.unique(ids, return_counts=True)
        best = int(vals[np.argmax(counts)])
        if counts.max() * 3 < np.count_nonzero(mine):
            continue
        if np.count_nonzero(win == best) * 3 < np.count_nonzero(instances == best):
            continue
        out[o.id] = best
    return out


@dataclass
class RangeBands:
    """Relative range errors (|measured - true| / true) pooled by the true range's band."""

    errors: dict[str, list[float]] = field(default_factory=lambda: {_band_name(b): [] for b in BANDS})

    def add(self, measured: float, true: float) -> None:
        for lo, hi in BANDS:
            if lo <= true < hi:
                self.errors[_band_name((lo, hi))].append(abs(measured - true) / true)

    def summary(self) -> dict[str, dict[str, float | int]]:
        """Per band, and within 50 m (the first two bands pooled): n, median, 90th percentile."""
        out: dict[str, dict[str, float | int]] = {}
        pooled = {"0-50": [e for band in ("0-15", "15-50") for e in self.errors.get(band, [])]}
        for name, e in (self.errors | pooled).items():
            a = np.asarray(e)
            out[name] = {
                "n": int(a.size),
                "median": float(np.median(a)) if a.size else float("nan"),
                "p90": float(np.percentile(a, 90)) if a.size else float("nan"),
            }
        return out


def _band_name(band: tuple[float, float]) -> str:
    lo, hi = band
    return f"{lo:g}-{hi:g}" if np.isfinite(hi) else f"{lo:g}+"


def free_space_errors(predicted: FreeSpace | None, truth: FreeSpace, within_m: float) -> list[float]:
    """Per bearing whose true free range is finite and at most ``within_m``: the relative error of the
    predicted one (a bearing the prediction does not have, or calls free, counts as 1)."""
    out = []
    for b, r in zip(truth.bearings_deg, truth.ranges_m, strict=True):
        if not np.isfinite(r) or r > within_m or r <= 0:
            continue
        p = predicted.range_at(float(b)) if predicted is not None else float("nan")
        out.append(min(1.0, abs(p - float(r)) / float(r)) if np.isfinite(p) else 1.0)
    return out


class IdentityCounter:
    """Identity switches (CLEAR-MOT's IDSW): a true instance matched to a different track than the last
    track it was matched to. Where several tracks cover one instance in a frame (its region split in two),
    the one it was matched to before is kept if it is among them (CLEAR-MOT keeps a correspondence while it
    holds), else the oldest (the lowest id)."""

    def __init__(self) -> None:
        self.last: dict[int, int] = {}
        self.switches = 0
        self.matches = 0

    def update(self, tracks_of_instance: dict[int, list[int]] | dict[int, int]) -> None:
        for inst, cand in tracks_of_instance.items():
            ids = [cand] if isinstance(cand, int) else list(cand)
            if not ids:
                continue
            trk = self.last[inst] if self.last.get(inst) in ids else min(ids)
            self.matches += 1
            if inst in self.last and self.last[inst] != trk:
                self.switches += 1
            self.last[inst] = trk
