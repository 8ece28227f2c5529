"""The planner outputs' settings: one section, ``navigation:``, in every pipeline's config."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from waterseg.errors import ConfigError
from waterseg.geometry.bev import BEVConfig

__all__ = ["NavigationConfig", "TrackConfig"]


@dataclass(frozen=True)
class TrackConfig:
    """The obstacle tracker (constant velocity in the water frame, one Kalman filter a track, assignment by
    scipy's ``linear_sum_assignment``).

    max_missed: a track not seen in this many frames in a row is dropped (it coasts until then);
    min_hits: frames a new track must be seen in before it is reported (a single photo has no tracks);
    gate_m / gate_fraction / bearing_gate_fraction: a detection joins a track only within
    ``max(gate_m, gate_fraction x range)`` along its line of sight and ``max(gate_m / 2,
    bearing_gate_fraction x range)`` across it of where the track was predicted (a range error grows with
    the range, a bearing error much less); frame_interval_s: the time between
    frames where the frames carry no stamps; accel_sigma: the white-noise acceleration (m/s^2) of the
    motion model; range_sigma_fraction / bearing_sigma_fraction: a measured position's standard deviation along / across
    the line of sight as a share of its range; iou_gate: a detection whose image box overlaps a track's last
    box by this much joins it even beyond the metric gate (0: never), unless LiDAR measured it (its position
    is trusted over its box) or it is nearer than ``fragment_range_fraction`` allows (something in front);
    merge_fragments: a detection inside a track's gate that the track did not
    take starts no track of its own, nor does one at the range of a tracked (or a larger new) detection
    whose box it overlaps or touches: a fragment of a region that split; and two tracks inside one another's
    gate, one of them coasting, become one (the one seen more often); fragment_range_fraction: how far
    off a range from stereo disparity or the water contact may be, as a share of the nearer range (at 25 m
    a 0.12 m baseline's disparity is uncertain by a fifth): "at the range" there, and the most an image-
    overlap join may bring a track nearer (LiDAR's ranges: within the gate); coast_gate_growth: a coasting
    track's gate grows by this share of itself for each frame it has been missed (its prediction drifts:
    a boat lost for a few frames behind another's region is taken back where it reappears, not given a
    second id); gate_sigmas: the gate along the line of sight is also at least this many of the
    detection's own range uncertainty (``Obstacle.range_sigma_m``: a stereo range at 35 m is uncertain by a
    tenth), which also weighs it in the filter (range_sigma_fraction, twice it for a water contact, is the
    least uncertainty a detection's position is given: where on the object it was measured moves it too);
    contact_iou_gate: a detection ranged only by its water contact whose box overlaps by this much the last
    box of a track that stereo disparity has measured joins it however much nearer it reads (0: never). A far boat's stereo range falls back to its
    contact on the frames its points lie too far behind it, and that contact reads a quarter or more near: the
    track keeps its identity, and takes the detection's bearing while its range barely moves (the
    detection's range uncertainty is taken as at least the gap)."""

    enabled: bool = True
    max_missed: int = 10
    min_hits: int = 2
    gate_m: float = 3.0
    gate_fraction: float = 0.15
    bearing_gate_fraction: float = 0.04
    frame_interval_s: float = 0.1
    accel_sigma: float = 1.0
    range_sigma_fraction: float = 0.03
    bearing_sigma_fraction: float = 0.005
    iou_gate: float = 0.3
    merge_fragments: bool = True
    fragment_range_fraction: float = 0.5
    coast_gate_growth: float = 0.05
    gate_sigmas: float = 3.0
    contact_iou_gate: float = 0.3

    def __post_init__(self) -> None:
        if not 0.0 <= self.iou_gate <= 1.0:
            raise ConfigError("navigation.track.iou_gate must be in [0, 1]")
        if not 0.0 <= self.contact_iou_gate <= 1.0:
            raise ConfigError("navigation.track.contact_iou_gate must be in [0, 1]")
        if self.max_missed < 0 or self.min_hits < 1:
            raise ConfigError("navigation.track: max_missed >= 0 and min_hits >= 1 are required")
        if not 0.0 <= self.fragment_range_fraction <= 1.0:  # NaN too
            raise ConfigError("navigation.track.fragment_range_fraction must be in [0, 1]")
        if not 0.0 <= self.coast_gate_growth <= 1.0:  # NaN too
            raise ConfigError("navigation.track.coast_gate_growth must be in [0, 1]")
        for name in (
            "gate_m",
            "gate_fraction",
            "bearing_gate_fraction",
            "frame_interval_s",
            "accel_sigma",
            "range_sigma_fraction",
            "bearing_sigma_fraction",
            "gate_sigmas",
        ):
            if not getattr(self, name) > 0:
                raise ConfigError(f"navigation.track.{name} must be positive")


@dataclass(frozen=True)
class NavigationConfig:
    """danger_range_m: an obstacle this close (m) is in the danger zone (MODS: 15 m); bearing_step_deg: free
    space every this many degrees across the camera's field of view; min_range_m / max_range_m: the ranges
    free space is looked for in (beyond max: no obstacle, +inf); static_width_m: an obstacle region wider
    than this (m) is static (a shore, a quay), as is one wider than tall_static_width_m that goes on above the
    horizon (the land behind a quay), one that touches the image's bottom row, and one that runs out of the
    image's side against the sky; depth_edge: a jump of this share of the range between neighbouring measured pixels
    splits one region into two obstacles (a boat moored in front of a quay); depth_edge_px: where the
    points come from disparity, neighbouring pieces of one region cut apart so whose disparities (each
    piece's median) differ by no more than this are one obstacle again (beyond about 25 m a share of the
    range is less than a pixel's disparity noise, and a far hull was cut into fragments that each got a
    track; 0: never); sparse_depth_gap: where the points are sparse (LiDAR), a region splits where its
    points' ranges fall into groups of at least ``min_points`` each, this share of the nearer range
    apart (:mod:`waterseg.navigation.sparse_ranges`; 0: never); min_points: the measured
    points an obstacle needs for its range to come from them (else from its water contact);
    free_space_points: a bearing whose free space ends at an obstacle takes its range from that obstacle's
    LiDAR points on the bearing, where it has them (not the labels' boundary on the water plane; stereo's
    free space stays the labels': its points were measured worse, bearing by bearing);
    waterline_correction: a stereo plane fitted to the disparity is corrected where obstacles meet the
    water before the free space and the bird's-eye grid are ranged on it (SGBM reads the water's disparity
    low: its reflections lie behind the surface; :mod:`waterseg.navigation.waterline`);
    disparity_sigma_px / contact_sigma_px / lidar_sigma_m: how far off, one standard deviation, a region's
    disparity (stereo), its water contact's row (the labels' boundary and the horizon) and its LiDAR range
    may be: each obstacle's ``range_sigma_m`` comes from them through its evidence's geometry (a disparity's
    range error grows with the square of the range), and the tracker weighs and gates its position by it."""

    enabled: bool = True
    danger_range_m: float = 15.0
    bearing_step_deg: float = 1.0
    min_range_m: float = 0.5
    max_range_m: float = 200.0
    static_width_m: float = 40.0
    tall_static_width_m: float = 10.0
    depth_edge: float = 0.12
    depth_edge_px: float = 0.8
    sparse_depth_gap: float = 0.3
    min_points: int = 8
    free_space_points: bool = True
    waterline_correction: bool = True
    disparity_sigma_px: float = 0.2
    contact_sigma_px: float = 1.5
    lidar_sigma_m: float = 0.1
    track: TrackConfig = field(default_factory=TrackConfig)
    #: the bird's-eye grid (the OccupancyGrid topic) of a pipeline without one of its own (mono, LiDAR: on
    #: their water plane); stereo's is its ``bev``. None: no grid
    grid: BEVConfig | None = field(default_factory=BEVConfig)

    def __post_init__(self) -> None:
        if not 0 < self.bearing_step_deg <= 30:
            raise ConfigError("navigation.bearing_step_deg must be in (0, 30]")
        if not 0 < self.min_range_m < self.max_range_m or not math.isfinite(self.max_range_m):
            raise ConfigError("navigation: 0 < min_range_m < max_range_m (finite) is required")
        if min(self.danger_range_m, self.static_width_m, self.tall_static_width_m, self.depth_edge) <= 0:
            raise ConfigError(
                "navigation: danger_range_m, static_width_m, tall_static_width_m and depth_edge must be positive"
            )
        if not 0 <= self.depth_edge_px < math.inf:
            raise ConfigError("navigation.depth_edge_px must be zero or positive, and finite")
        if not 0 <= self.sparse_depth_gap < math.inf:
            raise ConfigError("navigation.sparse_depth_gap must be zero or positive, and finite")
        if self.min_points < 1:
            raise ConfigError("navigation.min_points must be at least 1")
        for name in ("disparity_sigma_px", "contact_sigma_px", "lidar_sigma_m"):
            if not 0 < getattr(self, name) < math.inf:  # NaN too
                raise ConfigError(f"navigation.{name} must be positive and finite")
