"""Shared helpers for the benchmark scripts: machine facts, a results folder, JSON output."""

from __future__ import annotations

import contextlib
import json
import os
import platform
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import waterseg

RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> dict[str, Any]:
    info: dict[str, Any] = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "waterseg": waterseg.__version__,
        "cpu": cpu_info(),
    }
    try:
        import cv2
        import numpy as np

        info["numpy"] = np.__version__
        info["opencv"] = cv2.__version__
    except ImportError:
        pass
    with contextlib.suppress(OSError):
        info["git"] = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=False,
            cwd=Path(__file__).parent,
        ).stdout.strip()
    return info


def cpu_info() -> dict[str, Any]:
    """The CPU's model, its vector / matrix flags (AVX2, AVX-512, VNNI, AMX: what INT8 and BF16 run on) and
    OpenVINO's view of its precisions, when installed."""
    info: dict[str, Any] = {"model": platform.processor() or platform.machine(), "flags": []}
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["model"] = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = line.split(":", 1)[1].split()
                info["flags"] = sorted(
                    f for f in flags if f.startswith(("avx", "amx")) or f in ("fma", "f16c")
                )
                break
    with contextlib.suppress(ImportError):
        from waterseg.appearance.openvino_runtime import cpu_precisions

        info["openvino_precisions"] = cpu_precisions()
    return info


def write_json(name: str, payload: dict[str, Any]) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps({"machine": machine(), **payload}, indent=2))
    return path


def export_appearance(size: tuple[int, int] | None = None) -> Path:
    """The shipped appearance network exported to ONNX (at ``size`` (W, H), default its own) by the CLI in
    its own process, so that the calling one never imports torch (nor pays for its threads)."""
    import sys
    import tempfile

    path = Path(tempfile.mkdtemp()) / "appearance.onnx"
    cmd = [
        sys.executable,
        "-m",
        "waterseg.cli.main",
        "export",
        "onnx",
        "--model",
        "appearance",
        "--out",
        str(path),
    ]
    if size is not None:
        cmd += ["--size", f"{size[0]}x{size[1]}"]
    subprocess.run(cmd, check=True, capture_output=True)
    return path


def random_cm_network(
    work: Path, batch: dict[str, Any], preset: str = "cpu-small", arch: str = "cm-unet"
) -> Any:
    """A randomly initialised CM network of ``arch`` (640x320, 16k points) saved to ``work``, exported to ONNX
    and opened: (torch model, OnnxCMNetwork, the batch's first frame as numpy with the image scaled to
    0..1, as the ONNX graph takes it)."""
    import torch

    from waterseg.config import to_dict
    from waterseg.export import export_cm_onnx
    from waterseg.lidar.onnx_runtime import OnnxCMNetwork
    from waterseg.models import CMNet
    from waterseg.models.checkpoint import save_checkpoint
    from waterseg.train import create_train_config

    lo, hi = batch["image"].min(), batch["image"].max()
    frame = {k: v[0].numpy() for k, v in batch.items()} | {
        "image": ((batch["image"][0] - lo) / (hi - lo)).numpy()
    }
    torch.manual_seed(0)
    cfg = create_train_config(preset, arch)
    model = CMNet(cfg.model).eval()
    ck = work / f"{arch}.pt"
    meta = {"train_config": {"size": [640, 320], "num_points": 16384}}
    save_checkpoint(
        {
            "model": model.state_dict(),
            "model_config": json.dumps(to_dict(cfg.model)),
            "meta": json.dumps(meta),
        },
        ck,
    )
    return model, OnnxCMNetwork(export_cm_onnx(work / f"{arch}.onnx", ck)), frame


ROOT = Path(__file__).resolve().parents[1]


def short_revision(rev: str) -> str:
    """The short hash of a revision of this repository (the A/B scripts' ``--against``); exits with a
    one-line error for one it does not have."""
    out = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short", rev], capture_output=True, text=True
    )
    if out.returncode or not out.stdout.strip():
        raise SystemExit(f"error: {rev!r} is not a revision of this repository")
    return out.stdout.strip()


@contextlib.contextmanager
def checkout(rev: str, folder: Path) -> Iterator[Path]:
    """``rev`` checked out with ``git worktree`` at ``folder`` for the block (removed after it): its
    ``src`` folder, to import the earlier code from (``PYTHONPATH``)."""
    subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(folder), rev], check=True
    )
    try:
        yield folder / "src"
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(folder)], check=False)
