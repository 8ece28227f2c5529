"""Plug-in 2D networks: input (B, C, H, W) features -> (B, classes, H, W) logits.

- ``unet``: the CM paper's UNet: residual blocks (two 3x3 conv + BN + ReLU with a shortcut), 2x2
  stride-2 convolutions down, 2x2 stride-2 transposed convolutions up, skip concatenation.
- ``fcn``: FCN-8s style head on a segmentation_models_pytorch encoder (1x1 scores at strides 8, 16, 32,
  upsampled and summed).
- ``deeplabv3plus``: segmentation_models_pytorch's DeepLabV3+.
- ``smp-unet``: segmentation_models_pytorch's UNet (other encoders).

``encoder_weights``: None (random, the default), a local file (a state dict of the encoder, loaded with
``weights_only=True``) or "imagenet" (downloaded by segmentation_models_pytorch: online users only).
Inputs of any size are padded to a multiple of the network's stride and cropped back.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from waterseg.errors import ConfigError, DataError

__all__ = ["FCN", "NETS_2D", "ResUNet", "create_net2d"]


class ResBlock(nn.Module):
    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(cin, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(True),
            nn.Conv2d(cout, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
        )
        self.short = (
            nn.Identity()
            if cin == cout
            else nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout))
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.body(x) + self.short(x))


class ResUNet(nn.Module):
    def __init__(
        self, in_channels: int, classes: int = 2, widths: Sequence[int] = (32, 64, 128, 256)
    ) -> None:
        super().__init__()
        self.stride = 2 ** (len(widths) - 1)
        self.stem = ResBlock(in_channels, widths[0])
        self.down = nn.ModuleList()
        self.enc = nn.ModuleList()
        for a, b in itertools.pairwise(widths):
            self.down.append(
                nn.Sequential(nn.Conv2d(a, a, 2, stride=2, bias=False), nn.BatchNorm2d(a), nn.ReLU(True))
            )
            self.enc.append(ResBlock(a, b))
        self.up = nn.ModuleList()
        self.dec = nn.ModuleList()
        for a, b in zip(widths[::-1][:-1], widths[::-1][1:], strict=True):
            self.up.append(
                nn.Sequential(
                    nn.ConvTranspose2d(a, b, 2, stride=2, bias=False), nn.BatchNorm2d(b), nn.ReLU(True)
                )
            )
            self.dec.append(ResBlock(2 * b, b))
        self.head = nn.Conv2d(widths[0], classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = [self.stem(x)]
        y = skips[0]
        for down, enc in zip(self.down, self.enc, strict=True):
            y = enc(down(y))
            skips.append(y)
        for up, dec, skip in zip(self.up, self.dec, skips[-2::-1], strict=True):
            y = dec(torch.cat([up(y), skip], 1))
        return self.head(y)


class FCN(nn.Module):
    """FCN-8s head on an smp encoder."""

    def __init__(
        self,
        in_channels: int,
        classes: int = 2,
        encoder_name: str = "resnet18",
        encoder_weights: str | None = None,
    ):
        super().__init__()
        from segmentation_models_pytorch.encoders import get_encoder

        self.encoder = get_encoder(encoder_name, in_channels=in_channels, depth=5, weights=encoder_weights)
        ch = self.encoder.out_channels
        self.score = nn.ModuleList([nn.Conv2d(ch[i], classes, 1) for i in (3, 4, 5)])
        self.stride = 32

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feats = self.encoder(x)
        s8, s16, s32 = (conv(feats[i]) for conv, i in zip(self.score, (3, 4, 5), strict=True))
        y = F.interpolate(s32, size=s16.shape[-2:], mode="bilinear", align_corners=False) + s16
        y = F.interpolate(y, size=s8.shape[-2:], mode="bilinear", align_corners=False) + s8
        return F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)


class _SMP(nn.Module):
    def __init__(
        self, arch: str, in_channels: int, classes: int, encoder_name: str, encoder_weights: str | None
    ):
        super().__init__()
        import segmentation_models_pytorch as smp

        cls = {"deeplabv3plus": smp.DeepLabV3Plus, "smp-unet": smp.Unet}[arch]
        self.net = cls(
            encoder_name=encoder_name,
            encoder_weights=encoder_weights,
            in_channels=in_channels,
            classes=classes,
        )
        self.encoder = self.net.encoder
        self.stride = 32 if arch == "smp-unet" else 16

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class _Padded(nn.Module):
    """Pad the input to a multiple of the inner network's stride, crop the output back."""

    def __init__(self, inner: nn.Module) -> None:
        super().__init__()
        self.inner = inner

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = int(getattr(self.inner, "stride", 1))
        h, w = x.shape[-2:]
        ph, pw = (-h) % s, (-w) % s
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph), mode="replicate")
        return self.inner(x)[..., :h, :w]


NETS_2D = ("unet", "fcn", "deeplabv3plus", "smp-unet")


def _load_encoder_weights(model: nn.Module, path: str) -> None:
    p = Path(path).expanduser()
    if not p.is_file():
        raise DataError("encoder weights file not found", p)
    try:
        state = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise DataError(f"cannot read encoder weights: {exc}", p) from None
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    encoder = getattr(model, "encoder", None)
    if encoder is None:
        raise ConfigError("this 2D network has no pretrained encoder to load weights into")
    if not isinstance(state, dict):
        raise DataError("expected a state dict of the encoder", p)
    own = encoder.state_dict()
    matched = {k: v for k, v in state.items() if k in own and getattr(v, "shape", None) == own[k].shape}
    if not matched:
        raise DataError(f"no encoder weights matched (keys such as {list(state)[:3]})", p)
    own.update(matched)
    nn.Module.load_state_dict(encoder, own)


def create_net2d(
    name: str,
    in_channels: int,
    classes: int = 2,
    encoder_name: str = "resnet18",
    encoder_weights: str | None = None,
    widths: Sequence[int] = (32, 64, 128, 256),
) -> nn.Module:
    if name not in NETS_2D:
        raise ConfigError(f"unknown 2D network {name!r}; choose one of {', '.join(NETS_2D)}")
    local = encoder_weights if encoder_weights not in (None, "imagenet") else None
    smp_weights = "imagenet" if encoder_weights == "imagenet" else None
    if name == "unet":
        if encoder_weights is not None:
            raise ConfigError("the paper's UNet has no pretrained encoder; use smp-unet for encoder weights")
        inner: nn.Module = ResUNet(in_channels, classes, widths)
    elif name == "fcn":
        inner = FCN(in_channels, classes, encoder_name, smp_weights)
    else:
        inner = _SMP(name, in_channels, classes, encoder_name, smp_weights)
    if local is not None:
        _load_encoder_weights(inner, local)
    return _Padded(inner)
