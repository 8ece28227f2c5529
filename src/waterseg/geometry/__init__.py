"""Pure-numpy geometry: cameras, stereo, LiDAR projection, planes and rigid transforms.

Layer: building blocks. It imports from its own layer and the ones below (core); never from above
(tests/test_architecture.py's LAYERS)."""

from waterseg.geometry.camera import distort, project, undistort, unproject
from waterseg.geometry.horizon import (
    attitude_from_plane,
    horizon_from_plane,
    plane_from_attitude,
    plane_from_horizon,
)
from waterseg.geometry.lidar import LidarProjection, gather, project_lidar, scatter, scatter_index
from waterseg.geometry.plane import PlaneFit, fit_plane_lstsq, fit_plane_ransac, point_plane_distance
from waterseg.geometry.stereo import (
    SGBM_PRESETS,
    RectificationMaps,
    SGBMConfig,
    SGBMSettings,
    StereoRectification,
    compute_disparity,
    create_sgbm,
    create_sgbm_config,
    depth_to_disparity,
    disparity_to_depth,
    disparity_to_points,
    rectification_maps,
    rectify_pair,
    stereo_rectify,
)
from waterseg.geometry.transforms import (
    apply_transform,
    finite_rows,
    invert_transform,
    is_rotation,
    make_transform,
    rotation_from_euler,
)

__all__ = [
    "SGBM_PRESETS",
    "LidarProjection",
    "PlaneFit",
    "RectificationMaps",
    "SGBMConfig",
    "SGBMSettings",
    "StereoRectification",
    "apply_transform",
    "attitude_from_plane",
    "compute_disparity",
    "create_sgbm",
    "create_sgbm_config",
    "depth_to_disparity",
    "disparity_to_depth",
    "disparity_to_points",
    "distort",
    "finite_rows",
    "fit_plane_lstsq",
    "fit_plane_ransac",
    "gather",
    "horizon_from_plane",
    "invert_transform",
    "is_rotation",
    "make_transform",
    "plane_from_attitude",
    "plane_from_horizon",
    "point_plane_distance",
    "project",
    "project_lidar",
    "rectification_maps",
    "rectify_pair",
    "rotation_from_euler",
    "scatter",
    "scatter_index",
    "stereo_rectify",
    "undistort",
    "unproject",
]
