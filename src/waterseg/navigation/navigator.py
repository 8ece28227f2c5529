"""The per-frame planner outputs of any pipeline: obstacles measured and split, free space, tracks."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from waterseg.classes import Label
from waterseg.fusion.outputs import Obstacle, obstacle_components
from waterseg.geometry.bev import BEVGrid, bev_grid
from waterseg.geometry.transforms import finite_rows
from waterseg.navigation.config import NavigationConfig
from waterseg.navigation.free_space import FreeSpace, free_space
from waterseg.navigation.measure import (
    Evidence,
    depth_ranges,
    measure_obstacles,
    rejoin_fragments,
    split_by_depth,
)
from waterseg.navigation.sparse_ranges import sparse_ranges
from waterseg.navigation.tracking import Track, Tracker
from waterseg.navigation.waterline import WaterlineCorrection
from waterseg.types import HorizonLine, Plane

__all__ = ["NavigationOutputs", "Navigator", "camera_plane", "intrinsics_from_fov"]


def intrinsics_from_fov(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """(3, 3) K of a pinhole camera with square pixels, its principal point at the image centre."""
    f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def camera_plane(
    horizon: HorizonLine | None, shape: tuple[int, int], height_m: float | None, hfov_deg: float | None
) -> tuple[Plane | None, np.ndarray | None]:
    """(water plane, K) of a camera of known height and field of view from its horizon (mono), or (None,
    None) where one of them is not known."""
    if horizon is None or height_m is None or hfov_deg is None:
        return None, None
    from waterseg.geometry.horizon import plane_from_horizon

    K = intrinsics_from_fov(shape[1], shape[0], hfov_deg)
    return plane_from_horizon(horizon, K, height_m), K


@dataclass
class NavigationOutputs:
    """obstacles (measured; their ids are their labels in ``components``); free_space (None without a
    plane); tracks (None where tracking is off)."""

    obstacles: list[Obstacle]
    free_space: FreeSpace | None
    tracks: list[Track] | None
    components: np.ndarray
    #: (N, 3) float32 points of the obstacles in the water frame (a costmap's obstacle layer): their
    #: measured 3D points (every other pixel's, stereo), else where free space meets them, on the water
    points: np.ndarray | None = None
    #: the water plane the outputs were measured on (None: no plane, no ranges)
    plane: Plane | None = None
    #: the bird's-eye grid on that plane (``grid=True`` in :meth:`Navigator.update`)
    bev: BEVGrid | None = None


class Navigator:
    """Held by a pipeline: ``update(...)`` once a frame, ``reset()`` where its sequence starts or cuts."""

    def __init__(self, config: NavigationConfig | None = None) -> None:
        self.config = config or NavigationConfig()
        self.tracker = Tracker(self.config.track)
        #: a stereo sequence's water plane, corrected at the obstacles' waterlines (the stereo outputs
        #: update it a frame; :mod:`waterseg.navigation.waterline`)
        self.waterline = WaterlineCorrection()
        if self.config.enabled and self.config.track.enabled:
            # scipy.optimize (the assignment; 0.2 s) now, not on the first frame with two tracks; on this
            # thread: an import on a thread of its own raced the pipeline's own scipy imports
            import scipy.optimize  # noqa: F401

    def reset(self) -> None:
        self.tracker.reset()
        self.waterline.reset()

    def free_space(self, labels: np.ndarray, plane: Plane, K: np.ndarray) -> FreeSpace:
        """Free space by bearing with this config's bearings and ranges."""
        cfg = self.config
        return free_space(
            labels,
            plane,
            K,
            step_deg=cfg.bearing_step_deg,
            min_range_m=cfg.min_range_m,
            max_range_m=cfg.max_range_m,
        )

    def state_dict(self) -> dict[str, np.ndarray]:
        """The tracks as arrays, their keys prefixed ``track_`` (to sit beside a pipeline's own state)."""
        return {f"track_{k}": v for k, v in self.tracker.state_dict().items()}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore :meth:`state_dict`'s tracks from ``state`` (other keys are ignored; none: no change); a
        ValueError for a malformed one."""
        tracks = {k[len("track_") :]: v for k, v in state.items() if k.startswith("track_")}
        if tracks:
            try:
                self.tracker.load_state_dict(tracks)
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"a bad tracker state ({exc})") from None

    def update(
        self,
        labels: np.ndarray,
        obstacle_mask: np.ndarray,
        *,
        plane: Plane | None,
        K: np.ndarray | None,
        min_area: int,
        evidence: Evidence | None = None,
        water_prob: np.ndarray | None = None,
        dt: float | None = None,
        track: bool = True,
        pixel_map: tuple[np.ndarray, np.ndarray] | None = None,
        require_contact: bool = False,
        free: FreeSpace | bool = True,
        grid: bool = False,
    ) -> NavigationOutputs:
        """One frame: ``labels`` (H, W) Label and the obstacle pixels to measure (below the horizon),
        ``plane`` and ``K`` in the frame of those pixels, the 3D ``evidence`` if any. Where ``plane``
        and ``K`` are of another frame than these pixels (stereo's rectified frame when it returns the
        input frame's), ``pixel_map`` (map x, map y: each of these pixels' place in that frame) takes a
        water contact there. ``require_contact``: only regions that meet the water are obstacles. ``free``: the free space
        computed already (:meth:`free_space`), or False: none here (the caller computes it elsewhere, e.g.
        on another thread, and adds it). ``grid``: also the bird's-eye grid (the config's ``grid``) on the
        plane."""
        cfg = self.config
        obstacles, comps = self._obstacles(
            labels, obstacle_mask, plane, K, min_area, evidence, water_prob, pixel_map, require_contact
        )
        fs = free if isinstance(free, FreeSpace) else None
        if free is True and plane is not None and K is not None:
            fs = self.free_space(labels, plane, K)
        tracks = None
        if cfg.track.enabled and track:
            tracks = self.tracker.update(obstacles, dt)
        if fs is not None and plane is not None and evidence is not None and cfg.free_space_points:
            fs = _measured_by_points(fs, comps, evidence, plane, K)
        points = _obstacle_points(comps, plane, evidence, fs) if plane is not None else None
        bev = None
        if grid and cfg.grid is not None and plane is not None and K is not None:
            bev = bev_grid(labels, plane, K, cfg.grid)
        return NavigationOutputs(obstacles, fs, tracks, comps, points, plane, bev)

    def _obstacles(
        self,
        labels: np.ndarray,
        obstacle_mask: np.ndarray,
        plane: Plane | None,
        K: np.ndarray | None,
        min_area: int,
        evidence: Evidence | None,
        water_prob: np.ndarray | None,
        pixel_map: tuple[np.ndarray, np.ndarray] | None,
        require_contact: bool,
    ) -> tuple[list[Obstacle], np.ndarray]:
        """The obstacles, split and measured, and their regions. The work is done in the band of rows the
        obstacle pixels span (one row more each side, for the water under them and what lies above), with
        K shifted to it: obstacles sit in a narrow band about the horizon."""
        cfg = self.config
        h, w = labels.shape
        rows = np.flatnonzero(obstacle_mask.any(axis=1))
        comps_full = np.zeros((h, w), np.int32)
        if not rows.size:
            return [], comps_full
        r0, r1 = max(0, int(rows[0]) - 1), min(h, int(rows[-1]) + 2)
        lab, mask = labels[r0:r1], obstacle_mask[r0:r1]
        Kc = None if K is None else np.asarray(K, np.float64) - np.array([[0, 0, 0], [0, 0, r0], [0, 0, 0]])
        ev = evidence.band(r0, r1) if evidence is not None else None
        split = mask
        if ev is not None and ev.points is not None and plane is not None:
            ranges = depth_ranges(mask, ev.points, plane)
            split = split_by_depth(mask, ev.points, plane, cfg.depth_edge, ranges)
            if ev.focal_baseline is not None and cfg.depth_edge_px > 0:
                split = rejoin_fragments(
                    mask, split, ev.points, plane, ev.focal_baseline, cfg.depth_edge_px, ranges
                )
        elif ev is not None and ev.uv is not None and ev.xyz is not None and plane is not None:
            # sparse points (LiDAR): a region whose points fall into groups by range is cut between them
            gap = cfg.sparse_depth_gap
            sparse = sparse_ranges(mask, ev.uv, ev.xyz, plane, gap, cfg.min_points) if gap > 0 else None
            if sparse is not None:
                cut = split_by_depth(mask, None, plane, cfg.depth_edge, sparse, sparse=True)
                split = cut if (cut != mask).any() else mask
        found, comps = obstacle_components(
            split, min_area, water=lab == Label.WATER, connectivity=4 if split is not mask else 8
        )
        if require_contact:
            keep = [o for o in found if o.contact is not None]
            lut = np.zeros(len(found) + 1, np.int32)
            lut[[o.id for o in keep]] = np.arange(1, len(keep) + 1, dtype=np.int32)
            comps = lut[comps]
            found = with_ids(keep)
        sky = lab == Label.SKY
        measured = measure_obstacles(
            found,
            comps,
            plane=plane,
            K=Kc,
            config=cfg,
            evidence=ev,
            water_prob=None if water_prob is None else water_prob[r0:r1],
            sky=sky if sky.any() else None,
            # the map's rows are the whole frame's; K is shifted to the band
            pixel_map=None if pixel_map is None else (pixel_map[0][r0:r1], pixel_map[1][r0:r1] - r0),
            above=(lab == Label.OBSTACLE) & ~mask,
            bottom=r1 == h,
        )
        comps_full[r0:r1] = comps
        return [_shifted(o, r0) for o in measured], comps_full


def _shifted(o: Obstacle, rows: int) -> Obstacle:
    """``o`` found in a band of rows starting at row ``rows``, in the whole image's pixels."""
    if not rows:
        return o
    x0, y0, x1, y1 = o.box
    return dataclasses.replace(
        o,
        box=(x0, y0 + rows, x1, y1 + rows),
        centroid=(o.centroid[0], o.centroid[1] + rows),
        contact=None if o.contact is None else (o.contact[0], o.contact[1] + rows),
    )


#: every how many pixels (in u and v) a stereo point of an obstacle goes into the obstacle cloud
POINT_STRIDE = 2


def free_space_points(fs: FreeSpace) -> np.ndarray:
    """(N, 3) float32 water-frame points on the water where free space meets an obstacle."""
    from waterseg.navigation.free_space import END_OBSTACLE

    hit = fs.ends == END_OBSTACLE
    th = np.radians(fs.bearings_deg[hit])
    r = fs.ranges_m[hit].astype(np.float64)
    return np.ascontiguousarray(np.stack([r * np.cos(th), r * np.sin(th), np.zeros_like(r)], -1), np.float32)


def _obstacle_points(
    comps: np.ndarray, plane: Plane, evidence: Evidence | None, fs: FreeSpace | None
) -> np.ndarray:
    from waterseg.navigation.frames import to_water

    pts = np.zeros((0, 3))
    if evidence is not None and evidence.points is not None:
        # every POINT_STRIDE-th row and column of the frame, in the rows the regions span
        rows = np.flatnonzero(comps.any(axis=1))
        r0 = int(rows[0]) + (-int(rows[0])) % POINT_STRIDE if rows.size else 0
        r1 = int(rows[-1]) + 1 if rows.size else 0
        sub = evidence.points[r0:r1:POINT_STRIDE, ::POINT_STRIDE]
        pts = sub[comps[r0:r1:POINT_STRIDE, ::POINT_STRIDE] > 0]
    elif evidence is not None:
        pts = evidence.in_regions(comps)[1]
    pts = pts[finite_rows(pts)]
    if pts.shape[0]:
        return np.ascontiguousarray(to_water(pts, plane), np.float32)
    return np.zeros((0, 3), np.float32) if fs is None else free_space_points(fs)


def _measured_by_points(
    fs: FreeSpace, comps: np.ndarray, evidence: Evidence, plane: Plane, K: np.ndarray | None
) -> FreeSpace:
    """``fs`` with its obstacle ends ranged by the obstacles' LiDAR points (:func:`measured_free_space`);
    a stereo frame's is left as it is (its points, one a pixel, are too noisy bearing by bearing: on the
    simulator's presets they made its free space worse at night, 6.6 -> 9.0 %)."""
    if evidence.uv is None or evidence.xyz is None:
        return fs
    from waterseg.navigation.frames import to_water
    from waterseg.navigation.free_space import measured_free_space

    pc, xyz = evidence.in_regions(comps)
    if not pc.size:
        return fs
    return measured_free_space(fs, comps, pc, to_water(xyz, plane), plane=plane, K=K)


def with_ids(obstacles: list[Obstacle]) -> list[Obstacle]:
    """``obstacles`` renumbered 1.. in their order."""
    return [dataclasses.replace(o, id=i + 1) for i, o in enumerate(obstacles)]
