"""Per-metric accumulators: one class per benchmark metric with ``update(frame, record)``, ``summary()`` and
``reset()`` (the lars_evaluator shape). ``waterseg.evaluation`` turns each scored frame into a
:class:`FrameEval` and hands it to every metric; each adds its per-frame numbers to the frame's record
and its dataset-wide numbers to the summary. A new metric is one class here plus one line in
``waterseg.evaluation.default_metrics``.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from waterseg.classes import Label
from waterseg.metrics.calibration import CalibrationCounts
from waterseg.metrics.horizon import attitude_errors, episode_horizon_rmsd, horizon_rmsd, horizon_sq_errors
from waterseg.metrics.lars import LarsCounts, LarsInstances
from waterseg.metrics.mods import DetectionCounts, obstacle_detection, water_edge_errors
from waterseg.metrics.road import RoadCounts, road_metrics
from waterseg.metrics.segmentation import SegmentationEvaluator, binary_iou
from waterseg.types import Attitude, HorizonLine

__all__ = [
    "AttitudeMetric",
    "CalibrationMetric",
    "FrameEval",
    "HorizonMetric",
    "LarsMetric",
    "Metric",
    "ObstacleMetric",
    "PointRoadMetric",
    "RoadMetric",
    "SegmentationMetric",
    "SequenceMetric",
]


@dataclass
class FrameEval:
    """One scored frame: the prediction, the ground truth the dataset has for it, and the run's log record.

    pred: (H, W) class ids; water_prob: (H, W) in [0, 1]; gt: (H, W) class ids (IGNORE 255); the other
    truths are None when the dataset has none: water_edge (MODS / MODD2 polylines), boxes (obstacle
    boxes), horizon_points (K, 2) reference points, attitude, danger_zone (H, W) bool; point_prob /
    point_truth: per LiDAR point water probability and truth (valid points only)."""

    id: str
    sequence: str
    index: int
    pred: np.ndarray
    water_prob: np.ndarray
    gt: np.ndarray
    log: dict[str, Any] = field(default_factory=dict)
    water_edge: Sequence[np.ndarray] | None = None
    boxes: np.ndarray | None = None
    horizon_points: np.ndarray | None = None
    attitude: Attitude | None = None
    danger_zone: np.ndarray | None = None
    point_prob: np.ndarray | None = None
    point_truth: np.ndarray | None = None
    #: the frame's obstacles as LaRS splits them (static / dynamic instances); None: the proxy of the gt
    instances: LarsInstances | None = None
    #: the prediction's own water probability (a probability map, or a run's water_prob/ image); None when
    #: the prediction holds class ids only (then no calibration is scored)
    probability: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        return self.gt != Label.IGNORE

    @property
    def status(self) -> str:
        return str(self.log.get("status", "ok"))


class Metric:
    """Base class: ``update`` one frame (adding its numbers to ``record``), ``summary`` over all frames."""

    def update(self, frame: FrameEval, record: dict[str, Any]) -> None:
        raise NotImplementedError

    def summary(self) -> dict[str, Any]:
        raise NotImplementedError

    def reset(self) -> None:
        self.__init__()  # type: ignore[misc]


class SegmentationMetric(Metric):
    """Dataset-wide confusion (IoU per class, mIoU, pixel accuracy); per frame water and obstacle IoU."""

    def __init__(self) -> None:
        self.evaluator = SegmentationEvaluator()

    def update(self, frame: FrameEval, record: dict[str, Any]) -> None:
        self.evaluator.update(frame.pred, frame.gt, frame.id)
        record["water_iou"] = binary_iou(frame.pred == Label.WATER, frame.gt == Label.WATER, frame.valid)
        record["obstacle_iou"] = binary_iou(
            frame.pred == Label.OBSTACLE, frame.gt == Label.OBSTACLE, frame.valid
        )

    def summary(self) -> dict[str, Any]:
        return {"segmentation": self.evaluator.result()}


class LarsMetric(Metric):
    """LaRS' semantic track (:mod:`waterseg.metrics.lars`): mIoU, water IoU, water-edge accuracy,
    dynamic-obstacle F1 (Pr / Re, TP / FP / FN) and Q, pooled over the dataset; per frame its TP / FP / FN
    and water-edge accuracy. The frame's own instances where the dataset has them, else the proxy."""

    def __init__(self) -> None:
        self.counts = LarsCounts()

    def update(self, frame: FrameEval, record: dict[str, Any]) -> None:
        f = self.counts.update(frame.pred, frame.gt, frame.instances)
        record["lars"] = {k: f[k] for k in ("tp", "fp", "fn", "we_acc")}

    def summary(self) -> dict[str, Any]:
        return {"lars": self.counts.summary()} if self.counts.frames else {}


class CalibrationMetric(Metric):
    """The water probability's expected calibration error (15 bins, pooled over the scored pixels) of the
    frames whose prediction has a probability (:mod:`waterseg.metrics.calibration`)."""

    def __init__(self) -> None:
        self.counts = CalibrationCounts()
        self.frames = 0

    def update(self, frame: FrameEval, record: dict[str, Any]) -> None:
        if frame.probability is None:
            return
        self.counts.update(frame.probability, frame.gt == Label.WATER, frame.valid)
        self.frames += 1

    def summary(self) -> dict[str, Any]:
        if not self.frames:
            return {}
        return {"calibration": {"frames": self.frames, **self.counts.summary()}}


class RoadMetric(Metric):
    """KITTI-road MaxF / AvgPrec / ... of the water (road) probability over the pixels."""

    def __init__(self) -> None:
        self.counts = RoadCounts()

    def update(self, frame: FrameEval, record: dict[str, Any]) -> None:
        self.counts.update(frame.water_prob, frame.gt == Label.WATER, frame.valid)

    def summary(self) -> dict[str, Any]:
        return {"road": road_metrics(self.counts).as_dict(percent=True)}


class PointRoadMetric(Metric):
    """KITTI-road metrics per LiDAR point, where the dataset has point labels."""

    def __init__(self) -> None:
        self.counts = RoadCounts()
        self.frames = 0

    def update(self, frame: FrameEval, record: dict[str, Any]) -> None:
        if frame.point_prob is None or frame.point_truth is None:
            return
        self.counts.update(frame.point_prob, frame.point_truth)
        self.frames += 1

    def summary(self) -> dict[str, Any]:
        if not self.counts.positives + self.counts.negatives:
            return {}
        return {"road_points": road_metrics(self.counts).as_dict(percent=True)}


class ObstacleMetric(Metric):
    """MODS: the water-edge error and obstacle detection (TP / FP / FN, F1), overall and inside the danger
    zone when the frame has one."""

    def __init__(
        self, max_edge_distance: float = 20.0, min_overlap: float = 0.15, area_threshold: int = 25
    ) -> None:
        self.max_edge_distance, self.min_overlap, self.area_threshold = (
            max_edge_distance,
            min_overlap,
            area_threshold,
        )
        self.edges: list[dict[str, float]] = []
        self.det, self.det_zone = DetectionCounts(), DetectionCounts()
        self.has_zone = False

    def update(self, frame: FrameEval, record: dict[str, Any]) -> None:
        if not frame.water_edge:
            return
        boxes = frame.boxes if frame.boxes is not None else np.zeros((0, 4))
        e = water_edge_errors(frame.pred, frame.water_edge, boxes, self.max_edge_distance)
        self.edges.append(e)
        self.has_zone = self.has_zone or frame.danger_zone is not None
        a, b = obstacle_detection(
            frame.pred, boxes, frame.water_edge, frame.danger_zone, self.min_overlap, self.area_threshold
        )
        self.det += a
        self.det_zone += b
        record["water_edge_px"] = e["edge_mean_px"]
        record["obstacles"] = {"TP": a.tp, "FP": a.fp, "FN": a.fn}

    def summary(self) -> dict[str, Any]:
        if not self.edges:
            return {}

        def mean_of(key: str) -> float:
            vals = [e[key] for e in self.edges if np.isfinite(e[key])]
            return float(np.mean(vals)) if vals else float("nan")

        out: dict[str, Any] = {
            "water_edge": {
                k: mean_of(k) for k in ("edge_mean_px", "edge_rmse_px", "edge_mean_mods_px", "edge_detected")
            },
            "obstacles": self.det.as_dict(),
        }
        if self.has_zone:
            out["obstacles_danger_zone"] = self.det_zone.as_dict()
        return out


class AttitudeMetric(Metric):
    """Roll, pitch and camera-height errors of the logged attitude against the dataset's (IMU / truth)."""

    def __init__(self) -> None:
        self.errors: dict[str, list[float]] = {"roll_deg": [], "pitch_deg": [], "height_m": []}

    def update(self, frame: FrameEval, record: dict[str, Any]) -> None:
        att = frame.log.get("attitude")
        if not att or frame.attitude is None:
            return
        est = Attitude.from_degrees(float(att["roll_deg"]), float(att["pitch_deg"]), float(att["height"]))
        err = attitude_errors(est, frame.attitude)
        record["attitude_errors"] = err
        for k in self.errors:
            self.errors[k].append(err[k])

    def summary(self) -> dict[str, Any]:
        from waterseg.metrics.horizon import summarize

        if not self.errors["roll_deg"]:
            return {}
        return {"attitude": {k: summarize(v) for k, v in self.errors.items()}}


class HorizonMetric(Metric):
    """Horizon RMSD (waterseg.metrics.horizon's one definition) of the logged horizon, per sequence and
    overall (the mean over sequences), with the pooled RMSD beside it."""

    def __init__(self) -> None:
        self.lines: dict[str, list[HorizonLine]] = defaultdict(list)
        self.points: dict[str, list[np.ndarray]] = defaultdict(list)

    def update(self, frame: FrameEval, record: dict[str, Any]) -> None:
        hz = frame.log.get("horizon")
        pts = frame.horizon_points
        if not hz or pts is None or not pts.size:
            return
        line = HorizonLine(float(hz["a"]), float(hz["b"]), float(hz["c"]))
        self.lines[frame.sequence].append(line)
        self.points[frame.sequence].append(pts)
        record["horizon_rmsd"] = horizon_rmsd(line, pts)

    def by_sequence(self) -> dict[str, dict[str, float]]:
        out = {}
        for seq, lines in self.lines.items():
            ep = episode_horizon_rmsd(lines, self.points[seq])
            out[seq] = {"horizon_rmsd": ep["rmsd_frame_mean"], "horizon_rmsd_pooled": ep["rmsd_pooled"]}
        return out

    def summary(self) -> dict[str, Any]:
        per = self.by_sequence()
        if not per:
            return {}
        sq = [
            horizon_sq_errors(ln, pts)
            for seq in self.lines
            for ln, pts in zip(self.lines[seq], self.points[seq], strict=True)
        ]
        return {
            "horizon_rmsd": float(np.mean([p["horizon_rmsd"] for p in per.values()])),
            "horizon_rmsd_pooled": float(math.sqrt(np.concatenate(sq).mean())),
        }


class SequenceMetric(Metric):
    """Water IoU per frame averaged per sequence (the paper's mIoU), without the first ``skip_first``
    frames, and without failed frames (any status but ok / initialising); then the mean over sequences."""

    def __init__(self, skip_first: int = 0) -> None:
        self.skip_first = skip_first
        self.iou: dict[str, list[float]] = defaultdict(list)
        self.index: dict[str, list[int]] = defaultdict(list)
        self.failed: dict[str, list[bool]] = defaultdict(list)

    def update(self, frame: FrameEval, record: dict[str, Any]) -> None:
        iou = record.get("water_iou")
        if iou is None:
            iou = binary_iou(frame.pred == Label.WATER, frame.gt == Label.WATER, frame.valid)
        self.iou[frame.sequence].append(float(iou))
        self.index[frame.sequence].append(frame.index)
        self.failed[frame.sequence].append(frame.status not in ("ok", "initialising", ""))

    def by_sequence(self) -> dict[str, dict[str, Any]]:
        out = {}
        for seq, vals in self.iou.items():
            ious, idx, failed = np.array(vals), np.array(self.index[seq]), np.array(self.failed[seq])
            after = idx >= self.skip_first
            out[seq] = {
                "frames": int(ious.size),
                "miou": float(ious.mean()) if ious.size else float("nan"),
                "miou_without_init": float(ious[after].mean()) if after.any() else float("nan"),
                "miou_without_failed": float(ious[~failed].mean()) if (~failed).any() else float("nan"),
                "failed_frames": int(failed.sum()),
            }
        return out

    def summary(self) -> dict[str, Any]:
        mious = [s["miou"] for s in self.by_sequence().values() if np.isfinite(s["miou"])]
        return {"water_miou_by_sequence": float(np.mean(mious)) if mious else float("nan")}
