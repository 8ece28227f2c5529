"""The LiDAR's coverage (waterseg.lidar.coverage): where its beams would hit a region standing on the water,
and which regions gave none of them back; the camera + LiDAR pipeline's planner outputs without them."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from waterseg.config import from_dict
from waterseg.errors import ConfigError
from waterseg.lidar.coverage import LIDAR_MODELS, LidarCoverage, LidarRays, unreturned_regions
from waterseg.types import Plane

W, H = 640, 480
F = 457.0
K = np.array([[F, 0.0, (W - 1) / 2], [0.0, F, (H - 1) / 2], [0.0, 0.0, 1.0]])
CAMERA_HEIGHT = 1.4
LIDAR_ABOVE = 0.3
#: LiDAR (x forward, y left, z up) to camera (x right, y down, z forward), the LiDAR 0.3 m above the camera
T_CAM_LIDAR = np.array(
    [[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -LIDAR_ABOVE], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
#: level water 1.4 m under the camera (its normal up: -y in the camera frame)
PLANE = Plane((0.0, -1.0, 0.0), CAMERA_HEIGHT)
SIM = LIDAR_MODELS["waterseg-sim"]


def _box(range_m: float, width_m: float, height_m: float) -> np.ndarray:
    """The pixels of a box ``width_m`` wide and ``height_m`` tall standing on the water ``range_m`` ahead."""
    x0, x1 = -width_m / 2, width_m / 2
    y_top, y_bottom = CAMERA_HEIGHT - height_m, CAMERA_HEIGHT  # camera y points down
    u0, u1 = F * x0 / range_m + K[0, 2], F * x1 / range_m + K[0, 2]
    v0, v1 = F * y_top / range_m + K[1, 2], F * y_bottom / range_m + K[1, 2]
    mask = np.zeros((H, W), bool)
    mask[
        max(0, math.ceil(v0)) : min(H, math.floor(v1) + 1), max(0, math.ceil(u0)) : min(W, math.floor(u1) + 1)
    ] = True
    return mask


def _expected_beams(cov: LidarCoverage, range_m: float, width_m: float, height_m: float) -> int:
    """The beams x azimuths that hit such a box, counted from the scan pattern alone: a beam's height at
    the box (the LiDAR is 1.7 m over the water) within it, an azimuth within its half-width's angle."""
    el = np.radians(np.linspace(cov.vfov_deg[0], cov.vfov_deg[1], cov.beams))
    z = CAMERA_HEIGHT + LIDAR_ABOVE + range_m * np.tan(el)
    beams = int(np.count_nonzero((z >= 0) & (z <= height_m)))
    half = math.atan(width_m / 2 / range_m)
    n_az = round(360.0 / cov.azimuth_step_deg)
    az = -math.pi + np.arange(n_az) * (2 * math.pi / n_az)
    return beams * int(np.count_nonzero(np.abs(az) <= half))


def test_a_scan_pattern_is_read_by_name_or_as_settings_and_checked():
    assert LidarCoverage.from_value("hdl-64e") is LIDAR_MODELS["hdl-64e"]
    assert LIDAR_MODELS["hdl-64e"].beams == 64 and LIDAR_MODELS["hdl-64e"].vfov_deg == (-24.9, 2.0)
    got = from_dict(LidarCoverage, {"beams": 16, "vfov_deg": [-15, 15], "azimuth_step_deg": 0.2})
    assert got.beams == 16 and got.vfov_deg == (-15.0, 15.0) and got.min_expected == 5
    with pytest.raises(ConfigError, match="LiDAR's name"):
        LidarCoverage.from_value("hdl-32")
    bad = [
        {"beams": 0},
        {"vfov_deg": (10.0, -10.0)},
        {"vfov_deg": (float("nan"), 10.0)},
        {"azimuth_step_deg": 0.0},
        {"min_range_m": 200.0},
        {"judged_within_m": 0.0},
        {"min_return_share": 0.0},
        {"min_expected": 0},
    ]
    for change in bad:
        with pytest.raises(ConfigError, match="coverage"):
            dataclasses.replace(SIM, **change)


def test_the_pipeline_config_takes_a_sensor_name_or_none():
    from waterseg.lidar.pipeline import LidarPipelineConfig

    assert from_dict(LidarPipelineConfig, {}).coverage is None
    from waterseg.config import resolve_config
    from waterseg.lidar.pipeline import LIDAR_PRESETS

    # `run lidar --preset hdl-64e`: the default pipeline told KITTI's LiDAR
    told = resolve_config(LidarPipelineConfig, LIDAR_PRESETS, "hdl-64e")
    assert told == LidarPipelineConfig(coverage=LIDAR_MODELS["hdl-64e"])
    assert resolve_config(LidarPipelineConfig, LIDAR_PRESETS).coverage is None  # the first: default
    assert from_dict(LidarPipelineConfig, {"coverage": "vlp-16"}).coverage == LIDAR_MODELS["vlp-16"]
    with pytest.raises(ConfigError):
        from_dict(LidarPipelineConfig, {"coverage": "no-such-lidar"})
    # as `run lidar --set coverage=hdl-64e --set coverage.min_expected=8` gives it
    from waterseg.config import apply_overrides, parse_sets

    cfg = apply_overrides(LidarPipelineConfig(), parse_sets(["coverage=hdl-64e"]))
    assert cfg.coverage == LIDAR_MODELS["hdl-64e"]
    cfg = apply_overrides(cfg, parse_sets(["coverage.min_expected=8"]))
    assert cfg.coverage == dataclasses.replace(LIDAR_MODELS["hdl-64e"], min_expected=8)


@pytest.mark.parametrize(
    ("range_m", "width_m", "height_m"), [(4.0, 2.0, 1.0), (10.0, 3.0, 1.5), (18.0, 6.0, 2.5)]
)
def test_the_beams_that_hit_a_box_on_the_water_are_the_scan_patterns_own(range_m, width_m, height_m):
    """Counted through the calibration and the image, the beams that fall in a box's pixels are those the
    scan pattern alone puts on it (a pixel's rounding at its edges aside)."""
    rays = LidarRays(SIM, T_CAM_LIDAR, K, (W, H))
    box = _box(range_m, width_m, height_m)
    uv = rays.hits(PLANE, range_m)
    got = int(np.count_nonzero(box[uv[:, 1], uv[:, 0]]))
    want = _expected_beams(SIM, range_m, width_m, height_m)
    assert want > 20
    assert abs(got - want) <= 0.1 * want
    # every hit lies on the surface: its ray at that range, above the water
    assert uv[:, 0].min() >= 0 and uv[:, 1].max() < H


def test_a_region_the_beams_cross_that_gave_nothing_back_is_cleared_and_one_that_did_is_not():
    rays = LidarRays(SIM, T_CAM_LIDAR, K, (W, H))
    comps = np.zeros((H, W), np.int32)
    comps[_box(5.0, 2.0, 0.8)] = 1  # a glint 5 m out (as the network draws it)
    comps[_box(12.0, 3.0, 1.2) & (comps == 0)] = 2  # a boat 12 m out
    comps[_box(40.0, 8.0, 3.0) & (comps == 0)] = 3  # too far out to be judged
    tiny = _box(8.0, 0.1, 0.1) & (comps == 0)
    comps[tiny] = 4  # too small for the beams to say anything
    boat_pixels = np.argwhere(comps == 2)[::7][:, ::-1] + 0.5  # returns on the boat, as (u, v)
    water_return = np.array([[K[0, 2], 470.0]])  # one stray return from the water near the bow
    ranges = {1: 5.0, 2: 12.0, 3: 40.0, 4: 8.0}
    empty, judged = unreturned_regions(comps, ranges, rays, PLANE, np.vstack([boat_pixels, water_return]))
    assert empty == [1]
    assert set(judged) == {1, 2}
    assert judged[1][1] == 0 and judged[1][0] >= SIM.min_expected
    assert judged[2][1] >= SIM.min_return_share * judged[2][0]
    # a region without a range (no water contact) is not judged; a stray return does not keep a glint
    few = np.array([[float(u) + 0.5, float(v) + 0.5] for v, u in np.argwhere(comps == 1)[:1]])
    empty, judged = unreturned_regions(comps, {1: 5.0}, rays, PLANE, few)
    assert empty == [1] and judged[1][1] == 1
    assert unreturned_regions(comps, {}, rays, PLANE, few) == ([], {})
    # NaN pixels (points behind the camera) and pixels outside the image are ignored
    odd = np.array([[np.nan, 3.0], [-5.0, 10.0], [W + 3.0, 10.0]])
    assert unreturned_regions(comps, {1: 5.0}, rays, PLANE, odd)[0] == [1]


class _GlintNetwork:
    """A stand-in for the CM network: water everywhere below the horizon row but one patch a few metres
    out (a sun glint the network takes for an obstacle); each point scored by its true label."""

    arch = "glint"
    normalise = True

    def __init__(
        self, size: tuple[int, int], num_points: int, patch: tuple[slice, slice], water: np.ndarray
    ) -> None:
        self.size, self.num_points, self.patch, self.water = size, num_points, patch, water

    def infer(self, frame, timings):
        w, h = self.size
        prob = np.ones((h, w), np.float32)
        prob[: h // 2 - 2] = 0.0  # above the horizon: not water
        prob[self.patch] = 0.0
        idx = frame["index"]
        return prob, np.where(idx >= 0, self.water[np.maximum(idx, 0)], 0.0).astype(np.float32)


def test_the_lidar_pipeline_clears_a_glint_its_beams_crossed_for_the_planner_and_keeps_the_labels():
    pytest.importorskip("torch")
    from waterseg.classes import Label
    from waterseg.lidar.pipeline import LidarCameraWaterSegmenter, LidarPipelineConfig
    from waterseg.sim import Simulator, create_config
    from waterseg.types import Frame

    cfg = create_config("harbour-day", frames=1, seed=5)
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=320, height=240))
    f = Simulator(cfg).frame(0)
    lidar = cfg.lidar
    coverage = LidarCoverage(
        lidar.beams, lidar.vfov_deg, lidar.azimuth_step_deg, lidar.min_range, lidar.max_range
    )
    results = {}
    for name, cov in (("told", coverage), ("not told", None)):
        seg = LidarCameraWaterSegmenter.from_config(LidarPipelineConfig(coverage=cov), f.lidar_calibration)
        w, h = seg.size
        # rows about 5 m out on the water (at 320 x 240 the horizon is near the middle)
        patch = (slice(int(h * 0.68), int(h * 0.8)), slice(w // 3, w // 2))
        seg.network = _GlintNetwork(seg.size, seg.num_points, patch, (f.point_labels == Label.WATER) * 1.0)
        results[name] = seg.step(Frame(f.left, points=f.points))
    told, plain = results["told"], results["not told"]
    assert np.array_equal(told.labels, plain.labels)  # the labels are the network's either way
    near = [o for o in plain.obstacles if o.distance_m is not None and o.distance_m < 10]
    assert near, "the glint is an obstacle to a pipeline not told the scan pattern"
    assert told.stages["coverage"] == "1 cleared" and "coverage" not in plain.stages
    assert not [o for o in told.obstacles if o.distance_m is not None and o.distance_m < 10]
    # its free space runs through the glint where the other one's stops at it
    assert told.free_space is not None and plain.free_space is not None
    stopped = plain.free_space.ranges_m < 10  # NaN (not seen): False
    assert stopped.any() and (told.free_space.ranges_m[stopped] > 10).all()


def test_the_simulators_scan_pattern_is_the_one_named_for_it():
    from waterseg.sim.config import LidarConfig

    sim = LidarConfig()
    named = LIDAR_MODELS["waterseg-sim"]
    assert (named.beams, named.vfov_deg, named.azimuth_step_deg) == (
        sim.beams,
        sim.vfov_deg,
        sim.azimuth_step_deg,
    )
    assert (named.min_range_m, named.max_range_m) == (sim.min_range, sim.max_range)


def test_a_scan_pattern_set_in_part_names_what_it_misses():
    from waterseg.config import apply_overrides, parse_sets
    from waterseg.lidar.pipeline import LidarPipelineConfig

    with pytest.raises(ConfigError, match="coverage: missing setting.*vfov_deg, azimuth_step_deg"):
        apply_overrides(LidarPipelineConfig(), parse_sets(["coverage.beams=16"]))
