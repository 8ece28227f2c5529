"""Training frames for the CM networks: a dataset layout with LiDAR, each frame prepared by
:func:`waterseg.lidar.inputs.prepare_frame` (the path inference uses too) with per-epoch augmentation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from waterseg.errors import DataError
from waterseg.lidar.inputs import (
    DEGRADATIONS,
    IMAGENET_MEAN,
    IMAGENET_STD,
    AugmentConfig,
    degrade_image,
    prepare_frame,
    scaled_calibration,
)

__all__ = [
    "DEGRADATIONS",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "AugmentConfig",
    "CMFrames",
    "degrade_image",
    "prepare_frame",
    "scaled_calibration",
]


class CMFrames:
    """Indexable frames of a dataset layout with LiDAR (the simulator's kitti layout, KITTI object, ...)
    prepared by :func:`prepare_frame`. ``frames[i]`` with ``epoch`` set for per-epoch augmentation."""

    def __init__(
        self,
        root: str | Path,
        dataset: str = "kitti-object",
        size: tuple[int, int] = (320, 160),
        num_points: int = 4096,
        augment: AugmentConfig | None = None,
        seed: int = 0,
        **options: Any,
    ) -> None:
        from waterseg.data import open_dataset

        root = Path(root)
        # a folder of several sequences (one sub-folder each) or one sequence
        subdirs = sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []
        own = any(
            (root / n).is_dir() for n in ("image_2", "training", "testing", "image_02", "video_data", "meta")
        )
        roots = [root] if own or not subdirs else subdirs
        self.datasets = [open_dataset(dataset, r, **options) for r in roots]
        self.index = [(k, i) for k, ds in enumerate(self.datasets) for i in range(len(ds))]
        if not self.index:
            raise DataError("no frames", root)
        self.size, self.num_points, self.augment, self.seed = size, num_points, augment, seed
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        k, j = self.index[i]
        s = self.datasets[k][j]
        if s.points is None or s.lidar_calibration is None:
            raise DataError(
                f"frame {s.id} has no LiDAR points or LiDAR calibration", s.record.image if s.record else None
            )
        rng = np.random.default_rng([self.seed, self.epoch, i]) if self.augment is not None else None
        return prepare_frame(
            s.image,
            s.points,
            s.lidar_calibration,
            self.size,
            self.num_points,
            s.labels,
            s.point_labels,
            rng,
            self.augment,
        )
