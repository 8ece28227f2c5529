"""Sparse (LiDAR) points give each pixel of their region a range, and a LiDAR region holding something near
before something far splits into two obstacles, each measured by its own points."""

from __future__ import annotations

import math

import numpy as np
import pytest

from waterseg.classes import Label
from waterseg.navigation import Navigator
from waterseg.navigation.measure import Evidence
from waterseg.navigation.navigator import intrinsics_from_fov
from waterseg.navigation.sparse_ranges import sparse_ranges
from waterseg.types import Plane

W, H = 320, 240
K = intrinsics_from_fov(W, H, 70.0)
PLANE = Plane.horizontal(2.0)  # a level camera 2 m above the water


def _row(r: float) -> float:
    return K[1, 2] + K[1, 1] * 2.0 / r


def _points_on(mask: np.ndarray, depth: float, step: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """(uv, xyz) of a LiDAR-like grid of points on ``mask``'s pixels (every ``step``-th row and column), at
    ``depth`` (camera z)."""
    vs, us = np.nonzero(mask)
    keep = (vs % step == 0) & (us % step == 0)
    vs, us = vs[keep], us[keep]
    uv = np.stack([us, vs], -1).astype(np.float64)
    rays = np.stack([us, vs, np.ones(us.size)], -1) @ np.linalg.inv(K).T
    return uv, rays * depth


def _scene() -> tuple[np.ndarray, np.ndarray]:
    """Debris 8 m out in front of a boat 30 m out, one region in the image; and the labels."""
    labels = np.full((H, W), Label.SKY, np.uint8)
    labels[int(math.ceil(K[1, 2])) :] = Label.WATER
    v_near, v_far = int(round(_row(8.0))), int(round(_row(30.0)))
    boat = np.zeros((H, W), bool)
    boat[v_far - 25 : v_far + 1, 60:200] = True
    debris = np.zeros((H, W), bool)
    debris[v_near - 6 : v_near + 1, 90:130] = True
    debris[v_far : v_near - 6, 100:120] = True  # its top joins the boat in the image
    labels[boat | debris] = Label.OBSTACLE
    return labels, debris


def test_each_pixel_takes_its_own_regions_nearest_point():
    labels, debris = _scene()
    mask = labels == Label.OBSTACLE
    uv_b, xyz_b = _points_on(mask & ~debris, 30.0)
    uv_d, xyz_d = _points_on(debris, 8.0)
    lone = np.zeros((H, W), bool)
    lone[200:210, 10:20] = True  # a region of its own without points
    mask |= lone
    got = sparse_ranges(mask, np.vstack([uv_b, uv_d]), np.vstack([xyz_b, xyz_d]), PLANE, 0.3, 8)
    assert got is not None and got.dtype == np.float32
    assert (got[~mask] == 0).all()
    assert (got[lone] == 0).all()  # its nearest points are another region's: no range
    # the debris' lower part reads its group's range, the boat's far from the debris its own
    v_near = int(round(_row(8.0)))
    assert np.median(got[v_near - 3 : v_near + 1, 95:125]) == pytest.approx(8.0, rel=0.05)
    v_far = int(round(_row(30.0)))
    assert np.median(got[v_far - 20 : v_far - 10, 150:190]) == pytest.approx(30.0, rel=0.05)
    # no point inside the mask: None
    assert sparse_ranges(mask, np.array([[5.0, 5.0]]), np.array([[0.0, 0.0, 3.0]]), PLANE, 0.3, 8) is None


def _debris_evidence() -> tuple[np.ndarray, np.ndarray, Evidence, Evidence]:
    """(labels, obstacle mask, LiDAR evidence on the debris and the boat, on the boat alone) of _scene."""
    labels, debris = _scene()
    mask = labels == Label.OBSTACLE
    uv_b, xyz_b = _points_on(mask & ~debris, 30.0)
    uv_d, xyz_d = _points_on(debris, 8.0)
    both = Evidence("lidar", uv=np.vstack([uv_b, uv_d]), xyz=np.vstack([xyz_b, xyz_d]))
    return labels, mask, both, Evidence("lidar", uv=uv_b, xyz=xyz_b)


def test_a_lidar_region_of_debris_before_a_boat_splits_into_two_measured_obstacles():
    labels, mask, ev, boat_only = _debris_evidence()
    out = Navigator().update(labels, mask, plane=PLANE, K=K, min_area=10, evidence=ev)
    measured = sorted(o.distance_m for o in out.obstacles if o.evidence == "lidar")
    assert len(measured) == 2
    assert measured[0] == pytest.approx(8.0, rel=0.05) and measured[1] == pytest.approx(30.0, rel=0.1)
    # without the debris' points the region stays one, ranged by the boat's
    one = Navigator().update(labels, mask, plane=PLANE, K=K, min_area=10, evidence=boat_only)
    assert len(one.obstacles) == 1


def test_ranges_fall_into_groups_only_where_each_side_has_enough_points():
    from waterseg.navigation.sparse_ranges import _cuts

    near, boat, shore = np.full(10, 14.0), np.linspace(33.0, 37.0, 30), np.full(12, 99.0)
    assert _cuts(np.concatenate([near, boat, shore]), 0.3, 8) == [10, 40]  # debris, boat, shore
    # a hull whose ranges spread evenly, and a few stray far points (a beam past its edge), do not split
    assert _cuts(np.linspace(20.0, 40.0, 60), 0.3, 8) == []
    assert _cuts(np.concatenate([boat, np.full(3, 99.0)]), 0.3, 8) == []
    assert _cuts(np.concatenate([np.full(5, 14.0), boat]), 0.3, 8) == []
    assert _cuts(boat[:10], 0.3, 8) == []


def test_the_sparse_split_is_a_setting():
    from waterseg.errors import ConfigError
    from waterseg.navigation import NavigationConfig

    labels, mask, ev, _ = _debris_evidence()
    off = Navigator(NavigationConfig(sparse_depth_gap=0.0))
    assert len(off.update(labels, mask, plane=PLANE, K=K, min_area=10, evidence=ev).obstacles) == 1
    for bad in (-0.1, float("inf"), float("nan")):
        with pytest.raises(ConfigError, match="sparse_depth_gap"):
            NavigationConfig(sparse_depth_gap=bad)
