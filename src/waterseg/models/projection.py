"""2D <-> 3D transfers in torch, matching waterseg.geometry.lidar (gather / scatter_index / scatter dilation).

pixels (B, N, 2) long (u, v) = floor of the projection; valid (B, N) bool; depth (B, N) float.
The nearest point wins each pixel (ties: lower index); the winner map is computed without gradients and
the features are then gathered through it, so scattering is differentiable in the features.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["dilate_index", "gather_image_features", "gather_map", "scatter_features", "scatter_index"]


def gather_image_features(feat: torch.Tensor, pixels: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """2D -> 3D: feat (B, C, H, W), pixels (B, N, 2) -> (B, N, C); invalid points get zeros."""
    b, c, h, w = feat.shape
    u = pixels[..., 0].clamp(0, w - 1)
    v = pixels[..., 1].clamp(0, h - 1)
    flat = (v * w + u).long()  # (B, N)
    out = torch.gather(feat.reshape(b, c, h * w), 2, flat.unsqueeze(1).expand(-1, c, -1))  # (B, C, N)
    return out.transpose(1, 2) * valid.unsqueeze(-1)


@torch.no_grad()
def _depth_rank(depth: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(B, N) rank of each point by (depth, index): 0 = nearest; invalid points rank last."""
    b, n = depth.shape
    d = torch.where(valid, depth, torch.full_like(depth, float("inf")))
    # stable sort by depth keeps lower indices first among equal depths
    order = torch.sort(d, dim=1, stable=True).indices
    rank = torch.empty_like(order)
    rank.scatter_(1, order, torch.arange(n, device=depth.device).expand(b, -1))
    return rank


@torch.no_grad()
def scatter_index(
    pixels: torch.Tensor, depth: torch.Tensor, valid: torch.Tensor, size: tuple[int, int]
) -> torch.Tensor:
    """(B, H, W) long index of the nearest valid point at each pixel, -1 where none. size = (W, H)."""
    w, h = size
    b, n = depth.shape
    rank = _depth_rank(depth, valid)
    key = torch.where(valid, rank, torch.full_like(rank, n))
    flat = (pixels[..., 1].clamp(0, h - 1) * w + pixels[..., 0].clamp(0, w - 1)).long()
    best = torch.full((b, h * w), n, dtype=torch.long, device=depth.device)
    best = best.scatter_reduce(1, flat, key, reduce="amin", include_self=True)
    # rank -> point index
    order = torch.sort(
        torch.where(valid, depth, torch.full_like(depth, float("inf"))), dim=1, stable=True
    ).indices
    order = torch.cat([order, torch.full((b, 1), -1, dtype=torch.long, device=depth.device)], dim=1)
    return torch.gather(order, 1, best).reshape(b, h, w)


@torch.no_grad()
def dilate_index(
    index: torch.Tensor, depth: torch.Tensor, valid: torch.Tensor, radius: int = 1
) -> torch.Tensor:
    """Fill empty pixels (-1) of a scatter index map (B, H, W) with the nearest-depth point in the
    (2 radius + 1)^2 window (as geometry.scatter_index's dilation); occupied pixels keep their point."""
    if radius <= 0:
        return index
    kernel = 2 * radius + 1
    b, h, w = index.shape
    n = depth.shape[1]
    rank = _depth_rank(depth, valid)
    rank_pad = torch.cat([rank, torch.full((b, 1), n, dtype=rank.dtype, device=rank.device)], dim=1)
    idx = torch.where(index >= 0, index, torch.full_like(index, n))
    key = torch.gather(rank_pad, 1, idx.reshape(b, -1)).reshape(b, 1, h, w).float()
    pad = radius
    win = -F.max_pool2d(-key, kernel, stride=1, padding=pad)  # window minimum of the rank
    win = win.reshape(b, -1).long()
    order = torch.sort(
        torch.where(valid, depth, torch.full_like(depth, float("inf"))), dim=1, stable=True
    ).indices
    order = torch.cat([order, torch.full((b, 1), -1, dtype=torch.long, device=depth.device)], dim=1)
    filled = torch.gather(order, 1, win.clamp(max=n)).reshape(b, h, w)
    return torch.where(index >= 0, index, filled)


def gather_map(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """3D -> 2D: values (B, N, C) through an index map (B, H, W) -> (B, C, H, W); zeros where index is -1.
    Differentiable in ``values``."""
    b, n, c = values.shape
    _, h, w = index.shape
    padded = torch.cat([values, values.new_zeros(b, 1, c)], dim=1)
    idx = torch.where(index >= 0, index, torch.full_like(index, n)).reshape(b, -1)
    out = torch.gather(padded, 1, idx.unsqueeze(-1).expand(-1, -1, c))  # (B, HW, C)
    return out.transpose(1, 2).reshape(b, c, h, w)


def scatter_features(
    values: torch.Tensor,
    pixels: torch.Tensor,
    depth: torch.Tensor,
    valid: torch.Tensor,
    size: tuple[int, int],
    dilation: int = 0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """values (B, N, C) -> (B, C, H, W) image of the nearest point's values, and the (B, 1, H, W) occupancy.
    dilation: radius in pixels used to densify (0: none)."""
    idx = scatter_index(pixels, depth, valid, size)
    if dilation > 0:
        idx = dilate_index(idx, depth, valid, dilation)
    return gather_map(values, idx), (idx >= 0).unsqueeze(1).to(values.dtype)
