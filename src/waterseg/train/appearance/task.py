"""The appearance network's training task: its loss, its model (from ImageNet or earlier weights), its
optimiser and schedule, its validation, and the export of a checkpoint's weights for inference."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from waterseg._version import __version__
from waterseg.config import to_dict
from waterseg.errors import ConfigError, DataError
from waterseg.io import atomic_write_text, dumps_json
from waterseg.metrics.lars import LarsCounts
from waterseg.models.appearance import AppearanceNet, AppearanceNetConfig, load_imagenet_encoder
from waterseg.models.checkpoint import load_checkpoint, save_checkpoint
from waterseg.train.appearance.config import IGNORE, AppearanceTrainConfig
from waterseg.train.appearance.data import AppearanceFrames, LabelledImage, class_weights
from waterseg.train.engine import fit, resolve_device
from waterseg.train.mix import MixSampler, build_pools

__all__ = [
    "AppearanceTask",
    "appearance_loss",
    "build_model",
    "export_appearance",
    "load_init_weights",
    "predict_items",
    "resolve_device",
    "train_appearance",
]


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


class AppearanceTask:
    """The appearance network as a :class:`~waterseg.train.engine.TrainTask`: its frames (each source in its
    share of every batch where ``shares`` are given: :class:`~waterseg.train.mix.MixSampler`), AdamW with a
    warmed-up cosine schedule, cross-entropy + focal loss with per-instance weights, and validation by water
    IoU, mIoU and LaRS' obstacle F1 / Q, ``best.pt`` by ``best_by``."""

    keep_every_epoch = False

    def __init__(
        self,
        config: AppearanceTrainConfig,
        train_items: Sequence[LabelledImage],
        val_items: Sequence[LabelledImage] | None = None,
        shares: dict[str, float] | None = None,
        equal_groups: Sequence[str] = (),
    ) -> None:
        self.config = config
        self.train_items = list(train_items)
        self.val_items = list(val_items) if val_items else None
        self.shares = shares
        self.equal_groups = list(equal_groups)
        self.mix: MixSampler | None = None
        self.weights: torch.Tensor | None = None

    def build(self, device: torch.device) -> tuple[nn.Module, Any]:
        cfg = self.config
        if not self.train_items:
            raise DataError("no training frames")
        model = build_model(cfg).to(device)
        frames = AppearanceFrames(self.train_items, cfg)
        if cfg.balance:
            self.weights = torch.tensor(
                class_weights(self.train_items, cfg.model.classes), dtype=torch.float32, device=device
            )
        return model, frames

    def optimizer(self, model: nn.Module) -> torch.optim.Optimizer:
        return _optimizer(model, self.config)  # type: ignore[arg-type]

    def scheduled(self, opt: torch.optim.Optimizer) -> torch.optim.Optimizer:
        return opt

    def lr_lambda(self, iters_per_epoch: int) -> Callable[[int], float]:
        return _lr_lambda(self.config, iters_per_epoch)

    def frames_per_epoch(self, frames: Any, rank: int, world: int) -> int:
        cfg = self.config
        if self.shares is None:
            return len(frames)
        items = self.train_items
        pools, pool_shares, parents = build_pools(
            [it.source for it in items], [it.group for it in items], self.shares, self.equal_groups
        )
        self.mix = MixSampler(
            pools, pool_shares, cfg.epoch_frames or len(frames), cfg.seed, rank, world, parents
        )
        return len(self.mix) * world

    def sampler(self, frames: Any, epoch: int) -> Any | None:
        if self.mix is None:
            return None
        self.mix.set_epoch(epoch)
        return self.mix

    def collate(self, items: list[Any]) -> dict[str, torch.Tensor]:
        return _collate(items)

    def loss(self, model: nn.Module, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        logits = model({"image": batch["image"], "prior": batch["prior"]})["logits"]
        return appearance_loss(logits, batch["target"], self.config, self.weights, batch.get("pixel_weight"))

    def validate(self, model: nn.Module, device: torch.device, epoch: int) -> tuple[dict[str, Any], float]:
        from waterseg.metrics import confusion_matrix, mean_iou, water_iou

        cfg = self.config
        val: dict[str, Any] = {}
        if self.val_items:
            probs = predict_items(model, self.val_items, cfg, device=device)
            conf = np.zeros((cfg.model.classes, cfg.model.classes + 1), np.int64)
            ious = []
            lars = LarsCounts()  # LaRS' semantic track: are the boats found, and no phantom on the water?
            for it_, p in zip(self.val_items, probs, strict=True):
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
        return val, val.get(cfg.best_by, float(epoch))  # no validation: the latest epoch is the best

    def checkpoint_fields(self, epoch: int, val: dict[str, Any]) -> dict[str, Any]:
        return {
            "kind": "appearance",
            "model_config": json.dumps(to_dict(self.config.model)),
            "train_config": json.dumps(to_dict(self.config)),
            "meta": dumps_json({"epoch": epoch, "val": val}),
        }

    def write_files(self, out: Path) -> None:
        if self.shares is not None:
            counts = {n: sum(1 for it in self.train_items if it.source == n) for n in self.shares}
            mix_info = {"shares": self.shares, "frames": counts, "equal_groups": self.equal_groups}
            atomic_write_text(out / "data_mix.json", json.dumps(mix_info, indent=2))

    def epoch_info(self, val: dict[str, Any], score: float) -> dict[str, float]:
        nan = float("nan")
        return {k: val.get(k, nan) for k in ("water_iou", "f1", "q")}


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
    task = AppearanceTask(cfg, train_items, val_items, shares, equal_groups)
    return fit(task, out, resume=resume, progress=progress)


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
