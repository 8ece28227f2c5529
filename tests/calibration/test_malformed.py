"""Malformed files of each kind raise CalibrationError naming the file and the key (property-based)."""

from __future__ import annotations

import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

import waterseg.calibration as cal
from waterseg import CalibrationError

from .samples import KITTI_RAW_CAM, SAMPLES

# keys that may be absent (dropping them is not an error) and free-text keys
OPTIONAL = {"Tr_imu_to_velo", "delta_f", "delta_c", "calib_time", "corner_dist", "D1", "D2", "image_size"}
FREE_TEXT = {"calib_time"}
ROTATIONS = re.compile(r"^(R0_rect|Tr_velo_to_cam|Tr_imu_to_velo|Tr_cam_to_road|R_\d\d|R_rect_\d\d|R)$")
KEY_VALUE_FORMATS = ["kitti-object", "kitti-road", "kitti-raw-cam", "kitti-raw-rigid", "plain"]

MUTATIONS = ["drop_key", "drop_value", "extra_value", "nan", "inf", "text", "rotation"]


def _blocks(text: str) -> list[tuple[str, list[str]]]:
    """(key, lines) blocks of a KEY: values file (continuation lines belong to the key before)."""
    blocks: list[tuple[str, list[str]]] = []
    for line in text.splitlines():
        m = re.match(r"^([A-Za-z_][A-Za-z0-9_]*):", line)
        if m:
            blocks.append((m.group(1), [line]))
        elif blocks and line.strip() and not line.startswith("#"):
            blocks[-1][1].append(line)
    return blocks


def _mutate_values(values: list[str], mutation: str, index: int) -> list[str]:
    i = index % len(values)
    if mutation == "drop_value":
        return values[:i] + values[i + 1 :]
    if mutation == "extra_value":
        return [*values, "1.0"]
    if mutation == "nan":
        return [*values[:i], "nan", *values[i + 1 :]]
    if mutation == "inf":
        return [*values[:i], "-inf", *values[i + 1 :]]
    if mutation == "text":
        return [*values[:i], "abc", *values[i + 1 :]]
    if mutation == "rotation":
        return [f"{float(v) * 1.1:.6e}" for v in values]
    raise AssertionError(mutation)


def _expected_to_fail(key: str, mutation: str) -> bool:
    if key in FREE_TEXT:
        return False
    if mutation == "drop_key":
        return key not in OPTIONAL
    if mutation == "rotation":
        return bool(ROTATIONS.match(key))
    # dropping one of 5 distortion coefficients leaves a valid 4-coefficient model
    return not (mutation == "drop_value" and re.match(r"^D(_\d\d|\d)?$", key))


@st.composite
def malformed_key_value_file(draw):
    fmt = draw(st.sampled_from(KEY_VALUE_FORMATS))
    text, name = SAMPLES[fmt]
    blocks = _blocks(text)
    keys = [k for k, _ in blocks]
    key = draw(st.sampled_from(keys))
    mutation = draw(st.sampled_from(MUTATIONS))
    if not _expected_to_fail(key, mutation):
        mutation = "text" if key not in FREE_TEXT else "drop_key"
        if key in FREE_TEXT:
            key = draw(st.sampled_from([k for k in keys if k not in OPTIONAL]))
    index = draw(st.integers(0, 20))
    out = []
    for k, lines in blocks:
        if k != key:
            out.extend(lines)
            continue
        if mutation == "drop_key":
            continue
        values = " ".join([lines[0].split(":", 1)[1], *lines[1:]]).split()
        out.append(f"{k}: " + " ".join(_mutate_values(values, mutation, index)))
    return fmt, name, key, mutation, "\n".join(out) + "\n"


@given(malformed_key_value_file())
def test_malformed_key_value_files_name_the_key(tmp_path_factory, case):
    fmt, name, key, mutation, text = case
    p = tmp_path_factory.mktemp(fmt) / name
    p.write_text(text)
    with pytest.raises(CalibrationError) as info:
        cal.load(p, format=fmt)
    msg = str(info.value)
    assert str(p) in msg, msg
    if not (mutation == "drop_key" and fmt == "plain" and key == "K1"):
        assert f"'{key}'" in msg, (mutation, msg)


def test_missing_key_message_is_exact(tmp_path):
    p = tmp_path / "000000.txt"
    p.write_text("\n".join(l for l in SAMPLES["kitti-object"][0].splitlines() if not l.startswith("P2:")))
    with pytest.raises(CalibrationError, match=r"000000.txt: key 'P2': missing$"):
        cal.load(p, format="kitti-object")
    p.write_text(SAMPLES["kitti-object"][0].replace("P3: 7.070493e+02 ", "P3: "))
    with pytest.raises(CalibrationError, match=r"key 'P3': expected 12 values, got 11"):
        cal.load(p)


def test_duplicate_key_and_garbage_line(tmp_path):
    p = tmp_path / "c.txt"
    p.write_text(SAMPLES["kitti-object"][0] + "P2: 1 2 3\n")
    with pytest.raises(CalibrationError, match="key 'P2': appears twice"):
        cal.load(p)
    p.write_text(SAMPLES["kitti-object"][0] + "just some words\n")
    with pytest.raises(CalibrationError, match="line 8"):
        cal.load(p, format="kitti-object")


def test_raw_bad_image_size(tmp_path):
    p = tmp_path / "calib_cam_to_cam.txt"
    p.write_text(KITTI_RAW_CAM.replace("S_rect_01: 1.242000e+03", "S_rect_01: -1.242000e+03"))
    with pytest.raises(CalibrationError, match="key 'S_rect_01'"):
        cal.load(p)


YAML_MATRIX_KEYS = ["M1", "D1", "M2", "D2", "R", "T"]
YAML_MUTATIONS = ["drop_key", "nan", "text", "drop_value", "rotation"]


@given(
    key=st.sampled_from(YAML_MATRIX_KEYS), mutation=st.sampled_from(YAML_MUTATIONS), index=st.integers(0, 8)
)
def test_malformed_opencv_yaml_names_the_key(tmp_path_factory, key, mutation, index):
    text = SAMPLES["opencv-yaml"][0]
    lines = text.splitlines()
    start = next(i for i, l in enumerate(lines) if l.startswith(f"{key}:"))
    end = next((i for i in range(start + 1, len(lines)) if re.match(r"^\S", lines[i])), len(lines))
    block = "\n".join(lines[start:end])
    if mutation == "rotation" and key != "R":
        mutation = "nan"
    if mutation == "drop_key":
        new_block = ""
    else:
        data = re.search(r"data: \[(.*?)\]", block, re.S)
        assert data is not None
        values = [v.strip() for v in data.group(1).replace("\n", " ").split(",")]
        values = _mutate_values(
            values,
            {"nan": "nan", "text": "text", "drop_value": "drop_value", "rotation": "rotation"}[mutation],
            index,
        )
        if mutation == "nan":
            values = [".nan" if v == "nan" else v for v in values]
        new_block = block[: data.start(1)] + ", ".join(values) + block[data.end(1) :]
        if mutation == "drop_value" and key in ("D1", "D2"):
            new_block = new_block.replace("cols: 5", "cols: 4")  # 4 coefficients are valid: break it harder
            new_block = new_block.replace(values[0] + ",", "", 1).replace("cols: 4", "cols: 3")
    p = tmp_path_factory.mktemp("yaml") / "calibration.yaml"
    p.write_text("\n".join([*lines[:start], new_block, *lines[end:]]) + "\n")
    with pytest.raises(CalibrationError) as info:
        cal.load(p)
    assert str(p) in str(info.value)
    assert f"'{key}'" in str(info.value), str(info.value)


def test_opencv_yaml_syntax_error_has_line(tmp_path):
    p = tmp_path / "calibration.yaml"
    p.write_text(SAMPLES["opencv-yaml"][0].replace("rows: 3", "rows: [3", 1))
    with pytest.raises(CalibrationError, match="invalid YAML at line"):
        cal.load(p)


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("image_width: 1280", "image_width: wide", "image_width"),
        (
            "data: [1050.2, 0, 640.5, 0, 1049.8, 480.1, 0, 0, 1]",
            "data: [1050.2, 0, 640.5, 0, 1049.8, 480.1, 0, 0]",
            "camera_matrix",
        ),
        (
            "data: [-0.04, 0.01, 0.0001, -0.0002, 0]",
            "data: [-0.04, .nan, 0.0001, -0.0002, 0]",
            "distortion_coefficients",
        ),
        ("data: [1, 0, 0, 0, 1, 0, 0, 0, 1]", "data: [2, 0, 0, 0, 1, 0, 0, 0, 1]", "rectification_matrix"),
        ("camera_matrix:\n  rows: 3", "camera_matrix_x:\n  rows: 3", "camera_matrix"),
    ],
)
def test_malformed_ros_camera_info(tmp_path, old, new, key):
    text = SAMPLES["ros-camera-info"][0]
    assert old in text
    p = tmp_path / "left.yaml"
    p.write_text(text.replace(old, new))
    with pytest.raises(CalibrationError, match=f"key '{key}'"):
        cal.load(p, format="ros-camera-info")


def _all_cases():
    for fmt in KEY_VALUE_FORMATS:
        text, name = SAMPLES[fmt]
        for key, _ in _blocks(text):
            for mutation in MUTATIONS:
                if _expected_to_fail(key, mutation):
                    yield fmt, name, key, mutation


@pytest.mark.parametrize(("fmt", "name", "key", "mutation"), list(_all_cases()))
def test_every_key_and_mutation(tmp_path, fmt, name, key, mutation):
    text = SAMPLES[fmt][0]
    out = []
    for k, lines in _blocks(text):
        if k != key:
            out.extend(lines)
        elif mutation != "drop_key":
            values = " ".join([lines[0].split(":", 1)[1], *lines[1:]]).split()
            out.append(f"{k}: " + " ".join(_mutate_values(values, mutation, 1)))
    p = tmp_path / name
    p.write_text("\n".join(out) + "\n")
    with pytest.raises(CalibrationError, match=re.escape(str(p))) as info:
        cal.load(p, format=fmt)
    assert f"'{key}'" in str(info.value)
