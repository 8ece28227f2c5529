"""One training epoch, shared by every waterseg training loop."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch

__all__ = ["train_epoch"]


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
