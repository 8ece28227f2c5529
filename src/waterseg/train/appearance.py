"""Training of the learned obstacle / water / sky network (``waterseg train appearance``).

Data: any labelled layout waterseg reads (``oasis``, ``mastr1325``, ``lars``, ``folder``, the simulator's
``sim`` layout), given as ``layout:path`` sources, plus simulator frames rendered once at the start
(``sim_frames``, domain-randomised over the condition presets). Augmentation keeps maritime structure (no
vertical flips, small rolls only): horizontal flips, scale crops, a small roll, colour / exposure jitter,
blur, noise, JPEG, and synthetic glare, fog, rain and night. Loss: cross-entropy + focal loss (ignore
255), class-balanced with ``balance=True`` (more obstacle recall, less water IoU). Optimiser AdamW (the
ImageNet encoder's learning rate scaled by ``encoder_lr_scale``), cosine schedule after a linear warm-up.
Exact resume from ``last.pt`` (data order and augmentation are seeded per epoch and frame), torchrun DDP,
checkpoints of plain tensors only.

The horizon prior channel is trained with dropout: with probability ``prior_dropout`` a frame gets no prior
(zeros), otherwise the horizon its labels imply (:func:`waterseg.appearance.prior.horizon_from_labels`)
moved by a random offset and tilt, so the network learns to use a rough horizon and to work without one.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from waterseg._version import __version__
from waterseg.appearance.prior import prior_map
from waterseg.classes import Label
from waterseg.config import to_dict
from waterseg.errors import ConfigError, DataError
from waterseg.geometry.labels import horizon_from_labels
from waterseg.io import atomic_write_text, dumps_json, truncate_log
from waterseg.metrics.lars import LarsCounts
from waterseg.models.appearance import AppearanceNet, AppearanceNetConfig, load_imagenet_encoder
from waterseg.models.checkpoint import load_checkpoint, save_checkpoint
from waterseg.train._epoch import TimeBudget, train_epoch
from waterseg.train.mix import DataSource, MixSampler, build_pools, parse_source, restore_aspect, split_ids
from waterseg.types import HorizonLine

__all__ = [
    "APPEARANCE_PRESETS",
    "BEST_BY",
    "AppearanceAugment",
    "AppearanceFrames",
    "AppearanceTrainConfig",
    "LabelledImage",
    "appearance_loss",
    "augment_frame",
    "create_appearance_config",
    "load_labelled",
    "render_sim_frames",
    "train_appearance",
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


# -- data ---------------------------------------------------------------------------------------------


@dataclass
class LabelledImage:
    """One training / validation image in memory: (H, W, 3) uint8 RGB, (H, W) uint8 labels."""

    id: str
    image: np.ndarray
    labels: np.ndarray
    group: str = ""  # type / sequence (for per-type scores)
    horizon: HorizonLine | None = None  # the horizon its labels imply (training prior), if any
    source: str = ""  # the data source it came from (its sampling share: waterseg.train.mix)


def load_labelled(
    sources: Sequence[str | tuple[str, str | Path] | DataSource], max_side: int = 640
) -> list[LabelledImage]:
    """Read every labelled frame of ``sources`` into memory, downscaled so the longer side is at most
    ``max_side``: specs ``LAYOUT:PATH[@WEIGHT][?split=..&aspect=W:H&exclude=..]``
    (:func:`waterseg.train.mix.parse_source`), (layout, path) pairs or :class:`DataSource` s. Each source's
    split and exclusions are applied and its aspect restored before anything else. Frames without labels are
    refused."""
    from waterseg.data import open_dataset

    out: list[LabelledImage] = []
    for src in sources:
        if isinstance(src, DataSource):
            source = src
        elif isinstance(src, str):
            source = parse_source(src)
        else:
            source = parse_source(f"{src[0]}:{src[1]}")
        ds = open_dataset(source.layout, Path(source.path))
        keep = split_ids(source)
        excluded = set(source.exclude)
        n = 0
        for rec in ds.records:
            if (keep is not None and rec.id not in keep) or rec.id in excluded:
                continue
            s = ds.load(rec)
            if s.labels is None:
                raise DataError(f"frame {rec.id} has no labels", rec.image)
            image, labels = s.image, s.labels
            if image.shape[:2] != labels.shape:
                image = cv2.resize(image, labels.shape[::-1], interpolation=cv2.INTER_AREA)
            image, labels = restore_aspect(image, labels, source.aspect)
            img, lab = _fit(image, labels, max_side)
            out.append(
                LabelledImage(
                    f"{source.layout}:{rec.id}", img, lab, rec.sequence, horizon_from_labels(lab), source.name
                )
            )
            n += 1
        if n == 0:
            raise DataError(f"no frames left in {source.name} (split / exclude)", source.path)
    return out


def _fit(image: np.ndarray, labels: np.ndarray, max_side: int) -> tuple[np.ndarray, np.ndarray]:
    h, w = labels.shape
    if image.shape[:2] != (h, w):
        image = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
    s = max_side / max(h, w)
    if s < 1:
        size = (round(w * s), round(h * s))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        labels = cv2.resize(labels, size, interpolation=cv2.INTER_NEAREST)
    return np.ascontiguousarray(image), np.ascontiguousarray(labels.astype(np.uint8))


def render_sim_frames(n: int, size: tuple[int, int], seed: int = 1000) -> list[LabelledImage]:
    """``n`` simulator frames, domain-randomised: each short run has its own preset, seed, camera height and
    field of view; labels and horizon (the training prior) are the simulator's exact ones."""
    from waterseg.sim import PRESETS, create_config, generate

    rng = np.random.default_rng(seed)
    names = sorted(PRESETS)
    out: list[LabelledImage] = []
    per = 4
    run = 0
    while len(out) < n:
        preset = names[int(rng.integers(len(names)))]
        cfg = create_config(preset, frames=per, seed=int(seed + run))
        cam = dataclasses.replace(
            cfg.camera,
            width=int(size[0]),
            height=int(size[1]),
            height_above_water=float(rng.uniform(0.8, 3.0)),
            hfov_deg=float(rng.uniform(50, 80)),
        )
        cfg = dataclasses.replace(cfg, camera=cam)
        for k, fr in enumerate(generate(cfg)):
            if k % 2 == 0:  # every other frame: less redundancy
                # the true horizon: simulator frames train the prior channel like real ones (without it the
                # network learns "a prior means a real photo", and a prior on simulator frames costs)
                out.append(
                    LabelledImage(f"sim:{preset}/{run}/{k}", fr.left, fr.labels, "sim", fr.horizon, "sim")
                )
        run += 1
    return out[:n]


def _prior_for(
    item: LabelledImage, rng: np.random.Generator, cfg: AppearanceTrainConfig
) -> np.ndarray | None:
    if item.horizon is None or rng.random() < cfg.prior_dropout:
        return None
    h, w = item.labels.shape
    hz = item.horizon
    v0, v1 = float(hz.v_at(0.0)), float(hz.v_at(w - 1.0))
    jitter = cfg.prior_jitter_px * h / cfg.size[1]
    dv = rng.uniform(-jitter, jitter)
    tilt = math.tan(math.radians(rng.uniform(-cfg.prior_tilt_deg, cfg.prior_tilt_deg))) * (w - 1) / 2
    line = HorizonLine.from_points((0.0, v0 + dv - tilt), (w - 1.0, v1 + dv + tilt))
    return prior_map(line, (h, w))


def _water_edge_row(labels: np.ndarray) -> float | None:
    """The median over columns of the water's first row (its far edge), or None without water."""
    water = labels == Label.WATER
    cols = water.any(axis=0)
    if not cols.any():
        return None
    return float(np.median(water[:, cols].argmax(axis=0)))


def augment_frame(
    image: np.ndarray,
    labels: np.ndarray,
    prior: np.ndarray | None,
    size: tuple[int, int],
    rng: np.random.Generator,
    aug: AppearanceAugment | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """One augmented (image, labels, prior) at ``size`` (width, height). Geometric steps move the labels and
    the prior with the image; photometric steps touch the image only. ``aug=None``: a plain resize."""
    w, h = size
    if aug is None:
        return (
            np.asarray(cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)),
            np.asarray(cv2.resize(labels, (w, h), interpolation=cv2.INTER_NEAREST)),
            None if prior is None else np.asarray(cv2.resize(prior, (w, h), interpolation=cv2.INTER_LINEAR)),
        )
    H, W = labels.shape
    # scale crop with the output aspect (or, a ``band`` share of the time, a closer one centred on the
    # water's far edge), a small roll about the crop centre
    edge = _water_edge_row(labels) if aug.band > 0 and rng.random() < aug.band else None
    s = rng.uniform(*(aug.scale if edge is None else aug.band_scale))
    cw = min(W, H * w / h) * s
    ch = cw * h / w
    cx = rng.uniform(cw / 2, W - cw / 2)
    if edge is None:
        cy = rng.uniform(ch / 2, H - ch / 2)
    else:
        cy = float(np.clip(edge + rng.uniform(-ch / 4, ch / 4), ch / 2, H - ch / 2))
    angle = rng.uniform(-aug.roll_deg, aug.roll_deg) if not aug.plain else 0.0
    M = cv2.getRotationMatrix2D((cx, cy), angle, w / cw)
    M[:, 2] += (w / 2 - cx, h / 2 - cy)
    const = cv2.BORDER_CONSTANT
    interp = cv2.INTER_AREA if w / cw < 1 else cv2.INTER_LINEAR
    img: np.ndarray = np.asarray(
        cv2.warpAffine(image, M, (w, h), flags=interp, borderMode=const, borderValue=(0, 0, 0))
    )
    lab: np.ndarray = np.asarray(
        cv2.warpAffine(labels, M, (w, h), flags=cv2.INTER_NEAREST, borderMode=const, borderValue=IGNORE)
    )
    pr: np.ndarray | None = (
        None
        if prior is None
        else np.asarray(
            cv2.warpAffine(prior, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=const, borderValue=0)
        )
    )
    if rng.random() < aug.flip:
        img, lab = img[:, ::-1], lab[:, ::-1]
        pr = None if pr is None else pr[:, ::-1]
    f = img.astype(np.float32) / 255.0
    if rng.random() < aug.colour:
        f = _colour_jitter(f, rng)
    if not aug.plain:
        f = _photometric(f, rng, aug)
    img = np.clip(f * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if not aug.plain and rng.random() < aug.jpeg:
        q = int(rng.integers(30, 90))
        ok, enc = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, q])
        if ok:
            img = np.asarray(cv2.imdecode(enc, cv2.IMREAD_COLOR))[..., ::-1]
    return (
        np.ascontiguousarray(img),
        np.ascontiguousarray(lab),
        None if pr is None else np.ascontiguousarray(pr),
    )


def _colour_jitter(f: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    f = f * rng.uniform(0.7, 1.3)  # brightness
    m = f.mean()
    f = (f - m) * rng.uniform(0.7, 1.3) + m  # contrast
    g = f.mean(axis=2, keepdims=True)
    f = (f - g) * rng.uniform(0.6, 1.4) + g  # saturation
    f = f * (1 + rng.uniform(-0.06, 0.06, 3)).astype(np.float32)  # white balance / hue shift
    return np.clip(f, 0, 1)


def _photometric(f: np.ndarray, rng: np.random.Generator, aug: AppearanceAugment) -> np.ndarray:
    h, w = f.shape[:2]
    if rng.random() < aug.exposure:
        f = np.clip(f, 0, 1) ** rng.uniform(0.5, 2.0)
    if rng.random() < aug.fog:  # haze thickening towards the top, towards a grey-blue airlight
        a = rng.uniform(0.6, 0.95)
        air = np.array([a, a, min(a + 0.05, 1.0)], np.float32)
        ramp = np.linspace(1.0, 0.3, h, dtype=np.float32)[:, None, None]
        t = rng.uniform(0.3, 0.8) * ramp
        f = f * (1 - t) + air * t
    if rng.random() < aug.glare:  # a low sun: a bright blob, a glitter band below it
        cx, cy = rng.uniform(0, w), rng.uniform(0, h * 0.6)
        r = rng.uniform(0.05, 0.25) * w
        vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
        blob = np.exp(-((uu - cx) ** 2 + (vv - cy) ** 2) / (2 * r * r))
        band = np.exp(-((uu - cx) ** 2) / (2 * (0.6 * r) ** 2)) * (vv > cy)
        sparkle = (rng.random((h, w)) < 0.08).astype(np.float32) * band
        f = f + rng.uniform(0.4, 1.0) * blob[..., None] + rng.uniform(0.3, 0.8) * sparkle[..., None]
    if rng.random() < aug.rain:  # streaks + a veil
        n = int(rng.integers(100, 400))
        layer = np.zeros((h, w), np.float32)
        xs, ys = rng.integers(0, w, n), rng.integers(0, h, n)
        ln = int(rng.integers(6, 16))
        dx = int(rng.integers(-3, 4))
        for x, y in zip(xs, ys, strict=True):
            cv2.line(layer, (int(x), int(y)), (int(x) + dx, int(y) + ln), 1.0, 1)
        layer = np.asarray(cv2.GaussianBlur(layer, (3, 3), 0), np.float32)
        f = f * rng.uniform(0.75, 0.95) + 0.1 + 0.35 * layer[..., None]
    if rng.random() < aug.night:  # dark, blue, noisy, with a few point lights
        f = (np.clip(f, 0, 1) ** rng.uniform(1.2, 2.0)) * rng.uniform(0.15, 0.45)
        f = f * np.array([0.8, 0.9, 1.2], np.float32)
        for _ in range(int(rng.integers(0, 12))):
            x, y = int(rng.integers(0, w)), int(rng.integers(int(h * 0.2), int(h * 0.7)))
            col = tuple(float(c) for c in rng.uniform(0.6, 1.0, 3))
            cv2.circle(f, (x, y), int(rng.integers(1, 4)), col, -1)
        f = f + rng.normal(0, rng.uniform(0.01, 0.04), f.shape).astype(np.float32)
    if rng.random() < aug.blur:
        if rng.random() < 0.5:
            k = int(rng.choice([3, 5, 7]))
            f = cv2.GaussianBlur(f, (k, k), 0)
        else:
            k = int(rng.choice([5, 7, 9]))
            kern = np.zeros((k, k), np.float32)
            kern[k // 2] = 1.0 / k
            rot = cv2.getRotationMatrix2D((k / 2 - 0.5, k / 2 - 0.5), float(rng.uniform(0, 180)), 1.0)
            kern = np.asarray(cv2.warpAffine(kern, rot, (k, k)), np.float32)
            f = cv2.filter2D(f, -1, kern / max(float(kern.sum()), 1e-6))
    if rng.random() < aug.noise:
        f = f + rng.normal(0, rng.uniform(0.01, 0.05), f.shape).astype(np.float32)
    return np.clip(f, 0, 1).astype(np.float32)


class AppearanceFrames(torch.utils.data.Dataset):
    """Items for the network: ``image`` (3, H, W) float [0, 1], ``prior`` (1, H, W), ``target`` (H, W) int64.
    Augmentation is seeded by (seed, epoch, index), so an epoch is reproducible and resume is exact."""

    def __init__(
        self,
        items: Sequence[LabelledImage],
        cfg: AppearanceTrainConfig,
        augment: bool = True,
        use_prior: bool | None = None,
    ) -> None:
        self.items = list(items)
        self.cfg = cfg
        self.augment = augment
        self.use_prior = use_prior  # None: training dropout; True: always (when known); False: never
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        it = self.items[i]
        rng = np.random.default_rng([self.cfg.seed, self.epoch, i])
        if self.use_prior is None:
            prior = _prior_for(it, rng, self.cfg)
        elif self.use_prior and it.horizon is not None:
            prior = prior_map(it.horizon, it.labels.shape)
        else:
            prior = None
        img, lab, pr = augment_frame(
            it.image, it.labels, prior, self.cfg.size, rng, self.cfg.augment if self.augment else None
        )
        h, w = lab.shape
        out = {
            "image": torch.from_numpy(img.transpose(2, 0, 1).astype(np.float32) / 255.0),
            "prior": torch.from_numpy((pr if pr is not None else np.zeros((h, w), np.float32))[None].copy()),
            "target": torch.from_numpy(lab.astype(np.int64)),
        }
        if self.cfg.instance_weight > 0:
            out["pixel_weight"] = torch.from_numpy(instance_pixel_weights(lab, self.cfg))
        return out


def instance_pixel_weights(labels: np.ndarray, cfg: AppearanceTrainConfig) -> np.ndarray:
    """(H, W) float32 loss weights: 1, and on each obstacle on the water (the LaRS proxy's dynamic
    obstacles of ``labels``) ``instance_weight x instance_ref_area / area``, clipped to [1,
    ``instance_max_weight``]."""
    from waterseg.metrics.lars import proxy_instances

    inst = proxy_instances(labels).dynamic
    weights = np.ones(labels.shape, np.float32)
    if not inst.any():
        return weights
    area = np.bincount(inst.ravel())
    per = np.ones(area.size, np.float32)
    per[1:] = np.clip(
        cfg.instance_weight * cfg.instance_ref_area / np.maximum(area[1:], 1), 1.0, cfg.instance_max_weight
    )
    return per[inst]


# -- loss, training -----------------------------------------------------------------------------------


def class_weights(items: Sequence[LabelledImage], classes: int = 3) -> list[float]:
    """Inverse-log-frequency weights 1 / ln(1.02 + p_c) over the labelled pixels (ENet)."""
    counts = np.zeros(classes)
    for it in items:
        lab = it.labels[it.labels != IGNORE]
        counts += np.bincount(lab.ravel(), minlength=classes)[:classes]
    p = counts / max(counts.sum(), 1)
    return [float(x) for x in 1.0 / np.log(1.02 + p)]


def appearance_loss(
    logits: torch.Tensor,
    target: torch.Tensor,
    cfg: AppearanceTrainConfig,
    weights: torch.Tensor | None,
    pixel_weight: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Class-weighted cross-entropy (+ focal loss), ignore 255; each pixel's terms times ``pixel_weight``
    (the per-instance weights, :func:`instance_pixel_weights`) when given. Normalised by the valid pixels'
    count, so weights add emphasis without rescaling the sea's share."""
    ce_map = F.cross_entropy(logits, target, weight=weights, ignore_index=IGNORE, reduction="none")
    valid = target != IGNORE
    n = valid.sum().clamp(min=1)
    pw = pixel_weight if pixel_weight is not None else torch.ones_like(ce_map)
    ce = (ce_map * pw).sum() / n
    terms = {"ce": float(ce.detach())}
    loss = ce
    if cfg.loss == "ce+focal":
        logp = F.log_softmax(logits, 1)
        t = target.clamp(max=logits.shape[1] - 1)
        lp = logp.gather(1, t[:, None])[:, 0]
        focal = (-((1 - lp.exp()) ** cfg.focal_gamma) * lp * pw)[valid].sum() / n
        loss = loss + cfg.focal_weight * focal
        terms["focal"] = float(focal.detach())
    return loss, terms


def _collate(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"--device {name}: no CUDA device is available here (use cpu or auto)")
    try:
        return torch.device(name)
    except RuntimeError as exc:
        raise ConfigError(f"--device {name}: {exc}") from None


def build_model(cfg: AppearanceTrainConfig) -> AppearanceNet:
    model = AppearanceNet(cfg.model)
    if cfg.init_weights:
        load_init_weights(model, cfg)
    elif cfg.pretrained:
        load_imagenet_encoder(model, cfg.encoder_weights)
    return model


def load_init_weights(model: AppearanceNet, cfg: AppearanceTrainConfig) -> None:
    """Every weight of ``model`` from ``cfg.init_weights`` (a checkpoint or exported weights, read as plain
    tensors). A file of another architecture is refused, naming what differs."""
    from waterseg.config import from_dict

    path = Path(str(cfg.init_weights))
    ck = load_checkpoint(path)
    if ck.get("kind") not in (None, "appearance") or not isinstance(ck.get("model"), dict):
        raise DataError("not an appearance network's weights (no 'model' state of kind 'appearance')", path)
    if "model_config" in ck:
        theirs = from_dict(AppearanceNetConfig, json.loads(ck["model_config"]))
        if theirs != cfg.model:
            diff = [
                f"{k} {getattr(theirs, k)!r} (config: {getattr(cfg.model, k)!r})"
                for k in to_dict(cfg.model)
                if getattr(theirs, k) != getattr(cfg.model, k)
            ]
            raise ConfigError(f"init_weights {path}: another network: " + ", ".join(diff))
    state = {k: v.float() if v.is_floating_point() else v for k, v in ck["model"].items()}
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise DataError(f"weights do not fit the network: {str(exc).splitlines()[0][:200]}", path) from None


def _optimizer(model: AppearanceNet, cfg: AppearanceTrainConfig) -> torch.optim.Optimizer:
    enc = [p for n, p in model.named_parameters() if n.startswith("net.encoder.")]
    rest = [p for n, p in model.named_parameters() if not n.startswith("net.encoder.")]
    scale = cfg.encoder_lr_scale if cfg.pretrained or cfg.init_weights else 1.0
    return torch.optim.AdamW(
        [{"params": enc, "lr": cfg.lr * scale}, {"params": rest, "lr": cfg.lr}],
        lr=cfg.lr,
        weight_decay=cfg.weight_decay,
    )


def _lr_lambda(cfg: AppearanceTrainConfig, iters: int) -> Callable[[int], float]:
    warm = max(int(cfg.warmup_epochs * iters), 1)
    total = max(cfg.epochs * iters, warm + 1)

    def f(it: int) -> float:
        if it < warm:
            return 0.1 + 0.9 * (it + 1) / warm
        return 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * (it - warm) / (total - warm)))

    return f


@torch.no_grad()
def predict_items(
    model: nn.Module,
    items: Sequence[LabelledImage],
    cfg: AppearanceTrainConfig,
    use_prior: bool = False,
    device: torch.device | None = None,
    batch_size: int = 4,
) -> list[np.ndarray]:
    """(H, W, C) float32 class probabilities of each item at its own resolution (the network at cfg.size)."""
    device = device or torch.device("cpu")
    model.eval()
    frames = AppearanceFrames(items, cfg, augment=False, use_prior=use_prior)
    out = []
    for start in range(0, len(frames), batch_size):
        idx = range(start, min(start + batch_size, len(frames)))
        b = _collate([frames[i] for i in idx])
        with torch.inference_mode():
            logits = model({"image": b["image"].to(device), "prior": b["prior"].to(device)})["logits"]
            prob = torch.softmax(logits.float(), 1).cpu().numpy()
        for j, i in enumerate(idx):
            h, w = items[i].labels.shape
            p = cv2.resize(prob[j].transpose(1, 2, 0), (w, h), interpolation=cv2.INTER_LINEAR)
            out.append(p.astype(np.float32))
    return out


def _dist() -> tuple[int, int]:
    return int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1"))


def train_appearance(
    cfg: AppearanceTrainConfig,
    train_items: Sequence[LabelledImage],
    out: str | Path,
    *,
    val_items: Sequence[LabelledImage] | None = None,
    resume: bool = False,
    progress: Callable[[str, int, int, dict[str, float]], None] | None = None,
    shares: dict[str, float] | None = None,
    equal_groups: Sequence[str] = (),
) -> dict[str, Any]:
    """Train on ``train_items`` into ``out`` (``log.jsonl``, ``last.pt``, ``best.pt`` when ``val_items`` are
    given, else the last epoch); returns the last epoch's record. ``resume`` continues from ``last.pt``
    exactly, and first cuts ``log.jsonl`` back to the checkpoint's epoch. ``shares``: each source's share
    of every batch (:func:`waterseg.train.mix.mix_weights`; the items' ``source`` names them), drawn by
    :class:`~waterseg.train.mix.MixSampler` (``cfg.epoch_frames`` a epoch); ``equal_groups``: sources whose
    groups share equally. None: every frame once an epoch, in a seeded random order."""
    import torch.distributed as dist
    from torch.utils.data import DataLoader, DistributedSampler, RandomSampler

    from waterseg.metrics import confusion_matrix, mean_iou, water_iou

    out = Path(out)
    rank, world = _dist()
    device = resolve_device(cfg.device)
    if world > 1 and not dist.is_initialized():
        if device.type == "cuda":
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
            device = torch.device("cuda", torch.cuda.current_device())
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    if not train_items:
        raise DataError("no training frames")
    torch.manual_seed(cfg.seed)
    model: nn.Module = build_model(cfg).to(device)
    inner = model
    if world > 1:
        model = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    frames = AppearanceFrames(train_items, cfg)
    weights = (
        torch.tensor(class_weights(train_items, cfg.model.classes), dtype=torch.float32, device=device)
        if cfg.balance
        else None
    )
    opt = _optimizer(inner, cfg)  # type: ignore[arg-type]
    mix: MixSampler | None = None
    if shares is not None:
        pools, pool_shares, parents = build_pools(
            [it.source for it in train_items], [it.group for it in train_items], shares, equal_groups
        )
        mix = MixSampler(pools, pool_shares, cfg.epoch_frames or len(frames), cfg.seed, rank, world, parents)
    per_epoch = len(mix) * world if mix is not None else len(frames)
    iters = max(math.ceil(math.ceil(per_epoch / world) / cfg.batch_size), 1)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _lr_lambda(cfg, iters))
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "log.jsonl"
    start_epoch, best = 0, -1.0
    if resume and (out / "last.pt").is_file():
        ck = load_checkpoint(out / "last.pt")
        inner.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        torch.set_rng_state(ck["rng"])
        start_epoch = int(ck["epoch"]) + 1
        best = float(ck.get("best", -1.0))
        if rank == 0:
            truncate_log(log_path, int(ck["epoch"]))
    elif rank == 0:
        atomic_write_text(log_path, "")
    if rank == 0:
        atomic_write_text(out / "train_config.json", json.dumps(to_dict(cfg), indent=2))
        if shares is not None:
            counts = {n: sum(1 for it in train_items if it.source == n) for n in shares}
            mix_info = {"shares": shares, "frames": counts, "equal_groups": list(equal_groups)}
            atomic_write_text(out / "data_mix.json", json.dumps(mix_info, indent=2))
    record: dict[str, Any] = {}
    budget = TimeBudget(cfg.time_budget_s)
    for epoch in range(start_epoch, cfg.epochs):
        if budget.stop_before(device):
            record = {**record, "stopped": "time_budget", **budget.summary()}
            break
        frames.epoch = epoch
        sampler: Any
        if mix is not None:
            mix.set_epoch(epoch)
            sampler = mix
        elif world > 1:
            sampler = DistributedSampler(frames, num_replicas=world, rank=rank, shuffle=True, seed=cfg.seed)
            sampler.set_epoch(epoch)
        else:
            sampler = RandomSampler(frames, generator=torch.Generator().manual_seed(cfg.seed * 1000 + epoch))
        loader = DataLoader(
            frames, batch_size=cfg.batch_size, sampler=sampler, collate_fn=_collate, num_workers=cfg.workers
        )
        model.train()

        def loss_fn(b: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
            logits = model({"image": b["image"], "prior": b["prior"]})["logits"]
            return appearance_loss(logits, b["target"], cfg, weights, b.get("pixel_weight"))

        means, seen, train_s = train_epoch(
            loader, loss_fn, opt, sched, device, epoch=epoch, progress=progress, rank=rank
        )
        if world > 1:
            dist.barrier()
        if rank != 0:
            continue
        val: dict[str, float] = {}
        if val_items:
            probs = predict_items(inner, val_items, cfg, device=device)
            conf = np.zeros((cfg.model.classes, cfg.model.classes + 1), np.int64)
            ious = []
            lars = LarsCounts()  # LaRS' semantic track: are the boats found, and no phantom on the water?
            for it_, p in zip(val_items, probs, strict=True):
                pred = p.argmax(-1).astype(np.uint8)
                conf += confusion_matrix(pred, it_.labels, cfg.model.classes)
                ious.append(water_iou(pred, it_.labels))
                lars.update(pred, it_.labels)
            ls = lars.summary()
            val = {
                "water_iou": float(np.mean(ious)),
                "miou": float(mean_iou(conf)),
                "f1": float(ls["f1"]),
                "precision": float(ls["precision"]),
                "recall": float(ls["recall"]),
                "q": float(ls["q"] or 0.0),
            }
        score = val.get(cfg.best_by, float(epoch))
        record = {
            "epoch": epoch,
            "lr": float(sched.get_last_lr()[-1]),
            "train": means,
            "train_frames_per_s": seen * world / max(train_s, 1e-9),
            "val": val,
        }
        with log_path.open("a", encoding="utf-8") as fh:
            fh.write(dumps_json(record) + "\n")
        is_best = score > best
        best = max(best, score)
        ck = {
            "model": inner.state_dict(),
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "rng": torch.get_rng_state(),
            "epoch": epoch,
            "best": best,
            "kind": "appearance",
            "model_config": json.dumps(to_dict(cfg.model)),
            "train_config": json.dumps(to_dict(cfg)),
            "meta": dumps_json({"epoch": epoch, "val": val}),
            "waterseg_version": __version__,
        }
        save_checkpoint(ck, out / "last.pt")
        if is_best:
            save_checkpoint(ck, out / "best.pt")
        if progress is not None:
            nan = float("nan")
            progress("epoch", epoch + 1, cfg.epochs, {k: val.get(k, nan) for k in ("water_iou", "f1", "q")})
    if world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return record


def export_appearance(
    checkpoint: str | Path,
    path: str | Path,
    *,
    half: bool = False,
    data: Sequence[str] = (),
    inference_size: tuple[int, int] = (512, 384),
) -> None:
    """Weights + model config of a training checkpoint (for inference / shipping; ``half``: float16), with
    the training config, the data it saw, its last validation and the inference size in ``meta``."""
    ck = load_checkpoint(checkpoint)
    state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in ck["model"].items()}
    meta = {
        "kind": "appearance",
        "epoch": int(ck.get("epoch", -1)),
        "train_config": json.loads(ck.get("train_config", "{}")),
        "data": list(data),
        "inference_size": list(inference_size),
        "classes": ["obstacle", "water", "sky"],
        "val": json.loads(ck.get("meta", "{}")).get("val", {}),
    }
    save_checkpoint(
        {
            "model": state,
            "model_config": ck["model_config"],
            "meta": json.dumps(meta),
            "kind": "appearance",
            "waterseg_version": __version__,
        },
        path,
    )
