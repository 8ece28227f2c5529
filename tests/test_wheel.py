"""The wheel carries waterseg whole, its weights included: ``python -m build``, install the wheel with the
``nn`` extra in a fresh venv, then run ``waterseg demo`` and ``waterseg run mono`` from a folder with no
source tree. CI runs this once (it is part of the suite).

The venv sees the test environment's site-packages (``--system-site-packages``) so that torch and the
other dependencies are not downloaded again; waterseg itself comes only from the wheel (the test checks
that the imported package lives in the venv, not in the source tree)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def _run(
    cmd: list[str], cwd: Path, env: dict[str, str], timeout: int = 900
) -> subprocess.CompletedProcess[str]:
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, (
        f"{' '.join(cmd)} -> {res.returncode}\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    )
    return res


def test_the_wheel_installs_and_runs_without_the_source_tree(tmp_path):
    pytest.importorskip("build", reason="the dev extra's 'build' is not installed")
    pytest.importorskip("torch", reason="the wheel test installs the nn extra")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env |= {"HF_HUB_OFFLINE": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    dist = tmp_path / "dist"
    _run(
        [sys.executable, "-m", "build", "--wheel", "--outdir", str(dist), str(ROOT)],
        tmp_path,
        env,
    )
    (wheel,) = dist.glob("waterseg-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for shipped in ("waterseg/weights/appearance-lite0-fpn.pt", "waterseg/weights/cm-unet-sim.pt"):
        assert shipped in names, f"{shipped} is not in the wheel"
    assert not [n for n in names if n.startswith(("tests/", "benchmarks/"))]

    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], tmp_path, env)
    py = venv / "bin" / "python"
    # the wheel, not the editable source install, must be what the venv imports
    _run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--force-reinstall", str(wheel)], tmp_path, env)
    _run(
        [str(py), "-m", "pip", "install", "-q", "-c", str(ROOT / "constraints.txt"), f"{wheel}[nn]"],
        tmp_path,
        env,
    )
    work = tmp_path / "work"
    work.mkdir()
    where = _run([str(py), "-c", "import waterseg, sys; print(waterseg.__file__)"], work, env).stdout.strip()
    assert Path(where).is_relative_to(venv) and not Path(where).is_relative_to(ROOT), where
    exe = str(venv / "bin" / "waterseg")

    _run([exe, "demo", "--frames", "12", "--size", "320x240", "--out", "demo"], work, env)
    result = json.loads((work / "demo" / "demo.json").read_text())
    assert (work / "demo" / "report.html").is_file() and result["frames"] == 12
    assert "skipped" not in result.get("lidar", {"skipped": "missing"}), result.get(
        "lidar"
    )  # the CM weights came along

    import cv2

    photo = work / "photo.jpg"
    rng = np.random.default_rng(0)
    img = np.zeros((240, 320, 3), np.uint8)
    img[:110] = (200, 170, 120)  # sky
    img[110:] = (60, 90, 40)  # water
    cv2.imwrite(str(photo), img + rng.integers(0, 20, img.shape, dtype=np.uint8))
    _run([exe, "run", "mono", "--input", str(photo), "--out", "mono"], work, env)
    mask = cv2.imread(str(work / "mono" / "masks" / "photo.png"), cv2.IMREAD_UNCHANGED)
    assert mask.shape == (240, 320) and set(np.unique(mask)) <= {0, 1, 2}
    summary = json.loads((work / "mono" / "summary.json").read_text())
    assert summary["frames_succeeded"] == 1
