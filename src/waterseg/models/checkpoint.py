"""Checkpoints: plain tensors and containers only, written atomically, read with ``weights_only=True``.

Inference code (pipelines, export) loads weights from here; it never imports training code.
"""

from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from waterseg.errors import DataError
from waterseg.io import atomic_write_bytes

if TYPE_CHECKING:
    from waterseg.models.cm import CMNet

__all__ = ["load_checkpoint", "load_model", "save_checkpoint"]


def save_checkpoint(obj: dict[str, Any], path: str | Path) -> None:
    """``obj`` (tensors, numbers, strings, lists, dicts) to ``path``, atomically."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(Path(path), buf.getvalue())


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """A checkpoint as saved by waterseg; never unpickles anything beyond plain tensors and containers."""
    p = Path(path)
    if not p.is_file():
        raise DataError("checkpoint not found", p)
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise DataError(
            f"not a waterseg checkpoint (or an unsafe one): {type(exc).__name__}: {exc}", p
        ) from None
    if not isinstance(obj, dict):
        raise DataError(f"not a waterseg checkpoint: a {type(obj).__name__}, not a dict", p)
    return dict(obj)


def load_model(path: str | Path, device: str = "cpu") -> tuple[CMNet, dict[str, Any]]:
    """A CM network (``train cm`` checkpoint or export) in eval mode on ``device``, and its metadata."""
    from waterseg.config import from_dict
    from waterseg.models.cm import CMModelConfig, CMNet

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
