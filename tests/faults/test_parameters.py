"""Parameters that used to hang or divide by zero are refused with a ValueError naming them."""

from __future__ import annotations

import numpy as np
import pytest

from waterseg.geometry import fit_plane_ransac


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"batch": 0}, "batch"),
        ({"refine_subset": 0}, "refine_subset"),
        ({"threshold": float("nan")}, "threshold"),
        ({"threshold": float("inf")}, "threshold"),
        ({"threshold": -0.1}, "threshold"),
        ({"confidence": 1.0}, "confidence"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"score_subset": 2}, "score_subset"),
        ({"min_iterations": 50, "max_iterations": 10}, "min_iterations"),
    ],
)
def test_fit_plane_ransac_checks_its_parameters(kwargs, name):
    pts = np.random.default_rng(0).normal(size=(200, 3))
    with pytest.raises(ValueError, match=name):
        fit_plane_ransac(pts, **{"threshold": 0.1, **kwargs})
