"""The simulator's ground truth is exact and self-consistent."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from waterseg.classes import Label
from waterseg.geometry import point_plane_distance, project_lidar, unproject
from waterseg.sim import Simulator, create_config


@pytest.fixture(scope="module")
def harbour():
    return Simulator(create_config("harbour-day", frames=40, seed=7))


@pytest.fixture(scope="module")
def harbour_frame(harbour):
    return harbour.frame(12)


@pytest.mark.slow
def test_horizon_on_water_sky_boundary_open_sea_1280x960():
    cfg = create_config("open-sea", frames=30, seed=11)
    cfg = dataclasses.replace(
        cfg,
        camera=dataclasses.replace(cfg.camera, width=1280, height=960),
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        scene=dataclasses.replace(cfg.scene, hills=False),
    )  # no coast on the horizon
    sim = Simulator(cfg)
    checked = 0
    for index in (3, 17):
        f = sim.frame(index)
        h, w = f.labels.shape
        for u in range(0, w, 4):
            col = f.labels[:, u]
            v_line = float(f.horizon.v_at(float(u)))
            lo, hi = math.floor(v_line) - 4, math.ceil(v_line) + 4
            if lo < 1 or hi >= h - 1:
                continue
            window = col[lo:hi]
            if np.any(window == Label.OBSTACLE):
                continue  # a boat or the coast stands on the horizon here
            first_water = lo + int(np.argmax(window == Label.WATER))
            assert col[first_water - 1] == Label.SKY
            # the boundary between row r-1 (sky) and row r (water) is at r - 0.5
            assert abs((first_water - 0.5) - v_line) <= 1.0, (index, u, first_water, v_line)
            checked += 1
    assert checked > 400


def test_disparity_agrees_with_depth_and_plane(harbour_frame):
    f = harbour_frame
    fx = f.calibration.rectified.fx
    B = f.calibration.baseline
    finite = np.isfinite(f.depth)
    assert np.allclose(f.disparity[finite] * f.depth[finite], fx * B, rtol=1e-5)
    assert np.all(f.disparity[~finite] == 0)
    assert np.all(f.labels[~finite] == Label.SKY)
    water = f.labels == Label.WATER
    v, u = np.nonzero(water)
    pts = unproject(
        np.column_stack([u, v]).astype(float), f.depth[water].astype(float), f.calibration.rectified.K
    )
    dist = point_plane_distance(pts, f.plane)
    assert np.abs(dist).max() < 2e-6 * f.depth[water].max() + 1e-4
    # the disparity of a water pixel is the plane's disparity there
    n, d = f.plane.normal, f.plane.d
    Kinv = np.linalg.inv(f.calibration.rectified.K)
    rays = np.column_stack([u, v, np.ones_like(u)]) @ Kinv.T
    z_plane = -d / (rays @ n)
    assert np.allclose(f.disparity[water], fx * B / z_plane, rtol=1e-4)


def test_plane_horizon_attitude_consistent(harbour, harbour_frame):
    f = harbour_frame
    assert f.plane.d > 0 and abs(np.linalg.norm(f.plane.normal) - 1) < 1e-12
    # the true attitude is the vessel's roll and pitch (camera mounted level) and height above water
    m = harbour.config.motion
    t = f.index / m.fps
    T_wb = harbour.body_pose(t)
    up_body = T_wb[:3, :3].T @ [0, 0, 1]
    roll_body = math.atan2(up_body[1], up_body[2])
    pitch_body = math.asin(up_body[0])
    assert f.attitude.roll == pytest.approx(roll_body, abs=1e-9)
    assert f.attitude.pitch == pytest.approx(pitch_body, abs=1e-9)
    assert f.attitude.height == pytest.approx(f.T_world_cam[2, 3], abs=1e-9)
    # the horizon is the vanishing line: directions on the plane project onto it
    K = f.calibration.rectified.K
    n = f.plane.normal
    forward = np.array([0.0, 0.0, 1.0]) - n[2] * n  # forward, projected onto the plane
    side = np.cross(n, forward)
    for s in (-0.5, 0.0, 0.5):
        pt = K @ (forward + s * side)
        dist = f.horizon.signed_distance(np.array([pt[0] / pt[2]]), np.array([pt[1] / pt[2]]))[0]
        assert dist == pytest.approx(0, abs=1e-6)


def test_motion_stays_within_configured_amplitudes(harbour):
    rolls, pitches, heights = [], [], []
    for i in range(0, 40, 4):
        f = harbour.frame(i)
        rolls.append(f.attitude.roll_deg)
        pitches.append(f.attitude.pitch_deg)
        heights.append(f.attitude.height)
    m = harbour.config.motion
    assert max(map(abs, rolls)) <= sum(m.roll_amplitudes_deg) + 1e-6
    assert max(map(abs, pitches)) <= sum(m.pitch_amplitudes_deg) + 1e-6
    assert np.ptp(rolls) > 1.0  # the sea does move the boat
    cam = harbour.config.camera
    assert all(abs(h - cam.height_above_water) < 0.3 for h in heights)


def test_lidar_labels_match_label_map(harbour_frame):
    f = harbour_frame
    assert f.points.dtype == np.float32 and f.points.shape[1] == 4
    assert f.point_labels.shape == (f.points.shape[0],)
    proj = project_lidar(f.points, f.lidar_calibration)
    v, u = proj.pixels[proj.valid, 1], proj.pixels[proj.valid, 0]
    z = proj.depth[proj.valid]
    labels_pt = f.point_labels[proj.valid]
    h, w = f.labels.shape
    inner = (u > 0) & (u < w - 1) & (v > 0) & (v < h - 1)
    # not occluded: the image sees the same surface at that pixel; away from label edges
    same_depth = np.abs(f.depth[v, u] - z) < 0.02 * z + 0.1
    patch = np.stack(
        [
            f.labels[np.clip(v + dv, 0, h - 1), np.clip(u + du, 0, w - 1)]
            for dv in (-1, 0, 1)
            for du in (-1, 0, 1)
        ]
    )
    uniform = np.all(patch == patch[0], axis=0)
    ok = inner & same_depth & uniform
    assert ok.sum() > 500
    assert np.array_equal(labels_pt[ok], f.labels[v[ok], u[ok]])
    assert set(np.unique(f.point_labels)) <= {Label.OBSTACLE, Label.WATER}
    # point instances agree with the instance map too
    inst_pt = f.point_instances[proj.valid]
    assert np.array_equal(inst_pt[ok], f.instances[v[ok], u[ok]] * (labels_pt[ok] == Label.OBSTACLE))


def test_water_returns_are_few_and_configurable():
    def water_fraction(**lidar):
        cfg = create_config("harbour-day", frames=5, seed=4)
        cfg = dataclasses.replace(
            cfg,
            camera=dataclasses.replace(cfg.camera, width=160, height=120),
            lidar=dataclasses.replace(cfg.lidar, **lidar),
        )
        f = Simulator(cfg).frame(2)
        return float((f.point_labels == Label.WATER).mean()), f

    base, _f = water_fraction()
    assert 0.0 < base < 0.15
    more, _ = water_fraction(water_return_prob=0.05, near_shore_return_prob=0.6)
    none, g = water_fraction(water_return_prob=0.0, near_shore_return_prob=0.0, steep_return_prob=0.0)
    assert more > 2 * base
    assert none == 0.0 and g.points.shape[0] > 0


def test_static_and_dynamic_obstacles_and_boxes(harbour_frame):
    f = harbour_frame
    kinds = {info.kind for info in f.instance_info.values()}
    assert {"quay", "building", "boat", "buoy"} <= kinds
    dyn = f.dynamic_mask
    assert dyn.any() and np.all(f.labels[dyn] == Label.OBSTACLE)
    static_obstacle = (f.labels == Label.OBSTACLE) & ~dyn
    assert static_obstacle.any()
    assert f.obstacles, "expected visible in-water obstacles"
    for box in f.obstacles:
        info = f.instance_info[box.id]
        assert info.in_water and box.kind == info.kind and box.dynamic == info.dynamic
        sub = f.instances[box.y0 : box.y1 + 1, box.x0 : box.x1 + 1] == box.id
        assert sub.sum() == box.area == (f.instances == box.id).sum()
        assert sub[0].any() and sub[-1].any() and sub[:, 0].any() and sub[:, -1].any()  # tight box


def test_water_edge(harbour_frame):
    f = harbour_frame
    _h, w = f.labels.shape
    edge = f.water_edge
    assert edge.shape == (w,)
    in_water_ids = [i for i, info in f.instance_info.items() if info.in_water]
    waterlike = (f.labels == Label.WATER) | np.isin(f.instances, in_water_ids)
    for u in range(0, w, 7):
        if np.isnan(edge[u]):
            assert not waterlike[-1, u]
            continue
        r = int(edge[u])
        assert waterlike[r:, u].all()
        assert r == 0 or not waterlike[r - 1, u]
    polys = f.water_edge_polylines()
    assert polys and all(p.shape[1] == 2 for p in polys)
    # every per-column edge point lies within ~1 px of the simplified polyline (Douglas-Peucker, eps 1)
    for p in polys:
        us = np.arange(int(p[0, 0]), int(p[-1, 0]) + 1)
        pts = np.column_stack([us, edge[us]])
        a, b = p[:-1], p[1:]
        ab = b - a
        t = np.clip(
            ((pts[:, None, :] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1
        )
        closest = a[None] + t[..., None] * ab[None]
        dist = (
            np.linalg.norm(pts[:, None, :] - closest, axis=-1).min(axis=1)
            if len(p) > 1
            else np.zeros(len(us))
        )
        assert dist.max() <= 1.5
