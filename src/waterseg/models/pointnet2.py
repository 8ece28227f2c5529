"""PointNet++ segmentation in pure torch (Qi et al. 2017), batched over frames with a validity mask.

Shapes: xyz (B, N, 3), features (B, N, C) or None, valid (B, N) bool (padding points are False).
Set abstraction: farthest point sampling over the valid points -> k nearest valid neighbours (optionally
limited to a ball radius: neighbours beyond it are replaced by the nearest one, as ball query pads) ->
shared MLP on [relative xyz, features] -> max pool. Feature propagation: inverse-distance weighted
interpolation from the 3 nearest coarse points, concatenated with the skip features, shared MLP.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import nn

__all__ = [
    "FeaturePropagation",
    "PointNet2Seg",
    "SetAbstraction",
    "farthest_point_sample",
    "index_points",
    "knn_group",
]


def index_points(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """points (B, N, C), idx (B, ...) long -> (B, ..., C)."""
    b = points.shape[0]
    flat = idx.reshape(b, -1)
    out = torch.gather(points, 1, flat.unsqueeze(-1).expand(-1, -1, points.shape[-1]))
    return out.reshape(*idx.shape, points.shape[-1])


@torch.no_grad()
def farthest_point_sample(xyz: torch.Tensor, npoint: int, valid: torch.Tensor | None = None) -> torch.Tensor:
    """(B, npoint) indices of farthest point sampling over the valid points, starting from the first valid
    point (deterministic). Frames with fewer valid points than npoint repeat their points."""
    b, n, _ = xyz.shape
    device = xyz.device
    if valid is None:
        valid = torch.ones(b, n, dtype=torch.bool, device=device)
    # invalid points start at -1: the running minimum with a squared distance (>= 0) keeps them there,
    # so they are never picked while a valid point is left
    dist = torch.full((b, n), float("inf"), device=device, dtype=xyz.dtype).masked_fill(~valid, -1.0)
    first = torch.argmax(valid.to(torch.int8), dim=1)  # index of the first valid point (0 if none)
    picked = []
    cur = first
    diff = torch.empty_like(xyz)
    gidx = torch.empty(b, 1, 3, dtype=torch.long, device=device)
    for _ in range(npoint):
        picked.append(cur)
        centre = torch.gather(xyz, 1, gidx.copy_(cur.view(b, 1, 1).expand(b, 1, 3)))
        torch.sub(xyz, centre, out=diff)
        dist = torch.minimum(dist, diff.square_().sum(-1))
        cur = torch.argmax(dist, dim=1)
    return torch.stack(picked, 1)


def _sq_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B, M, N) squared distances |a_i - b_j|^2 by one batched matrix product (clamped at 0)."""
    aa = (a * a).sum(-1, keepdim=True)
    bb = (b * b).sum(-1).unsqueeze(1)
    return torch.baddbmm(aa + bb, a, b.transpose(1, 2), alpha=-2.0).clamp_min_(0.0)


def knn_group(
    query: torch.Tensor,
    xyz: torch.Tensor,
    k: int,
    valid: torch.Tensor | None = None,
    radius: float | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices (B, M, k) of the k nearest valid points of ``xyz`` (B, N, 3) to each query (B, M, 3), and
    their squared distances. With ``radius``, neighbours beyond it are replaced by the nearest one."""
    d = _sq_dist(query, xyz)  # (B, M, N)
    if valid is not None and not bool(valid.all()):
        d = d.masked_fill(~valid.unsqueeze(1), float("inf"))
    k = min(k, xyz.shape[1])
    dist, idx = torch.topk(d, k, dim=-1, largest=False, sorted=True)
    if radius is not None:
        far = dist > radius * radius
        idx = torch.where(far, idx[..., :1].expand_as(idx), idx)
        dist = torch.where(far, dist[..., :1].expand_as(dist), dist)
    return idx, dist


def _mlp(channels: Sequence[int], dim: int = 2) -> nn.Sequential:
    conv = nn.Conv2d if dim == 2 else nn.Conv1d
    bn = nn.BatchNorm2d if dim == 2 else nn.BatchNorm1d
    layers: list[nn.Module] = []
    for cin, cout in itertools.pairwise(channels):
        layers += [conv(cin, cout, 1, bias=False), bn(cout), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    #: farthest point sampling runs over at most about this many (evenly spaced) points; 0 = all
    fps_candidates = 2048

    def __init__(
        self, npoint: int, k: int, in_channels: int, mlp: Sequence[int], radius: float | None = None
    ):
        super().__init__()
        self.npoint, self.k, self.radius = npoint, k, radius
        self.mlp = _mlp([in_channels + 3, *mlp])
        self.out_channels = mlp[-1]

    @torch.no_grad()
    def neighbourhoods(self, xyz: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(centre indices (B, M), their k nearest points (B, M, k)): geometry only, no learned part."""
        n = xyz.shape[1]
        npoint = min(self.npoint, n)
        step = max(n // self.fps_candidates, 1) if self.fps_candidates else 1
        if step > 1:  # FPS over an evenly spaced subset: the centres only need to cover the scene
            centre_idx = farthest_point_sample(xyz[:, ::step], npoint, valid[:, ::step]) * step
        else:
            centre_idx = farthest_point_sample(xyz, npoint, valid)
        idx, _ = knn_group(index_points(xyz, centre_idx), xyz, self.k, valid, self.radius)
        return centre_idx, idx

    def forward(
        self,
        xyz: torch.Tensor,
        features: torch.Tensor | None,
        valid: torch.Tensor,
        nbr: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        centre_idx, idx = nbr if nbr is not None else self.neighbourhoods(xyz, valid)
        centres = index_points(xyz, centre_idx)  # (B, M, 3)
        centre_valid = torch.gather(valid, 1, centre_idx)
        grouped = index_points(xyz, idx) - centres.unsqueeze(2)  # (B, M, k, 3)
        if features is not None:
            grouped = torch.cat([grouped, index_points(features, idx)], dim=-1)
        x = self.mlp(grouped.permute(0, 3, 1, 2))  # (B, C, M, k)
        x = x.max(dim=-1).values.transpose(1, 2)  # (B, M, C)
        return centres, x * centre_valid.unsqueeze(-1), centre_valid


class FeaturePropagation(nn.Module):
    def __init__(self, in_channels: int, mlp: Sequence[int]):
        super().__init__()
        self.mlp = _mlp([in_channels, *mlp], dim=1)
        self.out_channels = mlp[-1]

    def forward(
        self,
        xyz_fine: torch.Tensor,
        xyz_coarse: torch.Tensor,
        feat_fine: torch.Tensor | None,
        feat_coarse: torch.Tensor,
        valid_coarse: torch.Tensor,
        nbr: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        idx, d2 = nbr if nbr is not None else knn_group(xyz_fine, xyz_coarse, 3, valid_coarse)
        w = 1.0 / (d2.clamp_min(0) + 1e-8)
        w = torch.where(torch.isfinite(d2), w, torch.zeros_like(w))
        w = w / w.sum(-1, keepdim=True).clamp_min(1e-12)
        interp = (index_points(feat_coarse, idx) * w.unsqueeze(-1)).sum(2)  # (B, N, C)
        x = interp if feat_fine is None else torch.cat([feat_fine, interp], dim=-1)
        return self.mlp(x.transpose(1, 2)).transpose(1, 2)


class PointNet2Seg(nn.Module):
    """Per-point features F3D (B, N, feature_dim) and logits O3D (B, N, classes).

    levels: (npoint, k, mlp) per set-abstraction level; the decoder mirrors them."""

    def __init__(
        self,
        in_channels: int,
        classes: int = 2,
        levels: Sequence[tuple[int, int, Sequence[int]]] = (
            (1024, 32, (32, 32, 64)),
            (256, 32, (64, 64, 128)),
            (64, 32, (128, 128, 256)),
        ),
        feature_dim: int = 64,
        radii: Sequence[float | None] | None = None,
        dropout: float = 0.5,
    ) -> None:
        super().__init__()
        self.in_channels = in_channels
        radii = list(radii) if radii is not None else [None] * len(levels)
        self.sa = nn.ModuleList()
        chans = [in_channels]
        c = in_channels
        for (npoint, k, mlp), r in zip(levels, radii, strict=True):
            sa = SetAbstraction(npoint, k, c, mlp, r)
            self.sa.append(sa)
            c = sa.out_channels
            chans.append(c)
        self.fp = nn.ModuleList()
        for i in range(len(levels), 0, -1):
            skip = chans[i - 1]
            out = feature_dim if i == 1 else max(chans[i - 1], feature_dim)
            fp = FeaturePropagation(c + skip, (max(c, out), out))
            self.fp.append(fp)
            c = out
        self.feature_dim = c
        self.head = nn.Sequential(nn.Dropout(dropout), nn.Linear(c, classes))

    @torch.no_grad()
    def neighbourhoods(self, xyz: torch.Tensor, valid: torch.Tensor) -> list[torch.Tensor]:
        """Every index the network gathers through, from the points alone (no learned part): per
        set-abstraction level its centres and their k nearest points, then per propagation level the 3
        nearest coarse points of each fine point and their squared distances. The order of
        :meth:`forward`'s ``nbr``: a split graph computes these outside (waterseg.lidar.neighbourhoods)."""
        out: list[torch.Tensor] = []
        levels = [(xyz, valid)]
        for sa in self.sa:
            assert isinstance(sa, SetAbstraction)
            x, v = levels[-1]
            centre_idx, idx = sa.neighbourhoods(x, v)
            out += [centre_idx, idx]
            levels.append((index_points(x, centre_idx), torch.gather(v, 1, centre_idx)))
        for j in range(len(self.fp)):
            (x_f, _v_f), (x_c, v_c) = levels[-2 - j], levels[-1 - j]
            out += list(knn_group(x_f, x_c, 3, v_c))
        return out

    def forward(
        self,
        xyz: torch.Tensor,
        features: torch.Tensor | None,
        valid: torch.Tensor,
        nbr: Sequence[torch.Tensor] | None = None,
    ) -> dict[str, torch.Tensor]:
        """Per-point features and logits; ``nbr``: the :meth:`neighbourhoods` computed before (None: here)."""
        levels = [(xyz, features, valid)]
        for i, sa in enumerate(self.sa):
            x, f, v = levels[-1]
            levels.append(sa(x, f, v, (nbr[2 * i], nbr[2 * i + 1]) if nbr is not None else None))
        x_c, f_c, v_c = levels[-1]
        off = 2 * len(self.sa)
        for j, fp in enumerate(self.fp):
            x_f, f_f, v_f = levels[-2 - j]
            pair = (nbr[off + 2 * j], nbr[off + 2 * j + 1]) if nbr is not None else None
            f_c = fp(x_f, x_c, f_f, f_c, v_c, pair)
            x_c, v_c = x_f, v_f
        assert f_c is not None
        f_c = f_c * valid.unsqueeze(-1)
        return {"features": f_c, "logits": self.head(f_c)}
