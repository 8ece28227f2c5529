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

Compiled code where it is installed (the ``onnx`` extra brings both): farthest-point sampling by
``fpsample`` (its vanilla FPS, the same picks as the numpy loop: tested on the real scans), and the k-d
tree queries by ``pykdtree`` (OpenMP threads), else by scipy's ``cKDTree`` on every core. Without them the
numpy loop and a one-thread ``cKDTree`` give the same indices, slower. :func:`index_backends` says which
run.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

try:  # compiled farthest-point sampling (the onnx extra)
    import fpsample as _fpsample
except ImportError:  # pragma: no cover - the numpy loop instead
    _fpsample = None
_PyKDTree: Any
try:  # a k-d tree that queries on OpenMP threads (the onnx extra)
    from pykdtree.kdtree import KDTree as _PyKDTree
except ImportError:  # pragma: no cover - scipy's cKDTree instead
    _PyKDTree = None

__all__ = [
    "cm_neighbourhoods",
    "dilate_index",
    "farthest_point_sample",
    "index_backends",
    "knn",
    "scatter_index",
    "scatter_indices",
]


def index_backends() -> dict[str, str]:
    """What computes the indices in this install: ``fps`` and ``knn``, each a library name."""
    return {
        "fps": "fpsample" if _fpsample is not None else "numpy",
        "knn": "pykdtree" if _PyKDTree is not None else "scipy cKDTree",
    }


def farthest_point_sample(
    xyz: np.ndarray, npoint: int, valid: np.ndarray, compiled: bool = True
) -> np.ndarray:
    """(npoint,) indices: farthest point sampling over the valid points from the first valid one
    (invalid points start at -1, so they are never picked while a valid one is left). ``compiled``:
    fpsample where it is installed (the valid points' own FPS, mapped back: the same picks), the numpy
    loop otherwise and where fewer points are valid than are asked for (the loop's repeats)."""
    xyz = np.asarray(xyz, np.float32)
    valid = np.asarray(valid, bool)
    vidx = np.flatnonzero(valid)
    if compiled and _fpsample is not None and 0 < npoint <= vidx.size:
        sub = np.ascontiguousarray(xyz[vidx, :3])
        return vidx[np.asarray(_fpsample.fps_sampling(sub, npoint, start_idx=0), np.int64)]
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
#: k-th place fall the same way); on the real KITTI scans 1 already agreed with torch as well as 4 did
_SPARE = 2


def _sq_dist(q: np.ndarray, x: np.ndarray, cand: np.ndarray | None = None) -> np.ndarray:
    """|a|^2 + |b|^2 - 2 a.b, clamped at 0, in float32: the torch twin's formula, from queries q (M, 3) to
    x (M, K, 3), or to the points x (N, 3) named by ``cand`` (M, K)."""
    xt = np.moveaxis(x, -1, 0) if cand is None else x.T  # per coordinate
    qt = q.T[:, :, None]
    x0 = xt[0] if cand is None else xt[0][cand]  # (M, K)
    xx, dot = x0 * x0, qt[0] * x0
    for c in (1, 2):  # the same sums as (x * x).sum(-1) and an einsum, without their generic loops
        xc = xt[c] if cand is None else xt[c][cand]
        xx += xc * xc
        dot += qt[c] * xc
    qq = q[:, 0] * q[:, 0]  # (q * q).sum(-1) as numpy sums three terms, in their order
    qq += q[:, 1] * q[:, 1]
    qq += q[:, 2] * q[:, 2]
    d = qq[:, None] + xx
    d -= np.float32(2.0) * dot
    return np.maximum(d, np.float32(0.0), out=d)


def _rank(cand: np.ndarray, d: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The first k of each row by (distance, index): one sort of int64 keys (a non-negative float32's bits
    order as the float does, inf last), the same order as a lexsort."""
    key = (np.ascontiguousarray(d, np.float32).view(np.int32).astype(np.int64) << 32) | cand
    key.sort(axis=1)
    key = key[:, :k]
    return key & 0xFFFFFFFF, (key >> 32).astype(np.int32).view(np.float32)


def _tree_query(points: np.ndarray, query: np.ndarray, k: int, threads: bool) -> np.ndarray:
    """(M, k) indices of the k nearest of ``points`` by a k-d tree (pykdtree's OpenMP threads, or cKDTree
    on every core; ``threads=False``: cKDTree on one)."""
    if threads and _PyKDTree is not None:
        _, nn = _PyKDTree(points).query(query, k=k)
        return np.asarray(nn, np.int64).reshape(query.shape[0], k)
    _, nn = cKDTree(points).query(query, k=k, workers=-1 if threads else 1)
    return np.asarray(nn, np.int64).reshape(query.shape[0], k)


def knn(
    query: np.ndarray, xyz: np.ndarray, k: int, valid: np.ndarray, threads: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """(M, k) indices of the k nearest valid points of ``xyz`` to each query, nearest first (ties: lower
    index), and their squared distances by the torch twin's formula. A k-d tree over the valid points
    finds k + 2 candidates, which are re-ranked by that formula; with fewer valid points than k, a brute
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
        cand = vidx[_tree_query(np.ascontiguousarray(x[vidx]), q, kk, threads)]
        d = _sq_dist(q, x, cand)
    return _rank(cand, d, k)


def _depth_order(depth: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(order, rank): the points by (depth, index), invalid last, and each point's place in that order.
    One sort of int64 keys (a float32's bits made to order as the float does, then the index): the order
    of a stable argsort of the depths (-0 as 0, NaN after inf), six times faster."""
    d = np.where(valid, np.asarray(depth, np.float32), np.float32(np.inf)) + np.float32(0.0)  # -0 -> +0
    d[np.isnan(d)] = np.float32(np.nan)  # one NaN, after inf, as argsort puts every NaN
    bits = d.view(np.int32)
    bits = np.where(bits < 0, bits ^ np.int32(0x7FFFFFFF), bits).astype(np.int64)  # negatives in order
    key = (bits << 32) | np.arange(d.size, dtype=np.int64)
    key.sort()
    order = key & 0xFFFFFFFF
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return order, rank


def _pixel_keys(pixels: np.ndarray, rank: np.ndarray, valid: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W) int32 rank (in the depth order) of the nearest valid point at each pixel, n where none."""
    w, h = size
    n = rank.shape[0]
    key = np.where(valid, rank, n).astype(np.int32)
    flat = np.clip(pixels[:, 1], 0, h - 1) * w + np.clip(pixels[:, 0], 0, w - 1)
    best = np.full(h * w, n, np.int32)
    np.minimum.at(best, flat, key)
    return best.reshape(h, w)


def _dilate_keys(keys: np.ndarray, n: int, radius: int) -> np.ndarray:
    """Empty pixels (n) take the window's least key: a grey erosion (float32 holds every key below 2^24
    exactly; beyond that scipy's minimum filter)."""
    size = 2 * radius + 1
    if n < 2**24:
        win = cv2.erode(
            keys.astype(np.float32),
            np.ones((size, size), np.uint8),
            borderType=cv2.BORDER_CONSTANT,
            borderValue=float(n),
        ).astype(np.int32)
    else:  # pragma: no cover - clouds of 16M points
        win = ndimage.minimum_filter(keys, size=size, mode="constant", cval=n)
    return np.where(keys < n, keys, win)


def scatter_indices(
    pixels: np.ndarray, depth: np.ndarray, valid: np.ndarray, size: tuple[int, int], radius: int
) -> tuple[np.ndarray, np.ndarray]:
    """(index, dilated), each (H, W): the nearest valid point at each pixel (ties: lower index; -1 where
    none), and the same with empty pixels given the nearest-depth point of the (2 radius + 1)^2 window
    (hit pixels keep theirs). One depth order serves both."""
    n = depth.shape[0]
    order, rank = _depth_order(depth, valid)
    keys = _pixel_keys(pixels, rank, valid, size)
    lookup = np.append(order, -1)
    index = lookup[keys]
    return index, (lookup[_dilate_keys(keys, n, radius)] if radius > 0 else index)


def scatter_index(
    pixels: np.ndarray, depth: np.ndarray, valid: np.ndarray, size: tuple[int, int]
) -> np.ndarray:
    """(H, W) index of the nearest valid point at each pixel (ties: lower index), -1 where none."""
    return scatter_indices(pixels, depth, valid, size, 0)[0]


def dilate_index(index: np.ndarray, depth: np.ndarray, valid: np.ndarray, radius: int) -> np.ndarray:
    """Empty pixels (-1) take the nearest-depth point of the (2 radius + 1)^2 window; hit pixels keep theirs."""
    if radius <= 0:
        return index
    n = depth.shape[0]
    order, rank = _depth_order(depth, valid)
    keys = np.append(rank, n).astype(np.int32)[np.where(index >= 0, index, n)]
    return np.append(order, -1)[_dilate_keys(keys, n, radius)]


def cm_neighbourhoods(
    points: np.ndarray,
    pixels: np.ndarray,
    valid: np.ndarray,
    image_size: tuple[int, int],
    levels: Sequence[tuple[int, int]],
    image_stride: int,
    dilation: int,
    fps_candidates: int = 2048,
    compiled: bool = True,
) -> list[np.ndarray]:
    """The exported CM network's index inputs for one frame (batch 1, in its input order): points (N, 3+)
    in the camera frame, pixels (N, 2), valid (N,); ``levels``: (npoint, k) per set-abstraction level;
    image_size (W, H) of the network input. ``compiled=False``: the numpy FPS loop and one-thread cKDTree
    queries (the same indices, slower: the benchmarks' reference)."""
    xyz = np.asarray(points[:, :3], np.float32)
    valid = np.asarray(valid, bool)
    out: list[np.ndarray] = []
    lv = [(xyz, valid)]
    for npoint, k in levels:
        x, v = lv[-1]
        n = x.shape[0]
        m = min(npoint, n)
        step = max(n // fps_candidates, 1) if fps_candidates else 1
        centres = farthest_point_sample(x[::step], m, v[::step], compiled) * step
        idx, _ = knn(x[centres], x, k, v, compiled)
        out += [centres[None], idx[None]]
        lv.append((x[centres], v[centres]))
    for j in range(len(levels)):
        (x_f, _), (x_c, v_c) = lv[-2 - j], lv[-1 - j]
        idx, d2 = knn(x_f, x_c, 3, v_c, compiled)
        out += [idx[None], d2[None]]
    w, h = image_size
    s = image_stride
    hs, ws = -(-h // s), -(-w // s)
    pix = pixels // s if s > 1 else pixels
    depth = np.asarray(points[:, 2], np.float32)
    idx, dilated = scatter_indices(pix, depth, valid, (ws, hs), dilation)
    out += [idx[None], dilated[None]]
    return out
