"""The LaRS benchmark's semantic track (Žust et al., ICCV 2023), as its evaluator scores it: IoU per class
and mIoU, water-edge accuracy and IoU, dynamic-obstacle detection (TP / FP / FN, Pr, Re, F1) and
Q = mIoU x F1 / 100. Every count is pooled over the dataset. Pure numpy + OpenCV.

Per frame, with ``gt`` the semantic labels (0 obstacle, 1 water, 2 sky, 255 ignore), ``static`` the
ground-truth static obstacles (shore, piers) and ``dynamic`` the ground-truth dynamic obstacles (boats,
buoys, swimmers: one id per instance):

- **IoU**: per class c, intersection and union of ``pred == c`` (outside ignored pixels) and ``gt == c``.
- **Detection**: a dynamic obstacle is a true positive when predicted obstacle pixels that are not on
  ground-truth static obstacles, inside its mask dilated by a 7x7 square, cover more than 70 % of its
  (undilated) area; otherwise a false negative.
- **False positives**: each 8-connected component of predicted obstacle inside the ground-truth water
  eroded by a 21x21 square is one false positive.
- **Water edge**: the band ``dilate(static, 11x11) & dilate(water, 11x11) & (static | water)``, minus the
  dynamic obstacles' 7x7 dilations; the accuracy is the share of its pixels labelled right; its IoU is the
  evaluator's min(i_obstacle, i_water) / (band area - max(i_obstacle, i_water)).

OpenCV's erosion and dilation treat the outside of the image as they do in the evaluator (erosion never
eats in from the border). Where a dataset has no instances (MaSTr1325, OASIs, plain folders) they come
from :func:`proxy_instances`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from waterseg.classes import Label

__all__ = [
    "LARS_FP_EROSION",
    "LARS_MIN_COVERAGE",
    "LARS_OBJECT_DILATION",
    "LARS_WE_DILATION",
    "PROXY_MIN_AREA",
    "LarsCounts",
    "LarsInstances",
    "instances_from_ids",
    "proxy_instances",
]

#: a dynamic obstacle is found when more than this share of its area is covered
LARS_MIN_COVERAGE = 0.7
#: the square a dynamic obstacle's mask is dilated by before its coverage is counted
LARS_OBJECT_DILATION = 7
#: the square static obstacles and water are dilated by to find the water edge between them
LARS_WE_DILATION = 11
#: the square the ground-truth water is eroded by before predicted obstacles in it count as false positives
LARS_FP_EROSION = 21
#: the smallest obstacle component the proxy calls a dynamic obstacle, pixels
PROXY_MIN_AREA = 10

_CLASSES = (int(Label.OBSTACLE), int(Label.WATER), int(Label.SKY))
_NAMES = ("obstacle", "water", "sky")


@dataclass(frozen=True)
class LarsInstances:
    """A frame's obstacles as LaRS splits them: ``static`` (H, W) bool, ``dynamic`` (H, W) int32 instance
    ids (0: none), and where they came from: "panoptic" (LaRS' own annotations), "simulator" (exact
    instances) or "proxy" (:func:`proxy_instances`)."""

    static: np.ndarray
    dynamic: np.ndarray
    source: str = "proxy"

    @property
    def count(self) -> int:
        return len(np.unique(self.dynamic[self.dynamic > 0]))


def _square(k: int) -> np.ndarray:
    return np.ones((k, k), np.uint8)


def proxy_instances(gt: np.ndarray, min_area: int = PROXY_MIN_AREA) -> LarsInstances:
    """The instances of a dataset that has none: an 8-connected obstacle component of at least
    ``min_area`` px is a dynamic obstacle when it touches no sky pixel (sky dilated by 3x3) and not the
    image's bottom row (the vessel's own bow, a shore cut by the frame); every other obstacle pixel is
    static."""
    gt = np.asarray(gt)
    if gt.ndim != 2:
        raise ValueError(f"gt must be an (H, W) label map, got {gt.shape}")
    obstacle = (gt == Label.OBSTACLE).astype(np.uint8)
    n, comp, stats, _ = cv2.connectedComponentsWithStats(obstacle, connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area
    sky_d = cv2.dilate((gt == Label.SKY).astype(np.uint8), _square(3)).astype(bool)
    keep[np.unique(comp[sky_d & (obstacle > 0)])] = False
    keep[np.unique(comp[-1])] = False
    keep[0] = False
    ids = np.zeros(n, np.int32)
    ids[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
    dynamic = ids[comp]
    return LarsInstances(static=(obstacle > 0) & (dynamic == 0), dynamic=dynamic, source="proxy")


def instances_from_ids(
    gt: np.ndarray,
    instance_ids: np.ndarray,
    dynamic_ids: Any,
    static: np.ndarray | None = None,
    source: str = "",
) -> LarsInstances:
    """Instances from an instance-id map (a panoptic mask's segment ids, the simulator's instance ids):
    the ids in ``dynamic_ids`` are dynamic obstacles; ``static`` (bool) the static obstacles, by default
    every ground-truth obstacle pixel that is not a dynamic one."""
    inst = np.asarray(instance_ids)
    if inst.shape != np.asarray(gt).shape:
        raise ValueError(f"instance map {inst.shape} does not match the labels {np.asarray(gt).shape}")
    wanted = np.asarray(sorted({int(i) for i in dynamic_ids if int(i) != 0}), np.int64)
    dynamic = np.zeros(inst.shape, np.int32)
    if wanted.size:
        pos = np.searchsorted(wanted, inst.astype(np.int64))
        pos = np.clip(pos, 0, wanted.size - 1)
        hit = wanted[pos] == inst
        dynamic[hit] = (pos[hit] + 1).astype(np.int32)
    if static is None:
        static = (np.asarray(gt) == Label.OBSTACLE) & (dynamic == 0)
    return LarsInstances(static=np.asarray(static, bool), dynamic=dynamic, source=source)


def _dilated_instances(dynamic: np.ndarray) -> list[tuple[tuple[slice, slice], np.ndarray, int]]:
    """Per dynamic obstacle: its window (its box grown by the dilation's reach, clipped), its 7x7-dilated
    mask in that window, and its area."""
    from scipy import ndimage

    out = []
    r = LARS_OBJECT_DILATION // 2
    h, w = dynamic.shape
    for k, box in enumerate(ndimage.find_objects(dynamic), start=1):
        if box is None:
            continue
        ys, xs = box
        win = (
            slice(max(ys.start - r, 0), min(ys.stop + r, h)),
            slice(max(xs.start - r, 0), min(xs.stop + r, w)),
        )
        mask = (dynamic[win] == k).astype(np.uint8)
        out.append((win, cv2.dilate(mask, _square(LARS_OBJECT_DILATION)), int(mask.sum())))
    return out


@dataclass
class LarsCounts:
    """The semantic track's counts, pooled over the frames :meth:`update` is given; :meth:`summary` gives
    the numbers the evaluator reports (percentages, as LaRS prints them)."""

    intersection: np.ndarray = field(default_factory=lambda: np.zeros(3, np.int64))
    union: np.ndarray = field(default_factory=lambda: np.zeros(3, np.int64))
    we_correct: int = 0
    we_area: int = 0
    we_intersection: int = 0
    we_union: int = 0
    tp: int = 0
    fn: int = 0
    fp: int = 0
    fp_area: int = 0
    water_area: int = 0
    frames: int = 0
    sources: dict[str, int] = field(default_factory=dict)

    def update(
        self, pred: np.ndarray, gt: np.ndarray, instances: LarsInstances | None = None
    ) -> dict[str, Any]:
        """One frame (``pred`` and ``gt``: (H, W) class ids; ``instances``: the frame's obstacles, by
        default :func:`proxy_instances` of ``gt``); returns the frame's own numbers."""
        pred = np.asarray(pred)
        gt = np.asarray(gt)
        if pred.shape != gt.shape or gt.ndim != 2:
            raise ValueError(f"pred {pred.shape} and gt {gt.shape} must be the same (H, W)")
        inst = instances if instances is not None else proxy_instances(gt)
        self.frames += 1
        self.sources[inst.source] = self.sources.get(inst.source, 0) + 1
        frame: dict[str, Any] = {}
        scored = gt != Label.IGNORE
        for i, c in enumerate(_CLASSES):
            p, g = (pred == c) & scored, gt == c
            inter, union = int(np.count_nonzero(p & g)), int(np.count_nonzero(p | g))
            self.intersection[i] += inter
            self.union[i] += union
            frame[f"iou_{_NAMES[i]}"] = 100.0 * inter / union if union else 100.0

        # dynamic obstacles: found or missed
        pred_obstacle = pred == Label.OBSTACLE
        found_by = pred_obstacle & ~inst.static
        near_dynamic = np.zeros(gt.shape, bool)
        tp = fn = 0
        for win, dilated, area in _dilated_instances(inst.dynamic):
            d = dilated.astype(bool)
            near_dynamic[win] |= d
            covered = int(np.count_nonzero(found_by[win] & d))
            if covered > LARS_MIN_COVERAGE * area:
                tp += 1
            else:
                fn += 1

        # the water edge between static obstacles and water, away from the dynamic ones
        water = (gt == Label.WATER).astype(np.uint8)
        static = inst.static.astype(np.uint8)
        band = (
            cv2.dilate(static, _square(LARS_WE_DILATION)).astype(bool)
            & cv2.dilate(water, _square(LARS_WE_DILATION)).astype(bool)
            & ((static | water) > 0)
            & ~near_dynamic
        )
        we_area = int(np.count_nonzero(band))
        we_correct = int(np.count_nonzero((gt == pred) & band))
        i_o = int(np.count_nonzero((gt == Label.OBSTACLE) & pred_obstacle & band))
        i_w = int(np.count_nonzero((gt == Label.WATER) & (pred == Label.WATER) & band))
        we_inter, we_union = min(i_o, i_w), we_area - max(i_o, i_w)

        # false positives: obstacle blobs on open water
        water_e = cv2.erode(water, _square(LARS_FP_EROSION))
        on_water = (pred_obstacle & (water_e > 0)).astype(np.uint8)
        n_fp = cv2.connectedComponents(on_water, connectivity=8)[0] - 1
        fp_area, water_area = int(np.count_nonzero(on_water)), int(np.count_nonzero(water_e))

        self.tp += tp
        self.fn += fn
        self.fp += n_fp
        self.we_area += we_area
        self.we_correct += we_correct
        self.we_intersection += we_inter
        self.we_union += we_union
        self.fp_area += fp_area
        self.water_area += water_area
        frame.update(
            {
                "we_acc": 100.0 * we_correct / we_area if we_area else 100.0,
                "we_iou": 100.0 * we_inter / we_union if we_union else 100.0,
                "tp": tp,
                "fn": fn,
                "fp": n_fp,
                "fp_water_share": 100.0 * fp_area / water_area if water_area else 0.0,
            }
        )
        return frame

    _SCALARS = (
        "we_correct",
        "we_area",
        "we_intersection",
        "we_union",
        "tp",
        "fn",
        "fp",
        "fp_area",
        "water_area",
        "frames",
    )

    def as_counts(self) -> dict[str, Any]:
        """The raw counts (what :meth:`from_counts` reads back: a fleet pools its sequences' counts)."""
        out: dict[str, Any] = {"intersection": self.intersection.tolist(), "union": self.union.tolist()}
        out.update({k: int(getattr(self, k)) for k in self._SCALARS})
        out["sources"] = dict(self.sources)
        return out

    @classmethod
    def from_counts(cls, data: dict[str, Any]) -> LarsCounts:
        out = cls(np.asarray(data["intersection"], np.int64), np.asarray(data["union"], np.int64))
        for k in cls._SCALARS:
            setattr(out, k, int(data[k]))
        out.sources = {str(k): int(v) for k, v in dict(data.get("sources", {})).items()}
        return out

    def merge(self, other: LarsCounts) -> LarsCounts:
        """Both counts pooled (per-sequence counts into a dataset's)."""
        out = LarsCounts(self.intersection + other.intersection, self.union + other.union)
        for name in self._SCALARS:
            setattr(out, name, getattr(self, name) + getattr(other, name))
        out.sources = {
            k: self.sources.get(k, 0) + other.sources.get(k, 0) for k in {*self.sources, *other.sources}
        }
        return out

    def summary(self) -> dict[str, Any]:
        """The semantic track's numbers: IoU per class and mIoU (pooled), WE_acc and WE_IoU, TP / FP / FN
        with Pr, Re and F1, Q = mIoU x F1 / 100, the share of the water's area under false positives, and
        which instances were used (``instances``: frames by source)."""
        iou = {
            _NAMES[i]: (100.0 * self.intersection[i] / self.union[i] if self.union[i] else None)
            for i in range(3)
        }
        known = [v for v in iou.values() if v is not None]
        miou = sum(known) / len(known) if known else None
        pr = self.tp / (self.tp + self.fp) if self.tp + self.fp else 0.0
        re = self.tp / (self.tp + self.fn) if self.tp + self.fn else 0.0
        f1 = 100.0 * 2 * pr * re / (pr + re) if pr + re else 0.0
        return {
            "frames": self.frames,
            "instances": dict(sorted(self.sources.items())),
            "iou": iou,
            "miou": miou,
            "water_iou": iou["water"],
            "we_acc": 100.0 * self.we_correct / self.we_area if self.we_area else None,
            "we_iou": 100.0 * self.we_intersection / self.we_union if self.we_union else None,
            "tp": self.tp,
            "fp": self.fp,
            "fn": self.fn,
            "precision": 100.0 * pr,
            "recall": 100.0 * re,
            "f1": f1,
            "q": miou * f1 / 100.0 if miou is not None else None,
            "fp_water_share": 100.0 * self.fp_area / self.water_area if self.water_area else 0.0,
            "counts": self.as_counts(),
        }
