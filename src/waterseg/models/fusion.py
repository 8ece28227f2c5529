"""Fusion blocks of the CM method.

Image-wise fusion of image features x2 (B, C2, H, W) with scattered 3D features x3 (B, C3, H, W) into
(B, C, H, W): ``max``, ``sum``, ``concat``, ``cbam`` (conv + CBAM attention) and ``cen`` (conv + channel
exchanging, Wang et al. 2020: one BatchNorm per modality; a channel whose |gamma| is below the threshold
takes the other modality's channel; an L1 penalty on the gammas of a designated half of each modality's
channels drives the exchange during training). Conv-CEN is the default.

Prediction fusion (uncertainty-aware): refined 2D = domain weight (2) x spatial weight (B, 2, H, W) over
[O2D, dilated projected O3D]; refined 3D = sigmoid(MLP 4-64-128-64-2 with BN, ReLU, dropout) over
[O2D at the points, O3D] weighting the two. Alternatives for the ablation: max, sum, mean.
"""

from __future__ import annotations

import itertools

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "CBAM",
    "IMAGE_FUSIONS",
    "PREDICTION_FUSIONS",
    "CENFusion",
    "UncertaintyFusion2D",
    "UncertaintyFusion3D",
    "create_image_fusion",
]


def _conv_bn(cin: int, cout: int, k: int = 3) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, padding=k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(True)
    )


class _Align(nn.Module):
    """Both modalities to C channels (1x1 conv), then an elementwise rule."""

    def __init__(self, c2: int, c3: int, out: int, rule: str) -> None:
        super().__init__()
        self.p2 = nn.Conv2d(c2, out, 1)
        self.p3 = nn.Conv2d(c3, out, 1)
        self.rule = rule
        self.out_channels = out

    def forward(self, x2: torch.Tensor, x3: torch.Tensor) -> torch.Tensor:
        a, b = self.p2(x2), self.p3(x3)
        return torch.maximum(a, b) if self.rule == "max" else a + b


class ConcatFusion(nn.Module):
    def __init__(self, c2: int, c3: int, out: int) -> None:
        super().__init__()
        self.conv = _conv_bn(c2 + c3, out, 1)
        self.out_channels = out

    def forward(self, x2: torch.Tensor, x3: torch.Tensor) -> torch.Tensor:
        return self.conv(torch.cat([x2, x3], 1))


class CBAM(nn.Module):
    """Channel attention (shared MLP over avg- and max-pooled) then spatial attention (7x7 conv)."""

    def __init__(self, channels: int, reduction: int = 8) -> None:
        super().__init__()
        hidden = max(channels // reduction, 4)
        self.mlp = nn.Sequential(
            nn.Conv2d(channels, hidden, 1), nn.ReLU(True), nn.Conv2d(hidden, channels, 1)
        )
        self.spatial = nn.Conv2d(2, 1, 7, padding=3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        ca = torch.sigmoid(self.mlp(F.adaptive_avg_pool2d(x, 1)) + self.mlp(F.adaptive_max_pool2d(x, 1)))
        x = x * ca
        sa = torch.sigmoid(self.spatial(torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True)], 1)))
        return x * sa


class CBAMFusion(nn.Module):
    def __init__(self, c2: int, c3: int, out: int) -> None:
        super().__init__()
        self.conv = _conv_bn(c2 + c3, out, 3)
        self.cbam = CBAM(out)
        self.out_channels = out

    def forward(self, x2: torch.Tensor, x3: torch.Tensor) -> torch.Tensor:
        return self.cbam(self.conv(torch.cat([x2, x3], 1)))


class CENFusion(nn.Module):
    """Conv + channel exchanging between the image (m=0) and LiDAR (m=1) branches."""

    def __init__(self, c2: int, c3: int, out: int, threshold: float = 2e-2) -> None:
        super().__init__()
        self.conv = nn.ModuleList(
            [nn.Conv2d(c2, out, 3, padding=1, bias=False), nn.Conv2d(c3, out, 3, padding=1, bias=False)]
        )
        self.bn = nn.ModuleList([nn.BatchNorm2d(out), nn.BatchNorm2d(out)])
        self.threshold = threshold
        self.out_channels = out
        half = out // 2
        # the channels whose gammas get the L1 penalty: the first half of the image's, the second of LiDAR's
        self.register_buffer(
            "sparse_mask",
            torch.stack([torch.arange(out) < half, torch.arange(out) >= half]),
            persistent=False,
        )

    def _gamma(self, m: int) -> torch.Tensor:
        bn = self.bn[m]
        assert isinstance(bn, nn.BatchNorm2d)
        return bn.weight

    def exchange_masks(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(out,) bool per modality: channels that take the other modality's channel."""
        return self._gamma(0).abs() < self.threshold, self._gamma(1).abs() < self.threshold

    def forward(self, x2: torch.Tensor, x3: torch.Tensor) -> torch.Tensor:
        y2 = self.bn[0](self.conv[0](x2))
        y3 = self.bn[1](self.conv[1](x3))
        m2, m3 = self.exchange_masks()
        e2 = torch.where(m2[None, :, None, None], y3, y2)
        e3 = torch.where(m3[None, :, None, None], y2, y3)
        return F.relu(e2) + F.relu(e3)

    def l1_penalty(self) -> torch.Tensor:
        mask: torch.Tensor = self.sparse_mask  # type: ignore[assignment]
        return self._gamma(0).abs()[mask[0]].sum() + self._gamma(1).abs()[mask[1]].sum()


IMAGE_FUSIONS = ("max", "sum", "concat", "cbam", "cen")


def create_image_fusion(name: str, c2: int, c3: int, out: int, cen_threshold: float = 2e-2) -> nn.Module:
    from waterseg.errors import ConfigError

    if name in ("max", "sum"):
        return _Align(c2, c3, out, name)
    if name == "concat":
        return ConcatFusion(c2, c3, out)
    if name == "cbam":
        return CBAMFusion(c2, c3, out)
    if name == "cen":
        return CENFusion(c2, c3, out, cen_threshold)
    raise ConfigError(f"unknown image-wise fusion {name!r}; choose one of {', '.join(IMAGE_FUSIONS)}")


PREDICTION_FUSIONS = ("uncertainty", "max", "sum", "mean")


def _simple(rule: str, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    if rule == "max":
        return torch.maximum(a, b)
    if rule == "sum":
        return a + b
    return (a + b) / 2


class UncertaintyFusion2D(nn.Module):
    """Refined 2D logits from O2D (B, K, H, W) and the dilated projected O3D (B, K, H, W) with its
    occupancy (B, 1, H, W): domain weight (2 learnt values, softmax) x spatial weight (B, 2, H, W)."""

    def __init__(self, classes: int = 2, hidden: int = 16, rule: str = "uncertainty") -> None:
        super().__init__()
        self.rule = rule
        self.domain = nn.Parameter(torch.zeros(2))
        self.spatial = nn.Sequential(
            nn.Conv2d(2 * classes + 1, hidden, 3, padding=1),
            nn.BatchNorm2d(hidden),
            nn.ReLU(True),
            nn.Conv2d(hidden, 2, 1),
        )

    def forward(self, o2d: torch.Tensor, o3d: torch.Tensor, occupancy: torch.Tensor) -> torch.Tensor:
        if self.rule != "uncertainty":
            return torch.where(occupancy > 0, _simple(self.rule, o2d, o3d), o2d)
        wd = torch.softmax(self.domain, 0)
        ws = torch.softmax(self.spatial(torch.cat([o2d, o3d, occupancy], 1)), 1)
        w2 = wd[0] * ws[:, :1]
        w3 = wd[1] * ws[:, 1:] * occupancy
        return (w2 * o2d + w3 * o3d) / (w2 + w3).clamp_min(1e-6)


class UncertaintyFusion3D(nn.Module):
    """Refined 3D logits from O2D at the points (B, N, K) and O3D (B, N, K): weights = sigmoid(MLP)."""

    def __init__(self, classes: int = 2, dropout: float = 0.3, rule: str = "uncertainty") -> None:
        super().__init__()
        self.rule = rule
        dims = [2 * classes, 64, 128, 64]
        layers: list[nn.Module] = []
        for a, b in itertools.pairwise(dims):
            layers += [nn.Linear(a, b), nn.BatchNorm1d(b), nn.ReLU(True), nn.Dropout(dropout)]
        layers.append(nn.Linear(64, 2))
        self.mlp = nn.Sequential(*layers)

    def forward(self, o2d_pts: torch.Tensor, o3d: torch.Tensor) -> torch.Tensor:
        if self.rule != "uncertainty":
            return _simple(self.rule, o2d_pts, o3d)
        b, n, k = o3d.shape
        w = torch.sigmoid(self.mlp(torch.cat([o2d_pts, o3d], -1).reshape(b * n, 2 * k))).reshape(b, n, 2)
        return w[..., :1] * o2d_pts + w[..., 1:] * o3d
