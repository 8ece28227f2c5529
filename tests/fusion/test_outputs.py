"""Connected obstacles, ranges on the water plane, the water edge and the bird's-eye view."""

from __future__ import annotations

import numpy as np
import pytest

from waterseg import Label, Plane
from waterseg.fusion import connected_obstacles, ground_range, water_edge
from waterseg.geometry.bev import BEVConfig, bev_grid, plane_grid_pixels
from waterseg.geometry.horizon import horizon_from_plane

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
LEVEL = Plane(np.array([0.0, -1.0, 0.0]), 2.0)  # camera 2 m above level water


def test_connected_obstacles_boxes_areas_order_and_distance():
    m = np.zeros((480, 640), bool)
    m[300:340, 100:150] = True  # 2000 px, bottom row 339
    m[250:260, 400:410] = True  # 100 px
    m[10, 10] = True  # below min_area
    obs = connected_obstacles(m, min_area=30, plane=LEVEL, K=K)
    assert [o.id for o in obs] == [1, 2]
    assert obs[0].box == (100, 300, 149, 339) and obs[0].area == 2000
    assert obs[1].box == (400, 250, 409, 259) and obs[1].area == 100
    # bottom centre (u = 125, v = 339): the ray meets the plane at depth 2 * 500 / 99, lateral (125-320)/500 z
    z = 2.0 * 500 / (339 - 240)
    x = (125 - 320) / 500 * z
    assert obs[0].distance_m == pytest.approx(np.hypot(z, x), rel=1e-9)
    assert connected_obstacles(m, min_area=30)[0].distance_m is None
    d = obs[0].as_dict()
    assert d["box"] == [100, 300, 149, 339] and isinstance(d["distance_m"], float)


def test_ground_range_above_horizon_is_nan():
    r = ground_range(np.array([320.0, 320.0]), np.array([100.0, 440.0]), LEVEL, K)
    assert np.isnan(r[0])
    assert r[1] == pytest.approx(2.0 * 500 / 200)


def test_water_edge_connected_to_bottom():
    w = np.zeros((10, 6), bool)
    w[6:, :] = True
    w[3:, 2] = True  # column 2 reaches higher
    w[0:2, 4] = True  # an island not connected to the bottom is ignored
    w[:, 5] = False  # no water in the last column
    np.testing.assert_array_equal(water_edge(w), [6, 6, 3, 6, 6, -1])
    assert (water_edge(np.zeros((4, 4), bool)) == -1).all()


def test_bev_level_camera_geometry():
    cfg = BEVConfig(forward_m=30.0, lateral_m=10.0, resolution_m=0.5)
    uv, ok = plane_grid_pixels(LEVEL, K, cfg)
    assert uv.shape == (60, 40, 2) and ok.all()
    # cell of row r lies (60 - 0.5 - r) * 0.5 m ahead; pick 10.25 m ahead, lateral +0.25 m (col 20)
    r = 60 - 0.5 - 10.25 / 0.5
    assert r == int(r)
    u, v = uv[int(r), 20]
    assert v == pytest.approx(240 + 500 * 2.0 / 10.25)
    assert u == pytest.approx(320 + 500 * 0.25 / 10.25)
    labels = np.full((480, 640), Label.OBSTACLE, np.uint8)
    hz = horizon_from_plane(LEVEL, K)
    vv = np.arange(480)[:, None] * np.ones((1, 640))
    labels[hz.signed_distance(np.arange(640)[None, :] * np.ones((480, 1)), vv) > 0] = Label.WATER
    g = bev_grid(labels, LEVEL, K, cfg)
    assert g.cells.shape == (60, 40)
    ahead = (60 - 0.5 - np.arange(60)) * 0.5
    visible = 240 + 500 * 2.0 / ahead < 480  # nearer than ~4.2 m the plane is below the image
    assert (g.cells[visible, 20] == Label.WATER).all()  # straight ahead: water all the way
    assert (g.cells[~visible, 20] == 255).all()
    # near cells far to the side are outside the field of view: unknown
    assert g.cells[-1, 0] == 255


def test_bev_tilted_plane_is_still_metric():
    # roll the camera: the grid is defined on the plane, so the far-ahead cell still projects near the centre
    from waterseg.geometry.horizon import plane_from_attitude
    from waterseg.types import Attitude

    plane = plane_from_attitude(Attitude.from_degrees(5.0, 0.0, 2.0))
    uv, ok = plane_grid_pixels(plane, K, BEVConfig(forward_m=40.0, lateral_m=0.2, resolution_m=0.2))
    assert ok.all()
    u_far, v_far = uv[0, 0]
    assert abs(u_far - 320) < 10 and v_far > 240


def test_contact_is_the_median_column_of_each_region_s_lowest_row_on_water():
    """Each region's contact (its lowest pixel row with water right below it, the median column of that
    row, the mean of the two middle ones where even) against a plain per-region reference."""
    from waterseg.fusion.outputs import obstacle_components

    rng = np.random.default_rng(3)
    for _ in range(20):
        obstacle = rng.random((40, 60)) < 0.35
        water = ~obstacle & (rng.random((40, 60)) < 0.7)
        found, comps = obstacle_components(obstacle, min_area=1, water=water, connectivity=4)
        below = np.zeros_like(water)
        below[:-1] = water[1:]
        for o in found:
            vs, us = np.nonzero((comps == o.id) & below)
            if not vs.size:
                assert o.contact is None
                continue
            row = vs.max()
            assert o.contact == (float(np.median(us[vs == row])), float(row))
