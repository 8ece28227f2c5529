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

Stereo measures the shore's offset in the current frame, with no plane confirmed before (a run that
starts on a calm mirror): the water's edge at distance D lies f h / D below the horizon, and with the
disparity of what stands there d = f B / D that is h d / B pixels (camera height h, baseline B), whatever
the focal length. Per column, the median disparity just above the water's top gives that column's offset
(zero where water meets sky), and a robust line through the corrected rows is the horizon: it needs no
straight shore (a shore that recedes on one side tilts the water's edge against the horizon; a near boat
lifts it). It comes before the learned shore offset, which was learned on textured water, where the
network draws the water's edge differently than on a mirror that reflects the shore. The FusedWSS SGBM
settings search disparities from 1 px up: a shore farther than f B / 1 px reads 1 px whatever its true
disparity d, which lifts the line by (1 - d) h / B pixels (6 px for d = 0.45 px at h = 1.4 m, B = 0.12 m);
measured on the simulator, that and the network's edge on a mirror (drawn a few pixels low: it takes
part of the shore's reflection for shore) leave 3-4.5 px of error, against 15-19 px for a stale plane.

A frame that shows no line keeps the last hint for ``hold_frames`` frames (kind "held"): fresher than the
kept plane it would otherwise fall back on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from waterseg.classes import Label
from waterseg.geometry.labels import fit_horizon_line, horizon_from_labels, water_edge_points, water_top
from waterseg.geometry.stereo import column_nanmedian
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
        stereo_share: float = 0.3,
        hold_frames: int = 5,
    ) -> None:
        self.rate = rate
        self.min_frames = min_frames
        self.max_offset_px = max_offset_px
        self.shore_tolerance = shore_tolerance
        self.shore_share = shore_share
        self.stereo_share = stereo_share
        self.hold_frames = hold_frames
        self.reset()

    def reset(self) -> None:
        self._offsets = {"sky": _Offset(), "shore": _Offset()}
        self._seen: tuple[str, HorizonLine] | None = None
        self._last: HorizonLine | None = None  # the last hint, and how many frames ago it was seen
        self._last_age = 0
        self.kind = "none"  # what the last observe() found: "sky", "shore", "shore_stereo", "held", "none"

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
        """The horizon hint of this frame's labels: the water-sky line; else the water's top raised by
        the offsets stereo measures from ``disparity`` (same image, NaN invalid), ``baseline`` (m) and the
        camera ``height`` (m); else a straight shore line moved by its learned offset; else the last hint
        while it is at most ``hold_frames`` frames old (kind "held": fresher than a kept plane); else None."""
        hint = self._observe(labels, disparity, baseline, height)
        if hint is not None:
            self._last, self._last_age = hint, 0
            return hint
        if self._last is not None and self._last_age < self.hold_frames:
            self._last_age += 1
            self.kind = "held"
            return self._last
        self._last = None
        return None

    def _observe(
        self,
        labels: np.ndarray,
        disparity: np.ndarray | None,
        baseline: float | None,
        height: float | None,
    ) -> HorizonLine | None:
        top = water_top(labels)  # once for the three lines below
        line = horizon_from_labels(labels, top=top)
        if line is not None:
            self._seen, self.kind = ("sky", line), "sky"
            off = self.offset("sky")
            return line if off is None else shift_line(line, -off)
        shore = self._shore(labels, top)
        self._seen = ("shore", shore) if shore is not None else None
        if disparity is not None and baseline and height:
            hint = self.stereo_horizon(labels, disparity, baseline, height, top=top)
            if hint is not None:
                self.kind = "shore_stereo"
                return hint
        off = self.offset("shore")
        if shore is not None and off is not None:  # learned while the plane held
            self.kind = "shore"
            return shift_line(shore, -off)
        self.kind = "shore" if shore is not None else "none"
        return None

    def stereo_horizon(
        self,
        labels: np.ndarray,
        disparity: np.ndarray,
        baseline: float,
        height: float,
        band: tuple[int, int] = (2, 10),
        min_disparities: int = 3,
        top: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> HorizonLine | None:
        """The horizon from the water's top in each column, raised by height x disparity / baseline, the
        disparity the median of the rows ``band`` pixels above the top (at least ``min_disparities`` of
        them valid; no offset where water meets sky): a robust line through the columns, kept when at
        least ``stereo_share`` of the image's columns lie within the shore tolerance of it (see the module
        docstring). ``top``: :func:`~waterseg.geometry.labels.water_top` of ``labels``, when known."""
        h, w = labels.shape
        u, v = water_top(labels) if top is None else top
        if u.size < max(10, w // 4):
            return None
        ui, vi = u.astype(int), v.astype(int)
        rows = vi[None, :] - np.arange(band[0], band[1] + 1)[:, None]
        d = disparity[np.clip(rows, 0, h - 1), np.broadcast_to(ui, rows.shape)].astype(np.float64)
        d[(rows < 0) | ~np.isfinite(d) | (d <= 0)] = np.nan
        enough = np.count_nonzero(np.isfinite(d), axis=0) >= min_disparities
        med = np.full(u.shape, np.nan)
        if enough.any():
            med[enough] = column_nanmedian(d[:, enough])
        sky = labels[np.clip(vi - 1, 0, h - 1), ui] == Label.SKY
        off = np.where(sky, 0.0, height * med / baseline)
        use = np.isfinite(off) & (off <= self.max_offset_px)
        cols, rows_h = u[use], (v - 0.5 - off)[use]  # each column's horizon (the edge above the water)
        line = fit_horizon_line(cols, rows_h, w, min_points=max(10, w // 4))
        if line is None:
            return None
        tol = max(2.0, self.shore_tolerance * h)
        near = np.abs(np.asarray(line.v_at(cols)) - rows_h) <= tol
        return line if np.count_nonzero(near) >= self.stereo_share * w else None

    def _shore(
        self, labels: np.ndarray, top: tuple[np.ndarray, np.ndarray] | None = None
    ) -> HorizonLine | None:
        h, w = labels.shape
        u, v = water_edge_points(labels, top)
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
