"""Every usage error is one clear usage message and exit 2, never a traceback (typer vendors its click)."""

from __future__ import annotations

import pytest

from waterseg.cli.main import main


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["run"],
        ["run", "stereo", "--input", "x"],  # missing --out
        ["simulate", "--frames", "abc", "--out", "x"],
        ["simulate", "--frames", "-1", "--out", "x"],
        ["nosuchcommand"],
        ["run", "stereo", "--bogus"],
        ["run", "mono", "--input", "x"],
    ],
)
def test_usage_errors_exit_2_without_traceback(argv, capsys):
    rc = main(argv)
    captured = capsys.readouterr()
    text = captured.out + captured.err
    assert rc == 2, text
    assert "Traceback" not in text
    assert "Usage" in text or "Commands" in text


def test_missing_input_is_one_line(tmp_path, capsys):
    rc = main(["run", "mono", "--input", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 3 and "nothing" in err and "Traceback" not in err


def test_device_cuda_without_a_gpu_is_a_clear_error(tmp_path, capsys):
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("a GPU is present")
    img = tmp_path / "a.png"
    import numpy as np

    from waterseg.io import write_image

    write_image(img, np.zeros((32, 32, 3), np.uint8))
    rc = main(["run", "mono", "--input", str(img), "--out", str(tmp_path / "o"), "--device", "cuda"])
    err = capsys.readouterr().err
    assert rc == 2 and "cuda" in err.lower() and "Traceback" not in err


#: as a core install has it: neither torch nor OpenVINO (which runs the shipped INT8 network without torch)
NO_TORCH = """
import sys
class _Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("torch", "openvino", "nncf"):
            raise ImportError(f"No module named {name!r} (blocked by the test)")
        return None
sys.meta_path.insert(0, _Block())
from waterseg.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "lidar", "--input", "{tmp}", "--out", "{tmp}/o", "--checkpoint", "{tmp}/c.pt"],
        ["run", "mono", "--input", "{tmp}/a.png", "--out", "{tmp}/o"],
        ["train", "cm", "--data", "{tmp}", "--out", "{tmp}/o"],
        ["train", "appearance", "--data", "oasis:{tmp}", "--out", "{tmp}/o"],
        ["ablate", "--table", "1", "--data", "{tmp}"],
    ],
)
def test_core_install_names_the_extra_it_needs(tmp_path, argv):
    """As in an install without torch: one line naming the nn extra, exit 5, no traceback."""
    import subprocess
    import sys

    import numpy as np

    from waterseg.io import write_image

    write_image(tmp_path / "a.png", np.zeros((32, 32, 3), np.uint8))
    args = [a.format(tmp=tmp_path) for a in argv]
    r = subprocess.run([sys.executable, "-c", NO_TORCH, *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 5, r.stderr
    assert "waterseg[nn]" in r.stderr and "Traceback" not in r.stderr


def test_the_core_default_stays_graph_and_coverage_and_fused_names_the_nn_extra(tmp_path):
    """Without torch the stereo default is today's graph proposer + coverage rule; the fused preset (the
    learned appearance network in the agree rule) is a one-line set-up error naming the nn extra."""
    import dataclasses
    import subprocess
    import sys

    from waterseg.sim import create_config, generate, write_sequence
    from waterseg.stereo.pipeline import PIPELINE_PRESETS, StereoPipelineConfig

    default = StereoPipelineConfig()
    assert default.proposer == "graph" and default.fusion.rule == "coverage"
    assert PIPELINE_PRESETS["fused"].fusion.rule == "agree"
    cfg = create_config("harbour-day", frames=1, seed=0)
    cfg = dataclasses.replace(
        cfg,
        lidar=dataclasses.replace(cfg.lidar, enabled=False),
        camera=dataclasses.replace(cfg.camera, width=160, height=120),
    )
    write_sequence(tmp_path / "seq", cfg, "waterseg", generate(cfg))
    args = [
        "run",
        "stereo",
        "--input",
        str(tmp_path / "seq"),
        "--out",
        str(tmp_path / "o"),
        "--preset",
        "fused",
    ]
    r = subprocess.run([sys.executable, "-c", NO_TORCH, *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 5, r.stderr
    assert "waterseg[nn]" in r.stderr and "Traceback" not in r.stderr
    assert len([line for line in r.stderr.splitlines() if "error" in line]) == 1


NO_RAY = NO_TORCH.replace('("torch", "openvino", "nncf")', '("torch", "openvino", "nncf", "ray")')


def test_engine_ray_without_the_ray_extra_names_it_and_writes_nothing(tmp_path):
    """A fleet with --engine ray where ray is not installed: one line naming the ray extra, exit 5, and no
    output folder (the engine is checked before the fleet claims its folder)."""
    import subprocess
    import sys

    for name in ("dawn", "dusk"):
        (tmp_path / "fleet" / name / "left").mkdir(parents=True)
        (tmp_path / "fleet" / name / "right").mkdir(parents=True)
    args = [
        "run",
        "stereo",
        "--input",
        str(tmp_path / "fleet"),
        "--out",
        str(tmp_path / "o"),
        "--engine",
        "ray",
        "--preset",  # (the blocker above raises in find_spec, which no real install does)
        "waterseg",
    ]
    r = subprocess.run([sys.executable, "-c", NO_RAY, *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 5, r.stderr
    assert "waterseg[ray]" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()
