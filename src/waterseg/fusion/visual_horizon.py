"""The horizon seen by the appearance network, for the geometry to fall back on (issue 13).

Where the stereo plane is lost (a calm mirror, night) and no IMU is given, the boat's roll and pitch are
what the fallback plane lacks. The learned segmentation still shows them: the line where water meets sky
(:func:`~waterseg.appearance.prior.horizon_from_labels`), or where a shore hides it, the straight far edge
of the water (a robust line through the water's top, most columns close to it). Neither lies exactly on the
true horizon: the shore line lies below it by the angle under which the camera sees the shore's distance
(atan(height / distance)), and the network's water-sky boundary can sit a few pixels off. While the plane
is confirmed, :class:`VisualHorizon` learns each kind's vertical offset from the plane's horizon (a slow
running mean: the boat moves, the shore's distance changes slowly); where the plane is lost, the line of
the current frame, shifted by that offset, is the hint RWPS takes for the fallback plane's attitude
(``RWPS.step(horizon_hint=...)``).

Where no plane was ever confirmed (a run that starts on a calm mirror), stereo still measures the shore
itself: the water's edge at distance D lies f h / D below the horizon, and with the shore's disparity
d = f B / D that is h d / B pixels (camera height h, baseline B), whatever the focal length. The median
disparity just above the shore line gives that offset; a disparity error of a quarter pixel moves it by
h / (4 B) pixels only, so even a far shore (d below 1 px) gives a usable horizon.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from waterseg.appearance.prior import fit_horizon_line, horizon_from_labels, water_top
from waterseg.types import HorizonLine

__all__ = ["VisualHorizon", "shift_line"]


def shift_line(line: HorizonLine, dv: float) -> HorizonLine:
    """``line`` moved by ``dv`` pixels along the image rows (positive: down)."""
    return HorizonLine(line.a, line.b, line.c - line.b * dv)


@dataclass
class _Offset:
    value: float = 0.0
    frames: int = 0


class VisualHorizon:
    """Per frame: :meth:`observe` the labels (the hint for this frame, or None), then :meth:`confirm` with
    the confirmed plane's horizon when the plane held (learns the offsets). ``rate``: the running mean's
    weight of a new frame once ``min_frames`` are in; ``max_offset_px``: a larger measured offset is not a
    horizon-and-shore pair (a near shore, a wrong segmentation) and is not learned. A shore line is the
    robust line through the top of the water in every column, kept when at least ``shore_share`` of the
    columns lie within ``shore_tolerance`` of it (a share of the image height; 1 % is 4.8 px at 480 rows):
    near boats and piers break the water's edge in some columns, the far shore runs straight in most."""

    def __init__(
        self,
        rate: float = 0.05,
        min_frames: int = 5,
        max_offset_px: float = 40.0,
        shore_tolerance: float = 0.01,
        shore_share: float = 0.5,
    ) -> None:
        self.rate = rate
        self.min_frames = min_frames
        self.max_offset_px = max_offset_px
        self.shore_tolerance = shore_tolerance
        self.shore_share = shore_share
        self.reset()

    def reset(self) -> None:
        self._offsets = {"sky": _Offset(), "shore": _Offset()}
        self._seen: tuple[str, HorizonLine] | None = None
        self.kind = "none"  # what the last observe() found: "sky", "shore", "none"

    def offset(self, kind: str) -> float | None:
        """The learned vertical offset of ``kind``'s line below the plane's horizon (px), None before
        ``min_frames`` confirmed frames."""
        o = self._offsets[kind]
        return o.value if o.frames >= self.min_frames else None

    def observe(
        self,
        labels: np.ndarray,
        disparity: np.ndarray | None = None,
        baseline: float | None = None,
        height: float | None = None,
    ) -> HorizonLine | None:
        """The horizon hint of this frame's labels (the water-sky line, else a shore line corrected by
        the learned offset, or without one by the offset stereo measures from ``disparity`` (same image,
        NaN invalid), ``baseline`` (m) and the camera ``height`` (m); else None)."""
        line = horizon_from_labels(labels)
        kind = "sky"
        if line is None:
            line = self._shore(labels)
            kind = "shore"
        if line is None:
            self._seen, self.kind = None, "none"
            return None
        self._seen, self.kind = (kind, line), kind
        off = self.offset(kind)
        if off is None and kind == "shore" and disparity is not None and baseline and height:
            off = self.stereo_offset(line, disparity, baseline, height)
            self.kind = "shore_stereo" if off is not None else kind
        if off is None:
            return line if kind == "sky" else None
        return shift_line(line, -off)

    def stereo_offset(
        self,
        line: HorizonLine,
        disparity: np.ndarray,
        baseline: float,
        height: float,
        band: tuple[int, int] = (2, 10),
    ) -> float | None:
        """How far ``line`` (the shore's foot) lies below the horizon, from the median disparity in the
        rows ``band`` pixels above it: height x disparity / baseline (see the module docstring)."""
        h, w = disparity.shape
        u = np.arange(w)
        v0 = np.asarray(line.v_at(u.astype(np.float64)))
        rows = np.round(v0[None, :] - np.arange(band[0], band[1] + 1)[:, None]).astype(int)
        ok = (rows >= 0) & (rows < h)
        vals = disparity[np.clip(rows, 0, h - 1), np.broadcast_to(u, rows.shape)][ok]
        vals = vals[np.isfinite(vals) & (vals > 0)]
        if vals.size < max(20, w // 8):
            return None
        off = float(height * np.median(vals) / baseline)
        return off if off <= self.max_offset_px else None

    def _shore(self, labels: np.ndarray) -> HorizonLine | None:
        h, w = labels.shape
        u, v = water_top(labels)
        line = fit_horizon_line(u, v, w, min_points=max(10, w // 4))
        if line is None:
            return None
        near = np.abs(np.asarray(line.v_at(u)) - v) <= max(2.0, self.shore_tolerance * h)
        return line if np.count_nonzero(near) >= self.shore_share * w else None

    def confirm(self, horizon: HorizonLine, width: int) -> None:
        """The plane was confirmed this frame and its horizon is ``horizon``: learn the offset of the line
        :meth:`observe` saw (mean over the image's columns)."""
        if self._seen is None:
            return
        kind, line = self._seen
        u = np.linspace(0.0, width - 1.0, 9)
        dv = float(np.mean(np.asarray(line.v_at(u)) - np.asarray(horizon.v_at(u))))
        if not np.isfinite(dv) or abs(dv) > self.max_offset_px:
            return
        o = self._offsets[kind]
        w = max(self.rate, 1.0 / (o.frames + 1))
        o.value += w * (dv - o.value)
        o.frames += 1
