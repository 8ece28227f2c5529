import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from waterseg.geometry import (
    apply_transform,
    invert_transform,
    is_rotation,
    make_transform,
    rotation_from_euler,
)

angles = st.floats(-np.pi, np.pi)
coords = st.floats(-100, 100)


@given(angles, angles, angles, coords, coords, coords)
def test_transform_times_inverse_is_identity(r, p, y, tx, ty, tz):
    T = make_transform(rotation_from_euler(r, p, y), [tx, ty, tz])
    assert np.allclose(T @ invert_transform(T), np.eye(4), atol=1e-9)
    assert np.allclose(invert_transform(T) @ T, np.eye(4), atol=1e-9)
    assert is_rotation(T[:3, :3])


def test_apply_and_inverse(rng):
    T = make_transform(rotation_from_euler(0.3, -0.1, 2.0), [1, 2, 3])
    pts = rng.normal(size=(50, 3))
    assert np.allclose(apply_transform(invert_transform(T), apply_transform(T, pts)), pts)


def test_is_rotation_rejects():
    assert not is_rotation(np.diag([1.0, 1.0, -1.0]))
    assert not is_rotation(np.eye(3) * 1.01)
    assert not is_rotation(np.full((3, 3), np.nan))
    assert not is_rotation(np.eye(4))


def test_euler_order_matches_axes():
    Rz = rotation_from_euler(0, 0, np.pi / 2)
    assert np.allclose(Rz @ [1, 0, 0], [0, 1, 0])
    Rx = rotation_from_euler(np.pi / 2, 0, 0)
    assert np.allclose(Rx @ [0, 1, 0], [0, 0, 1])


def test_finite_rows_is_every_value_of_the_row_finite(rng):
    from waterseg.geometry import finite_rows

    for cols in (1, 2, 3, 4):
        a = rng.normal(size=(500, cols)).astype(np.float32)
        a[rng.random(a.shape) < 0.05] = np.nan
        a[rng.random(a.shape) < 0.02] = np.inf
        a[rng.random(a.shape) < 0.02] = -np.inf
        np.testing.assert_array_equal(finite_rows(a), np.isfinite(a).all(axis=1))
    assert finite_rows(np.zeros((0, 3))).shape == (0,)
    assert finite_rows(np.zeros((4, 0))).all()
    strided = rng.normal(size=(10, 10, 3))[::2, ::3].reshape(-1, 3)
    np.testing.assert_array_equal(finite_rows(strided), np.ones(len(strided), bool))
    with pytest.raises(ValueError, match="N, C"):
        finite_rows(np.zeros(3))
