"""The stereo water plane corrected where the obstacles meet the water.

SGBM reads the water's disparity low: what the water reflects lies at the mirrored scene's depth, behind
the surface, and its texture pulls the matches there (on the simulator's daylight presets by 0.2-0.3 px
within 30 m). A plane fitted to those points is tilted: its horizon lies low, and a range on it reads long
(the exact labels on it were 8.9 % off within 30 m on the simulator's harbour). A uniform bias of the water's disparity leaves the
plane's slopes in disparity space as they are and moves only its offset; the obstacles' own disparity is
not biased so, and where an obstacle meets the water its bottom lies on the true plane. So the offset is
measured each frame: per image column where an obstacle meets the water, the median disparity of the
obstacle's lowest pixels above that contact, less the plane's disparity at the contact, the median over
the columns; and smoothed over the frames. Contacts whose disparity is too small for the matcher to
measure (within ``MEASURABLE_MARGIN_PX`` of its smallest disparity: SGBM reports nothing below it, and far
obstacles read high) are left out, as are points far under the plane (reflections).

A plane fitted to the disparity (RWPS's fit) updates the smoothed offset, and a fit RWPS kept from an
earlier frame takes it as it is. A plane that was not fitted (the nominal plane, or one from the seen
horizon's attitude: a calm mirror, where SGBM matches the mirrored scene) has no such bias; its error is
this frame's attitude, so it takes this frame's measurement alone, and leaves the smoothed offset as it is.
The stereo outputs range the free space and the bird's-eye grid on the corrected plane; the obstacles
(ranged by their own disparity) and the plane, horizon and attitude a pipeline reports are RWPS's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from waterseg.geometry.stereo import column_nanmedian
from waterseg.types import Plane

__all__ = ["WaterlineCorrection", "offset_plane", "waterline_offset"]

#: rows of an obstacle's pixels above its water contact whose disparity is its bottom's
CONTACT_ROWS = 4
#: a frame's offset is measured from at least this many contact columns
MIN_CONTACTS = 30
#: contacts where the plane's disparity is less than the matcher's smallest plus this are left out
MEASURABLE_MARGIN_PX = 0.5
#: points more than this far (m) under the plane are a reflection's, not the obstacle's
BELOW_WATER_M = 0.3
#: the smoothed offset moves this share of the way to each frame's measurement
GAIN = 0.3
#: a contact that reads more than this (px) off the plane is not used (so the offset is never more): beyond
#: it the contact is not where an obstacle meets the water (the reflection of a hull), or the fit is wrong
MAX_OFFSET_PX = 1.0


def offset_plane(plane: Plane, offset_px: float, focal_baseline: float) -> Plane:
    """``plane`` (camera frame of a rectified pair, K's principal rays with z = 1) whose disparity
    ``-fB (n . r) / d`` at every pixel is raised by ``offset_px``."""
    if offset_px == 0.0:
        return plane
    n = np.asarray(plane.normal, np.float64) - np.array([0.0, 0.0, offset_px * plane.d / focal_baseline])
    return Plane.from_coefficients(float(n[0]), float(n[1]), float(n[2]), plane.d)


def waterline_offset(
    obstacles: np.ndarray,
    water: np.ndarray,
    points: np.ndarray,
    plane: Plane,
    K: np.ndarray,
    focal_baseline: float,
    min_disparity: float,
) -> tuple[float, int] | None:
    """(disparity offset px, contact columns) that brings ``plane`` to the obstacles' water contacts, or
    None where fewer than ``MIN_CONTACTS`` columns measure it. ``obstacles`` / ``water`` (H, W) bool;
    ``points`` (H, W, 3) the pair's points (NaN: none), all in the frame of ``K``."""
    rows = np.flatnonzero(obstacles[:-1].any(axis=1))  # the band the obstacles span (narrow)
    if not rows.size:
        return None
    r0, r1 = int(rows[0]), int(rows[-1]) + 1
    vs, us = np.nonzero(obstacles[r0:r1] & water[r0 + 1 : r1 + 1])
    vs = vs + r0
    n = np.asarray(plane.normal, np.float64)
    # the plane's disparity at each contact (the boundary under the obstacle's pixel): only those the
    # matcher can measure are looked at
    Ki = np.linalg.inv(np.asarray(K, np.float64))
    on_plane = -focal_baseline * (
        (us * Ki[0, 0] + (vs + 0.5) * Ki[0, 1] + Ki[0, 2]) * n[0]
        + ((vs + 0.5) * Ki[1, 1] + Ki[1, 2]) * n[1]
        + n[2]
    )
    on_plane /= plane.d
    keep = on_plane >= min_disparity + MEASURABLE_MARGIN_PX
    if int(keep.sum()) < MIN_CONTACTS:
        return None
    vs, us, on_plane = vs[keep], us[keep], on_plane[keep]
    disp = np.full((CONTACT_ROWS, vs.size), np.nan)
    for k in range(CONTACT_ROWS):
        v = vs - k
        inside = v >= 0
        v = np.where(inside, v, 0)
        P = points[v, us].astype(np.float64)
        z = P[:, 2]
        with np.errstate(invalid="ignore"):
            own = inside & obstacles[v, us] & (z > 0) & (P @ n + plane.d >= -BELOW_WATER_M)
        disp[k, own] = focal_baseline / z[own]
    col = column_nanmedian(disp)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(col) & (col >= min_disparity) & (np.abs(col - on_plane) <= MAX_OFFSET_PX)
    if int(ok.sum()) < MIN_CONTACTS:
        return None
    return float(np.median(col[ok] - on_plane[ok])), int(ok.sum())


@dataclass
class WaterlineCorrection:
    """The smoothed offset of a stereo sequence's fitted planes (:func:`waterline_offset`), held by the
    navigator; ``reset()`` where the sequence starts or cuts."""

    offset_px: float = 0.0
    frames: int = 0
    #: the plane :meth:`plane_for` gave last (what the last frame's free space and grid were ranged on)
    last_plane: Plane | None = None

    def reset(self) -> None:
        self.offset_px, self.frames, self.last_plane = 0.0, 0, None

    def update(
        self,
        obstacles: np.ndarray,
        water: np.ndarray,
        points: np.ndarray,
        plane: Plane,
        K: np.ndarray,
        focal_baseline: float,
        min_disparity: float,
    ) -> Plane:
        """This frame's fitted ``plane`` corrected by the offset, after this frame's measurement (if any)
        has moved it (the first measurement is taken as it is)."""
        got = waterline_offset(obstacles, water, points, plane, K, focal_baseline, min_disparity)
        if got is not None and math.isfinite(got[0]):
            step = got[0] if self.frames == 0 else GAIN * (got[0] - self.offset_px)
            self.offset_px = float(self.offset_px + step)
            self.frames += 1
        return self.corrected(plane, focal_baseline)

    def plane_for(
        self,
        source: str,
        obstacles: np.ndarray,
        water: np.ndarray,
        points: np.ndarray | None,
        plane: Plane,
        K: np.ndarray,
        focal_baseline: float,
        min_disparity: float,
    ) -> Plane:
        """The corrected plane of a frame whose ``plane`` came from ``source`` (RWPS's: "fit", "previous",
        "hint" or "nominal"; ``points``: the frame's, None: none): a fit updates the offset, a kept fit takes
        it, any other plane this frame's own measurement (none: as it is)."""
        if source == "fit" and points is not None:
            out = self.update(obstacles, water, points, plane, K, focal_baseline, min_disparity)
        elif source in ("fit", "previous"):
            out = self.corrected(plane, focal_baseline)
        elif points is not None:
            got = waterline_offset(obstacles, water, points, plane, K, focal_baseline, min_disparity)
            out = plane if got is None else offset_plane(plane, got[0], focal_baseline)
        else:
            out = plane
        self.last_plane = out
        return out

    def corrected(self, plane: Plane, focal_baseline: float) -> Plane:
        """``plane`` with the current offset (none measured yet: as it is)."""
        return offset_plane(plane, self.offset_px, focal_baseline)
