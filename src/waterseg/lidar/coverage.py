"""Where the LiDAR looked and saw nothing: a region the image network calls an obstacle, that the LiDAR's
beams cross, and that gave none of them back, is no solid obstacle.

A LiDAR's returns say where something is; the beams that came back empty say where nothing solid is. A
point cloud carries only the first, so the scan pattern comes from the sensor's description
(:class:`LidarCoverage`: its beams, their vertical field of view and the azimuth step). For each region the
network calls not water, the beams that would hit it were it a solid surface standing on the water where the
region meets it (its water contact's range) are counted, through the LiDAR-to-camera calibration; a region
that at least ``min_expected`` beams would hit and that holds fewer than ``min_return_share`` of them
among the scan's points is water to the planner: sun glints and dark patches a few metres out, which the
network takes for obstacles and into which no LiDAR return falls (on the simulator's presets they were most
of the camera + LiDAR pipeline's false obstacles within the danger zone).

Water returns little to a LiDAR: that is why the water itself cannot be told apart by its returns, and why
an empty region says nothing where the beams do not reach it (below the lowest beam, beyond the range).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from waterseg.errors import ConfigError
from waterseg.navigation.frames import water_frame_transform
from waterseg.types import Plane

__all__ = ["LIDAR_MODELS", "LidarCoverage", "LidarRays", "unreturned_regions"]


@dataclass(frozen=True)
class LidarCoverage:
    """A spinning LiDAR's scan pattern and the rule that reads it.

    beams: the number of beams, evenly spaced over ``vfov_deg`` (lowest, highest elevation, degrees; a
    sensor with unevenly spaced beams is approximated); azimuth_step_deg: the angle between two firings of
    a beam; min_range_m / max_range_m: what it measures; min_expected: a region is judged only where at least
    this many beams would hit it; min_return_share: a region with fewer of the scan's points in it than
    this share of those beams gave them none back (what is solid returns most of its beams: a share, not
    none, so that a stray water return does not keep a glint)."""

    beams: int
    vfov_deg: tuple[float, float]
    azimuth_step_deg: float
    min_range_m: float = 1.0
    max_range_m: float = 100.0
    judged_within_m: float = 20.0
    min_expected: int = 5
    min_return_share: float = 0.1

    def __post_init__(self) -> None:
        lo, hi = self.vfov_deg
        if self.beams < 1 or not (-90.0 <= lo < hi <= 90.0):  # NaN fails too
            raise ConfigError("coverage: beams >= 1 and vfov_deg (lowest, highest) within +-90 are required")
        if not (0.0 < self.azimuth_step_deg <= 10.0):
            raise ConfigError("coverage: azimuth_step_deg must lie in (0, 10]")
        if not (0.0 <= self.min_range_m < self.max_range_m) or not self.judged_within_m > 0:
            raise ConfigError("coverage: 0 <= min_range_m < max_range_m and judged_within_m > 0 are required")
        if self.min_expected < 1 or not (0.0 < self.min_return_share <= 1.0):
            raise ConfigError("coverage: min_expected >= 1 and min_return_share in (0, 1] are required")

    @classmethod
    def from_value(cls, value: object, where: str = "coverage") -> LidarCoverage:
        """A sensor's name (:data:`LIDAR_MODELS`: ``coverage: hdl-64e``) or the settings themselves."""
        if isinstance(value, LidarCoverage):
            return value
        if isinstance(value, str) and value in LIDAR_MODELS:
            return LIDAR_MODELS[value]
        raise ConfigError(
            f"{where}: a LiDAR's name ({', '.join(LIDAR_MODELS)}) or a mapping of its scan pattern, got {value!r}"
        )


#: scan patterns by name: waterseg's simulator (its default LiDAR), Velodyne's HDL-64E (KITTI's; its two
#: laser blocks approximated as evenly spaced beams, 0.09 deg at 10 Hz), VLP-16 and Ouster's OS1-64 at 1024
#: columns
LIDAR_MODELS: dict[str, LidarCoverage] = {
    "waterseg-sim": LidarCoverage(32, (-25.0, 15.0), 0.25, 1.0, 120.0),
    "hdl-64e": LidarCoverage(64, (-24.9, 2.0), 0.09, 1.0, 120.0),
    "vlp-16": LidarCoverage(16, (-15.0, 15.0), 0.2, 1.0, 100.0),
    "os1-64": LidarCoverage(64, (-22.5, 22.5), 360.0 / 1024, 0.8, 120.0),
}


class LidarRays:
    """The rays of one LiDAR's scan that can reach a camera's image: their origin and directions in the
    camera frame (``T_cam_lidar``), those pointing ahead of the camera and within its image's columns
    (``K``, ``image_size`` (width, height))."""

    def __init__(
        self, coverage: LidarCoverage, T_cam_lidar: np.ndarray, K: np.ndarray, image_size: tuple[int, int]
    ) -> None:
        self.coverage = coverage
        T = np.asarray(T_cam_lidar, np.float64)
        self.K = np.asarray(K, np.float64)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        el = np.radians(np.linspace(coverage.vfov_deg[0], coverage.vfov_deg[1], coverage.beams))
        n_az = max(1, round(360.0 / coverage.azimuth_step_deg))
        az = -math.pi + np.arange(n_az) * (2 * math.pi / n_az)
        ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
        d = np.stack([ce * np.cos(az), ce * np.sin(az), np.broadcast_to(se, (el.size, az.size))], -1)
        d = d.reshape(-1, 3) @ T[:3, :3].T
        self.origin = T[:3, 3].copy()
        w = self.image_size[0]
        # ahead of the camera, and within its columns (the LiDAR sits near the camera: at any range the
        # column of a ray moves by the offset's parallax only, a margin of a tenth of the width)
        ahead = d[:, 2] > 1e-3
        u = np.full(d.shape[0], np.nan)
        u[ahead] = self.K[0, 0] * d[ahead, 0] / d[ahead, 2] + self.K[0, 2]
        keep = ahead & (u > -0.1 * w) & (u < 1.1 * w)
        order = np.argsort(u[keep], kind="stable")
        self.directions = np.ascontiguousarray(d[keep][order])
        #: each ray's image column far out (ascending): a region's rays are those about its columns
        self.columns = u[keep][order]
        # how far a ray's column at a range r moves from its far-out one: the LiDAR's offset, f x offset / r
        self._parallax = float(self.K[0, 0] * (abs(self.origin[0]) + abs(self.origin[2])))

    def hits(self, plane: Plane, range_m: float, columns: tuple[int, int] | None = None) -> np.ndarray:
        """(N, 2) int pixels (u, v) where the rays would hit a surface standing on the water ``range_m``
        (horizontally, from the camera's foot point) away: the rays that reach it above the water and
        within the LiDAR's range, inside the image. ``columns`` (first, last): only the rays that can land
        in them (the others are not projected)."""
        cov = self.coverage
        Tw = water_frame_transform(plane)
        o = Tw[:3, :3] @ self.origin + Tw[:3, 3]
        rays = self.directions
        if columns is not None:
            margin = self._parallax / max(float(range_m), 0.5) + 2.0
            lo = int(np.searchsorted(self.columns, columns[0] - margin, "left"))
            hi = int(np.searchsorted(self.columns, columns[1] + 1 + margin, "right"))
            rays = rays[lo:hi]
        d = rays @ Tw[:3, :3].T
        # |o_xy + t d_xy| = range: the positive root
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = 2.0 * (o[0] * d[:, 0] + o[1] * d[:, 1])
        c = o[0] ** 2 + o[1] ** 2 - float(range_m) ** 2
        disc = b * b - 4.0 * a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (-b + np.sqrt(disc)) / (2.0 * a)
        z = o[2] + t * d[:, 2]
        ok = (disc >= 0) & (a > 1e-12) & (t >= cov.min_range_m) & (t <= cov.max_range_m) & (z >= 0)
        p = self.origin + t[ok, None] * rays[ok]
        uvw = p @ self.K.T
        good = uvw[:, 2] > 1e-6
        uv = np.floor(uvw[good, :2] / uvw[good, 2:3])
        w, h = self.image_size
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        return uv[inside].astype(np.intp)


def unreturned_regions(
    components: np.ndarray,
    ranges_m: dict[int, float],
    rays: LidarRays,
    plane: Plane,
    point_pixels: np.ndarray,
    columns: dict[int, tuple[int, int]] | None = None,
    row0: int = 0,
) -> tuple[list[int], dict[int, tuple[int, int]]]:
    """(the ids of the regions no LiDAR return came back from, {id: (beams expected, points in it)} of every
    region judged). ``components`` (H, W) int: the regions (0: none); ``ranges_m``: each region's range on
    the water (its contact's; a region without one is not judged); ``point_pixels`` (N, 2) float: the scan's
    points in the image (every one of them, what the network calls water too); ``columns``: each region's
    first and last column, where known (only the rays about them are projected; the same counts); ``row0``:
    the image's row the components' first row is (a band of the image; the pixels are the image's)."""
    cov = rays.coverage
    h, w = components.shape
    pix = np.floor(np.asarray(point_pixels, np.float64)) - np.array([0.0, row0])
    ok = np.isfinite(pix).all(axis=1)
    pix = pix[ok]
    inside = (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)
    pix = pix[inside].astype(np.intp)
    n = int(components.max()) + 1 if components.size else 1
    seen = np.bincount(components[pix[:, 1], pix[:, 0]], minlength=n)
    judged: dict[int, tuple[int, int]] = {}
    empty: list[int] = []
    top = min(cov.max_range_m, cov.judged_within_m)
    for k, r in ranges_m.items():
        if not (math.isfinite(r) and cov.min_range_m <= r <= top) or not 0 < k < n:
            continue
        uv = rays.hits(plane, r, None if columns is None else columns.get(k))
        v = uv[:, 1] - row0
        band = (v >= 0) & (v < h)
        expected = int(np.count_nonzero(components[v[band], uv[band, 0]] == k))
        if expected < cov.min_expected:
            continue
        judged[k] = (expected, int(seen[k]))
        if seen[k] < cov.min_return_share * expected:
            empty.append(k)
    return empty, judged
