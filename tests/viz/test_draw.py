"""The label pictures: colour maps and overlays, checked against their per-pixel definitions."""

from __future__ import annotations

import numpy as np
import pytest

from waterseg.classes import DISPLAY_COLORS, LABEL_COLORS, colorize_labels
from waterseg.viz.draw import overlay_labels


def _colorize(labels: np.ndarray, palette: dict) -> np.ndarray:
    lut = np.zeros((256, 3), np.uint8)
    for label, color in palette.items():
        lut[int(label)] = color
    return lut[np.asarray(labels).astype(np.uint8)]


def _overlay(image: np.ndarray, labels: np.ndarray, alpha: float) -> np.ndarray:
    """The definition: in float32, (1 - alpha) x + alpha c per pixel not IGNORE, clipped, truncated."""
    colors = _colorize(labels, DISPLAY_COLORS).astype(np.float32)
    out = image.astype(np.float32)
    mask = labels != 255
    out[mask] = (1 - alpha) * out[mask] + alpha * colors[mask]
    return np.clip(out, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("alpha", [0.45, 0.4, 0.0, 1.0, 0.33])
def test_overlay_and_colour_maps_equal_their_definitions(alpha):
    rng = np.random.default_rng(int(alpha * 100))
    image = rng.integers(0, 256, (57, 83, 3), dtype=np.uint8)
    labels = rng.choice([0, 1, 2, 255, 7], size=(57, 83)).astype(np.uint8)  # 7: no display colour (black)
    before = image.copy()
    np.testing.assert_array_equal(overlay_labels(image, labels, alpha), _overlay(image, labels, alpha))
    np.testing.assert_array_equal(image, before)  # the input is never modified
    for palette in (LABEL_COLORS, DISPLAY_COLORS):
        np.testing.assert_array_equal(colorize_labels(labels, palette), _colorize(labels, palette))
    water = np.ones((57, 83), np.uint8)  # a single label, and IGNORE alone: unchanged pixels
    np.testing.assert_array_equal(overlay_labels(image, water, alpha), _overlay(image, water, alpha))
    np.testing.assert_array_equal(overlay_labels(image, np.full((57, 83), 255, np.uint8), alpha), image)
    assert overlay_labels(image[:0], labels[:0], alpha).shape == (0, 83, 3)


def test_the_free_space_boundary_joins_its_bearings_and_breaks_where_one_is_not_seen():
    """The overlay's free-space line runs through each bearing's end pixel, one segment between
    neighbours, and a bearing with no end in view (NaN) leaves a gap."""
    from waterseg.navigation.free_space import FreeSpace
    from waterseg.results import FrameResult
    from waterseg.viz.results import FREE_SPACE_RGB, render_result

    labels = np.full((60, 80), 1, np.uint8)
    pixels = np.array([[10, 40], [20, 40], [30, 40], [np.nan, np.nan], [50, 40], [60, 40]], np.float32)
    fs = FreeSpace(np.arange(6.0), np.full(6, 10, np.float32), np.ones(6, np.uint8), 1.0, 0.5, 200.0, pixels)
    res = FrameResult(labels, np.ones((60, 80), np.float32), free_space=fs)
    row = render_result(np.zeros((60, 80, 3), np.uint8), res)[40]
    yellow = (row[:, 0] > 120) & (row[:, 2] < 60)  # FREE_SPACE_RGB over the water's tint, anti-aliased
    assert FREE_SPACE_RGB[0] > 200 and FREE_SPACE_RGB[2] < 60
    assert yellow[10:31].all() and yellow[50:61].all()  # the two runs, drawn through
    assert not yellow[33:48].any() and not yellow[:8].any() and not yellow[63:].any()  # the gap, the ends
