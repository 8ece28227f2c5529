import json

import pytest
from typer.testing import CliRunner

from waterseg import __version__
from waterseg.cli.main import app, main

from .calibration.samples import SAMPLES

runner = CliRunner()


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and __version__ in result.output


def test_info_json_lists_extras_and_pipelines():
    result = runner.invoke(app, ["info", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["version"] == __version__
    assert data["extras"]["core"]["installed"] is True
    assert set(data["extras"]) >= {"core", "nn", "fastsam", "ros", "bench", "dev"}
    assert data["pipelines"]["stereo"]["needs"] == ["core"]  # the registered pipelines, by name
    assert data["pipelines"]["lidar"]["needs"] == ["core", "nn"]
    assert data["pipelines"]["mono"]["needs"] == ["core", "nn|openvino"]  # either runs the network
    assert data["defaults"]["stereo"]["preset"] in ("waterseg", "fused")
    # the devices and runtimes it sees, for what is installed
    import importlib.util

    acc = data["accelerators"]
    assert ("torch" in acc) == (importlib.util.find_spec("torch") is not None)
    if "torch" in acc:
        assert acc["torch"][0] == "cpu"
    if importlib.util.find_spec("onnxruntime") is not None:
        assert "CPUExecutionProvider" in acc["onnxruntime"]
    # which stereo preset runs without --preset: the core install keeps the graph + coverage default
    nn = all(importlib.util.find_spec(m) for m in ("torch", "segmentation_models_pytorch", "timm"))
    ov = importlib.util.find_spec("openvino") is not None
    assert data["defaults"]["stereo"]["preset"] == ("fused" if nn or ov else "waterseg")
    assert data["appearance_backend"]["backend"] == ("openvino" if ov else "torch")
    if ov:  # two frames at once in a run of frames on 2 cores or more
        from waterseg._shared import usable_cpus

        want = "2" if usable_cpus() >= 2 else "1"
        assert data["appearance_backend"]["frames_at_once_in_a_run"] == want


def test_run_stereo_without_a_preset_runs_the_installs_default(tmp_path):
    """No torch: today's graph proposer + coverage rule, and no torch imported; with the nn extra: the
    fused preset (the learned appearance network judges the segments with the plane), whose network runs
    on torch only without the openvino extra (with it: the INT8 network on OpenVINO, and no torch)."""
    import importlib.util
    import subprocess
    import sys

    import yaml

    from .test_runner import _simulate

    _simulate(tmp_path / "seq", n=2, seed=3, size=(160, 120))
    code = (
        "import sys; from waterseg.cli.main import main; rc = main(sys.argv[1:]); "
        "assert ('torch' in sys.modules) == bool(%r); sys.exit(rc)"
    )
    nn = all(importlib.util.find_spec(m) for m in ("torch", "segmentation_models_pytorch", "timm"))
    ov = importlib.util.find_spec("openvino") is not None
    args = [
        "run",
        "stereo",
        "--input",
        str(tmp_path / "seq"),
        "--out",
        str(tmp_path / "out"),
        "--video",
        "none",
    ]
    proc = subprocess.run(
        [sys.executable, "-c", code % (nn and not ov), *args], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    run_file = yaml.safe_load((tmp_path / "out" / "config.yaml").read_text())
    assert run_file["pipeline"] == "stereo" and run_file["run"]["input"] == str(tmp_path / "seq")
    used = run_file["config"]
    assert used["fusion"]["rule"] == ("agree" if nn or ov else "coverage")
    assert used["proposer"] == "graph"


def test_info_table():
    result = runner.invoke(app, ["info"])
    assert result.exit_code == 0
    assert "Extras" in result.output and "Pipelines" in result.output


def test_calib_show(tmp_path):
    p = tmp_path / "calibration.yaml"
    p.write_text(SAMPLES["opencv-yaml"][0])
    result = runner.invoke(app, ["calib", "show", str(p), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["format"] == "opencv-yaml" and data["type"] == "StereoCalibration"
    assert abs(data["calibration"]["T"][0] + 0.30125) < 1e-9


def test_calib_show_summary_of_every_format(tmp_path):
    """The human summary names image size, focal length, baseline and LiDAR-to-camera pose, per format."""
    for name, (text, *_rest) in SAMPLES.items():
        p = tmp_path / f"{name}.txt"
        p.write_text(text)
        result = runner.invoke(app, ["calib", "show", str(p)])
        assert result.exit_code == 0, (name, result.output)
        assert result.output.startswith(f"{p}: {name}") and "--json" in result.output
        assert "Traceback" not in result.output and "no summary" not in result.output, name
    p = tmp_path / "calibration.yaml"
    p.write_text(SAMPLES["opencv-yaml"][0])
    out = runner.invoke(app, ["calib", "show", str(p)]).output
    assert "baseline: 0.3013 m" in out and "image size:" in out and "focal" in out
    p = tmp_path / "kitti.txt"
    p.write_text(SAMPLES["kitti-object"][0])
    out = runner.invoke(app, ["calib", "show", str(p)]).output
    assert (
        "LiDAR to rectified camera 0: translation" in out
        and "rotation" in out
        and "baseline cameras 2-3" in out
    )


def test_calib_error_is_one_line_with_exit_code(tmp_path, capsys):
    p = tmp_path / "000000.txt"
    p.write_text(SAMPLES["kitti-object"][0].replace("P2:", "P9:"))
    code = main(["calib", "show", str(p), "--format", "kitti-object"])
    err = capsys.readouterr().err
    assert code == 4
    assert "error:" in err and "key 'P2': missing" in err and "Traceback" not in err


def test_no_torch_import_in_core():
    import subprocess
    import sys

    code = "import sys, waterseg, waterseg.geometry, waterseg.calibration, waterseg.cli.main; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_training_commands_list_their_registries():
    """The training choices shown in help (the CLI imports no torch) are exactly the registries' names."""
    pytest.importorskip("torch")
    from waterseg.cli import train as cli_train
    from waterseg.models import MODELS
    from waterseg.train import TRAIN_PRESETS
    from waterseg.train.appearance import APPEARANCE_PRESETS

    assert tuple(TRAIN_PRESETS) == cli_train.CM_PRESETS
    assert tuple(MODELS) == cli_train.CM_ARCHS
    assert tuple(APPEARANCE_PRESETS) == cli_train.APPEARANCE_PRESETS
