import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from waterseg import Attitude, Plane
from waterseg.geometry import attitude_from_plane, horizon_from_plane, plane_from_attitude

K = np.array([[800.0, 0, 640], [0, 800, 480], [0, 0, 1]])


def test_level_camera_textbook_horizon():
    # a level camera at any height sees the horizon as the row through the principal point
    for h in (0.5, 1.5, 10.0):
        line = horizon_from_plane(Plane.horizontal(h), K)
        assert line.v_at(0.0) == pytest.approx(480) and line.v_at(1279.0) == pytest.approx(480)
        att = attitude_from_plane(Plane.horizontal(h))
        assert (att.roll, att.pitch, att.height) == pytest.approx((0, 0, h))


def test_pitch_and_roll_move_the_horizon_as_expected():
    up = horizon_from_plane(plane_from_attitude(Attitude.from_degrees(0, 5, 1.5)), K)
    # nose up: the horizon moves down in the image by f tan(pitch)
    assert up.v_at(640.0) == pytest.approx(480 + 800 * math.tan(math.radians(5)))
    rolled = horizon_from_plane(plane_from_attitude(Attitude.from_degrees(4, 0, 1.5)), K)
    # right side down: the horizon rises on the right, i.e. v falls with u, at an angle of -roll
    assert rolled.angle == pytest.approx(-math.radians(4))
    assert rolled.v_at(640.0) == pytest.approx(480)


@given(st.floats(-20, 20), st.floats(-20, 20), st.floats(0.2, 20))
def test_attitude_plane_roundtrip(roll, pitch, height):
    att = Attitude.from_degrees(roll, pitch, height)
    back = attitude_from_plane(plane_from_attitude(att))
    assert back.roll == pytest.approx(att.roll, abs=1e-9)
    assert back.pitch == pytest.approx(att.pitch, abs=1e-9)
    assert back.height == pytest.approx(height)


def test_below_horizon_uses_pixel_centres_on_a_tilted_line():
    """Pixel (u, v) has its centre at the image point (u, v): on the line v = 2 + u / 4 the pixels (0, 2),
    (4, 3), (8, 4) have their centres exactly on it (not below), the ones under them are below. Every user
    of "the region below the horizon" shares this one function: the fusion rules, RWPS's mask, the mono
    and LiDAR pipelines' obstacles and the network's prior."""
    from waterseg.appearance.prior import prior_map
    from waterseg.fusion import below_horizon as fusion_below
    from waterseg.geometry.horizon import below_horizon, horizon_distance_map
    from waterseg.types import HorizonLine

    line = HorizonLine.from_points((0.0, 2.0), (8.0, 4.0))
    below = below_horizon(line, (8, 12))
    for u, v in ((0, 2), (4, 3), (8, 4)):
        assert not below[v, u] and below[v + 1, u] and not below[v - 1, u]
        assert abs(horizon_distance_map(line, (8, 12))[v, u]) < 1e-9
    assert below[7, 11] and not below[0, 0]
    # a line a quarter pixel lower: the centres on the old line are now above it
    lower = HorizonLine.from_points((0.0, 2.25), (8.0, 4.25))
    assert not below_horizon(lower, (8, 12))[3, 4] and below_horizon(lower, (8, 12))[4, 4]
    assert fusion_below is below_horizon
    prior = prior_map(line, (8, 12))
    np.testing.assert_array_equal(prior > 0, below)  # the prior's +1 side is the same region
    assert below_horizon(None, (3, 4)).all()


def test_below_horizon_is_shared_read_only_and_keyed_by_line_and_shape():
    """A frame asks for its horizon's region several times: the same read-only array comes back for the
    same line and shape, and a different line or shape gets its own."""
    from waterseg import HorizonLine
    from waterseg.geometry.horizon import below_horizon, horizon_distance_map

    line = HorizonLine(0.02, 1.0, -20.3)
    a = below_horizon(line, (48, 64))
    assert below_horizon(HorizonLine(0.02, 1.0, -20.3), (48, 64)) is a
    assert not a.flags.writeable
    with pytest.raises(ValueError):
        a[0, 0] = True
    np.testing.assert_array_equal(a, horizon_distance_map(line, (48, 64)) > 0)
    other = below_horizon(HorizonLine(0.02, 1.0, -30.3), (48, 64))
    assert np.count_nonzero(other) < np.count_nonzero(a)
    assert below_horizon(line, (40, 64)).shape == (40, 64)
    for k in range(20):  # the cache stays small
        below_horizon(HorizonLine(0.0, 1.0, -float(k)), (8, 8))
    np.testing.assert_array_equal(below_horizon(line, (48, 64)), a)
    assert below_horizon(None, (4, 5)).all()
