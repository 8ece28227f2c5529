"""Score predictions against a dataset exactly as the benchmarks define it (``waterseg eval``).

A waterseg run's folder is scored at the mask paths its frames.jsonl lists (and only those frames);
another predictions folder is searched per frame with
:func:`waterseg.data.predictions.prediction_candidates`. Each scored frame becomes a
:class:`~waterseg.metrics.accumulators.FrameEval` handed to every metric of :func:`default_metrics`
(segmentation, per-sequence mIoU, KITTI road in pixels and points, MODS water edge and obstacles with the
danger zone, horizon RMSD, attitude); the result holds each metric's summary, the per-sequence numbers and
one record per frame. The frames.jsonl record (``horizon`` {a, b, c}, ``attitude`` {roll_deg,
pitch_deg, height}, ``status``) adds horizon and attitude errors and the "without failed frames" mIoU.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from waterseg._version import __version__
from waterseg.classes import Label
from waterseg.data import Dataset, Sample, open_dataset
from waterseg.data.predictions import frame_path, prediction_candidates, read_prediction
from waterseg.errors import ConfigError, DataError
from waterseg.metrics.accumulators import (
    AttitudeMetric,
    CalibrationMetric,
    FrameEval,
    HorizonMetric,
    LarsMetric,
    Metric,
    ObstacleMetric,
    PointRoadMetric,
    RoadMetric,
    SegmentationMetric,
    SequenceMetric,
)
from waterseg.metrics.horizon import horizon_reference_points
from waterseg.metrics.lars import LarsInstances, instances_from_ids
from waterseg.types import Attitude

#: the layout of ``evaluate``'s result (2: LaRS' semantic track under ``lars`` for maritime datasets, road
#: metrics for road datasets only, the per-sequence water mIoU as ``water_miou_by_sequence``)
EVAL_SCHEMA_VERSION = 2

__all__ = [
    "EVAL_SCHEMA_VERSION",
    "ROAD_DATASETS",
    "EvalOptions",
    "default_metrics",
    "evaluate",
    "evaluate_dataset",
    "find_prediction",
    "frame_log_by_id",
]


@dataclass(frozen=True)
class EvalOptions:
    skip_bad: bool = False
    skip_first: int = (
        0  # frames at the start of each sequence left out of the "without initialisation" numbers
    )
    max_edge_distance: float = 20.0
    danger_range: float = 15.0  # metres, as MODS
    min_overlap: float = 0.15
    area_threshold: int = 25
    #: how grey prediction files are read: "ids", "probability", or "auto": what the run logged
    #: (--mask-format kitti: probabilities), else probabilities for the KITTI layouts (as the devkit), else ids
    mask_format: str = "auto"
    #: score the frames that have a prediction when others have none (``--allow-missing``); otherwise a
    #: missing prediction is a DataError naming how many and the first few
    allow_missing: bool = False

    def __post_init__(self) -> None:
        if self.mask_format not in ("auto", "ids", "probability"):
            raise ConfigError(f"unknown mask format {self.mask_format!r} (auto, ids or probability)")


def find_prediction(pred_root: Path, sample: Sample, dataset: str) -> Path | None:
    """The prediction file of ``sample`` in a predictions folder that is not a waterseg run (a run's
    frames.jsonl names its masks): the first of :func:`waterseg.data.predictions.prediction_candidates`."""
    rec = sample.record
    kitti_name = rec.meta.get("kitti_name") if rec is not None else None
    for c in prediction_candidates(pred_root, sample.sequence, _stem(sample), sample.id, kitti_name):
        if c.is_file():
            return c
    return None


def _relative(path: Path, root: Path) -> str:
    try:
        return str(Path(path).relative_to(root))
    except ValueError:
        return str(path)


def _point_predictions(pred_root: Path, sample: Sample, n: int) -> np.ndarray | None:
    """Per-point water probabilities written by `waterseg run lidar` (points/<seq>/<frame>.bin, float32,
    NaN = not scored), or None."""
    stem = _stem(sample)
    for c in (
        frame_path(pred_root / "points", sample.sequence, stem, ".bin"),
        pred_root / "points" / f"{stem}.bin",
    ):
        if c.is_file():
            arr = np.fromfile(c, dtype="<f4").astype(np.float64)
            if arr.size != n:
                raise DataError(f"{arr.size} point predictions for {n} points", c)
            return arr
    return None


def frame_log_by_id(path: Path) -> dict[str, dict[str, Any]]:
    """id -> record of a run's frames.jsonl (:func:`waterseg.run.folder.read_frame_log`: a torn last line is
    dropped, as ``--resume`` drops it; a malformed line elsewhere raises DataError naming the line)."""
    from waterseg.run.folder import read_frame_log

    return {str(rec.get("id", rec.get("frame", n))): rec for n, rec in enumerate(read_frame_log(path))}


def _grey_format(options: EvalOptions, dataset: str, rec: dict[str, Any] | None) -> str:
    if options.mask_format != "auto":
        return options.mask_format
    if rec is not None and rec.get("mask_format"):
        return "probability" if rec["mask_format"] == "kitti" else "ids"
    return "probability" if dataset.startswith("kitti") else "ids"


def _stem(sample: Sample) -> str:
    rec = sample.record
    return Path(rec.image).stem if rec is not None and rec.image is not None else sample.id


def _horizon_points(sample: Sample) -> np.ndarray:
    """The points a horizon estimate is scored against: the true horizon where the dataset knows it (the
    simulator), every 8th column; else the annotated water line (MODD2's sea edge, as FusedWSS does)."""
    if sample.horizon is not None:
        return horizon_reference_points(sample.horizon, sample.image.shape[1])
    if sample.water_edge:
        return np.concatenate([np.asarray(p, float).reshape(-1, 2) for p in sample.water_edge])
    return np.zeros((0, 2))


def _danger_zone(sample: Sample, range_m: float) -> np.ndarray | None:
    """MODS's danger zone from the frame's attitude (IMU) and the left camera, when both are known."""
    from waterseg.geometry.horizon import plane_from_attitude
    from waterseg.metrics import danger_zone_mask
    from waterseg.types import StereoCalibration

    if sample.attitude is None or not isinstance(sample.calibration, StereoCalibration):
        return None
    h, w = sample.image.shape[:2]
    K = sample.calibration.rectified.K
    height = sample.attitude.height if sample.attitude.height > 0 else 0.7
    att = Attitude(sample.attitude.roll, sample.attitude.pitch, height)
    return danger_zone_mask(plane_from_attitude(att), K, (w, h), range_m)


#: the datasets of roads (KITTI): scored by the KITTI-road metrics; every other one is maritime, scored
#: by LaRS' semantic track
ROAD_DATASETS = ("kitti-road", "kitti-object", "kitti-raw")


def is_road_dataset(dataset: str) -> bool:
    return dataset in ROAD_DATASETS


def default_metrics(options: EvalOptions, dataset: str = "") -> list[Metric]:
    """The metrics ``waterseg eval`` reports for ``dataset`` (each adds what the dataset supports): KITTI
    road's for road datasets, LaRS' semantic track for maritime ones (every other dataset)."""
    domain: list[Metric] = (
        [RoadMetric(), PointRoadMetric()] if is_road_dataset(dataset) else [LarsMetric(), PointRoadMetric()]
    )
    return [
        SegmentationMetric(),
        SequenceMetric(options.skip_first),
        *domain,
        CalibrationMetric(),
        ObstacleMetric(options.max_edge_distance, options.min_overlap, options.area_threshold),
        HorizonMetric(),
        AttitudeMetric(),
    ]


def frame_instances(sample: Sample) -> LarsInstances | None:
    """The sample's own obstacle instances for LaRS' metric (None: the dataset has none, the proxy is
    used)."""
    if sample.instance_ids is None or sample.labels is None:
        return None
    return instances_from_ids(
        sample.labels,
        sample.instance_ids,
        sample.dynamic_ids,
        sample.static_obstacles,
        source=sample.instances_source or "dataset",
    )


def evaluate_dataset(
    ds: Dataset,
    pred_root: Path,
    options: EvalOptions = EvalOptions(),
    progress: Callable[[Sample], None] | None = None,
    metrics: list[Metric] | None = None,
) -> dict[str, Any]:
    """All metrics the dataset supports, dataset-wide, per sequence and per frame."""
    pred_root = Path(pred_root)
    log_path = pred_root / "frames.jsonl"
    log = frame_log_by_id(log_path) if log_path.is_file() else {}
    by_stem = {(str(r.get("sequence", "")), str(r.get("stem", ""))): r for r in log.values() if r.get("stem")}
    run_log = any("mask" in r for r in log.values())  # written by `waterseg run` (not a horizon-only log)
    if run_log:  # no mask it names is read from outside the run's folder
        from waterseg.run.folder import check_records

        check_records(pred_root, log.values(), ("mask", "water_prob"), log_path)
    metrics = metrics if metrics is not None else default_metrics(options, ds.name)
    skipped: list[dict[str, str]] = []
    missing: list[str] = []
    per_frame: list[dict[str, Any]] = []
    point_sources = {"network": 0, "pixels": 0}

    def on_skip(rec: Any, exc: Exception) -> None:
        skipped.append({"id": rec.id, "error": str(exc)})

    for sample in ds.iter(skip_bad=options.skip_bad, on_skip=on_skip):
        if progress is not None:
            progress(sample)
        if sample.labels is None:
            continue
        rec_log = (log.get(sample.id) or by_stem.get((sample.sequence, _stem(sample)))) if run_log else None
        path = _prediction_path(pred_root, sample, ds.name, rec_log, run_log)
        if path is None:
            missing.append(sample.id)
            continue
        try:
            frame, source = _frame_eval(
                pred_root, path, sample, ds.name, options, rec_log if run_log else None, log
            )
        except DataError as exc:
            if not options.skip_bad:
                raise
            skipped.append({"id": sample.id, "error": str(exc)})
            continue
        if source is not None:
            point_sources[source] += 1
        record: dict[str, Any] = {
            "id": sample.id,
            "sequence": sample.sequence,
            "index": sample.index,
            "prediction": _relative(path, pred_root),
            "status": frame.status,
        }
        for metric in metrics:
            metric.update(frame, record)
        per_frame.append(record)
    result: dict[str, Any] = {
        "frames_evaluated": len(per_frame),
        "frames_total": len(per_frame) + len(missing) + len(skipped),
        "frames_missing_prediction": len(missing),
        "missing_predictions": missing,
        "frames_skipped": skipped,
    }
    for metric in metrics:
        result.update(metric.summary())
    if "road_points" in result:
        result["road_points_frames_by_source"] = point_sources
    sequences = next((m.by_sequence() for m in metrics if isinstance(m, SequenceMetric)), {})
    for m in metrics:
        if isinstance(m, HorizonMetric):
            for seq, hz in m.by_sequence().items():
                sequences.setdefault(seq, {}).update(hz)
    result["sequences"] = sequences
    result["per_frame"] = per_frame
    return result


def _prediction_path(
    pred_root: Path, sample: Sample, dataset: str, rec_log: dict[str, Any] | None, run_log: bool
) -> Path | None:
    """Where a frame's prediction is: a waterseg run's logged mask (only the frames it logged), else the
    file found by the benchmark's naming; None where there is none."""
    if not run_log:
        return find_prediction(pred_root, sample, dataset)
    path = pred_root / str(rec_log["mask"]) if rec_log and rec_log.get("mask") else None
    return path if path is not None and path.is_file() else None


def _frame_eval(
    pred_root: Path,
    path: Path,
    sample: Sample,
    dataset: str,
    options: EvalOptions,
    rec_log: dict[str, Any] | None,
    log: dict[str, dict[str, Any]],
) -> tuple[FrameEval, str | None]:
    """One frame's prediction read and set beside its truth (a DataError for a bad file or a size that
    differs): the FrameEval every metric updates from, and where its LiDAR points' scores came from."""
    assert sample.labels is not None
    pred, prob = read_prediction(path, _grey_format(options, dataset, rec_log))
    if pred.shape != sample.labels.shape:
        raise DataError(
            f"prediction is {pred.shape[1]}x{pred.shape[0]}, ground truth "
            f"{sample.labels.shape[1]}x{sample.labels.shape[0]}",
            path,
        )
    frame = FrameEval(
        id=sample.id,
        sequence=sample.sequence,
        index=sample.index,
        pred=pred,
        water_prob=prob if prob is not None else (pred == Label.WATER).astype(np.float64),
        gt=sample.labels,
        log=log.get(sample.id) or log.get(Path(path).stem) or {},
        water_edge=sample.water_edge or None,
        boxes=sample.obstacles,
        horizon_points=_horizon_points(sample),
        attitude=sample.attitude,
        danger_zone=_danger_zone(sample, options.danger_range) if sample.water_edge else None,
        instances=frame_instances(sample),
        probability=prob if prob is not None else _run_probability(pred_root, rec_log, pred.shape),
    )
    source = None
    if sample.points is not None and sample.point_labels is not None and sample.lidar_calibration is not None:
        frame.point_prob, frame.point_truth, source = _point_scores(pred_root, sample, frame.water_prob)
    return frame, source


def _run_probability(
    pred_root: Path, rec: dict[str, Any] | None, shape: tuple[int, ...]
) -> np.ndarray | None:
    """The water probability a run wrote for the frame (``water_prob/``, 0-255 grey), for the calibration
    error; None when it wrote none (or one of another size)."""
    from waterseg.io import read_image

    if not rec or not rec.get("water_prob"):
        return None
    path = pred_root / str(rec["water_prob"])
    if not path.is_file():
        return None
    img = read_image(path)
    if img.ndim != 2 or img.shape != tuple(shape) or img.dtype != np.uint8:
        return None
    return img.astype(np.float64) / 255.0


def _point_scores(
    pred_root: Path, sample: Sample, water_prob: np.ndarray
) -> tuple[np.ndarray, np.ndarray, str]:
    """Per valid LiDAR point: the water probability (the network's own answer where the run wrote one, the
    pixel's elsewhere), the truth, and which source gave it."""
    from waterseg.geometry import project_lidar

    assert (
        sample.points is not None and sample.point_labels is not None and sample.lidar_calibration is not None
    )
    proj = project_lidar(sample.points, sample.lidar_calibration)
    v = proj.valid
    point_prob = np.zeros(len(v))
    point_prob[v] = water_prob[proj.pixels[v, 1], proj.pixels[v, 0]]
    own = _point_predictions(pred_root, sample, len(v))
    source = "pixels"
    if own is not None:
        point_prob = np.where(np.isfinite(own), own, point_prob)
        source = "network"
    return point_prob[v], sample.point_labels[v] == Label.WATER, source


def evaluate(
    dataset: str,
    root: str | Path,
    predictions: str | Path,
    options: EvalOptions = EvalOptions(),
    progress: Callable[[Sample], None] | None = None,
    **dataset_options: Any,
) -> dict[str, Any]:
    """Open ``dataset`` at ``root`` and score ``predictions``; the result records config and version."""
    ds = open_dataset(dataset, root, **dataset_options)
    pred = Path(predictions)
    if not pred.is_dir():
        raise DataError("predictions folder not found", pred)
    metrics = evaluate_dataset(ds, pred, options, progress)
    if not metrics["frames_evaluated"]:
        raise DataError(
            f"no prediction matched any of the {len(ds)} frames of {dataset}{_why_none(pred, dataset)}", pred
        )
    missing = metrics["missing_predictions"]
    if missing and not options.allow_missing:
        first = ", ".join(missing[:5]) + (", ..." if len(missing) > 5 else "")
        raise DataError(
            f"{len(missing)} of the {metrics['frames_total']} frames of {dataset} have no prediction (first: "
            f"{first}); scoring only the others would report a number for a subset: pass --allow-missing to "
            "do so anyway",
            pred,
        )
    return {
        "schema_version": EVAL_SCHEMA_VERSION,
        "waterseg_version": __version__,
        "dataset": dataset,
        "root": str(root),
        "predictions": str(predictions),
        "options": vars(options) | dataset_options,
        "frames": len(ds),
        "metrics": metrics,
    }


def _why_none(pred: Path, dataset: str) -> str:
    """A hint for an evaluation that matched nothing."""
    log_path = pred / "frames.jsonl"
    if not any(pred.iterdir()):
        return " (the folder is empty)"
    if log_path.is_file():
        log = frame_log_by_id(log_path)
        if not log:
            return " (its frames.jsonl lists no frame)"
        masks = [str(r.get("mask", "")) for r in log.values()]
        if dataset == "kitti-road" and not any("_road_" in m for m in masks):
            return "; the run wrote class-id masks: run it again with --mask-format kitti"
        return f"; its frames.jsonl lists {len(log)} frames, e.g. {next(iter(log))!r}, none of them this dataset's"
    return " (expected <sequence>/<frame>.png, <frame>.png or a waterseg run's frames.jsonl)"
