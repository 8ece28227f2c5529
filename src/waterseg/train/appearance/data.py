"""The appearance training's data: labelled frames in memory from any layout waterseg reads (each source's
split, exclusions and aspect applied), simulator frames rendered once, the network's items (augmented,
with the horizon prior under dropout, seeded by seed, epoch and index) and the loss weights they carry."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from waterseg.appearance.prior import prior_map
from waterseg.errors import DataError
from waterseg.geometry.labels import horizon_from_labels
from waterseg.train.appearance.augment import augment_frame
from waterseg.train.appearance.config import IGNORE, AppearanceTrainConfig
from waterseg.train.mix import DataSource, parse_source, restore_aspect, split_ids
from waterseg.types import HorizonLine

__all__ = [
    "AppearanceFrames",
    "LabelledImage",
    "class_weights",
    "instance_pixel_weights",
    "load_labelled",
    "render_sim_frames",
]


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


def class_weights(items: Sequence[LabelledImage], classes: int = 3) -> list[float]:
    """Inverse-log-frequency weights 1 / ln(1.02 + p_c) over the labelled pixels (ENet)."""
    counts = np.zeros(classes)
    for it in items:
        lab = it.labels[it.labels != IGNORE]
        counts += np.bincount(lab.ravel(), minlength=classes)[:classes]
    p = counts / max(counts.sum(), 1)
    return [float(x) for x in 1.0 / np.log(1.02 + p)]
