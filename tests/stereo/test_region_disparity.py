"""An obstacle's disparity refined as a whole: on a rendered pair whose disparities are known to the
hundredth of a pixel, through the navigator, and on the simulator against its exact depths."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from waterseg.classes import Label
from waterseg.errors import ConfigError
from waterseg.navigation import Navigator
from waterseg.navigation.measure import Evidence
from waterseg.stereo.region_disparity import RegionDisparity, RegionDisparityConfig
from waterseg.types import Plane

W, H = 240, 120
F, BASELINE = 200.0, 0.12
FB = F * BASELINE
K = np.array([[F, 0.0, W / 2], [0.0, F, H / 2], [0.0, 0.0, 1.0]])
BOX = (100, 40, 160, 80)  # x0, y0, x1, y1 of the object (inclusive)
TRUE_D = 2.35  # the object's disparity (px); the background's is 0.6


def _texture(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """A smooth random texture, evaluable at any (sub-pixel) position."""
    rng = np.random.default_rng(seed)
    out = np.zeros(np.broadcast(x, y).shape)
    for _ in range(12):
        fx, fy = rng.uniform(0.05, 0.6, 2)
        out += rng.uniform(5, 20) * np.sin(fx * x + fy * y + rng.uniform(0, 2 * np.pi))
    return 128 + out


def _pair() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(left, right, object mask): the object at TRUE_D in front of a background at 0.6 px, rendered so
    that left(x) = right(x - d) exactly."""
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    x0, y0, x1, y1 = BOX
    obj = (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)
    left = np.where(obj, _texture(xs, ys, 1), _texture(xs, ys, 2))
    # the right image: at (x, y) it shows what the left shows at x + d (the object shifted by its d)
    xr = xs + TRUE_D
    obj_r = (xr >= x0) & (xr <= x1) & (ys >= y0) & (ys <= y1)
    right = np.where(obj_r, _texture(xr, ys, 1), _texture(xs + 0.6, ys, 2))
    return left.astype(np.float32), right.astype(np.float32), obj


def _rays(vs: np.ndarray, us: np.ndarray) -> np.ndarray:
    return np.stack([us, vs, np.ones(us.size)], -1) @ np.linalg.inv(K).T


def test_a_region_locked_to_a_whole_pixel_is_refined_to_its_true_disparity():
    left, right, obj = _pair()
    ref = RegionDisparity(left, right, FB, RegionDisparityConfig(), K=K)
    x0, y0, x1, y1 = BOX
    vs, us = np.nonzero(obj)
    assert ref.match(vs, us, 2.0) == pytest.approx(TRUE_D, abs=0.03)
    # the points SGBM locked at 2.0 px (and a spread it measured: kept, by the ratio) move along their rays
    pts = _rays(vs, us) * (FB / np.where(us % 2 == 0, 2.0, 2.1))[:, None]
    out = ref(obj[y0 : y1 + 1, x0 : x1 + 1], (x0, y0), pts)
    assert out is not None
    ratio = pts[:, 2] / out[:, 2]  # each point's new disparity over its old: one ratio for the region
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-9)
    d0 = np.median(FB / pts[:, 2])  # SGBM's median
    assert ratio[0] == pytest.approx(TRUE_D / d0, abs=0.03 / d0)
    np.testing.assert_allclose(np.cross(out, pts), 0.0, atol=1e-9)  # the same rays


def test_a_refined_disparity_below_the_matchers_floor_is_refused():
    """The background lies at 0.6 px; SGBM (minDisparity 1) put it at its floor, 1.0. Matched as a region
    it is 0.6, but the refiner of a matcher that searched no lower keeps SGBM's points: such a region may
    be a boat merged with the shore behind it."""
    left, right, obj = _pair()
    band = np.zeros_like(obj)
    band[5:30, 20:220] = True  # background only, above the object
    vs, us = np.nonzero(band)
    free = RegionDisparity(left, right, FB, RegionDisparityConfig())
    assert free.match(vs, us, 1.0) == pytest.approx(0.6, abs=0.03)
    floored = RegionDisparity(left, right, FB, RegionDisparityConfig(), min_disparity=1)
    assert floored.match(vs, us, 1.0) is None
    assert floored.match(*np.nonzero(obj), 2.0) == pytest.approx(TRUE_D, abs=0.03)  # above it: refined


def test_a_best_match_beyond_the_span_keeps_sgbm_points():
    left, right, obj = _pair()
    ref = RegionDisparity(left, right, FB, RegionDisparityConfig(span_px=0.5))
    vs, us = np.nonzero(obj)
    assert ref.match(vs, us, 4.0) is None  # the true 2.35 is outside 3.5-4.5
    pts = _rays(vs, us) * (FB / 4.0)
    x0, y0, x1, y1 = BOX
    assert ref(obj[y0 : y1 + 1, x0 : x1 + 1], (x0, y0), pts) is None


def test_a_region_without_points_is_measured_about_its_contact_depth():
    left, right, obj = _pair()
    ref = RegionDisparity(left, right, FB, RegionDisparityConfig(), K=K)
    x0, y0, x1, y1 = BOX
    pts = ref.points_of(obj[y0 : y1 + 1, x0 : x1 + 1], (x0, y0), FB / 2.0)  # the contact says 2.0 px
    assert pts is not None and pts.shape == (RegionDisparityConfig().max_pixels, 3)  # an even sample
    assert np.median(pts[:, 2]) == pytest.approx(FB / TRUE_D, rel=0.015)
    assert RegionDisparity(left, right, FB, RegionDisparityConfig()).points_of(obj, (0, 0), 10.0) is None


def test_labels_in_another_frame_are_matched_through_the_pixel_map():
    """Labels mapped back to a raw image (here: shifted 5 px right, 3 down from the rectified one)."""
    left, right, obj = _pair()
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    pixel_map = (xs - 5, ys - 3)  # raw (u, v) -> rectified (u - 5, v - 3)
    ref = RegionDisparity(left, right, FB, RegionDisparityConfig(ring_px=0), pixel_map=pixel_map)
    x0, y0, x1, y1 = BOX
    region = obj[y0 : y1 + 1, x0 : x1 + 1]
    pts = _rays(*np.nonzero(obj)) * (FB / 2.0)
    out = ref(region, (x0 + 5, y0 + 3), pts)
    assert out is not None and FB / np.median(out[:, 2]) == pytest.approx(TRUE_D, abs=0.03)


def test_the_navigator_measures_a_region_from_refined_points():
    """Through the navigator: an obstacle on the water whose SGBM points are locked at 2.0 px is ranged at
    its true disparity with the refiner, at SGBM's without."""
    left, right, obj = _pair()
    labels = np.full((H, W), Label.WATER, np.uint8)
    labels[: H // 2 - 20] = Label.SKY
    labels[obj] = Label.OBSTACLE
    vs, us = np.mgrid[0:H, 0:W]
    points = _rays(vs.ravel(), us.ravel()).reshape(H, W, 3) * (FB / 2.0)
    points[~obj] = np.nan
    plane = Plane.horizontal(2.0)
    ref = RegionDisparity(left, right, FB, RegionDisparityConfig(), K=K)
    got = {}
    for name, refine in (("sgbm", None), ("refined", ref)):
        out = Navigator().update(
            labels,
            labels == Label.OBSTACLE,
            plane=plane,
            K=K,
            min_area=10,
            evidence=Evidence("disparity", points=points, refine=refine),
        )
        (o,) = out.obstacles
        assert o.evidence == "disparity"
        got[name] = o.distance_m
    assert got["refined"] / got["sgbm"] == pytest.approx(2.0 / TRUE_D, rel=0.02)


def test_evidence_of_a_band_keeps_the_rows_place():
    ev = Evidence("disparity", points=np.zeros((10, 4, 3)), refine=None, row0=2)
    band = ev.band(3, 7)
    assert band.points is not None and band.points.shape[0] == 4 and band.row0 == 5
    lidar = Evidence("lidar", uv=np.array([[1.0, 5.0]]), xyz=np.ones((1, 3))).band(3, 7)
    assert lidar.uv is not None and lidar.uv[0, 1] == 2.0 and lidar.row0 == 3


def test_config_refuses_bad_values():
    for bad in (
        {"step_px": 0.0},
        {"span_px": 0.01},
        {"span_px": float("nan")},
        {"ring_px": -1},
        {"max_pixels": 4},
    ):
        with pytest.raises(ConfigError, match="refine_ranges"):
            RegionDisparityConfig(**bad)


@pytest.mark.slow
def test_on_the_simulator_refined_ranges_are_nearer_the_truth():
    """The simulator's harbour (two seeds, 20 frames each, 640x480; a 0.12 m baseline: 1-3 px of disparity
    at 15-50 m): the median relative range error of the obstacles matched to a true instance within 50 m,
    with and without (SGBM's locked disparities: 5.5 % -> 3.7 % in the benchmark)."""
    from waterseg.navigation.truth import instance_ranges, match_obstacles
    from waterseg.sim import Simulator, create_config
    from waterseg.stereo import StereoWaterSegmenter, create_pipeline_config
    from waterseg.types import Frame

    errors = {}
    for enabled in (False, True):
        e = []
        for seed in (901, 902):
            cfg = create_config("harbour-day", frames=20, seed=seed)
            cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=640, height=480))
            sim = Simulator(cfg)
            pc = create_pipeline_config(
                "waterseg",
                rwps={"nominal_height": cfg.camera.height_above_water},
                refine_ranges={"enabled": enabled},
            )
            seg = StereoWaterSegmenter(sim.calibration, pc)
            for i in range(20):
                f = sim.frame(i)
                res = seg.step(Frame(f.left, f.right))
                ids = [k for k, v in f.instance_info.items() if v.in_water]
                truth = instance_ranges(f.instances, f.depth, sim.K, f.plane, ids, 30)
                match = match_obstacles(res.obstacles, res.labels, f.instances, list(truth))
                e += [
                    abs(o.distance_m - truth[match[o.id]]) / truth[match[o.id]]
                    for o in res.obstacles
                    if o.id in match and o.distance_m is not None and truth[match[o.id]] < 50
                ]
            seg.close()
        assert len(e) >= 50
        errors[enabled] = float(np.median(e))
    assert errors[True] < 0.8 * errors[False]
    assert errors[True] < 0.05


def test_regions_refined_together_are_refined_as_each_alone():
    """refine_many (one gather for all the regions, then each one's costs) gives every region the points
    one call for it alone gives, bit for bit, and None where that gives None."""
    rng = np.random.default_rng(11)
    h, w = 60, 120
    left = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    right = np.roll(left, -3, axis=1)  # a 3 px disparity everywhere (the wrapped edge is noise)
    ref = RegionDisparity(left, right, FB, RegionDisparityConfig())
    items = []
    for x0, y0, d in ((5, 5, 3.1), (40, 20, 2.9), (80, 35, 3.3), (0, 0, 3.0), (100, 50, 8.0)):
        region = np.zeros((12, 18), bool)
        region[2:10, 3:15] = True
        n = int(region.sum())
        z = np.full(n, FB / d, np.float32)
        pts = np.stack([np.ones(n, np.float32), np.ones(n, np.float32), z], -1)
        items.append((region, (x0, y0), pts))
    alone = [ref(*item) for item in items]
    together = ref.refine_many(items)
    assert any(a is not None for a in alone)
    for a, t in zip(alone, together, strict=True):
        assert (a is None) == (t is None)
        if a is not None:
            np.testing.assert_array_equal(a, t)
    assert ref.refine_many([]) == [] and ref.match_many([]) == []
