"""The point branch's indices in numpy: what the CM network gathers through, computed from the points
alone (no learned part), for the ONNX split graph (``waterseg export onnx --model cm-unet``).

The exported network takes these as inputs: per PointNet++ set-abstraction level the farthest-point
centres and their k nearest points, per feature-propagation level the 3 nearest coarse points and their
squared distances, and the two scatter index maps (the nearest point at each feature-map pixel, and the
same densified by the refinement's dilation). Each function mirrors its torch twin in
:mod:`waterseg.models.pointnet2` / :mod:`waterseg.models.projection` step by step (float32 arithmetic, the
same tie rules), so onnxruntime with these indices gives torch's probabilities (the parity test checks
it on real KITTI scans). Sorting, top-k and the farthest-point loop stay here, outside the graph: they do
not export cleanly (an in-place copy per FPS step, data-dependent loops).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

__all__ = ["cm_neighbourhoods", "dilate_index", "farthest_point_sample", "knn", "scatter_index"]


def farthest_point_sample(xyz: np.ndarray, npoint: int, valid: np.ndarray) -> np.ndarray:
    """(npoint,) indices: farthest point sampling over the valid points from the first valid one
    (invalid points start at -1, so they are never picked while a valid one is left)."""
    xyz = np.asarray(xyz, np.float32)
    dist = np.where(valid, np.float32(np.inf), np.float32(-1.0)).astype(np.float32)
    cur = int(np.argmax(valid))
    picked = np.empty(npoint, np.int64)
    for i in range(npoint):
        picked[i] = cur
        diff = xyz - xyz[cur]
        dist = np.minimum(dist, np.square(diff).sum(-1, dtype=np.float32))
        cur = int(np.argmax(dist))
    return picked


#: extra candidates a k-d tree query fetches, re-ranked by the torch twin's arithmetic (so near-ties at the
#: k-th place fall the same way)
_SPARE = 4


def _sq_dist(q: np.ndarray, x: np.ndarray) -> np.ndarray:
    """|a|^2 + |b|^2 - 2 a.b, clamped at 0, in float32: the torch twin's formula (q (M, 3), x (M, K, 3))."""
    d = (q * q).sum(-1, keepdims=True) + (x * x).sum(-1) - np.float32(2.0) * np.einsum("mc,mkc->mk", q, x)
    return np.maximum(d, np.float32(0.0))


def knn(query: np.ndarray, xyz: np.ndarray, k: int, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, k) indices of the k nearest valid points of ``xyz`` to each query, nearest first (ties: lower
    index), and their squared distances by the torch twin's formula. A k-d tree over the valid points
    finds k + 4 candidates, which are re-ranked by that formula; with fewer valid points than k, a brute
    force search pads with invalid points (infinite distance), as torch's top-k does."""
    q = np.asarray(query, np.float32)
    x = np.asarray(xyz, np.float32)
    valid = np.asarray(valid, bool)
    k = min(k, x.shape[0])
    vidx = np.flatnonzero(valid)
    if vidx.size < k:
        d = _sq_dist(q, np.broadcast_to(x, (q.shape[0], *x.shape)))
        d[:, ~valid] = np.inf
        cand = np.broadcast_to(np.arange(x.shape[0]), d.shape)
    else:
        kk = min(k + _SPARE, vidx.size)
        _, nn = cKDTree(x[vidx]).query(q, k=kk)
        cand = vidx[np.asarray(nn).reshape(q.shape[0], kk)]
        d = _sq_dist(q, x[cand])
    order = np.lexsort((cand, d), axis=1)[:, :k]  # by distance, then index
    return np.take_along_axis(cand, order, 1).astype(np.int64), np.take_along_axis(d, order, 1).astype(
        np.float32
    )


def _depth_order(depth: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(order, rank): the points by (depth, index), invalid last, and each point's place in that order."""
    d = np.where(valid, depth, np.inf)
    order = np.argsort(d, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return order, rank


def scatter_index(
    pixels: np.ndarray, depth: np.ndarray, valid: np.ndarray, size: tuple[int, int]
) -> np.ndarray:
    """(H, W) index of the nearest valid point at each pixel (ties: lower index), -1 where none."""
    w, h = size
    n = depth.shape[0]
    order, rank = _depth_order(depth, valid)
    key = np.where(valid, rank, n)
    flat = np.clip(pixels[:, 1], 0, h - 1) * w + np.clip(pixels[:, 0], 0, w - 1)
    best = np.full(h * w, n, np.int64)
    np.minimum.at(best, flat, key)
    return np.append(order, -1)[best].reshape(h, w)


def dilate_index(index: np.ndarray, depth: np.ndarray, valid: np.ndarray, radius: int) -> np.ndarray:
    """Empty pixels (-1) take the nearest-depth point of the (2 radius + 1)^2 window; hit pixels keep theirs."""
    if radius <= 0:
        return index
    n = depth.shape[0]
    order, rank = _depth_order(depth, valid)
    key = np.append(rank, n)[np.where(index >= 0, index, n)]
    win = ndimage.minimum_filter(key, size=2 * radius + 1, mode="constant", cval=n)
    filled = np.append(order, -1)[np.minimum(win, n)]
    return np.where(index >= 0, index, filled)


def cm_neighbourhoods(
    points: np.ndarray,
    pixels: np.ndarray,
    valid: np.ndarray,
    image_size: tuple[int, int],
    levels: Sequence[tuple[int, int]],
    image_stride: int,
    dilation: int,
    fps_candidates: int = 2048,
) -> list[np.ndarray]:
    """The exported CM network's index inputs for one frame (batch 1, in its input order): points (N, 3+)
    in the camera frame, pixels (N, 2), valid (N,); ``levels``: (npoint, k) per set-abstraction level;
    image_size (W, H) of the network input."""
    xyz = np.asarray(points[:, :3], np.float32)
    valid = np.asarray(valid, bool)
    out: list[np.ndarray] = []
    lv = [(xyz, valid)]
    for npoint, k in levels:
        x, v = lv[-1]
        n = x.shape[0]
        m = min(npoint, n)
        step = max(n // fps_candidates, 1) if fps_candidates else 1
        centres = farthest_point_sample(x[::step], m, v[::step]) * step
        idx, _ = knn(x[centres], x, k, v)
        out += [centres[None], idx[None]]
        lv.append((x[centres], v[centres]))
    for j in range(len(levels)):
        (x_f, _), (x_c, v_c) = lv[-2 - j], lv[-1 - j]
        idx, d2 = knn(x_f, x_c, 3, v_c)
        out += [idx[None], d2[None]]
    w, h = image_size
    s = image_stride
    hs, ws = -(-h // s), -(-w // s)
    pix = pixels // s if s > 1 else pixels
    depth = np.asarray(points[:, 2], np.float32)
    idx = scatter_index(pix, depth, valid, (ws, hs))
    out += [idx[None], dilate_index(idx, depth, valid, dilation)[None]]
    return out
