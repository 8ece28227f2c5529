"""One trainer for every waterseg network: :func:`fit` runs a :class:`TrainTask`.

The engine owns what every training run does alike: the device and torchrun's process group (gloo on CPU,
nccl on GPU; rank 0 validates and writes), the seed, DistributedDataParallel, the learning-rate schedule
stepped per batch, the epochs (the task's sampler, or a seeded random order, a distributed one under
torchrun), the time budget, ``log.jsonl`` (one JSON line an epoch), ``train_config.json``, the checkpoints
(``last.pt`` every epoch, ``best.pt`` when the task's score improves; model, optimiser, scheduler and RNG
state, plain tensors only) and exact resume from ``last.pt`` (the log cut back to its epoch first).

A task supplies what differs between networks: its model and training frames, its optimiser and schedule,
its loss, its validation and score, and what its checkpoints record besides
(:class:`waterseg.train.loop.CMTask`, :class:`waterseg.train.appearance.task.AppearanceTask`).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import torch
from torch import nn

from waterseg._version import __version__
from waterseg.config import to_dict
from waterseg.errors import ConfigError
from waterseg.io import atomic_write_text, dumps_json, truncate_log
from waterseg.models.checkpoint import load_checkpoint, save_checkpoint

__all__ = ["Progress", "TimeBudget", "TrainTask", "fit", "resolve_device", "train_epoch"]

#: a training run's progress callback: (stage "train" or "epoch", step, of, numbers)
Progress = Callable[[str, int, int, dict[str, float]], None]


class TrainTask(Protocol):
    """What a network's training supplies to :func:`fit`. ``config`` is its training config (a dataclass
    with ``epochs``, ``batch_size``, ``seed``, ``workers``, ``device`` and ``time_budget_s``, saved as
    ``train_config.json``)."""

    config: Any
    #: also keep every epoch's checkpoint (``epoch_NNN.pt``)
    keep_every_epoch: bool

    def build(self, device: torch.device) -> tuple[nn.Module, Any]:
        """The model on ``device`` and the training frames (a Dataset with an ``epoch`` attribute), after
        the engine seeded torch."""
        ...

    def optimizer(self, model: nn.Module) -> torch.optim.Optimizer: ...

    def scheduled(self, opt: torch.optim.Optimizer) -> torch.optim.Optimizer:
        """The optimiser the learning-rate schedule drives (a wrapper's inner one)."""
        ...

    def lr_lambda(self, iters_per_epoch: int) -> Callable[[int], float]: ...

    def frames_per_epoch(self, frames: Any, rank: int, world: int) -> int:
        """Frames an epoch over every rank (where the task samples its own, set it up here)."""
        ...

    def sampler(self, frames: Any, epoch: int) -> Any | None:
        """The task's own sampler for ``epoch``, or None: the engine's seeded random (or distributed) order."""
        ...

    def collate(self, items: list[Any]) -> dict[str, torch.Tensor]: ...

    def loss(self, model: nn.Module, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """The batch's loss and its terms (``model`` may be DDP's wrapper)."""
        ...

    def validate(self, model: nn.Module, device: torch.device, epoch: int) -> tuple[dict[str, Any], float]:
        """(the epoch's validation record, the score ``best.pt`` keeps the highest of)."""
        ...

    def checkpoint_fields(self, epoch: int, val: dict[str, Any]) -> dict[str, Any]:
        """What a checkpoint records beside the engine's state (the model and training configs, meta)."""
        ...

    def write_files(self, out: Path) -> None:
        """Files of its own at the start of a run (rank 0)."""
        ...

    def epoch_info(self, val: dict[str, Any], score: float) -> dict[str, float]:
        """The numbers the progress callback gets at an epoch's end."""
        ...


def resolve_device(name: str) -> torch.device:
    """``auto`` (CUDA where there is one, else the CPU), ``cpu``, ``cuda``, ``cuda:N``; a ConfigError for a
    device this machine does not have."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"--device {name}: no CUDA device is available here (use cpu or auto)")
    try:
        return torch.device(name)
    except RuntimeError as exc:
        raise ConfigError(f"--device {name}: {exc}") from None


def _dist() -> tuple[int, int]:
    return int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1"))


def fit(
    task: TrainTask, out: str | Path, *, resume: bool = False, progress: Progress | None = None
) -> dict[str, Any]:
    """Train ``task`` into ``out``; returns the last epoch's record (with ``stopped`` where the time budget
    ended the run). ``resume`` continues from ``out/last.pt`` exactly. Under torchrun (WORLD_SIZE > 1) it
    runs distributed."""
    import torch.distributed as dist

    cfg = task.config
    out = Path(out)
    rank, world, device = _distributed(cfg.device)
    torch.manual_seed(cfg.seed)
    inner, frames = task.build(device)
    model: nn.Module = inner
    if world > 1:
        model = nn.parallel.DistributedDataParallel(
            inner, device_ids=[device.index] if device.type == "cuda" else None
        )
    opt = task.optimizer(inner)
    per_epoch = task.frames_per_epoch(frames, rank, world)
    iters = max(math.ceil(math.ceil(per_epoch / world) / cfg.batch_size), 1)
    sched = torch.optim.lr_scheduler.LambdaLR(task.scheduled(opt), task.lr_lambda(iters))
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "log.jsonl"
    start_epoch, best = 0, -1.0
    if resume and (out / "last.pt").is_file():
        start_epoch, best = _restore(out / "last.pt", inner, opt, sched, log_path if rank == 0 else None)
    elif rank == 0:
        atomic_write_text(log_path, "")
    if rank == 0:
        atomic_write_text(out / "train_config.json", json.dumps(to_dict(cfg), indent=2))
        task.write_files(out)
    record: dict[str, Any] = {}
    budget = TimeBudget(cfg.time_budget_s)
    for epoch in range(start_epoch, cfg.epochs):
        if budget.stop_before(device):
            record = {**record, "stopped": "time_budget", **budget.summary()}
            break
        means, seen, train_s = _train_one(
            task, model, frames, opt, sched, device, epoch, rank, world, progress
        )
        if world > 1:
            dist.barrier()
        if rank != 0:
            continue
        val, score = task.validate(inner, device, epoch)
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
        _save(task, out, inner, opt, sched, epoch, best, val, is_best)
        if progress is not None:
            progress("epoch", epoch + 1, cfg.epochs, task.epoch_info(val, score))
    if world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return record


def _distributed(name: str) -> tuple[int, int, torch.device]:
    """(rank, world size, device): under torchrun (WORLD_SIZE > 1) the process group is started, gloo on
    the CPU, nccl on GPUs (each rank on its LOCAL_RANK's)."""
    import torch.distributed as dist

    rank, world = _dist()
    device = resolve_device(name)
    if world > 1 and not dist.is_initialized():
        if device.type == "cuda":
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
            device = torch.device("cuda", torch.cuda.current_device())
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return rank, world, device


def _restore(
    path: Path, model: nn.Module, opt: torch.optim.Optimizer, sched: Any, log: Path | None
) -> tuple[int, float]:
    """Model, optimiser, schedule and RNG state from ``path``: (the first epoch to train, the best score).
    ``log`` (rank 0) is cut back to the checkpoint's epoch: a kill between an epoch's log line and its
    checkpoint must not repeat that epoch."""
    ck = load_checkpoint(path)
    model.load_state_dict(ck["model"])
    opt.load_state_dict(ck["optimizer"])
    sched.load_state_dict(ck["scheduler"])
    torch.set_rng_state(ck["rng"])
    if log is not None:
        truncate_log(log, int(ck["epoch"]))
    return int(ck["epoch"]) + 1, float(ck.get("best", -1.0))


def _save(
    task: TrainTask,
    out: Path,
    model: nn.Module,
    opt: torch.optim.Optimizer,
    sched: Any,
    epoch: int,
    best: float,
    val: dict[str, Any],
    is_best: bool,
) -> None:
    """The epoch's checkpoint: ``last.pt`` (and ``epoch_NNN.pt`` where the task keeps every one), and
    ``best.pt`` when its score is the best so far."""
    ck = {
        "model": model.state_dict(),
        "optimizer": opt.state_dict(),
        "scheduler": sched.state_dict(),
        "rng": torch.get_rng_state(),
        "epoch": epoch,
        "best": best,
        **task.checkpoint_fields(epoch, val),
        "waterseg_version": __version__,
    }
    if task.keep_every_epoch:
        save_checkpoint(ck, out / f"epoch_{epoch:03d}.pt")
    save_checkpoint(ck, out / "last.pt")
    if is_best:
        save_checkpoint(ck, out / "best.pt")


def _train_one(
    task: TrainTask,
    model: nn.Module,
    frames: Any,
    opt: torch.optim.Optimizer,
    sched: Any,
    device: torch.device,
    epoch: int,
    rank: int,
    world: int,
    progress: Progress | None,
) -> tuple[dict[str, float], int, float]:
    """One epoch's optimisation in the task's order of frames (or the engine's seeded one)."""
    from torch.utils.data import DataLoader, DistributedSampler, RandomSampler

    cfg = task.config
    frames.epoch = epoch
    sampler = task.sampler(frames, epoch)
    if sampler is None and world > 1:
        sampler = DistributedSampler(frames, num_replicas=world, rank=rank, shuffle=True, seed=cfg.seed)
        sampler.set_epoch(epoch)
    elif sampler is None:
        sampler = RandomSampler(frames, generator=torch.Generator().manual_seed(cfg.seed * 1000 + epoch))
    loader = DataLoader(
        frames, batch_size=cfg.batch_size, sampler=sampler, collate_fn=task.collate, num_workers=cfg.workers
    )
    model.train()
    return train_epoch(
        loader, lambda b: task.loss(model, b), opt, sched, device, epoch=epoch, progress=progress, rank=rank
    )


class TimeBudget:
    """A training run's wall-clock budget (``seconds``; None: none): :meth:`stop_before` says, at the start
    of each epoch, whether the next one would end past the budget, by the longest epoch so far. An
    invocation always trains one epoch; the checkpoints are the last finished epoch's, so ``--resume``
    continues where the budget stopped. Under torchrun every rank gets rank 0's answer."""

    def __init__(self, seconds: float | None) -> None:
        if seconds is not None and not seconds > 0:
            raise ValueError(f"a time budget is a positive number of seconds, got {seconds}")
        self.seconds = seconds
        self.start = time.monotonic()
        self.longest = 0.0
        self._last: float | None = None
        self.stopped = False

    def stop_before(self, device: torch.device | None = None) -> bool:
        now = time.monotonic()
        if self._last is not None:
            self.longest = max(self.longest, now - self._last)
        first, self._last = self._last is None, now
        if self.seconds is None or first:
            return False
        stop = now - self.start + self.longest > self.seconds
        import torch.distributed as dist

        if dist.is_available() and dist.is_initialized():
            flag = torch.tensor([float(stop)], device=device)
            dist.broadcast(flag, 0)
            stop = bool(flag.item())
        self.stopped = stop
        return stop

    def summary(self) -> dict[str, float | None]:
        return {
            "budget_s": self.seconds,
            "elapsed_s": round(time.monotonic() - self.start, 1),
            "longest_epoch_s": round(self.longest, 1),
        }


def train_epoch(
    loader: Any,
    loss_fn: Callable[[dict[str, torch.Tensor]], tuple[torch.Tensor, dict[str, float]]],
    opt: torch.optim.Optimizer,
    sched: Any,
    device: torch.device,
    *,
    epoch: int,
    progress: Progress | None = None,
    rank: int = 0,
) -> tuple[dict[str, float], int, float]:
    """Optimise over ``loader`` (a DataLoader) once (``loss_fn(batch on device) -> (loss, terms)``, a scheduler step per
    batch); returns the per-frame means of the loss and its terms, the frames seen and the seconds taken."""
    t0 = time.perf_counter()
    sums: dict[str, float] = {}
    seen = 0
    n_batches = len(loader)
    for it, batch in enumerate(loader):
        b = {k: v.to(device) for k, v in batch.items()}
        loss, terms = loss_fn(b)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        n = int(b["image"].shape[0])
        seen += n
        for k, v in {"loss": float(loss.detach()), **terms}.items():
            sums[k] = sums.get(k, 0.0) + v * n
        if progress is not None and rank == 0:
            progress("train", it + 1, n_batches, {"epoch": epoch, "loss": float(loss.detach())})
    means = {k: v / max(seen, 1) for k, v in sums.items()}
    return means, seen, time.perf_counter() - t0
