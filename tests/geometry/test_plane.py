"""RANSAC plane fitting: planted planes with outliers (model and inlier set), degenerate inputs, seeds."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from waterseg import Plane
from waterseg.geometry import fit_plane_lstsq, fit_plane_ransac, point_plane_distance


def planted(rng, n=20000, inlier_share=0.7, noise=0.03, normal=(0.05, -0.99, 0.1), d=1.5, extent=20.0):
    k = int(n * inlier_share)
    nrm = np.asarray(normal, float) / np.linalg.norm(normal)
    plane = Plane(nrm, d)
    # points on the plane: a basis of the plane + the foot point
    u = np.cross(nrm, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(nrm, u)
    ab = rng.uniform(-extent, extent, (k, 2))
    on = -d * nrm + ab[:, :1] * u + ab[:, 1:] * v + rng.normal(0, noise, (k, 3))
    out = rng.uniform(-extent, extent, (n - k, 3))
    out = out[np.abs(point_plane_distance(out, plane)) > 0.3]  # outliers are off the plane
    pts = np.vstack([on, out])
    truth = np.r_[np.ones(k, bool), np.zeros(len(out), bool)]
    perm = rng.permutation(len(pts))
    return pts[perm], truth[perm], plane


@pytest.mark.parametrize("share", [0.7, 0.4, 0.2])
def test_planted_plane_and_inlier_set_recovered(rng, share):
    pts, truth, plane = planted(rng, inlier_share=share)
    fit = fit_plane_ransac(pts, threshold=0.1, seed=3)
    assert fit.success and fit.plane is not None
    assert np.degrees(fit.plane.angle_to(plane)) < 0.05
    assert abs(fit.plane.d - plane.d) < 0.005
    assert fit.plane.normal @ plane.normal > 0  # oriented: the camera (origin) is on the positive side
    tp = np.count_nonzero(fit.inliers & truth)
    precision, recall = tp / fit.inliers.sum(), tp / truth.sum()
    assert precision > 0.99 and recall > 0.99
    assert fit.rms == pytest.approx(
        0.03 * np.sqrt(3) / np.sqrt(3), rel=0.3
    )  # ~ the planted noise along the normal
    assert 0 < fit.iterations <= 1000


def test_deterministic_for_a_seed(rng):
    pts, _, _ = planted(rng)
    a, b = fit_plane_ransac(pts, 0.1, seed=7), fit_plane_ransac(pts, 0.1, seed=7)
    assert a.plane == b.plane and np.array_equal(a.inliers, b.inliers) and a.iterations == b.iterations


def test_nan_rows_are_ignored(rng):
    pts, _truth, plane = planted(rng)
    pts[::4] = np.nan
    pts[1::7, 0] = np.inf
    fit = fit_plane_ransac(pts, 0.1)
    assert fit.success and not fit.inliers[::4].any() and not fit.inliers[1::7].any()
    assert np.degrees(fit.plane.angle_to(plane)) < 0.1


def test_adaptive_iterations_grow_with_outliers(rng):
    clean, _, _ = planted(rng, inlier_share=0.95)
    dirty, _, _ = planted(rng, inlier_share=0.25)
    assert fit_plane_ransac(clean, 0.1).iterations < fit_plane_ransac(dirty, 0.1).iterations


@pytest.mark.parametrize(
    ("points", "reason"),
    [
        (np.zeros((0, 3)), "fewer than 3"),
        (np.array([[0.0, 0, 1], [1, 0, 1]]), "fewer than 3"),
        (np.full((10, 3), np.nan), "fewer than 3"),
        (np.full((10, 3), np.inf), "fewer than 3"),
        (np.column_stack([np.arange(50.0), 2 * np.arange(50.0), np.zeros(50)]), "collinear"),
        (np.ones((30, 3)), "collinear"),
    ],
)
def test_degenerate_input_fails_with_a_reason(points, reason):
    with np.errstate(all="raise"):
        fit = fit_plane_ransac(points, 0.1)
    assert not fit.success and fit.plane is None and reason in fit.reason
    assert fit.inliers.shape == (len(points),) and not fit.inliers.any()


def test_bad_arguments():
    with pytest.raises(ValueError, match="shape"):
        fit_plane_ransac(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="threshold"):
        fit_plane_ransac(np.zeros((5, 3)), threshold=0)


def test_lstsq_plane():
    pts = np.array([[0.0, 1, 0], [1, 1, 0], [0, 1, 1], [1, 1, 1]])
    n, d, ratio = fit_plane_lstsq(pts)
    assert abs(abs(n[1]) - 1) < 1e-12 and abs(abs(d) - 1) < 1e-12 and ratio < 1e-12
    assert fit_plane_lstsq(pts[:2]) is None


@settings(max_examples=25, deadline=None)
@given(nx=st.floats(-0.3, 0.3), nz=st.floats(-0.3, 0.3), d=st.floats(0.3, 5.0), seed=st.integers(0, 1000))
def test_random_planes_property(nx, nz, d, seed):
    rng = np.random.default_rng(seed)
    pts, _, plane = planted(rng, n=3000, normal=(nx, -1.0, nz), d=d, noise=0.01)
    fit = fit_plane_ransac(pts, 0.05, seed=seed)
    assert fit.success and np.degrees(fit.plane.angle_to(plane)) < 0.2 and abs(fit.plane.d - d) < 0.02
