"""Malformed calibrations: every failure is a CalibrationError naming the file (and the key where there is
one), found at load; a Hypothesis fuzzer mutates every format, structurally and as text."""

from __future__ import annotations

import uuid

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.calibration.samples import OPENCV_MODD2, SAMPLES
from waterseg import calibration
from waterseg.errors import CalibrationError

MATRIX = "M1: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 8.4557e+02, 0., 6.3960e+02, 0., 8.4460e+02, 4.7490e+02, 0., 0., 1. ]\n"


def _with(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


P_RECT = (
    "R1: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [1., 0., 0., 0., 1., 0., 0., 0., 1.]\n"
    "R2: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [1., 0., 0., 0., 1., 0., 0., 0., 1.]\n"
    "P1: !!opencv-matrix\n   rows: 3\n   cols: 4\n   dt: d\n   data: [{fx}, 0., 640., 0., 0., 845., 475., 0., 0., 0., 1., 0.]\n"
    "P2: !!opencv-matrix\n   rows: 3\n   cols: 4\n   dt: d\n   data: [845., 0., 640., -254000., 0., 845., 475., 0., 0., 0., 1., 0.]\n"
    "Q: !!opencv-matrix\n   rows: 4\n   cols: 4\n   dt: d\n   data: [1., 0., 0., -640., 0., 1., 0., -475., 0., 0., 0., 845., 0., 0., 0.0033, 0.]\n"
)

CASES = {
    "a 400-digit integer": (_with(OPENCV_MODD2, "8.4557e+02", "1" + "0" * 400), "M1"),
    "rows: true": (_with(OPENCV_MODD2, "rows: 3", "rows: true"), "M1"),
    "sizes [-1, -9]": (_with(OPENCV_MODD2, "rows: 3\n   cols: 3", "sizes: [-1, -9]"), "M1"),
    "imageSize 99999999999": (
        _with(OPENCV_MODD2, "imageSize: [ 1278, 958 ]", "imageSize: [ 99999999999, 480 ]"),
        "imageSize",
    ),
    "deep nesting": (OPENCV_MODD2 + "deep: " + "[" * 5000 + "]" * 5000 + "\n", None),
    "P1 with fx = -1": (OPENCV_MODD2 + P_RECT.format(fx="-1."), "P1"),
    "2_2_8.5": (_with(OPENCV_MODD2, "8.4557e+02", "2_2_8.5"), "M1"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_malformed_opencv_yaml_is_a_calibration_error_naming_the_key(tmp_path, case):
    text, key = CASES[case]
    p = tmp_path / "calibration.yaml"
    p.write_text(text)
    with pytest.raises(CalibrationError) as info:
        calibration.load(p)
    assert "calibration.yaml" in str(info.value)
    if key is not None:
        assert info.value.key == key, str(info.value)


def test_a_good_stored_rectification_still_loads(tmp_path):
    p = tmp_path / "calibration.yaml"
    p.write_text(OPENCV_MODD2 + P_RECT.format(fx="845."))
    assert calibration.load(p).P1[0, 0] == 845.0


def test_detection_names_the_missing_key_of_the_likely_format(tmp_path):
    text, name = SAMPLES["kitti-object"]
    p = tmp_path / name
    p.write_text(
        "\n".join(line for line in text.splitlines() if not line.startswith("Tr_velo_to_cam")) + "\n"
    )
    with pytest.raises(CalibrationError, match="kitti-object calibration but lacks Tr_velo_to_cam") as info:
        calibration.load(p)
    assert info.value.key == "Tr_velo_to_cam"


def _mutate_text(text: str, data: st.DataObject) -> str:
    ops = data.draw(
        st.lists(st.sampled_from(["delete", "insert", "duplicate", "swap"]), min_size=1, max_size=4)
    )
    for op in ops:
        if not text:
            break
        i = data.draw(st.integers(0, len(text) - 1))
        j = data.draw(st.integers(i, min(len(text), i + 40)))
        if op == "delete":
            text = text[:i] + text[j:]
        elif op == "insert":
            text = (
                text[:i]
                + data.draw(
                    st.sampled_from(
                        [
                            "-",
                            "e",
                            "_",
                            "[",
                            "]",
                            ":",
                            " ",
                            "\n",
                            "nan",
                            "1e999",
                            "&a",
                            "*a",
                            "!!",
                            "0x1",
                            "\t",
                        ]
                    )
                )
                + text[i:]
            )
        elif op == "duplicate":
            text = text[:j] + text[i:j] + text[j:]
        else:
            text = text[:i] + text[j:] + text[i:j]
    return text


def _mutate_values(text: str, data: st.DataObject) -> str:
    """Structured: replace one number with something of another kind."""
    import re

    nums = list(re.finditer(r"-?\d+(\.\d+)?(e[+-]?\d+)?", text))
    if not nums:
        return text
    m = data.draw(st.sampled_from(nums))
    new = data.draw(
        st.sampled_from(
            ["true", "null", "[]", "{}", "-1", "0", "1" + "0" * 300, "1e400", "'x'", "2_2", "[1, [2]]"]
        )
    )
    return text[: m.start()] + new + text[m.end() :]


@settings(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(fmt=st.sampled_from(sorted(SAMPLES)), structured=st.booleans(), data=st.data())
def test_fuzzed_calibrations_load_or_raise_a_calibration_error(tmp_path, fmt, structured, data):
    text, name = SAMPLES[fmt]
    mutated = _mutate_values(text, data) if structured else _mutate_text(text, data)
    d = tmp_path / uuid.uuid4().hex
    d.mkdir()
    p = d / name
    p.write_text(mutated)
    try:
        calibration.load(p)
    except CalibrationError as exc:
        assert name in str(exc)
