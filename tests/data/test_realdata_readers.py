"""Readers and metrics on the real samples in ../shared/realdata (skipped with a reason when absent)."""

from __future__ import annotations

import numpy as np
import pytest

from waterseg.classes import Label
from waterseg.data import decode_rgb, open_dataset
from waterseg.data.predictions import MASTR_COLORS
from waterseg.geometry import project_lidar
from waterseg.io import read_image
from waterseg.metrics import binary_iou, road_counts, road_metrics

from ..conftest import realdata_path

pytestmark = pytest.mark.realdata


def test_oasis_dev_reads_122_frames_with_three_labels():
    ds = open_dataset("oasis", realdata_path("oasis-dev"))
    assert len(ds) == 122 and ds.sequences == ["type1", "type2", "type3"]
    seen = set()
    for s in ds:
        assert s.labels is not None and s.labels.shape == s.image.shape[:2]
        seen |= set(np.unique(s.labels).tolist())
    assert seen <= {Label.OBSTACLE, Label.WATER, Label.SKY}
    assert seen == {0, 1, 2}


@pytest.mark.parametrize("n", [10, 50, 120])
def test_mastr1325_samples_published_prediction(n):
    root = realdata_path("mastr1325-samples")
    gt = decode_rgb(read_image(root / f"Mask_{n}.png"), MASTR_COLORS.astype(np.int32))
    assert not np.any(gt == Label.IGNORE)  # the colour coding holds for every ground-truth pixel
    pred_img = read_image(root / f"Valid_{n}.png")
    exact = decode_rgb(pred_img, MASTR_COLORS.astype(np.int32))
    assert np.any(exact == Label.IGNORE)  # anti-aliased: intermediate colours exist
    pred = decode_rgb(pred_img, MASTR_COLORS.astype(np.int32), tolerance=255.0)  # nearest colour
    iou = binary_iou(pred == Label.WATER, gt == Label.WATER)
    m = road_metrics(road_counts((pred == Label.WATER).astype(float), gt == Label.WATER))
    print(f"MaSTr1325 sample {n}: water IoU {iou:.4f}, MaxF {100 * m.max_f:.2f}, Acc {100 * m.accuracy:.2f}")
    assert 0.9 < iou <= 1.0 and m.max_f > 0.9 and m.accuracy > 0.9


def test_kitti_object_frames_with_point_clouds():
    ds = open_dataset("kitti-object", realdata_path("kitti-object"))
    assert len(ds) == 3
    expected = {"000000": 20285, "000001": 18630, "000002": 20210}
    for s in ds:
        assert s.points is not None and s.points.shape[1] == 4 and s.points.shape[0] > 100_000
        assert s.lidar_calibration is not None
        assert s.lidar_calibration.image_size == (s.image.shape[1], s.image.shape[0])
        assert int(project_lidar(s.points, s.lidar_calibration).valid.sum()) == expected[s.id]
