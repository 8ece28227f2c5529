"""The appearance training's config: the recipe (size, epochs, batch, optimiser and schedule, loss, the
horizon prior's dropout and jitter, per-instance weights), its augmentation and its presets."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from waterseg.classes import Label
from waterseg.errors import ConfigError
from waterseg.models.appearance import AppearanceNetConfig

__all__ = [
    "APPEARANCE_PRESETS",
    "BEST_BY",
    "IGNORE",
    "AppearanceAugment",
    "AppearanceTrainConfig",
    "create_appearance_config",
]

IGNORE = int(Label.IGNORE)


@dataclass(frozen=True)
class AppearanceAugment:
    """Probabilities and ranges of each augmentation (0 switches one off). ``plain=True``: only flips, scale
    crops and colour jitter (the baseline recipe)."""

    flip: float = 0.5
    scale: tuple[float, float] = (0.5, 1.0)  # crop side as a share of the image's
    roll_deg: float = 4.0
    colour: float = 0.8
    exposure: float = 0.3
    blur: float = 0.2
    noise: float = 0.3
    jpeg: float = 0.3
    glare: float = 0.15
    fog: float = 0.15
    rain: float = 0.1
    night: float = 0.15
    plain: bool = False
    #: the share of crops that zoom on the band around the water's far edge (where the small boats and buoys
    #: are), their side a ``band_scale`` share of the image's (0: off; the other crops as ``scale``)
    band: float = 0.0
    band_scale: tuple[float, float] = (0.3, 0.6)


#: the validation scores ``best_by`` may name
BEST_BY = ("water_iou", "miou", "f1", "q")


@dataclass(frozen=True)
class AppearanceTrainConfig:
    model: AppearanceNetConfig = field(default_factory=AppearanceNetConfig)
    size: tuple[int, int] = (384, 288)  # (width, height) the network trains at (multiples of 32)
    epochs: int = 25
    batch_size: int = 8
    lr: float = 2e-3
    encoder_lr_scale: float = 1.0
    weight_decay: float = 1e-4
    warmup_epochs: float = 1.0
    loss: str = "ce+focal"  # ce, ce+focal
    focal_gamma: float = 2.0
    focal_weight: float = 1.0
    balance: bool = False  # inverse-log-frequency class weights from the training labels (held-out photos:
    # obstacle recall +0.07, water IoU -0.013, mIoU -0.024; docs/benchmarks.md)
    #: per-instance weights by inverse area (0: off): each pixel of an obstacle on the water (LaRS' dynamic
    #: obstacles, by the proxy of the crop's labels) weighs ``instance_weight x instance_ref_area / its
    #: area``, at least 1 and at most ``instance_max_weight``: a 30-pixel buoy counts, not only the sea
    instance_weight: float = 0.0
    instance_ref_area: float = 1000.0
    instance_max_weight: float = 50.0
    prior_dropout: float = 0.5
    prior_jitter_px: float = 12.0  # at the training height; the prior line moves up to this much
    prior_tilt_deg: float = 2.0
    augment: AppearanceAugment = field(default_factory=AppearanceAugment)
    pretrained: bool = True  # start the encoder from the ImageNet weights
    # a local file instead of the packaged ImageNet weights of model.encoder
    encoder_weights: str | None = None
    #: fine-tune: start the whole network from this appearance checkpoint or exported weights file (the
    #: shipped ``appearance-lite0-fpn.pt``, a ``last.pt``); its model config must equal ``model``
    init_weights: str | None = None
    #: the validation score ``best.pt`` keeps the best of: water_iou, miou, f1 or q (LaRS' mIoU x F1)
    best_by: str = "water_iou"
    #: wall-clock seconds this invocation may train (None: no limit): it stops before an epoch that would
    #: end past it (by the longest epoch so far), and ``--resume`` goes on from there
    time_budget_s: float | None = None
    sim_frames: int = 0  # simulator frames rendered at the start and mixed in
    sim_seed: int = 1000
    #: frames drawn per epoch when the sources are mixed in shares (None: as many as there are frames)
    epoch_frames: int | None = None
    seed: int = 0
    workers: int = 0
    device: str = "auto"

    def __post_init__(self) -> None:
        if self.loss not in ("ce", "ce+focal"):
            raise ConfigError(f"unknown loss {self.loss!r} (ce or ce+focal)")
        if self.size[0] % 32 or self.size[1] % 32 or min(self.size) < 32:
            raise ConfigError(f"size must be multiples of 32, got {self.size}")
        if self.epochs < 1 or self.batch_size < 1:
            raise ConfigError("epochs >= 1 and batch_size >= 1 are required")
        if not 0.0 <= self.prior_dropout <= 1.0:
            raise ConfigError("prior_dropout must lie in [0, 1]")
        if self.epoch_frames is not None and self.epoch_frames < 1:
            raise ConfigError(f"epoch_frames must be at least 1, got {self.epoch_frames}")
        if self.best_by not in BEST_BY:
            raise ConfigError(f"unknown best_by {self.best_by!r} ({', '.join(BEST_BY)})")
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise ConfigError(f"time_budget_s must be a positive number of seconds, got {self.time_budget_s}")
        if self.instance_weight < 0 or self.instance_ref_area <= 0 or self.instance_max_weight < 1:
            raise ConfigError(
                "instance_weight >= 0, instance_ref_area > 0 and instance_max_weight >= 1 are required"
            )


#: "cpu": trains on 2 cores well within an hour on oasis-dev; "baseline": the plain recipe (FPN, plain CE,
#: flips / scale crops / colour jitter, no prior, 25 epochs at 384x288); "paper": full resolution on a GPU;
#: "tiny": seconds, for tests.
APPEARANCE_PRESETS: dict[str, AppearanceTrainConfig] = {
    "cpu": AppearanceTrainConfig(
        model=AppearanceNetConfig(decoder_channels=64),
        batch_size=8,
        encoder_lr_scale=1.0,
        augment=AppearanceAugment(
            scale=(0.6, 1.0),
            roll_deg=3.0,
            colour=0.6,
            exposure=0.2,
            blur=0.15,
            noise=0.2,
            jpeg=0.2,
            glare=0.1,
            fog=0.1,
            rain=0.05,
            night=0.1,
        ),
    ),
    "baseline": AppearanceTrainConfig(
        model=AppearanceNetConfig(decoder_channels=64, prior=False),
        loss="ce",
        balance=False,
        encoder_lr_scale=1.0,
        augment=AppearanceAugment(plain=True),
        prior_dropout=1.0,
    ),
    "paper": AppearanceTrainConfig(
        model=AppearanceNetConfig(decoder_channels=128),
        size=(512, 384),
        epochs=100,
        batch_size=12,
        encoder_lr_scale=1.0,
        sim_frames=1000,
    ),
    "tiny": AppearanceTrainConfig(
        model=AppearanceNetConfig(decoder_channels=64),
        size=(64, 64),
        epochs=2,
        batch_size=2,
        pretrained=False,
    ),
}


def create_appearance_config(
    preset: str = "cpu", base: AppearanceTrainConfig | None = None, **overrides: Any
) -> AppearanceTrainConfig:
    """A preset (or ``base``) with overrides; nested dicts (``model={...}``, ``augment={...}``) override
    nested fields, so ``--set model.decoder=unet`` works as it reads."""
    from waterseg.config import apply_overrides

    if base is None:
        try:
            base = APPEARANCE_PRESETS[preset]
        except KeyError:
            raise ConfigError(
                f"unknown appearance training preset {preset!r}; choose one of {', '.join(APPEARANCE_PRESETS)}"
            ) from None
    return apply_overrides(base, overrides, "appearance training config")
