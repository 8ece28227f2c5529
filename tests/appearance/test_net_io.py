"""The appearance network's array plumbing, shared by every backend: the labels of its probabilities, its
input tensor and its output map, each equal to the plain numpy definition."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest

from waterseg.appearance.net_io import network_inputs, network_output
from waterseg.classes import argmax_labels


@pytest.mark.parametrize("shape", [(37, 53, 3), (4, 3), (2, 5, 7, 3), (9, 11, 4), (3,), (6, 2)])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_argmax_labels_is_numpys_argmax_ties_included(shape, dtype):
    rng = np.random.default_rng(len(shape))
    for scores in (rng.random(shape), rng.integers(0, 3, shape)):  # the integers: ties everywhere
        p = scores.astype(dtype)
        expected = p.argmax(axis=-1).astype(np.uint8)
        got = argmax_labels(p)
        assert got.dtype == np.uint8 and got.shape == expected.shape
        np.testing.assert_array_equal(got, expected)
    strided = rng.random((20, 30, 3)).astype(np.float32)[::2, ::3]  # a view, not contiguous
    np.testing.assert_array_equal(argmax_labels(strided), strided.argmax(axis=-1).astype(np.uint8))


@pytest.mark.parametrize("size", [(64, 48), (96, 64)])
def test_network_inputs_and_outputs_equal_their_definitions(size):
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    x, prior, shape = network_inputs(image, size)
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA if size[0] < 64 else cv2.INTER_LINEAR)
    expected = np.ascontiguousarray(small.transpose(2, 0, 1)[None], dtype=np.float32) / np.float32(255.0)
    assert x.dtype == np.float32 and x.flags.c_contiguous and prior is None and shape == (64, 48)
    np.testing.assert_array_equal(x, expected)

    prob = rng.random((3, size[1], size[0])).astype(np.float32)
    out = network_output(prob, shape)
    full = np.ascontiguousarray(prob.transpose(1, 2, 0))
    if size != (64, 48):
        full = cv2.resize(full, (64, 48), interpolation=cv2.INTER_LINEAR)
    assert out.dtype == np.float32 and out.flags.c_contiguous and out.shape == (48, 64, 3)
    np.testing.assert_array_equal(out, full)
    one = network_output(prob[:1], (size[0], size[1]))  # a single class keeps its channel axis
    assert one.shape == (size[1], size[0], 1)
    np.testing.assert_array_equal(one[..., 0], prob[0])


def test_openvino_is_imported_with_its_telemetry_off():
    """OpenVINO's import starts a usage-telemetry sender thread unless told not to: waterseg tells it."""
    pytest.importorskip("openvino")
    code = (
        "import threading\n"
        "from waterseg.appearance.openvino_runtime import cpu_precisions\n"
        "cpu_precisions()\n"
        "names = [t.name for t in threading.enumerate()]\n"
        "assert not any('telemetry' in n for n in names), names\n"
    )
    env = {k: v for k, v in __import__("os").environ.items() if k != "OPENVINO_TELEMETRY_OPTOUT"}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=120)
