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
