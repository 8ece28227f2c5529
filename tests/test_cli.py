import json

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
    assert data["pipelines"]["stereo (FusedWSS)"]["needs"] == ["core"]
    assert data["pipelines"]["lidar (CM)"]["needs"] == ["core", "nn"]


def test_info_table():
    result = runner.invoke(app, ["info"])
    assert result.exit_code == 0
    assert "Extras" in result.output and "Pipelines" in result.output


def test_calib_show(tmp_path):
    p = tmp_path / "calibration.yaml"
    p.write_text(SAMPLES["opencv-yaml"][0])
    result = runner.invoke(app, ["calib", "show", str(p)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["format"] == "opencv-yaml" and data["type"] == "StereoCalibration"
    assert abs(data["calibration"]["T"][0] + 0.30125) < 1e-9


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
