"""Shared helpers for the benchmark scripts: machine facts, a results folder, JSON output."""

from __future__ import annotations

import contextlib
import json
import os
import platform
import subprocess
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
