"""The stereo plane corrected at the obstacles' waterlines: the offset's geometry, its measurement on a
scene whose water disparity reads low, what it leaves out, its smoothing, and the stereo pipeline on the
simulator."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from waterseg.navigation.waterline import (
    GAIN,
    MAX_OFFSET_PX,
    MIN_CONTACTS,
    WaterlineCorrection,
    offset_plane,
    waterline_offset,
)
from waterseg.types import Plane

F, B = 457.0, 0.12
FB = F * B
W, H = 320, 240
K = np.array([[F, 0.0, (W - 1) / 2], [0.0, F, (H - 1) / 2], [0.0, 0.0, 1.0]])


def _plane(pitch_deg: float = 2.0, roll_deg: float = 1.0, height: float = 2.0) -> Plane:
    p, r = np.radians(pitch_deg), np.radians(roll_deg)
    n = np.array([np.sin(r), -np.cos(r) * np.cos(p), np.cos(r) * np.sin(p)])
    return Plane(n / np.linalg.norm(n), height)


def _disparity(plane: Plane, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    r = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    return -FB * (r @ plane.normal) / plane.d


def _rays() -> np.ndarray:
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    return np.stack([uu, vv, np.ones_like(uu)], -1) @ np.linalg.inv(K).T


def _scene(plane: Plane, wall_rows: tuple[int, int] = (190, 205), water_bias: float = -0.25):
    """(obstacles, water, points): a wall standing on ``plane`` across the image, its bottom row
    ``wall_rows[1] - 1``, its points at the depth of its water contact; the water below it with its
    disparity read ``water_bias`` px off; nothing above."""
    rays = _rays()
    d_water = (
        _disparity(plane, *np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))) + water_bias
    )
    obstacles = np.zeros((H, W), bool)
    obstacles[wall_rows[0] : wall_rows[1]] = True
    water = np.zeros((H, W), bool)
    water[wall_rows[1] :] = True
    z = np.full((H, W), np.nan)
    z[water] = FB / d_water[water]
    # the wall: every pixel at the depth of its column's contact (the boundary under its bottom row)
    contact_v = wall_rows[1] - 0.5
    z_contact = FB / _disparity(plane, np.arange(W, dtype=float), np.full(W, contact_v))
    z[obstacles] = np.broadcast_to(z_contact, (H, W))[obstacles]
    return obstacles, water, rays * z[..., None]


def test_offset_plane_raises_the_disparity_of_every_pixel_by_the_offset():
    plane = _plane()
    u = np.array([0.0, 100.0, 319.0, 160.0])
    v = np.array([239.0, 180.0, 200.0, 130.0])
    moved = offset_plane(plane, 0.3, FB)
    np.testing.assert_allclose(_disparity(moved, u, v), _disparity(plane, u, v) + 0.3, atol=1e-9)
    assert offset_plane(plane, 0.0, FB) is plane
    # back again
    back = offset_plane(moved, -0.3, FB)
    np.testing.assert_allclose(back.normal, plane.normal, atol=1e-12)
    assert back.d == pytest.approx(plane.d, abs=1e-12)


def test_a_plane_fitted_to_water_read_low_is_brought_back_to_the_waterline():
    true = _plane()
    fitted = offset_plane(true, -0.25, FB)  # what a uniform low bias of the water's disparity fits
    obstacles, water, points = _scene(true)
    got = waterline_offset(obstacles, water, points, fitted, K, FB, min_disparity=1.0)
    assert got is not None
    offset, columns = got
    assert columns == W
    assert offset == pytest.approx(0.25, abs=1e-6)
    corrected = offset_plane(fitted, offset, FB)
    assert np.degrees(corrected.angle_to(true)) < 1e-4
    assert corrected.d == pytest.approx(true.d, abs=1e-6)
    # the fitted plane's range at the waterline reads long; the corrected one's is right
    r = np.linalg.inv(K) @ np.array([160.0, 204.5, 1.0])
    depth = [-p.d / (r @ p.normal) for p in (true, fitted, corrected)]
    assert depth[1] > 1.05 * depth[0]
    assert depth[2] == pytest.approx(depth[0], rel=1e-6)


def test_contacts_the_matcher_cannot_measure_and_reflections_are_left_out():
    true = _plane()
    obstacles, water, points = _scene(true)
    # a minimum disparity above every contact's: nothing to measure
    assert waterline_offset(obstacles, water, points, true, K, FB, min_disparity=10.0) is None
    # a reflection: the wall's points pushed far under the plane in most columns are not its bottom's;
    # the columns left measure the offset alone
    mirrored = points.copy()
    cols = np.arange(W) >= MIN_CONTACTS + 5
    below = obstacles & cols[None, :]
    mirrored[below] = points[below] - 1.0 * true.normal  # 1 m under the plane
    got = waterline_offset(obstacles, water, mirrored, offset_plane(true, -0.2, FB), K, FB, 1.0)
    assert got is not None and got[1] == MIN_CONTACTS + 5
    assert got[0] == pytest.approx(0.2, abs=1e-6)
    # too few contact columns: no measurement
    few = obstacles & (np.arange(W) < MIN_CONTACTS - 1)[None, :]
    assert waterline_offset(few, water, points, true, K, FB, 1.0) is None


def test_the_correction_takes_its_first_measurement_then_smooths_clamps_and_resets():
    true = _plane()
    obstacles, water, points = _scene(true)
    wl = WaterlineCorrection()
    fitted = offset_plane(true, -0.2, FB)
    out = wl.update(obstacles, water, points, fitted, K, FB, 1.0)
    assert wl.frames == 1 and wl.offset_px == pytest.approx(0.2, abs=1e-6)
    assert np.degrees(out.angle_to(true)) < 1e-4
    # a frame reading 0.5: the offset moves GAIN of the way
    wl.update(obstacles, water, points, offset_plane(true, -0.5, FB), K, FB, 1.0)
    assert wl.offset_px == pytest.approx(0.2 + GAIN * 0.3, abs=1e-6)
    # a frame with nothing to measure keeps it, and corrects its plane by it
    kept = wl.offset_px
    out = wl.update(np.zeros_like(obstacles), water, points, fitted, K, FB, 1.0)
    assert wl.offset_px == kept and wl.frames == 2
    assert out == offset_plane(fitted, kept, FB)
    # a plane further off than MAX_OFFSET_PX at every contact: not a bias; nothing measured
    wl.reset()
    assert wl.offset_px == 0.0 and wl.frames == 0
    wl.update(obstacles, water, points, offset_plane(true, -1.5 * MAX_OFFSET_PX, FB), K, FB, 1.0)
    assert wl.offset_px == 0.0 and wl.frames == 0


def test_a_fitted_plane_updates_the_offset_a_kept_one_takes_it_and_an_assumed_one_its_frames_own():
    true = _plane()
    obstacles, water, points = _scene(true)
    wl = WaterlineCorrection()
    args = (obstacles, water, points)
    fitted = wl.plane_for("fit", *args, offset_plane(true, -0.2, FB), K, FB, 1.0)
    assert wl.frames == 1 and np.degrees(fitted.angle_to(true)) < 1e-4
    assert wl.last_plane is fitted
    # a kept fit: the stored offset, whatever this frame's contacts say, and no update
    kept = offset_plane(true, -0.5, FB)
    out = wl.plane_for("previous", *args, kept, K, FB, 1.0)
    assert out == offset_plane(kept, wl.offset_px, FB) and wl.frames == 1
    # a nominal or assumed plane (no reflection bias; its error is this frame's attitude): its own frame's
    # measurement, and the stored offset untouched
    for source in ("nominal", "hint"):
        assumed = offset_plane(true, 0.4, FB)
        out = wl.plane_for(source, *args, assumed, K, FB, 1.0)
        assert np.degrees(out.angle_to(true)) < 1e-4
        assert wl.frames == 1 and wl.offset_px == pytest.approx(0.2, abs=1e-6)
        # nothing to measure: as it is
        assert wl.plane_for(source, np.zeros_like(obstacles), water, points, assumed, K, FB, 1.0) is assumed
    # no points: a fit takes the stored offset, an assumed plane stays
    assert wl.plane_for("fit", obstacles, water, None, kept, K, FB, 1.0) == offset_plane(
        kept, wl.offset_px, FB
    )
    assert wl.plane_for("nominal", obstacles, water, None, kept, K, FB, 1.0) is kept


def _range_error(plane: Plane, truth: Plane, Kc: np.ndarray, rows: np.ndarray, u: float) -> np.ndarray:
    Ki = np.linalg.inv(Kc)
    out = []
    for v in rows:
        r = Ki @ np.array([u, v, 1.0])
        out.append((-plane.d / (r @ plane.normal)) / (-truth.d / (r @ truth.normal)) - 1.0)
    return np.asarray(out)


@pytest.mark.slow
def test_the_stereo_pipeline_ranges_its_outputs_on_the_corrected_plane():
    from waterseg import StereoWaterSegmenter
    from waterseg.sim import Simulator, create_config
    from waterseg.stereo import create_pipeline_config

    cfg = create_config("harbour-day", frames=6, seed=901)
    cfg = dataclasses.replace(
        cfg,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(cfg.camera, width=640, height=480),
    )
    sim = Simulator(cfg)
    frames = [sim.frame(i) for i in range(6)]
    pcfg = create_pipeline_config("waterseg", rwps={"nominal_height": cfg.camera.height_above_water})
    seg = StereoWaterSegmenter(frames[0].calibration, pcfg)
    off = StereoWaterSegmenter(
        frames[0].calibration,
        dataclasses.replace(
            pcfg, navigation=dataclasses.replace(pcfg.navigation, waterline_correction=False)
        ),
    )
    fb = float(frames[0].calibration.rectified.K[0, 0] * frames[0].calibration.baseline)
    Kc = frames[0].calibration.rectified.K
    raw_err, corr_err = [], []
    for f in frames:
        r = seg.segment(f.left, f.right)
        r_off = off.segment(f.left, f.right)
        # the segmentation and the reported plane are RWPS's either way
        np.testing.assert_array_equal(r.labels, r_off.labels)
        assert r.plane == r_off.plane
        assert r.plane is not None and r.free_space is not None
        corrected = seg.navigator.waterline.corrected(r.plane, fb)
        # the free space is the labels' on the corrected plane, the one the correction gave last
        assert seg.navigator.waterline.last_plane == corrected
        again = seg.navigator.free_space(r.labels, corrected, Kc)
        np.testing.assert_array_equal(again.ranges_m, r.free_space.ranges_m)
        rows = np.arange(300, 330)  # about 10-30 m on this boat's plane
        raw_err.append(np.abs(_range_error(r.plane, f.plane, Kc, rows, 320.0)).mean())
        corr_err.append(np.abs(_range_error(corrected, f.plane, Kc, rows, 320.0)).mean())
    assert seg.navigator.waterline.frames >= 3
    assert 0.05 < seg.navigator.waterline.offset_px < MAX_OFFSET_PX
    assert off.navigator.waterline.frames == 0
    # the fitted plane reads ranges long; the corrected one much less
    assert np.mean(corr_err[2:]) < 0.6 * np.mean(raw_err[2:])
    assert off.navigator.waterline.last_plane is None
    seg.reset()
    assert seg.navigator.waterline.frames == 0 and seg.navigator.waterline.last_plane is None
