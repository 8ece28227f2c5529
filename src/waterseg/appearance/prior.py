"""The horizon prior of the appearance network (numpy only).

The learned appearance network takes an optional prior channel: +1 below a known horizon, -1 above it, 0
where there is none. It can come from a stereo / LiDAR water plane, an IMU, or (for training) the horizon
implied by a ground-truth label map.
"""

from __future__ import annotations

import numpy as np

from waterseg.geometry.horizon import horizon_distance_map
from waterseg.geometry.labels import fit_horizon_line, horizon_from_labels, shore_line_from_labels, water_top
from waterseg.types import HorizonLine

# the lines of a label map are geometry (waterseg.geometry.labels); named here too for older imports
__all__ = ["fit_horizon_line", "horizon_from_labels", "prior_map", "shore_line_from_labels", "water_top"]


def prior_map(horizon: HorizonLine | None, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) float32: +1 below ``horizon``, -1 above it, a linear ramp over the pixel that the line crosses
    (by each pixel centre's distance, :func:`waterseg.geometry.horizon.horizon_distance_map`); zeros
    without a horizon (the network's "unknown")."""
    h, w = shape
    if horizon is None:
        return np.zeros((h, w), np.float32)
    return np.clip(horizon_distance_map(horizon, (h, w)), -1.0, 1.0).astype(np.float32)
