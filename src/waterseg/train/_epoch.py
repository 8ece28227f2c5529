"""One training epoch, shared by every waterseg training loop."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch

__all__ = ["TimeBudget", "train_epoch"]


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
    progress: Callable[[str, int, int, dict[str, float]], None] | None = None,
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
