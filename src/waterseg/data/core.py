"""The common index (FrameRecord), the frames readers yield (Sample), label decoders and the Dataset."""

from __future__ import annotations

import functools
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from waterseg.classes import LABEL_COLORS, Label
from waterseg.data.instances import load_instances
from waterseg.errors import CalibrationError, DataError
from waterseg.io import read_image, read_kitti_velodyne
from waterseg.types import Attitude, HorizonLine, LidarCameraCalibration, StereoCalibration

__all__ = ["LABEL_DECODERS", "Dataset", "FrameRecord", "Sample", "decode_labels"]

O, W, S, I = int(Label.OBSTACLE), int(Label.WATER), int(Label.SKY), int(Label.IGNORE)


@dataclass
class FrameRecord:
    """One entry of the common index that every layout parser produces."""

    id: str
    sequence: str = ""
    index: int = 0
    image: Path | None = None
    right: Path | None = None
    labels: Path | None = None
    label_format: str = "labels"
    calibration: Callable[[], StereoCalibration | LidarCameraCalibration | None] | None = None
    points: Path | None = None
    point_labels: Path | None = None
    imu: Path | None = None
    meta: dict[str, Any] = field(default_factory=dict)


@dataclass
class Sample:
    """A frame as readers yield it. Images are (H, W, 3) uint8 RGB; labels (H, W) uint8 Label."""

    id: str
    sequence: str
    index: int
    image: np.ndarray
    right: np.ndarray | None = None
    labels: np.ndarray | None = None
    calibration: StereoCalibration | LidarCameraCalibration | None = None
    lidar_calibration: LidarCameraCalibration | None = None
    points: np.ndarray | None = None
    point_labels: np.ndarray | None = None
    imu_horizon_mask: np.ndarray | None = None
    attitude: Attitude | None = None
    horizon: HorizonLine | None = None
    water_edge: list[np.ndarray] = field(default_factory=list)
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.int64))
    timestamp_ns: int | None = None
    record: FrameRecord | None = None
    #: the dataset's own obstacle instances, where it has them (LaRS' panoptic masks, the simulator's
    #: instances): (H, W) int instance ids, the ids that are dynamic obstacles (boats, buoys, swimmers:
    #: LaRS' detection metric), the static obstacles (H, W) bool (None: every other obstacle pixel) and
    #: where they came from ("panoptic", "simulator")
    instance_ids: np.ndarray | None = None
    dynamic_ids: tuple[int, ...] = ()
    static_obstacles: np.ndarray | None = None
    instances_source: str | None = None

    @property
    def valid(self) -> np.ndarray | None:
        return None if self.labels is None else self.labels != Label.IGNORE


# -- label decoders ------------------------------------------------------------------------------


def _read_grey(path: Path) -> np.ndarray:
    img = read_image(path)
    if img.ndim == 3:
        raise DataError("expected a single-channel label image, got colour", path)
    return img


def _check_values(lab: np.ndarray, allowed: set[int], path: Path) -> np.ndarray:
    bad = set(np.unique(lab).tolist()) - allowed
    if bad:
        raise DataError(f"unexpected label values {sorted(bad)[:8]} (allowed {sorted(allowed)})", path)
    return lab


def _labels(path: Path, rec: FrameRecord) -> np.ndarray:
    lab = _read_grey(path)
    return _check_values(lab, {O, W, S, I}, path).astype(np.uint8)


def _mastr(path: Path, rec: FrameRecord) -> np.ndarray:
    lab = _check_values(_read_grey(path), {0, 1, 2, 4, 255}, path).astype(np.uint8)
    lab[lab == 4] = I
    return lab


#: MaSTr1325's colour coding of obstacle, water, sky (the package's display colours)
MASTR_RGB = np.array(
    [LABEL_COLORS[Label.OBSTACLE], LABEL_COLORS[Label.WATER], LABEL_COLORS[Label.SKY]], np.int32
)


def decode_rgb(img: np.ndarray, colors: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
    """Colour-coded (H, W, 3) RGB -> labels 0..len(colors)-1; with ``tolerance`` > 0 the nearest colour
    within that RGB distance wins (anti-aliased masks), other pixels become IGNORE."""
    px = img.reshape(-1, 3).astype(np.int32)
    d = np.linalg.norm(px[:, None, :] - colors[None, :, :], axis=-1)
    best = d.argmin(axis=1)
    ok = d[np.arange(len(px)), best] <= tolerance
    out = np.where(ok, best, I).astype(np.uint8)
    return out.reshape(img.shape[:2])


def _mastr_rgb(path: Path, rec: FrameRecord) -> np.ndarray:
    img = read_image(path)
    if img.ndim != 3:
        raise DataError("expected an RGB colour-coded mask", path)
    return decode_rgb(img, MASTR_RGB, float(rec.meta.get("color_tolerance", 0.0)))


def _kitti_road(path: Path, rec: FrameRecord) -> np.ndarray:
    img = read_image(path)
    if img.ndim != 3:
        raise DataError("expected a KITTI road colour ground truth (RGB)", path)
    water = img[..., 2] > 0
    valid = img[..., 0] > 0
    out = np.where(water, W, O).astype(np.uint8)
    out[~valid & ~water] = I
    return out


def _lars_semantic(path: Path, rec: FrameRecord) -> np.ndarray:
    lab = _read_grey(path)
    values = set(np.unique(lab).tolist())
    one_based = rec.meta.get("lars_one_based")
    if one_based is None:
        one_based = 3 in values and values <= {0, 1, 2, 3}
    if one_based:  # 0 ignore, 1 obstacle, 2 water, 3 sky
        _check_values(lab, {0, 1, 2, 3}, path)
        lut = np.full(256, I, np.uint8)
        lut[1], lut[2], lut[3] = O, W, S
        return lut[lab]
    return _check_values(lab, {0, 1, 2, 255}, path).astype(np.uint8)


_LARS_PANOPTIC = {1: O, 3: W, 5: S}


def _lars_panoptic(path: Path, rec: FrameRecord) -> np.ndarray:
    img = read_image(path)
    if img.ndim != 3:
        raise DataError("expected an RGB panoptic mask (category id in the red channel)", path)
    cat = img[..., 0].astype(np.int32)
    lut = np.full(256, I, np.uint8)
    for k, v in _LARS_PANOPTIC.items():
        lut[k] = v
    lut[11:256] = O  # thing classes (boats, buoys, swimmers, ...) are obstacles
    return lut[cat]


def _binary_water(path: Path, rec: FrameRecord) -> np.ndarray:
    lab = _read_grey(path)
    return np.where(lab > 0, W, O).astype(np.uint8)


def _from_edge(rec: FrameRecord, shape: tuple[int, int]) -> np.ndarray:
    """MODD2 / MODS: water = the region below the sea edge minus the obstacle boxes (others: obstacle)."""
    from waterseg.metrics.mods import edge_rows_from_polylines

    h, w = shape
    rows = edge_rows_from_polylines(rec.meta.get("water_edge", []), w)
    v = np.arange(h)[:, None]
    water = np.isfinite(rows)[None, :] & (v >= np.where(np.isfinite(rows), rows, h)[None, :])
    out = np.where(water, W, O).astype(np.uint8)
    for x0, y0, x1, y1 in np.asarray(rec.meta.get("obstacles", np.zeros((0, 4))), dtype=np.int64).reshape(
        -1, 4
    ):
        out[max(y0, 0) : y1 + 1, max(x0, 0) : x1 + 1] = O
    return out


LABEL_DECODERS: dict[str, Callable[[Path, FrameRecord], np.ndarray]] = {
    "labels": _labels,
    "mastr": _mastr,
    "mastr-rgb": _mastr_rgb,
    "kitti-road": _kitti_road,
    "lars-semantic": _lars_semantic,
    "lars-panoptic": _lars_panoptic,
    "binary-water": _binary_water,
}  # and "edge" (MODD2 / MODS sea-edge polylines): drawn at the image's size by decode_labels


def decode_labels(rec: FrameRecord, image_shape: tuple[int, int] | None = None) -> np.ndarray | None:
    """The frame's label map; an ``edge`` record (MODD2 / MODS) is drawn at ``image_shape`` (H, W), the
    image's (None without it)."""
    if rec.label_format == "edge":
        return _from_edge(rec, image_shape) if image_shape is not None else None
    if rec.labels is None:
        return None
    try:
        decoder = LABEL_DECODERS[rec.label_format]
    except KeyError:
        raise DataError(f"unknown label format {rec.label_format!r}", rec.labels) from None
    return decoder(rec.labels, rec)


@functools.lru_cache(maxsize=256)
def read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError("file not found", path) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"invalid JSON: {exc}", path) from None


# -- the reader ----------------------------------------------------------------------------------


class Dataset:
    """A dataset from one layout's index. ``ds[i]`` loads frame i; iterate with :meth:`iter`.

    A missing or corrupt file raises DataError naming it, unless ``skip_bad`` is passed to
    :meth:`iter`, which then reports the frame to ``on_skip`` and goes on.
    """

    def __init__(self, name: str, root: Path, records: list[FrameRecord]) -> None:
        self.name = name
        self.root = Path(root)
        self.records = records

    def __len__(self) -> int:
        return len(self.records)

    def __repr__(self) -> str:
        return f"Dataset({self.name!r}, root={str(self.root)!r}, frames={len(self)})"

    @property
    def sequences(self) -> list[str]:
        seen: dict[str, None] = {}
        for r in self.records:
            seen.setdefault(r.sequence, None)
        return list(seen)

    def __getitem__(self, i: int) -> Sample:
        return self.load(self.records[i])

    def load(self, rec: FrameRecord) -> Sample:
        if rec.image is None:
            raise DataError(f"frame {rec.id} has no image")
        image = read_image(rec.image)
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        right = read_image(rec.right) if rec.right is not None else None
        labels = decode_labels(rec, image.shape[:2])  # the record is never modified by loading it
        if labels is not None and labels.shape != image.shape[:2]:
            raise DataError(
                f"labels are {labels.shape[1]}x{labels.shape[0]} but the image is "
                f"{image.shape[1]}x{image.shape[0]}",
                rec.labels,
            )
        calib = None
        if rec.calibration is not None:
            try:
                calib = rec.calibration()
            except CalibrationError as exc:
                raise DataError(str(exc)) from exc
            if isinstance(calib, LidarCameraCalibration) and calib.image_size is None:
                calib = calib.with_image_size((image.shape[1], image.shape[0]))
        lidar_calib = calib if isinstance(calib, LidarCameraCalibration) else None
        if lidar_calib is None and rec.meta.get("lidar_calibration") is not None:
            from waterseg.calibration import load_lidar_camera

            try:
                lidar_calib = load_lidar_camera(
                    rec.meta["lidar_calibration"], image_size=(image.shape[1], image.shape[0])
                )
            except CalibrationError as exc:
                raise DataError(str(exc)) from exc
        points = read_kitti_velodyne(rec.points) if rec.points is not None else None
        point_labels = None
        if rec.point_labels is not None:
            raw = np.fromfile(rec.point_labels, dtype=np.uint32)
            if points is not None and raw.size != points.shape[0]:
                raise DataError(f"{raw.size} labels for {points.shape[0]} points", rec.point_labels)
            point_labels = (raw & 0xFFFF).astype(np.uint8)
        imu = None
        if rec.imu is not None:
            m = read_image(rec.imu, grey=True)
            imu = m > 0
        instances = load_instances(rec.meta.get("instances"), image.shape[:2])
        return Sample(
            id=rec.id,
            sequence=rec.sequence,
            index=rec.index,
            image=image,
            right=right,
            labels=labels,
            calibration=calib,
            lidar_calibration=lidar_calib,
            points=points,
            point_labels=point_labels,
            imu_horizon_mask=imu,
            attitude=rec.meta.get("attitude"),
            horizon=rec.meta.get("horizon"),
            water_edge=list(rec.meta.get("water_edge", [])),
            obstacles=np.asarray(rec.meta.get("obstacles", np.zeros((0, 4))), dtype=np.int64).reshape(-1, 4),
            timestamp_ns=rec.meta.get("timestamp_ns"),
            record=rec,
            **instances,
        )

    def iter(
        self, skip_bad: bool = False, on_skip: Callable[[FrameRecord, Exception], None] | None = None
    ) -> Iterator[Sample]:
        for rec in self.records:
            try:
                yield self.load(rec)
            except DataError as exc:
                if not skip_bad:
                    raise
                if on_skip is not None:
                    on_skip(rec, exc)

    def __iter__(self) -> Iterator[Sample]:
        return self.iter()
