"""The camera's mounting learned from the water: :class:`Mounting` (height, mount roll and pitch, and the
IMU's offsets) and :class:`MountingEstimator`, a Hann-weighted mean of the confirmed planes' attitude over
a window that averages out the boat's wave motion (:func:`period_mean`). RWPS (:mod:`waterseg.stereo.rwps`)
feeds it; its estimate is the nominal plane once it rests on enough frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from waterseg.errors import ConfigError, DataError
from waterseg.types import Attitude

__all__ = ["Mounting", "MountingEstimator", "period_mean", "read_mounting", "write_mounting"]


@dataclass(frozen=True)
class Mounting:
    """The camera's mounting as learned from the water: height above the water (m) and the mean roll and
    pitch of the camera (degrees; the mount's offsets, the boat's wave motion averaged out), from
    ``frames`` confirmed planes."""

    height: float
    roll_deg: float
    pitch_deg: float
    frames: int = 0
    #: with an IMU: the camera's roll / pitch minus the IMU's (the mount offset), from ``imu_frames``
    imu_roll_offset_deg: float | None = None
    imu_pitch_offset_deg: float | None = None
    imu_frames: int = 0

    def as_dict(self) -> dict[str, float | int | None]:
        out: dict[str, float | int | None] = {
            "height": round(self.height, 5),
            "roll_deg": round(self.roll_deg, 5),
            "pitch_deg": round(self.pitch_deg, 5),
            "frames": self.frames,
        }
        if self.imu_roll_offset_deg is not None and self.imu_pitch_offset_deg is not None:
            out["imu_roll_offset_deg"] = round(self.imu_roll_offset_deg, 5)
            out["imu_pitch_offset_deg"] = round(self.imu_pitch_offset_deg, 5)
            out["imu_frames"] = self.imu_frames
        return out

    def attitude(self) -> Attitude:
        return Attitude.from_degrees(self.roll_deg, self.pitch_deg, self.height)

    @classmethod
    def from_dict(cls, data: object, where: str = "mounting") -> Mounting:
        """A mounting from its JSON form (:meth:`as_dict`); a bad value is a ConfigError naming it."""
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a mapping with height, roll_deg, pitch_deg")
        out: dict[str, float | int | None] = {}
        for key, lo, hi in (("height", 0.05, 100.0), ("roll_deg", -45.0, 45.0), ("pitch_deg", -45.0, 45.0)):
            v = data.get(key)
            if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= float(v) <= hi:
                raise ConfigError(f"{where}: {key} must be a number in [{lo}, {hi}], got {v!r}")
            out[key] = float(v)
        for key in ("imu_roll_offset_deg", "imu_pitch_offset_deg"):
            v = data.get(key)
            if v is not None and (
                isinstance(v, bool) or not isinstance(v, int | float) or abs(float(v)) > 45
            ):
                raise ConfigError(f"{where}: {key} must be a number in [-45, 45], got {v!r}")
            out[key] = None if v is None else float(v)
        for key in ("frames", "imu_frames"):
            v = data.get(key, 0)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"{where}: {key} must be a non-negative integer, got {v!r}")
            out[key] = v
        return cls(**out)  # type: ignore[arg-type]


class MountingEstimator:
    """Slow states from fast measurements: the mean of the last ``window`` attitudes over whole periods of
    the boat's motion.

    The boat's roll, pitch and heave oscillate with the waves; a plain running mean over a few periods
    keeps a few tenths of a degree of them (the part of a period the window cuts). Each quantity is
    averaged between its first and last crossing of its own mean in one direction (whole periods of its
    dominant oscillation, as ship-motion records are averaged: :func:`period_mean`); with less than one
    period seen, a Hann-weighted mean (the window's edges weighted down) is used. ``prior`` (a mounting read from a file) counts as
    ``prior.frames`` measurements until real ones replace it in the window."""

    def __init__(self, window: int = 300, prior: Mounting | None = None) -> None:
        self.window = window
        self.prior = prior
        self._samples: list[tuple[float, float, float]] = []
        self._offsets: list[tuple[float, float]] = []
        self._cached: Mounting | None = None
        self._dirty = True

    def update(self, attitude: Attitude, imu: Attitude | None = None) -> None:
        """One confirmed plane's attitude (and the IMU's at the same time, if any)."""
        if self.window <= 0:
            return
        self._dirty = True
        self._samples.append((attitude.roll_deg, attitude.pitch_deg, attitude.height))
        if len(self._samples) > self.window:
            del self._samples[0]
        if imu is not None:  # the camera relative to the hull: constant, so a plain mean converges fast
            self._offsets.append((attitude.roll_deg - imu.roll_deg, attitude.pitch_deg - imu.pitch_deg))
            if len(self._offsets) > self.window:
                del self._offsets[0]

    @property
    def frames(self) -> int:
        return len(self._samples)

    def estimate(self) -> Mounting | None:
        if self._dirty:
            self._cached = self._estimate()
            self._dirty = False
        return self._cached

    def _estimate(self) -> Mounting | None:
        n = len(self._samples)
        if n == 0:
            return self.prior
        a = np.asarray(self._samples)
        mean = np.array([period_mean(a[:, j]) for j in range(3)])
        if self.prior is not None and self.prior.frames > 0 and n < self.window:
            k = min(self.prior.frames, self.window - n) / (min(self.prior.frames, self.window - n) + n)
            prior = np.array([self.prior.roll_deg, self.prior.pitch_deg, self.prior.height])
            mean = k * prior + (1 - k) * mean
        total = n + (self.prior.frames if self.prior is not None else 0)
        roll_off = pitch_off = None
        k_imu = len(self._offsets)
        if k_imu:
            off = np.median(np.asarray(self._offsets), axis=0)  # robust to a few bad fits
            roll_off, pitch_off = float(off[0]), float(off[1])
        elif self.prior is not None and self.prior.imu_roll_offset_deg is not None:
            roll_off, pitch_off = self.prior.imu_roll_offset_deg, self.prior.imu_pitch_offset_deg
            k_imu = self.prior.imu_frames
        return Mounting(
            float(mean[2]),
            float(mean[0]),
            float(mean[1]),
            min(total, max(self.window, n)),
            roll_off,
            pitch_off,
            k_imu,
        )


def period_mean(x: np.ndarray, hysteresis: float = 0.25) -> float:
    """The mean of an oscillating series over whole periods: between its first and last upward (or
    downward, whichever spans more) crossing of its Hann-weighted mean, crossings counted with a
    hysteresis of ``hysteresis`` standard deviations so that noise near the mean does not count; the
    Hann-weighted mean when no whole period is seen."""
    x = np.asarray(x, dtype=np.float64)
    n = x.size
    if n == 0:
        return float("nan")
    w = np.sin(np.pi * (np.arange(n) + 0.5) / n) ** 2
    m = float((w * x).sum() / w.sum())
    if n < 8:
        return m
    y = x - m
    h = hysteresis * float(y.std())
    if h == 0:
        return m
    ups: list[int] = []
    downs: list[int] = []
    side = 0  # -1 below the band, +1 above it
    last_neg = last_pos = 0
    for i, v in enumerate(y):
        if v < 0:
            last_neg = i
        else:
            last_pos = i
        if v > h:
            if side == -1:
                ups.append(last_neg + 1)  # the first sample at or above the mean on the way up
            side = 1
        elif v < -h:
            if side == 1:
                downs.append(last_pos + 1)  # the first sample below the mean on the way down
            side = -1
    spans = [(c[-1] - c[0], c) for c in (ups, downs) if len(c) >= 2]
    if not spans:
        return m
    _, best = max(spans, key=lambda t: t[0])
    return float(x[best[0] : best[-1]].mean())


def read_mounting(path: Path) -> Mounting:
    """The camera mounting a stereo run wrote (``mounting_file``, ``--mounting FILE``)."""
    import json

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"cannot read the mounting file: {exc}", path) from None
    if isinstance(data, dict):
        data = {k: v for k, v in data.items() if k != "waterseg_version"}
    return Mounting.from_dict(data, str(path))


def write_mounting(path: Path, mounting: Mounting) -> None:
    """``mounting`` to ``path`` as JSON, atomically, with the version that learned it."""
    from waterseg._version import __version__
    from waterseg.io import atomic_write_text, dumps_json, user_named

    with user_named():  # the user's own file (--mounting), wherever they keep it: not the run folder's
        atomic_write_text(path, dumps_json(mounting.as_dict() | {"waterseg_version": __version__}, indent=2))
