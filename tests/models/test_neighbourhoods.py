"""The CM network's point indices from compiled code (fpsample's FPS, pykdtree's threaded queries, one
OpenCV erosion for the densified scatter) equal the plain numpy / one-thread scipy definitions: on the
real KITTI scans, and on small clouds with invalid points, duplicates and ties."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import realdata_path
from waterseg.lidar import neighbourhoods as nb


def _kitti_clouds(stride: int = 7) -> list[np.ndarray]:
    root = realdata_path("kitti-object", "velodyne")
    return [
        np.fromfile(p, np.float32).reshape(-1, 4)[::stride, :3].copy() for p in sorted(root.glob("*.bin"))
    ]


def _numpy_fps(xyz: np.ndarray, npoint: int, valid: np.ndarray) -> np.ndarray:
    return nb.farthest_point_sample(xyz, npoint, valid, compiled=False)


@pytest.mark.realdata
def test_compiled_fps_picks_the_numpy_loops_points_on_real_scans():
    pytest.importorskip("fpsample")
    for x in _kitti_clouds():
        xs = x[:: max(x.shape[0] // 2048, 1)]
        valid = np.ones(xs.shape[0], bool)
        valid[::11] = False  # every 11th point invalid: it is never picked
        for npoint in (1024, 256, 64):
            got = nb.farthest_point_sample(xs, npoint, valid)
            np.testing.assert_array_equal(got, _numpy_fps(xs, npoint, valid))
            assert valid[got].all() and len(set(got.tolist())) == npoint


def test_fps_falls_back_where_too_few_points_are_valid():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3)).astype(np.float32)
    valid = np.zeros(50, bool)
    valid[[3, 17, 40]] = True
    got = nb.farthest_point_sample(x, 8, valid)
    np.testing.assert_array_equal(got, _numpy_fps(x, 8, valid))
    assert got[0] == 3 and set(got[:3].tolist()) == {3, 17, 40}


def _is_farthest_point_sampling(x: np.ndarray, picked: np.ndarray, valid: np.ndarray) -> bool:
    """Each pick is a valid point at the largest distance from the picks before it (ties allowed)."""
    d = np.where(valid, np.inf, -1.0)
    for i, p in enumerate(picked):
        if i and d[p] != d.max():
            return False
        d = np.minimum(d, np.square(x - x[p]).sum(-1))
    return True


def test_fps_on_a_grid_of_ties():
    # an integer grid: many equal distances. fpsample breaks such exact ties its own way (the numpy loop
    # and torch take the lowest index), so here both must be a farthest point sampling, not the same one;
    # real scans have no exact ties (the test above) and the network's outputs stay equal (test_onnx_cm)
    g = np.stack(np.meshgrid(np.arange(8), np.arange(8), np.arange(4), indexing="ij"), -1)
    x = g.reshape(-1, 3).astype(np.float32)
    valid = np.ones(x.shape[0], bool)
    valid[5::9] = False
    for got in (nb.farthest_point_sample(x, 40, valid), _numpy_fps(x, 40, valid)):
        assert got[0] == 0 and valid[got].all() and len(set(got.tolist())) == 40
        assert _is_farthest_point_sampling(x, got, valid)


def _brute_knn(q: np.ndarray, x: np.ndarray, k: int, valid: np.ndarray) -> np.ndarray:
    d = nb._sq_dist(q, np.broadcast_to(x, (q.shape[0], *x.shape)))
    d[:, ~valid] = np.inf
    order = np.lexsort((np.broadcast_to(np.arange(x.shape[0]), d.shape), d), axis=1)
    return order[:, :k]


def test_knn_threaded_equals_one_thread_and_brute_force():
    rng = np.random.default_rng(1)
    x = (rng.normal(size=(3000, 3)) * 10).astype(np.float32)
    x[100:102] = x[0]  # coincident points (fewer than the spare candidates): ties go to the lower index
    valid = rng.random(3000) > 0.2
    q = x[rng.choice(3000, 300, replace=False)]
    for k in (3, 32):
        a_idx, a_d = nb.knn(q, x, k, valid, threads=True)
        b_idx, b_d = nb.knn(q, x, k, valid, threads=False)
        np.testing.assert_array_equal(a_idx, b_idx)
        np.testing.assert_array_equal(a_d, b_d)
        assert valid[a_idx].all()
        np.testing.assert_array_equal(a_idx, _brute_knn(q, x, k, valid))
        assert np.all(np.diff(a_d, axis=1) >= 0)  # nearest first


def test_knn_pads_with_invalid_points_when_too_few_are_valid():
    x = np.arange(30, dtype=np.float32).reshape(10, 3)
    valid = np.zeros(10, bool)
    valid[[2, 7]] = True
    idx, d = nb.knn(x[:4], x, 3, valid)
    assert set(idx[:, :2].ravel().tolist()) <= {2, 7} and np.isinf(d[:, 2]).all()


def test_rank_is_a_lexsort_by_distance_then_index():
    rng = np.random.default_rng(2)
    cand = rng.integers(0, 50, size=(200, 9))
    d = rng.integers(0, 4, size=(200, 9)).astype(np.float32) * np.float32(0.5)  # many ties
    d[::7, 3] = np.inf
    idx, dist = nb._rank(cand, d, 5)
    order = np.lexsort((cand, d), axis=1)[:, :5]
    np.testing.assert_array_equal(idx, np.take_along_axis(cand, order, 1))
    np.testing.assert_array_equal(dist, np.take_along_axis(d, order, 1))


def test_depth_order_is_a_stable_argsort_of_the_depths():
    """The scatter's depth order (one int64 key sort) is numpy's stable argsort of the depths, invalid
    points last: negative depths, -0 and 0, infinities, NaNs of either sign and ties included."""
    rng = np.random.default_rng(4)
    n = 3000
    depth = rng.normal(5.0, 10.0, n).astype(np.float32)
    for value, count in ((0.0, 40), (-0.0, 40), (np.inf, 10), (-np.inf, 10), (np.nan, 10), (-np.nan, 10)):
        depth[rng.integers(0, n, count)] = value
    depth[rng.integers(0, n, 300)] = depth[rng.integers(0, n, 300)]  # equal depths
    valid = rng.random(n) > 0.2
    order, rank = nb._depth_order(depth, valid)
    np.testing.assert_array_equal(order, np.argsort(np.where(valid, depth, np.inf), kind="stable"))
    np.testing.assert_array_equal(rank[order], np.arange(n))


def _brute_scatter(pixels, depth, valid, size, radius):
    w, h = size
    index = np.full((h, w), -1, np.int64)
    best = np.full((h, w), np.inf)
    for i in range(depth.shape[0]):  # nearest depth wins; ties: the lower index (seen first)
        u, v = np.clip(pixels[i, 0], 0, w - 1), np.clip(pixels[i, 1], 0, h - 1)
        if valid[i] and depth[i] < best[v, u]:
            best[v, u], index[v, u] = depth[i], i
    dilated = index.copy()
    for v, u in zip(*np.nonzero(index < 0), strict=True):
        win = index[max(v - radius, 0) : v + radius + 1, max(u - radius, 0) : u + radius + 1].ravel()
        win = win[win >= 0]
        if win.size:
            dilated[v, u] = win[np.lexsort((win, depth[win]))[0]]
    return index, dilated


def test_scatter_indices_equal_a_brute_force_scatter():
    rng = np.random.default_rng(3)
    n, size = 400, (40, 24)
    pixels = np.stack([rng.integers(-3, 43, n), rng.integers(-2, 26, n)], 1)
    depth = rng.integers(1, 20, n).astype(np.float32)  # many equal depths
    valid = rng.random(n) > 0.1
    for radius in (0, 1, 2):
        index, dilated = nb.scatter_indices(pixels, depth, valid, size, radius)
        ref_index, ref_dilated = _brute_scatter(pixels, depth, valid, size, radius)
        np.testing.assert_array_equal(index, ref_index)
        np.testing.assert_array_equal(dilated, ref_dilated if radius else ref_index)
        np.testing.assert_array_equal(nb.dilate_index(index, depth, valid, radius), dilated)
    np.testing.assert_array_equal(nb.scatter_index(pixels, depth, valid, size), ref_index)


def test_index_backends_name_the_libraries():
    backends = nb.index_backends()
    assert backends["fps"] in ("fpsample", "numpy") and backends["knn"] in ("pykdtree", "scipy cKDTree")
