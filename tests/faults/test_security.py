"""Fault injection: files a user (or an attacker) hands in. No payload runs; each error names the file."""

from __future__ import annotations

import os

import pytest

from waterseg.cli.main import main
from waterseg.errors import CalibrationError, ConfigError, DataError


def _evil_checkpoint(path, marker):
    torch = pytest.importorskip("torch")

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    torch.save({"model": Evil(), "train_args": {}}, path)


def _detection_model_gadget(path, marker, monkeypatch):
    """A FastSAM-looking .pt whose only global is ultralytics' own DetectionModel, built from a config dict
    whose ``activation`` is a shell command (the class interprets that string on some versions). So that the
    test holds whatever an ultralytics version does with the string, DetectionModel's constructor is also
    made to touch ``marker``: the file is safe only if nothing ever unpickles it."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("ultralytics")
    from ultralytics.nn import tasks

    real_init = tasks.DetectionModel.__init__

    def spy(self, *args, **kwargs):
        marker.touch()
        return real_init(self, *args, **kwargs)

    monkeypatch.setattr(tasks.DetectionModel, "__init__", spy)
    cfg = {
        "activation": f"__import__('os').system('touch {marker}')",
        "nc": 1,
        "scales": {"s": [0.33, 0.5, 1024]},
        "backbone": [[-1, 1, "Conv", [64, 3, 2]]],
        "head": [[-1, 1, "Conv", [64, 3, 2]]],
    }

    class Gadget:
        def __reduce__(self):
            return (tasks.DetectionModel, (cfg,))

    torch.save({"model": Gadget(), "train_args": {}, "date": "2024"}, path)


def test_fastsam_detection_model_gadget_never_runs(tmp_path, monkeypatch, capsys):
    """The allowlist of ultralytics classes that main had let this file through, and its constructor ran
    during `run stereo --proposer fastsam`; the adapter now never unpickles a FastSAM file."""
    from tests.test_runner import _simulate

    marker = tmp_path / "pwned"
    gadget = tmp_path / "FastSAM-s.pt"
    _detection_model_gadget(gadget, marker, monkeypatch)
    data = tmp_path / "seq"
    _simulate(data, n=2, size=(160, 120))
    rc = main(
        [
            "run", "stereo", "--input", str(data), "--out", str(tmp_path / "out"),
            "--proposer", "fastsam", "--proposer-weights", str(gadget), "--video", "none",
        ]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert not marker.exists()  # nothing of the file ran
    assert rc == 3 and "FastSAM-s.pt" in err and "waterseg convert fastsam" in err and "Traceback" not in err
    assert [line.startswith("error:") for line in err.splitlines() if line.strip()][-1:] == [True]
    assert sum("error" in line.lower() for line in err.splitlines()) == 1  # one line, not torch's paragraph
    from waterseg.appearance.fastsam import load_fastsam_state

    with pytest.raises(DataError, match=r"DetectionModel.*never unpickles"):
        load_fastsam_state(gadget)
    assert not marker.exists()


def test_fastsam_weights_with_a_pickle_payload_are_refused_before_unpickling(tmp_path):
    pytest.importorskip("torch")
    from waterseg.appearance import create_proposer

    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    _evil_checkpoint(evil, marker)
    with pytest.raises(DataError, match=r"evil\.pt.*system.*never unpickles"):
        create_proposer("fastsam", weights=str(evil))
    assert not marker.exists()


def test_legacy_pickle_weights_are_refused(tmp_path):
    pytest.importorskip("torch")
    import pickle

    from waterseg.appearance import create_proposer

    p = tmp_path / "old.pt"
    p.write_bytes(pickle.dumps({"a": 1}))
    with pytest.raises(DataError, match="old.pt"):
        create_proposer("fastsam", weights=str(p))


@pytest.mark.slow
def test_run_stereo_with_evil_proposer_weights_never_runs_the_payload(tmp_path, capsys):
    pytest.importorskip("torch")
    from tests.test_runner import _simulate

    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    _evil_checkpoint(evil, marker)
    data = tmp_path / "seq"
    _simulate(data, n=2, size=(160, 120))
    rc = main(
        [
            "run", "stereo", "--input", str(data), "--out", str(tmp_path / "out"),
            "--preset", "fusedwss-paper", "--proposer-weights", str(evil),
        ]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert rc != 0 and "evil.pt" in err and "Traceback" not in err
    assert not marker.exists()


def test_appearance_checkpoint_with_a_payload_is_refused(tmp_path):
    pytest.importorskip("torch")
    from waterseg.appearance import LearnedSegmenter

    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    _evil_checkpoint(evil, marker)
    with pytest.raises(DataError, match="evil.pt"):
        LearnedSegmenter(evil)
    assert not marker.exists()


BOMB = """%YAML:1.0
a: &a ["x","x","x","x","x","x","x","x","x"]
b: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]
c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]
d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]
e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]
f: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e]
g: &g [*f,*f,*f,*f,*f,*f,*f,*f,*f]
h: &h [*g,*g,*g,*g,*g,*g,*g,*g,*g]
i: &i [*h,*h,*h,*h,*h,*h,*h,*h,*h]
M1: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: *i
"""


def test_yaml_alias_bomb_is_refused_without_expanding(tmp_path, capsys):
    from waterseg import calibration
    from waterseg._yaml import expanded_size

    p = tmp_path / "bomb.yaml"
    p.write_text(BOMB)
    with pytest.raises(CalibrationError, match="bomb.yaml.*expands"):
        calibration.load(p)
    rc = main(["calib", "show", str(p)])
    err = capsys.readouterr().err
    assert rc == 4 and "expands" in err
    # the count itself is bounded by the unique objects: it stops at the limit
    import yaml

    doc = yaml.safe_load(BOMB.replace("%YAML:1.0\n", "").replace("!!opencv-matrix", ""))
    with pytest.raises(ValueError):
        expanded_size(doc, limit=10_000)


def test_yaml_bomb_in_a_config_file(tmp_path):
    from waterseg.config import load_yaml
    from waterseg.stereo import StereoPipelineConfig

    p = tmp_path / "cfg.yaml"
    p.write_text(BOMB.replace("%YAML:1.0\n", "").replace("!!opencv-matrix", ""))
    with pytest.raises(ConfigError, match="expands"):
        load_yaml(StereoPipelineConfig, p)


def test_recursive_alias_is_refused():
    from waterseg._yaml import YAMLTooLarge, expanded_size

    a: list = [1]
    a.append(a)
    with pytest.raises(YAMLTooLarge, match="itself"):
        expanded_size(a)


def test_oversized_calibration_is_refused_before_parsing(tmp_path, monkeypatch):
    import yaml

    from waterseg import calibration

    def never(*a, **k):
        raise AssertionError("an oversized file must not be parsed")

    monkeypatch.setattr(yaml, "load", never)
    p = tmp_path / "big.yaml"
    p.write_text("%YAML:1.0\nM1: [" + ",".join(["1.0"] * 600_000) + "]\n")
    with pytest.raises(CalibrationError, match="big.yaml.*bytes"):
        calibration.load(p)
