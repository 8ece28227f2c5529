"""Training and evaluation of the CM networks (CPU or GPU, single process or DDP through torchrun).

Loss = w1 CE(O2D) + w2 CE(refined O2D) + w3 CE(O3D) + w4 CE(refined O3D) (class-weighted, ignore 255)
+ cen_l1 * sum |gamma| over the CEN channels designated sparse. Optimiser RAdam + Lookahead
(pytorch-optimizer); learning rate warmed up linearly over ``warmup_epochs`` then multiplied by
``lr_decay`` every ``lr_decay_every`` epochs. Every epoch: validation (2D and 3D KITTI-road metrics),
a JSON line in ``log.jsonl``, ``last.pt`` and ``epoch_NNN.pt`` (model, optimiser, scheduler, RNG state,
config) written atomically, ``best.pt`` when the refined 2D MaxF improves. ``resume=True`` continues
from ``last.pt`` exactly (data order, augmentation and dropout are seeded per epoch). Checkpoints hold
only tensors and plain containers, and are loaded with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from waterseg._version import __version__
from waterseg.config import to_dict
from waterseg.errors import ConfigError
from waterseg.metrics import RoadCounts, road_metrics
from waterseg.models.checkpoint import load_checkpoint, save_checkpoint
from waterseg.models.cm import CMModelConfig, CMNet, load_model
from waterseg.train.data import AugmentConfig, CMFrames
from waterseg.train.engine import fit

__all__ = [
    "TRAIN_PRESETS",
    "CMTask",
    "TrainConfig",
    "class_weights",
    "cm_loss",
    "create_train_config",
    "evaluate_model",
    "load_checkpoint",
    "load_model",
    "save_model",
    "train",
]


@dataclass(frozen=True)
class TrainConfig:
    model: CMModelConfig = field(default_factory=CMModelConfig)
    dataset: str = "kitti-object"  # layout of the train/ and val/ folders
    size: tuple[int, int] = (320, 160)  # (width, height) the network sees
    num_points: int = 4096
    epochs: int = 10
    batch_size: int = 4
    lr: float = 0.01
    warmup_epochs: float = 1.0
    lr_decay: float = 0.9
    lr_decay_every: int = 10
    optimizer: str = "radam-lookahead"  # radam-lookahead, radam, adam, sgd
    weight_decay: float = 1e-4
    lookahead_k: int = 5
    lookahead_alpha: float = 0.5
    loss_weights: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)  # 2D, refined 2D, 3D, refined 3D
    class_weights_2d: tuple[float, float] | None = None  # None: from the training set
    class_weights_3d: tuple[float, float] | None = None
    cen_l1: float = 1e-4
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    seed: int = 0
    workers: int = 0
    device: str = "auto"  # auto, cpu, cuda
    #: wall-clock seconds this invocation may train (None: no limit); ``--resume`` goes on from there
    time_budget_s: float | None = None

    def __post_init__(self) -> None:
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise ConfigError(f"time_budget_s must be a positive number of seconds, got {self.time_budget_s}")
        if self.optimizer not in ("radam-lookahead", "radam", "adam", "sgd"):
            raise ConfigError(f"unknown optimizer {self.optimizer!r}")
        if self.epochs < 1 or self.batch_size < 1 or self.num_points < 16:
            raise ConfigError("epochs >= 1, batch_size >= 1 and num_points >= 16 are required")


_SMALL_POINTS = ((256, 16, (16, 16, 32)), (64, 16, (32, 32, 64)), (16, 16, (64, 64, 128)))
_TINY_POINTS = ((128, 8, (16, 16, 32)), (32, 8, (32, 32, 64)), (8, 8, (64, 64, 64)))

#: "cmws-paper": the paper's schedule (RAdam + Lookahead, lr 0.1 x 0.9 every 10 epochs, 64 epochs, batch 6)
#: at 640x320 with 16k points and the paper's augmentation; "cpu-small": a CPU-sized run that also degrades
#: the camera image of half the frames (over / under exposure, haze, noise, blur; the LiDAR is left as it is);
#: "cpu-tiny": seconds, for tests and smoke runs.
TRAIN_PRESETS: dict[str, TrainConfig] = {
    "cmws-paper": TrainConfig(
        size=(640, 320), num_points=16384, epochs=64, batch_size=6, lr=0.1, warmup_epochs=1.0
    ),
    "cpu-small": TrainConfig(
        model=CMModelConfig(
            point_levels=_SMALL_POINTS,
            unet_widths=(16, 32, 64, 128),
            image_features=16,
            point_features=32,
            fusion_channels=16,
            image_stride=2,
        ),
        size=(320, 160),
        num_points=2048,
        epochs=10,
        batch_size=4,
        lr=0.01,
        lr_decay_every=4,
        augment=AugmentConfig(degrade=0.5),  # half the frames with a camera degradation (docs/benchmarks.md)
    ),
    "cpu-tiny": TrainConfig(
        model=CMModelConfig(
            point_levels=_TINY_POINTS,
            unet_widths=(8, 16, 32),
            image_features=8,
            point_features=16,
            fusion_channels=8,
        ),
        size=(96, 48),
        num_points=512,
        epochs=2,
        batch_size=2,
        lr=0.01,
    ),
}


def create_train_config(
    preset: str = "cpu-small", arch: str | None = None, base: TrainConfig | None = None, **overrides: Any
) -> TrainConfig:
    """A preset (or ``base``, e.g. a train_config.json / YAML read back), optionally with another
    architecture (``cm-unet``, ``unet``, ...), and overrides; ``model={...}`` / ``augment={...}`` dicts
    override nested fields."""
    if base is not None:
        cfg = base
    else:
        try:
            cfg = TRAIN_PRESETS[preset]
        except KeyError:
            raise ConfigError(
                f"unknown training preset {preset!r}; choose one of {', '.join(TRAIN_PRESETS)}"
            ) from None
    model_over = dict(overrides.pop("model", {}) or {})
    if arch is not None:
        from waterseg.models import MODELS

        model_over = {**MODELS.lookup(arch), **model_over}
    aug_over = overrides.pop("augment", None)
    try:
        model = dataclasses.replace(cfg.model, **model_over)
        augment = dataclasses.replace(cfg.augment, **aug_over) if aug_over else cfg.augment
        return dataclasses.replace(cfg, model=model, augment=augment, **overrides)
    except TypeError as exc:
        raise ConfigError(f"training config: {exc}") from None


# -- loss --------------------------------------------------------------------------------------------


def cm_loss(
    out: dict[str, torch.Tensor],
    batch: dict[str, torch.Tensor],
    cfg: TrainConfig,
    model: nn.Module,
    w2d: torch.Tensor | None = None,
    w3d: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, float]]:
    terms: dict[str, torch.Tensor] = {}
    t2 = batch["target_2d"]
    terms["2d"] = F.cross_entropy(out["logits_2d"], t2, weight=w2d, ignore_index=255)
    terms["2d_refined"] = F.cross_entropy(out["logits_2d_refined"], t2, weight=w2d, ignore_index=255)
    if "logits_3d" in out and "target_3d" in batch:
        t3 = batch["target_3d"].reshape(-1)
        if (t3 != 255).any():
            terms["3d"] = F.cross_entropy(out["logits_3d"].reshape(-1, 2), t3, weight=w3d, ignore_index=255)
            terms["3d_refined"] = F.cross_entropy(
                out["logits_3d_refined"].reshape(-1, 2), t3, weight=w3d, ignore_index=255
            )
    weights = dict(zip(("2d", "2d_refined", "3d", "3d_refined"), cfg.loss_weights, strict=True))
    total = torch.stack([weights[k] * v for k, v in terms.items()]).sum()
    inner = _unwrap(model)
    cens = inner.cen_modules() if cfg.cen_l1 > 0 else []
    if cens:
        l1 = torch.stack([c.l1_penalty() for c in cens]).sum()
        terms["cen_l1"] = l1
        total = total + cfg.cen_l1 * l1
    return total, {k: float(v.detach()) for k, v in terms.items()}


def _unwrap(model: nn.Module) -> CMNet:
    """The CMNet inside a DistributedDataParallel wrapper (or the model itself)."""
    inner = model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model
    assert isinstance(inner, CMNet)
    return inner


def class_weights(frames: CMFrames, key: str, limit: int = 200) -> tuple[float, float]:
    """Inverse-log-frequency weights 1 / ln(1.02 + p_c) from up to ``limit`` training frames (ENet)."""
    counts = np.zeros(2)
    aug, frames.augment = frames.augment, None
    try:
        for i in range(min(len(frames), limit)):
            t = frames[i].get(key)
            if t is not None:
                counts += np.bincount(t[t != 255].ravel(), minlength=2)[:2]
    finally:
        frames.augment = aug
    if counts.sum() == 0:
        return (1.0, 1.0)
    p = counts / counts.sum()
    w = 1.0 / np.log(1.02 + p)
    return (float(w[0]), float(w[1]))


# -- checkpoints -------------------------------------------------------------------------------------


def _save(obj: dict[str, Any], path: Path) -> None:
    save_checkpoint(obj, path)


def save_model(
    model: CMNet, path: str | Path, meta: dict[str, Any] | None = None, half: bool = False
) -> None:
    """Weights + model config only (for inference / shipping); ``half`` stores float16 weights."""
    state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in model.state_dict().items()}
    _save(
        {
            "model": state,
            "model_config": json.dumps(to_dict(model.config)),
            "meta": json.dumps(meta or {}),
            "waterseg_version": __version__,
        },
        Path(path),
    )


# -- training ----------------------------------------------------------------------------------------


def _collate(items: list[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.stack([it[k] for it in items])) for k in items[0]}


def _optimizer(model: nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    params = [p for p in model.parameters() if p.requires_grad]
    if cfg.optimizer in ("radam-lookahead", "radam"):
        from pytorch_optimizer import Lookahead, RAdam

        base = RAdam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
        if cfg.optimizer == "radam":
            return base
        return Lookahead(base, k=cfg.lookahead_k, alpha=cfg.lookahead_alpha)
    if cfg.optimizer == "adam":
        return torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    return torch.optim.SGD(params, lr=cfg.lr, momentum=0.9, weight_decay=cfg.weight_decay)


def _lr_lambda(cfg: TrainConfig, iters_per_epoch: int) -> Callable[[int], float]:
    warm = max(int(cfg.warmup_epochs * iters_per_epoch), 0)

    def f(it: int) -> float:
        epoch = it // max(iters_per_epoch, 1)
        decay = cfg.lr_decay ** (epoch // max(cfg.lr_decay_every, 1))
        if warm and it < warm:
            return decay * (0.1 + 0.9 * (it + 1) / warm)
        return decay

    return f


@torch.no_grad()
def evaluate_model(
    model: nn.Module, frames: CMFrames, batch_size: int = 4, device: torch.device | None = None
) -> dict[str, Any]:
    """KITTI-road metrics (%) of the 2D outputs (pixels) and 3D outputs (points) over ``frames``."""
    counts = model_counts(model, frames, batch_size, device)
    return {k: road_metrics(c).as_dict(percent=True) for k, c in counts.items() if c.positives + c.negatives}


def model_counts(
    model: nn.Module, frames: CMFrames, batch_size: int = 4, device: torch.device | None = None
) -> dict[str, RoadCounts]:
    """The KITTI-road counts behind :func:`evaluate_model` ("2d", "2d_refined", "3d", "3d_refined"): add the
    counts of several sets and score the sum with ``road_metrics`` to pool them."""
    device = device or torch.device("cpu")
    model.eval()
    counts = {k: RoadCounts() for k in ("2d", "2d_refined", "3d", "3d_refined")}
    aug, frames.augment = frames.augment, None
    try:
        for start in range(0, len(frames), batch_size):
            batch = _collate([frames[i] for i in range(start, min(start + batch_size, len(frames)))])
            b = {k: v.to(device) for k, v in batch.items()}
            with torch.inference_mode():  # no autograd graph for validation
                out = model(b)
            t2 = batch["target_2d"].numpy()
            for key in ("2d", "2d_refined"):
                prob = torch.softmax(out[f"logits_{key}"], 1)[:, 1].cpu().numpy()
                valid = t2 != 255
                counts[key].update(prob, t2 == 1, valid)
            if "logits_3d" in out and "target_3d" in batch:
                t3 = batch["target_3d"].numpy()
                ok = t3 != 255
                for key in ("3d", "3d_refined"):
                    prob = torch.softmax(out[f"logits_{key}"], -1)[..., 1].cpu().numpy()
                    counts[key].update(prob[ok], t3[ok] == 1)
    finally:
        frames.augment = aug
    return counts


class CMTask:
    """The CM network as a :class:`~waterseg.train.engine.TrainTask`: CMFrames of ``data/train`` (or ``data``)
    with their class weights, RAdam + Lookahead (or the config's optimiser) with a step decay, the four
    cross-entropies and CEN's L1 penalty, KITTI-road validation on ``val`` scored by the refined 2D MaxF,
    and every epoch's checkpoint kept."""

    keep_every_epoch = True

    def __init__(self, config: TrainConfig, data: Path, val: Path | None) -> None:
        self.config = config
        self.train_root = data / "train" if (data / "train").is_dir() else data
        self.val_root = val if val is not None else (data / "val" if (data / "val").is_dir() else None)
        self.w2d: tuple[float, float] = (1.0, 1.0)
        self.w3d: tuple[float, float] = (1.0, 1.0)

    def build(self, device: torch.device) -> tuple[nn.Module, Any]:
        cfg = self.config
        frames = CMFrames(self.train_root, cfg.dataset, cfg.size, cfg.num_points, cfg.augment, cfg.seed)
        self.val_frames = (
            CMFrames(self.val_root, cfg.dataset, cfg.size, cfg.num_points, None, cfg.seed)
            if self.val_root
            else None
        )
        self.w2d = cfg.class_weights_2d or class_weights(frames, "target_2d")
        self.w3d = cfg.class_weights_3d or class_weights(frames, "target_3d")
        self.wt2 = torch.tensor(self.w2d, dtype=torch.float32, device=device)
        self.wt3 = torch.tensor(self.w3d, dtype=torch.float32, device=device)
        return CMNet(cfg.model).to(device), frames

    def optimizer(self, model: nn.Module) -> torch.optim.Optimizer:
        return _optimizer(model, self.config)

    def scheduled(self, opt: torch.optim.Optimizer) -> torch.optim.Optimizer:
        return opt.base_optimizer if hasattr(opt, "base_optimizer") else opt

    def lr_lambda(self, iters_per_epoch: int) -> Callable[[int], float]:
        return _lr_lambda(self.config, iters_per_epoch)

    def frames_per_epoch(self, frames: Any, rank: int, world: int) -> int:
        return len(frames)

    def sampler(self, frames: Any, epoch: int) -> Any | None:
        return None

    def collate(self, items: list[Any]) -> dict[str, torch.Tensor]:
        return _collate(items)

    def loss(self, model: nn.Module, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        return cm_loss(model(batch), batch, self.config, model, self.wt2, self.wt3)

    def validate(self, model: nn.Module, device: torch.device, epoch: int) -> tuple[dict[str, Any], float]:
        if self.val_frames is None:
            return {}, -1.0
        metrics = evaluate_model(model, self.val_frames, self.config.batch_size, device)
        return metrics, metrics.get("2d_refined", {}).get("MaxF", -1.0)

    def checkpoint_fields(self, epoch: int, val: dict[str, Any]) -> dict[str, Any]:
        meta = {"epoch": epoch, "val": val, "class_weights_2d": self.w2d, "class_weights_3d": self.w3d}
        return {
            "model_config": json.dumps(to_dict(self.config.model)),
            "train_config": json.dumps(to_dict(self.config)),
            "meta": json.dumps(meta),
        }

    def write_files(self, out: Path) -> None:
        pass

    def epoch_info(self, val: dict[str, Any], score: float) -> dict[str, float]:
        return {"MaxF": score}


def train(
    cfg: TrainConfig,
    data: str | Path,
    out: str | Path,
    resume: bool = False,
    progress: Callable[[str, int, int, dict[str, float]], None] | None = None,
    val: str | Path | None = None,
) -> dict[str, Any]:
    """Train on ``data/train`` (or ``data`` itself), validate on ``data/val`` (or ``val``); returns the
    last epoch's record. Under torchrun (WORLD_SIZE > 1) runs distributed: gloo on CPU, nccl on GPU."""
    task = CMTask(cfg, Path(data), Path(val) if val is not None else None)
    return fit(task, out, resume=resume, progress=progress)
