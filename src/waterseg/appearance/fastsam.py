"""FastSAM adapter (ultralytics, the optional ``fastsam`` extra, AGPL-3.0).

FusedWSS runs FastSAM in "segment everything" mode on the image below the horizon minus 50 px, with
retina masks, imgsz 1024, conf 0.4 and iou 0.9 (the FastSAM authors' settings); those are the defaults.

Weights are a local file, and waterseg never unpickles it. An ultralytics ``.pt`` (FastSAM-s.pt,
FastSAM-x.pt) is a pickle whose classes are rebuilt by calling them with data from the file. That data
is code in all but name: ultralytics' own model classes interpret configuration strings when they are
built. No allowlist of classes can make that safe, so waterseg builds the network itself from the
architecture YAML that ultralytics ships (YOLOv8-seg, the architecture of both FastSAM sizes). It then
loads only tensors into it: a safetensors file, or a ``.pt`` holding a plain state dict, read with
``torch.load(weights_only=True)``. The width of the stem gives the scale (s, x, ...). The head gives the
number of classes. A file whose tensors do not fit that network is refused.

An original ultralytics checkpoint is converted once, on purpose, by its owner:
``waterseg convert fastsam FastSAM-s.pt FastSAM-s.safetensors --trust-weights``
(:func:`convert_fastsam_checkpoint`). That unpickles the file, so the flag is required, and it is the
only place where the flag exists.
"""

from __future__ import annotations

import hashlib
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from waterseg.appearance.base import Proposals, check_rgb, crop_rows
from waterseg.errors import ConfigError, DataError, DependencyError
from waterseg.types import HorizonLine

__all__ = [
    "FASTSAM_SCALES",
    "FastSAMConfig",
    "FastSAMProposer",
    "build_fastsam_network",
    "convert_fastsam_checkpoint",
    "load_fastsam_state",
]

#: YOLOv8-seg scales by the stem's output channels (model.0.conv.weight: (C, 3, 3, 3))
FASTSAM_SCALES: dict[int, str] = {16: "n", 32: "s", 48: "m", 64: "l", 80: "x"}
_STEM = "model.0.conv.weight"
_CLASS_HEAD = "model.22.cv3.0.2.weight"  # the Segment head's first class-logit convolution: (nc, C, 1, 1)
FORMAT = "waterseg-fastsam-v1"


def _convert_hint(path: Path) -> str:
    return (
        f"convert it once with `waterseg convert fastsam {path} {path.with_suffix('.safetensors')} "
        "--trust-weights` (only for a file whose source you trust) and pass the .safetensors file"
    )


def _read_tensors(path: Path) -> tuple[dict[str, Any], dict[str, str]]:
    """The tensors of ``path`` and its metadata, without unpickling anything beyond plain tensors."""
    try:
        import torch
    except ImportError:
        raise DependencyError("torch", "fastsam", "The FastSAM proposer") from None
    with path.open("rb") as fh:
        head = fh.read(8)  # the format from its first bytes, not the whole file
    if path.suffix.lower() == ".safetensors" or (len(head) == 8 and not head.startswith(b"PK")):
        try:
            from safetensors import safe_open
        except ImportError:
            raise DependencyError("safetensors", "fastsam", "Reading FastSAM weights") from None
        try:
            with safe_open(str(path), framework="pt") as fh:
                meta = dict(fh.metadata() or {})
                return {k: fh.get_tensor(k) for k in fh.keys()}, meta  # noqa: SIM118 - not a dict
        except Exception as exc:
            if path.suffix.lower() == ".safetensors":
                msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise DataError(f"not a readable safetensors file ({msg})", path) from None
    try:
        with warnings.catch_warnings():  # torch warns of pickle protocols it may not read: refused anyway
            warnings.simplefilter("ignore")
            obj = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:
        names = _pickled_globals(path)
        if names:
            shown = ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")
            raise DataError(
                f"holds pickled Python objects ({shown}: an ultralytics checkpoint?), which waterseg never "
                f"unpickles because unpickling can run code; {_convert_hint(path)}",
                path,
            ) from None
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DataError(
            f"not a weights file waterseg reads (safetensors, or a .pt of a plain state dict): {first[:200]}",
            path,
        ) from None
    if isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
        meta = {
            str(k): str(v) for k, v in obj.items() if k != "state_dict" and isinstance(v, str | int | float)
        }
        obj = obj["state_dict"]
    else:
        meta = {}
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise DataError("expected a state dict of tensors (name -> tensor)", path)
    return dict(obj), meta


def _pickled_globals(path: Path) -> list[str]:
    """The classes and functions a torch checkpoint's pickle would call, read without running any of them
    (empty for a file that is no torch checkpoint)."""
    try:
        from torch.serialization import get_unsafe_globals_in_checkpoint

        return sorted(get_unsafe_globals_in_checkpoint(str(path)))
    except Exception:
        return []


def _architecture(state: dict[str, Any], path: Path) -> tuple[str, int]:
    """(scale, number of classes) of a YOLOv8-seg state dict, from its tensors' shapes."""
    stem, head = state.get(_STEM), state.get(_CLASS_HEAD)
    if stem is None or head is None or stem.ndim != 4 or head.ndim != 4:
        raise DataError(
            f"not a FastSAM / YOLOv8-seg network (no {_STEM!r} / {_CLASS_HEAD!r} tensors of 4 dimensions)",
            path,
        )
    scale = FASTSAM_SCALES.get(int(stem.shape[0]))
    nc = int(head.shape[0])
    if scale is None or not 1 <= nc <= 1000:
        raise DataError(
            f"not a FastSAM / YOLOv8-seg network (stem width {int(stem.shape[0])}, {nc} classes)", path
        )
    return scale, nc


def _yolo_env() -> None:
    os.environ.setdefault("YOLO_OFFLINE", "1")  # never reach for the network from a boat
    if "YOLO_CONFIG_DIR" not in os.environ:  # ultralytics writes a settings file: never into a user's home
        import tempfile

        os.environ["YOLO_CONFIG_DIR"] = os.path.join(tempfile.gettempdir(), "waterseg-ultralytics")


def build_fastsam_network(scale: str, nc: int) -> Any:
    """A YOLOv8-seg network of ``scale`` and ``nc`` classes from the architecture YAML ultralytics ships
    (never from a file a user hands in), randomly initialised."""
    _yolo_env()
    try:
        from ultralytics.nn.tasks import SegmentationModel
    except ImportError:
        raise DependencyError("ultralytics", "fastsam", "The FastSAM proposer") from None
    if scale not in FASTSAM_SCALES.values():
        raise ConfigError(f"fastsam: unknown scale {scale!r} ({', '.join(FASTSAM_SCALES.values())})")
    return SegmentationModel(f"yolov8{scale}-seg.yaml", nc=int(nc), verbose=False)


def load_fastsam_state(path: str | Path) -> Any:
    """The FastSAM network of a weights file (safetensors or state-dict .pt), built from ultralytics' own
    YAML with only the file's tensors loaded into it; DataError naming the file for anything else."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise DataError("FastSAM weights file not found", path)
    state, _meta = _read_tensors(path)
    scale, nc = _architecture(state, path)
    net = build_fastsam_network(scale, nc)
    own = net.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    wrong = sorted(k for k in set(own) & set(state) if tuple(own[k].shape) != tuple(state[k].shape))
    if missing or unexpected or wrong:
        what = (
            (f"{len(missing)} missing (e.g. {missing[0]})" if missing else "")
            + (f" {len(unexpected)} unexpected (e.g. {unexpected[0]})" if unexpected else "")
            + (f" {len(wrong)} of the wrong shape (e.g. {wrong[0]})" if wrong else "")
        )
        raise DataError(f"the tensors do not fit a YOLOv8{scale}-seg network: {what.strip()}", path)
    net.load_state_dict(state, strict=True)
    return net.float().eval()


def convert_fastsam_checkpoint(
    src: str | Path, dst: str | Path, *, trust_weights: bool = False
) -> dict[str, Any]:
    """Convert an original ultralytics FastSAM ``.pt`` into a safetensors file that waterseg loads without
    unpickling. This *does* unpickle ``src`` (running whatever it holds), so ``trust_weights`` must say that
    its owner trusts the file. Returns what was written (scale, classes, tensors, sha256 of ``src``)."""
    src, dst = Path(src).expanduser(), Path(dst).expanduser()
    if not trust_weights:
        raise ConfigError(
            f"converting {src} unpickles it, which runs any code it holds: pass --trust-weights if, and only "
            "if, you trust where the file came from"
        )
    if not src.is_file():
        raise DataError("file not found", src)
    if dst.suffix.lower() != ".safetensors":
        raise ConfigError(f"the output must be a .safetensors file, got {dst}")
    if dst.resolve() == src.resolve():
        raise ConfigError("the output must not replace the input")
    _yolo_env()
    try:
        import torch
        from safetensors.torch import save as save_safetensors
    except ImportError:
        raise DependencyError("safetensors", "fastsam", "Converting FastSAM weights") from None
    try:
        import ultralytics  # noqa: F401 - the checkpoint's classes live there
    except ImportError:
        raise DependencyError("ultralytics", "fastsam", "Converting FastSAM weights") from None
    try:
        ckpt = torch.load(str(src), map_location="cpu", weights_only=False)  # trusted by its owner
    except Exception as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DataError(f"cannot read the checkpoint: {first}", src) from None
    model: Any = (ckpt.get("ema") or ckpt.get("model")) if isinstance(ckpt, dict) else ckpt
    if model is not None and hasattr(model, "state_dict"):
        state = model.float().state_dict()
    elif isinstance(model, dict):
        state = model
    else:
        raise DataError("no network in the checkpoint (expected its 'model' entry)", src)
    state = {
        k: (v.detach().float() if v.is_floating_point() else v.detach()).contiguous()
        for k, v in state.items()
        if isinstance(v, torch.Tensor)
    }
    scale, nc = _architecture(state, src)
    sha = hashlib.sha256()
    with src.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            sha.update(block)
    digest = sha.hexdigest()
    meta = {"format": FORMAT, "architecture": f"yolov8{scale}-seg", "nc": str(nc), "source_sha256": digest}
    from waterseg.io import atomic_write_bytes

    data = save_safetensors(state, metadata=meta)
    tmp_check = dst.with_name(f".{dst.stem}.check.safetensors")
    try:
        atomic_write_bytes(tmp_check, data)
        load_fastsam_state(tmp_check)  # the converted file loads as every run will load it
        os.replace(tmp_check, dst)
    finally:
        tmp_check.unlink(missing_ok=True)
    return {
        "output": str(dst),
        "architecture": f"yolov8{scale}-seg",
        "classes": nc,
        "tensors": len(state),
    } | {"source_sha256": digest}


@dataclass(frozen=True)
class FastSAMConfig:
    weights: str | None = (
        None  # local FastSAM weights: .safetensors (`waterseg convert fastsam`) or a state dict
    )
    imgsz: int = 1024
    conf: float = 0.4
    iou: float = 0.9
    retina_masks: bool = True
    max_det: int = 100
    device: str = "cpu"  # "cpu", "cuda", "cuda:0", ...
    half: bool = False

    def __post_init__(self) -> None:
        if self.imgsz < 32 or self.imgsz % 32:
            raise ConfigError(f"fastsam: imgsz must be a positive multiple of 32, got {self.imgsz}")
        if not (0 <= self.conf <= 1 and 0 <= self.iou <= 1):
            raise ConfigError("fastsam: conf and iou must lie in [0, 1]")
        if self.max_det < 1:
            raise ConfigError(f"fastsam: max_det must be at least 1, got {self.max_det}")


def _predictor(net: Any, cfg: FastSAMConfig) -> Any:
    """ultralytics' FastSAM predictor (its pre- and post-processing) around a network built here."""
    try:
        from ultralytics.models.fastsam import FastSAMPredictor
    except ImportError:
        raise DependencyError("ultralytics", "fastsam", "The FastSAM proposer") from None
    overrides = {
        "task": "segment",
        "mode": "predict",
        "save": False,
        "verbose": False,
        "batch": 1,
        "rect": True,
        "imgsz": cfg.imgsz,
        "conf": cfg.conf,
        "iou": cfg.iou,
        "retina_masks": cfg.retina_masks,
        "max_det": cfg.max_det,
        "device": cfg.device,
    }
    if cfg.half:
        overrides["half"] = True
    pred = FastSAMPredictor(overrides=overrides)
    pred.setup_model(model=net, verbose=False)
    return pred


class FastSAMProposer:
    """``propose(image, horizon)`` -> overlapping masks (N, H, W) with confidences."""

    name = "fastsam"

    def __init__(self, config: FastSAMConfig | None = None) -> None:
        self.config = config or FastSAMConfig()
        if not self.config.weights:
            raise ConfigError(
                "the FastSAM proposer needs a local weights file (FastSAM-s / FastSAM-x, converted once with "
                "`waterseg convert fastsam IN.pt OUT.safetensors --trust-weights`): set fastsam.weights / "
                "--proposer-weights PATH; waterseg downloads nothing"
            )
        self._predictor = _predictor(load_fastsam_state(self.config.weights), self.config)

    def propose(
        self, image: np.ndarray, horizon: HorizonLine | None = None, margin_px: float = 50.0
    ) -> Proposals:
        img = check_rgb(image)
        h, w = img.shape[:2]
        top = crop_rows(horizon, (h, w), margin_px)
        crop_bgr = np.ascontiguousarray(img[top:, :, ::-1])  # ultralytics takes OpenCV's BGR arrays
        t0 = time.perf_counter()
        results = self._predictor(source=crop_bgr, stream=False)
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
