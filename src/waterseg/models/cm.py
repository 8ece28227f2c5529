"""The camera + LiDAR cross-modality network (CM-UNet / CM-FCN / CM-DeepLabV3+) and its image-only twin.

Inputs (dict): ``image`` (B, 3, H, W) normalised RGB; ``points`` (B, N, 4) x, y, z in the camera frame +
intensity; ``pixels`` (B, N, 2) long floor-projected (u, v); ``valid`` (B, N) bool (real points in the image).
Outputs (dict): ``logits_2d`` O2D and ``logits_2d_refined`` (B, 2, H, W); with the 3D branch also
``logits_3d`` O3D and ``logits_3d_refined`` (B, N, 2). Class 1 is water.

Modules (the ablation switches): A ``image_to_points`` (2D-to-3D: image features F2D carried onto the
points, the enhanced point cloud), B ``point_branch`` (PointNet++ on the points), C ``points_to_image``
(3D-to-2D: F3D and the occupancy scattered into the image and fused with F2D by the image-wise fusion),
D ``refine_2d`` and E ``refine_3d`` (uncertainty-aware prediction fusion).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from waterseg.errors import ConfigError, DataError
from waterseg.models.checkpoint import load_checkpoint
from waterseg.models.fusion import (
    IMAGE_FUSIONS,
    PREDICTION_FUSIONS,
    CENFusion,
    UncertaintyFusion2D,
    UncertaintyFusion3D,
    create_image_fusion,
)
from waterseg.models.nets2d import NETS_2D, create_net2d
from waterseg.models.pointnet2 import PointNet2Seg
from waterseg.models.projection import (
    dilate_index,
    gather_image_features,
    gather_map,
    scatter_features,
    scatter_index,
)

__all__ = ["CMModelConfig", "CMNet", "load_model"]


@dataclass(frozen=True)
class CMModelConfig:
    net2d: str = "unet"
    encoder_name: str = "resnet18"  # fcn / deeplabv3plus / smp-unet
    # None, a local file, "imagenet" (online only), or for encoder_name "tu-efficientnet_lite0" the offline
    # starts "lite0" (ImageNet) / "appearance" (the shipped appearance network's encoder): nets2d.LITE0_STARTS
    encoder_weights: str | None = None
    #: the CM networks: the RGB image (at the image side's resolution) joins the fused features at the 2D
    #: network's input, so a pretrained encoder sees the image it was trained on (its weights for the fused
    #: channels start at zero); implied by a pretrained start
    image_skip: bool = False
    unet_widths: tuple[int, ...] = (32, 64, 128, 256)
    image_features: int = 32  # D_I, channels of F2D
    point_features: int = 64  # channels of F3D
    point_levels: tuple[tuple[int, int, tuple[int, ...]], ...] = (
        (1024, 32, (32, 32, 64)),
        (256, 32, (64, 64, 128)),
        (64, 32, (128, 128, 256)),
    )
    fusion_channels: int = 32
    image_fusion: str = "cen"
    cen_threshold: float = 2e-2
    prediction_fusion: str = "uncertainty"
    dilation: int = 2  # radius (px) that densifies the projected O3D
    # the image side (features, fusion, 2D network, prediction fusion) runs at 1 / image_stride of the
    # input resolution and its logits are upsampled back (CPU presets); 1 = the paper's full resolution
    image_stride: int = 1
    #: extra residual 3x3 layers in the image feature network, dilated 2, 4, 8, ...: widen what each point's
    #: F2D sees beyond the stem's 5x5 window (0: the stem alone)
    image_context: int = 0
    classes: int = 2
    image_to_points: bool = True  # A
    point_branch: bool = True  # B (False: the image-only network)
    points_to_image: bool = True  # C
    refine_2d: bool = True  # D
    refine_3d: bool = True  # E

    def __post_init__(self) -> None:
        if self.net2d not in NETS_2D:
            raise ConfigError(f"unknown 2D network {self.net2d!r}; choose one of {', '.join(NETS_2D)}")
        if self.image_fusion not in IMAGE_FUSIONS:
            raise ConfigError(
                f"unknown image-wise fusion {self.image_fusion!r}; choose one of {', '.join(IMAGE_FUSIONS)}"
            )
        if self.image_stride not in (1, 2, 4):
            raise ConfigError(f"image_stride must be 1, 2 or 4, got {self.image_stride}")
        if not 0 <= self.image_context <= 6:
            raise ConfigError(f"image_context must be in 0..6, got {self.image_context}")
        if self.prediction_fusion not in PREDICTION_FUSIONS:
            raise ConfigError(
                f"unknown prediction fusion {self.prediction_fusion!r}; choose one of {', '.join(PREDICTION_FUSIONS)}"
            )


def _stem(cin: int, cout: int, stride: int = 1, context: int = 0) -> nn.Sequential:
    layers: list[nn.Module] = [
        nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(True),
    ]
    layers += [_Context(cout, 2 ** (i + 1)) for i in range(context)]
    return nn.Sequential(*layers)


class _Context(nn.Module):
    """A residual dilated 3x3 convolution (BN, ReLU): more image context at the same resolution."""

    def __init__(self, c: int, dilation: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c, c, 3, padding=dilation, dilation=dilation, bias=False)
        self.bn = nn.BatchNorm2d(c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.bn(self.conv(x)))


class CMNet(nn.Module):
    def __init__(self, config: CMModelConfig | None = None) -> None:
        super().__init__()
        cfg = config or CMModelConfig()
        self.config = cfg
        self.timings: dict[str, float] | None = None
        k = cfg.classes
        if not cfg.point_branch:  # the image-only network: the 2D network on RGB
            self.net2d = create_net2d(cfg.net2d, 3, k, cfg.encoder_name, cfg.encoder_weights, cfg.unet_widths)
            return
        self.image_net = _stem(3, cfg.image_features, cfg.image_stride, cfg.image_context)
        point_in = 1 + (
            cfg.image_features if cfg.image_to_points else 0
        )  # intensity (+ F2D); xyz is separate
        self.points = PointNet2Seg(point_in, k, cfg.point_levels, cfg.point_features)
        net_in = cfg.image_features
        if cfg.points_to_image:
            self.fusion = create_image_fusion(
                cfg.image_fusion,
                cfg.image_features,
                self.points.feature_dim + 1,
                cfg.fusion_channels,
                cfg.cen_threshold,
            )
            net_in = cfg.fusion_channels
        self.image_skip = cfg.image_skip or cfg.encoder_weights is not None
        self.net2d = create_net2d(
            cfg.net2d,
            net_in + (3 if self.image_skip else 0),
            k,
            cfg.encoder_name,
            cfg.encoder_weights,
            cfg.unet_widths,
            rgb_channels=(0, 3) if self.image_skip else None,
        )
        if cfg.refine_2d:
            self.refine2d = UncertaintyFusion2D(k, rule=cfg.prediction_fusion)
        if cfg.refine_3d:
            self.refine3d = UncertaintyFusion3D(k, rule=cfg.prediction_fusion)

    #: set ``profile = True`` to record each stage's seconds of the last forward in ``timings``
    profile: bool = False

    def _tick(self, name: str, t0: list[float]) -> None:
        if self.profile:
            if self.timings is None:
                self.timings = {}
            now = time.perf_counter()
            self.timings[name] = now - t0[0]
            t0[0] = now

    @property
    def uses_points(self) -> bool:
        return self.config.point_branch

    def cen_modules(self) -> list[CENFusion]:
        return [m for m in self.modules() if isinstance(m, CENFusion)]

    def forward(self, inputs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        cfg = self.config
        image = inputs["image"]
        self.timings = None
        t0 = [time.perf_counter()]
        s = cfg.image_stride
        h, w = image.shape[-2:]
        if not cfg.point_branch:
            x = image if s == 1 else F.avg_pool2d(image, s, ceil_mode=True)
            o2d = self._up(self.net2d(x), h, w)
            self._tick("net2d", t0)
            return {"logits_2d": o2d, "logits_2d_refined": o2d}
        points, pixels, valid = inputs["points"], inputs["pixels"], inputs["valid"]
        f2d = self.image_net(image)
        hs, ws = f2d.shape[-2:]
        pix = pixels if s == 1 else torch.div(pixels, s, rounding_mode="floor")
        self._tick("image_features", t0)
        feats = points[..., 3:4]
        if cfg.image_to_points:
            feats = torch.cat([feats, gather_image_features(f2d, pix, valid)], -1)
        self._tick("2d_to_3d", t0)
        names = self.neighbourhood_names()
        nbr = [inputs[k] for k in names[:-2]] if names[0] in inputs else None
        p = self.points(points[..., :3], feats, valid, nbr)
        f3d, o3d = p["features"], p["logits"]
        self._tick("pointnet2", t0)
        depth = points[..., 2]
        x = f2d
        if cfg.points_to_image:
            if "nb_scatter" in inputs:
                idx = inputs["nb_scatter"]
                proj, occ = gather_map(f3d, idx), (idx >= 0).unsqueeze(1).to(f3d.dtype)
            else:
                proj, occ = scatter_features(f3d, pix, depth, valid, (ws, hs))
            x = self.fusion(f2d, torch.cat([proj, occ], 1))
        if self.image_skip:
            rgb = image if s == 1 else F.avg_pool2d(image, s, ceil_mode=True)
            x = torch.cat([rgb, x], 1)
        self._tick("3d_to_2d_fusion", t0)
        o2d = self.net2d(x)
        self._tick("net2d", t0)
        out = {"logits_3d": o3d}
        refined = o2d
        if cfg.refine_2d:
            if "nb_scatter_dilated" in inputs:
                idx = inputs["nb_scatter_dilated"]
                o3d_img, occ_d = gather_map(o3d, idx), (idx >= 0).unsqueeze(1).to(o3d.dtype)
            else:
                o3d_img, occ_d = scatter_features(o3d, pix, depth, valid, (ws, hs), dilation=cfg.dilation)
            refined = self.refine2d(o2d, o3d_img, occ_d)
        if cfg.refine_3d:
            o2d_pts = gather_image_features(o2d, pix, valid)
            out["logits_3d_refined"] = self.refine3d(o2d_pts, o3d)
        else:
            out["logits_3d_refined"] = o3d
        out["logits_2d"] = self._up(o2d, h, w)
        out["logits_2d_refined"] = self._up(refined, h, w)
        self._tick("prediction_fusion", t0)
        return out

    def neighbourhood_names(self) -> list[str]:
        """The input names of the precomputed indices :meth:`forward` accepts (point branch only): the
        PointNet++ neighbourhoods in :meth:`PointNet2Seg.neighbourhoods`'s order, then the scatter index
        maps (nearest point per feature-map pixel, and with the refinement's dilation)."""
        if not self.config.point_branch:
            return []
        levels = len(self.points.sa)
        names = [f"nb_sa{i}_{k}" for i in range(levels) for k in ("centres", "knn")]
        names += [f"nb_fp{j}_{k}" for j in range(levels) for k in ("idx", "d2")]
        return [*names, "nb_scatter", "nb_scatter_dilated"]

    @torch.no_grad()
    def neighbourhoods(self, inputs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Every index of the point branch, from the points alone (see :meth:`neighbourhood_names`): what a
        split graph computes outside the exported network."""
        cfg = self.config
        if not cfg.point_branch:
            return {}
        image, points, pixels, valid = inputs["image"], inputs["points"], inputs["pixels"], inputs["valid"]
        s = cfg.image_stride
        h, w = image.shape[-2:]
        hs, ws = -(-h // s), -(-w // s)
        pix = pixels if s == 1 else torch.div(pixels, s, rounding_mode="floor")
        depth = points[..., 2]
        values = self.points.neighbourhoods(points[..., :3], valid)
        idx = scatter_index(pix, depth, valid, (ws, hs))
        values += [idx, dilate_index(idx, depth, valid, cfg.dilation) if cfg.dilation > 0 else idx]
        return dict(zip(self.neighbourhood_names(), values, strict=True))

    @staticmethod
    def _up(x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        if x.shape[-2:] == (h, w):
            return x
        return F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False)


def load_model(path: str | Path, device: str = "cpu") -> tuple[CMNet, dict[str, Any]]:
    """A CM network (``train cm`` checkpoint or export) in eval mode on ``device``, and its metadata."""
    from waterseg.config import from_dict

    ck = load_checkpoint(path)
    try:
        cfg = from_dict(CMModelConfig, json.loads(ck["model_config"]))
        if cfg.encoder_weights is not None:  # trained weights follow: no pretrained start to find or load
            cfg = dataclasses.replace(cfg, encoder_weights=None, image_skip=cfg.point_branch)
        model = CMNet(cfg)
        state = {k: v.float() if v.is_floating_point() else v for k, v in ck["model"].items()}
        model.load_state_dict(state)
    except (KeyError, RuntimeError, ValueError, TypeError) as exc:
        raise DataError(f"checkpoint does not fit a CM model: {exc}", Path(path)) from None
    model.to(device).eval()
    meta = json.loads(ck.get("meta", "{}")) if isinstance(ck.get("meta"), str) else {}
    if isinstance(ck.get("train_config"), str):  # a training checkpoint (an export keeps it in meta)
        meta.setdefault("train_config", json.loads(ck["train_config"]))
    return model, meta
