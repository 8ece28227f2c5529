"""Benchmark metrics: confusion counts first, pure metric functions over the counts.

- :mod:`~waterseg.metrics.road`: KITTI-road MaxF / AvgPrec / PRE / REC / FPR / FNR / Acc (pixels or points)
- :mod:`~waterseg.metrics.segmentation`: IoU per class, mIoU (dataset-wide and per-frame), pixel accuracy
- :mod:`~waterseg.metrics.horizon`: horizon RMSD (one definition: mean of per-frame RMSDs), roll / pitch / height errors
- :mod:`~waterseg.metrics.mods`: MODS-style water edge and obstacle detection with a danger zone
- :mod:`~waterseg.metrics.lars`: LaRS' semantic track (mIoU, water-edge accuracy, dynamic-obstacle F1, Q)
- :mod:`~waterseg.metrics.calibration`: the water probability's expected calibration error (15 bins)

Layer: building blocks. It imports from its own layer and the ones below (core); never from above
(tests/test_architecture.py's LAYERS).
"""

from waterseg.metrics.calibration import ECE_BINS, CalibrationCounts
from waterseg.metrics.horizon import (
    angle_error_deg,
    attitude_errors,
    episode_horizon_rmsd,
    horizon_reference_points,
    horizon_rmsd,
    rms,
)
from waterseg.metrics.lars import LarsCounts, LarsInstances, instances_from_ids, proxy_instances
from waterseg.metrics.mods import (
    DetectionCounts,
    danger_zone_mask,
    edge_rows_from_polylines,
    obstacle_detection,
    water_edge_errors,
)
from waterseg.metrics.road import THRESHOLDS, RoadCounts, RoadMetrics, road_counts, road_metrics
from waterseg.metrics.segmentation import (
    SegmentationEvaluator,
    binary_iou,
    confusion_matrix,
    iou_per_class,
    mean_iou,
    pixel_accuracy,
    water_iou,
    water_top_error,
)

__all__ = [
    "ECE_BINS",
    "THRESHOLDS",
    "CalibrationCounts",
    "DetectionCounts",
    "LarsCounts",
    "LarsInstances",
    "RoadCounts",
    "RoadMetrics",
    "SegmentationEvaluator",
    "angle_error_deg",
    "attitude_errors",
    "binary_iou",
    "confusion_matrix",
    "danger_zone_mask",
    "edge_rows_from_polylines",
    "episode_horizon_rmsd",
    "horizon_reference_points",
    "horizon_rmsd",
    "instances_from_ids",
    "iou_per_class",
    "mean_iou",
    "obstacle_detection",
    "pixel_accuracy",
    "proxy_instances",
    "rms",
    "road_counts",
    "road_metrics",
    "water_edge_errors",
    "water_iou",
    "water_top_error",
]
