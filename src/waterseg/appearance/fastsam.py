"""FastSAM adapter (ultralytics, the optional ``fastsam`` extra, AGPL-3.0).

FusedWSS runs FastSAM in "segment everything" mode on the image below the horizon minus 50 px, with
retina masks, imgsz 1024, conf 0.4 and iou 0.9 (the FastSAM authors' settings); those are the defaults.
Weights are a local file (FastSAM-s.pt / FastSAM-x.pt): nothing is downloaded. An ultralytics ``.pt``
file is a pickle, which ultralytics unpickles in full. So before it does, :func:`check_ultralytics_weights`
reads the names of every class and function the pickle would call (without running any of it) and refuses
the file unless each one is on an allowlist: torch's own modules and tensor rebuilders, ultralytics' network
modules, and a few plain containers. ``trust_weights=True`` (``--trust-weights``) skips the check, for a
file you made yourself.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from waterseg.appearance.base import Proposals, check_rgb, crop_rows
from waterseg.errors import ConfigError, DataError, DependencyError
from waterseg.types import HorizonLine

__all__ = ["ALLOWED_PICKLE_GLOBALS", "FastSAMConfig", "FastSAMProposer", "check_ultralytics_weights"]

#: what a real ultralytics checkpoint's pickle may name: module prefixes (classes inside them) and exact names
ALLOWED_PICKLE_GLOBALS: tuple[str, ...] = (
    "torch.nn.modules.",
    "ultralytics.nn.modules.",
    "ultralytics.nn.tasks.",
    "torch._utils._rebuild_",
    "torch.FloatStorage",
    "torch.HalfStorage",
    "torch.LongStorage",
    "torch.IntStorage",
    "torch.BoolStorage",
    "torch.storage.UntypedStorage",
    "torch.Size",
    "torch.float16",
    "torch.float32",
    "collections.OrderedDict",
    "builtins.set",
    "__builtin__.set",
    "ultralytics.utils.IterableSimpleNamespace",
    "ultralytics.yolo.utils.IterableSimpleNamespace",
    "types.SimpleNamespace",
    "pathlib.PosixPath",
    "pathlib.WindowsPath",
)
_EXACT = {g for g in ALLOWED_PICKLE_GLOBALS if not g.endswith((".", "_"))}
_PREFIXES = tuple(g for g in ALLOWED_PICKLE_GLOBALS if g.endswith((".", "_")))


def _allowed(name: str) -> bool:
    if name in _EXACT:
        return True
    if not name.startswith(_PREFIXES):
        return False
    if name.startswith("torch._utils._rebuild_"):
        return True
    # a class of an allowed module, never a function of it (e.g. a module-level helper with side effects)
    module, _, attr = name.rpartition(".")
    import importlib

    try:
        obj = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError):
        return False
    return isinstance(obj, type)


def check_ultralytics_weights(path: Path) -> None:
    """Refuse (DataError naming the file) an ultralytics checkpoint whose pickle names anything beyond
    :data:`ALLOWED_PICKLE_GLOBALS`; nothing in the file is executed to find out."""
    try:
        from torch.serialization import get_unsafe_globals_in_checkpoint
    except ImportError:
        raise DependencyError("torch", "fastsam", "Checking FastSAM weights") from None
    try:
        names = get_unsafe_globals_in_checkpoint(str(path))
    except Exception as exc:
        raise DataError(
            f"not a torch checkpoint archive, refused without unpickling it ({type(exc).__name__}: {exc}); "
            "pass --trust-weights only for a file you made yourself",
            path,
        ) from None
    bad = sorted(n for n in names if not _allowed(n))
    if bad:
        shown = ", ".join(bad[:5]) + (f" and {len(bad) - 5} more" if len(bad) > 5 else "")
        raise DataError(
            f"refusing to load: the pickle calls {shown}, which a FastSAM checkpoint never holds "
            "(it could run code); pass --trust-weights only for a file you made yourself",
            path,
        )


@dataclass(frozen=True)
class FastSAMConfig:
    weights: str | None = None  # local path of FastSAM-s.pt / FastSAM-x.pt (required)
    imgsz: int = 1024
    conf: float = 0.4
    iou: float = 0.9
    retina_masks: bool = True
    max_det: int = 100
    device: str = "cpu"  # "cpu", "cuda", "cuda:0", ...
    half: bool = False
    trust_weights: bool = False  # skip the allowlist check of the pickle (only for files you made)

    def __post_init__(self) -> None:
        if self.imgsz < 32 or self.imgsz % 32:
            raise ConfigError(f"fastsam: imgsz must be a positive multiple of 32, got {self.imgsz}")
        if not (0 <= self.conf <= 1 and 0 <= self.iou <= 1):
            raise ConfigError("fastsam: conf and iou must lie in [0, 1]")


def _load_fastsam(weights: Path) -> Any:
    os.environ.setdefault("YOLO_OFFLINE", "1")  # never reach for the network from a boat
    try:
        from ultralytics import FastSAM
    except ImportError:
        raise DependencyError("ultralytics", "fastsam", "The FastSAM proposer") from None
    try:
        return FastSAM(str(weights))
    except Exception as exc:  # ultralytics raises many kinds for a bad file
        raise DataError(f"cannot load FastSAM weights: {exc}", weights) from None


class FastSAMProposer:
    """``propose(image, horizon)`` -> overlapping masks (N, H, W) with confidences."""

    name = "fastsam"

    def __init__(self, config: FastSAMConfig | None = None) -> None:
        self.config = config or FastSAMConfig()
        if not self.config.weights:
            raise ConfigError(
                "the FastSAM proposer needs a local weights file (FastSAM-s.pt or FastSAM-x.pt): "
                "set fastsam.weights / --proposer-weights PATH; waterseg downloads nothing"
            )
        path = Path(self.config.weights).expanduser()
        if not path.is_file():
            raise DataError("FastSAM weights file not found", path)
        if not self.config.trust_weights:
            check_ultralytics_weights(path)
        self._model = _load_fastsam(path)

    def propose(
        self, image: np.ndarray, horizon: HorizonLine | None = None, margin_px: float = 50.0
    ) -> Proposals:
        cfg = self.config
        img = check_rgb(image)
        h, w = img.shape[:2]
        top = crop_rows(horizon, (h, w), margin_px)
        crop_bgr = np.ascontiguousarray(img[top:, :, ::-1])  # ultralytics takes OpenCV's BGR arrays
        t0 = time.perf_counter()
        results = self._model(
            crop_bgr,
            device=cfg.device,
            retina_masks=cfg.retina_masks,
            imgsz=cfg.imgsz,
            conf=cfg.conf,
            iou=cfg.iou,
            max_det=cfg.max_det,
            verbose=False,
            **({"half": True} if cfg.half else {}),
        )
        t1 = time.perf_counter()
        r = results[0]
        if r.masks is None or len(r.masks) == 0:
            out = Proposals((h, w), masks=np.zeros((0, h, w), bool), scores=np.zeros(0))
            out.timings = {"model": t1 - t0, "masks": time.perf_counter() - t1}
            return out
        data = r.masks.data.cpu().numpy() > 0.5
        n, mh, mw = data.shape
        if (mh, mw) != (h - top, w):  # retina_masks=False gives masks at the network's size
            import cv2

            data = np.stack(
                [
                    cv2.resize(m.astype(np.uint8), (w, h - top), interpolation=cv2.INTER_NEAREST) > 0
                    for m in data
                ]
            )
        masks = np.zeros((n, h, w), bool)
        masks[:, top:] = data
        scores = r.boxes.conf.cpu().numpy().astype(np.float64) if r.boxes is not None else np.ones(n)
        out = Proposals((h, w), masks=masks, scores=scores)
        out.timings = {"model": t1 - t0, "masks": time.perf_counter() - t1}
        return out
