"""Every dataset reader on files in its layout (the simulator writes complete test data for most)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from waterseg import ConfigError, DataError, LidarCameraCalibration, StereoCalibration
from waterseg.classes import Label
from waterseg.data import open_dataset
from waterseg.io import write_image
from waterseg.metrics import binary_iou
from waterseg.sim import create_config, generate, write_sequence

O, W, S, I = int(Label.OBSTACLE), int(Label.WATER), int(Label.SKY), int(Label.IGNORE)


@pytest.fixture(scope="module")
def sim_data(tmp_path_factory):
    cfg = create_config("harbour-day", frames=3, seed=21)
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=160, height=120))
    frames = list(generate(cfg))
    root = tmp_path_factory.mktemp("sim")
    for layout in ("waterseg", "modd2", "mastr", "kitti"):
        write_sequence(root / layout, cfg, layout, frames)
    return root, frames


def test_sim_reader(sim_data):
    root, frames = sim_data
    ds = open_dataset("sim", root / "waterseg")
    assert len(ds) == 3 and ds.sequences == ["waterseg"]
    s = ds[1]
    f = frames[1]
    assert np.array_equal(s.image, f.left) and np.array_equal(s.right, f.right)
    assert np.array_equal(s.labels, f.labels)
    assert isinstance(s.calibration, StereoCalibration) and s.calibration.baseline == pytest.approx(0.12)
    assert isinstance(s.lidar_calibration, LidarCameraCalibration)
    assert np.array_equal(s.points, f.points) and np.array_equal(s.point_labels, f.point_labels)
    assert s.attitude.roll == pytest.approx(f.attitude.roll) and s.horizon.c == pytest.approx(f.horizon.c)
    assert len(s.water_edge) == len(f.water_edge_polylines()) and s.obstacles.shape[1] == 4
    assert s.timestamp_ns == f.timestamp_ns


def test_sim_reader_ignores_uncommitted_frames(sim_data, tmp_path):
    import shutil

    root, _ = sim_data
    copy = tmp_path / "copy"
    shutil.copytree(root / "waterseg", copy)
    (copy / "meta" / "000002.json").unlink()  # frame 2 was never committed
    assert len(open_dataset("sim", copy)) == 2


def test_modd2_reader_water_from_sea_edge(sim_data):
    root, frames = sim_data
    ds = open_dataset("modd2", root / "modd2")
    assert len(ds) == 3
    s = ds[2]
    assert s.right is not None and isinstance(s.calibration, StereoCalibration)
    assert s.calibration.baseline == pytest.approx(0.12)
    f = frames[2]
    assert set(np.unique(s.labels)) <= {O, W}
    # water ground truth = below the sea edge minus obstacle boxes: it matches the true water closely
    assert binary_iou(s.labels == W, f.labels == W) > 0.97
    assert len(s.obstacles) == len(f.obstacles)
    assert s.horizon is not None
    # loading a frame never changes its index record (the edge labels are drawn at the image's size)
    before = dict(ds.records[2].meta)
    np.testing.assert_array_equal(ds[2].labels, s.labels)
    assert ds.records[2].meta.keys() == before.keys()


def test_mastr_reader(sim_data):
    root, frames = sim_data
    ds = open_dataset("mastr1325", root / "mastr")
    s = ds[0]
    assert np.array_equal(s.labels, frames[0].labels)
    assert s.imu_horizon_mask is not None and s.imu_horizon_mask.dtype == bool


def test_mastr_ignore_value_4(tmp_path):
    (tmp_path / "images").mkdir()
    write_image(tmp_path / "images" / "0001.jpg", np.zeros((4, 4, 3), np.uint8))
    write_image(tmp_path / "masks" / "0001m.png", np.array([[0, 1, 2, 4]] * 4, np.uint8))
    s = open_dataset("mastr1325", tmp_path)[0]
    assert s.labels[0].tolist() == [O, W, S, I]


def test_kitti_road_and_object_readers(sim_data):
    root, frames = sim_data
    road = open_dataset("kitti-road", root / "kitti")
    s = road[1]
    assert s.record.meta["kitti_name"] == "um_road_000001"
    assert np.array_equal(s.labels == W, frames[1].labels == W)
    assert isinstance(s.calibration, LidarCameraCalibration) and s.calibration.image_size == (160, 120)
    obj = open_dataset("kitti-object", root / "kitti")
    t = obj[1]
    assert np.array_equal(t.points, frames[1].points) and np.array_equal(
        t.point_labels, frames[1].point_labels
    )
    assert t.right is not None


def test_kitti_road_devkit_names(tmp_path):
    base = tmp_path / "training"
    write_image(base / "image_2" / "umm_000007.png", np.zeros((2, 3, 3), np.uint8))
    gt = np.zeros((2, 3, 3), np.uint8)
    gt[..., 0] = 255
    gt[0, :, 2] = 255  # top row road (water)
    gt[1, 2] = 0  # one pixel outside the valid area
    write_image(base / "gt_image_2" / "umm_road_000007.png", gt)
    s = open_dataset("kitti-road", tmp_path)[0]
    assert s.id == "umm_000007" and s.labels.tolist() == [[W, W, W], [O, O, I]]


def _lars(tmp_path, one_based: bool):
    base = tmp_path / "val"
    for name in ("b", "a"):
        write_image(base / "images" / f"{name}.jpg", np.zeros((2, 4, 3), np.uint8))
        sem = np.array([[1, 2, 3, 0]] * 2 if one_based else [[0, 1, 2, 255]] * 2, np.uint8)
        write_image(base / "semantic_masks" / f"{name}.png", sem)
    (base / "image_list.txt").write_text("b\na\n")
    return tmp_path


@pytest.mark.parametrize("one_based", [False, True])
def test_lars_semantic(tmp_path, one_based):
    ds = open_dataset("lars", _lars(tmp_path, one_based), split="val")
    assert [r.id for r in ds.records] == ["b", "a"]  # image_list order
    assert ds[0].labels[0].tolist() == [O, W, S, I]


def test_lars_panoptic(tmp_path):
    base = tmp_path / "train"
    write_image(base / "images" / "x.jpg", np.zeros((1, 4, 3), np.uint8))
    pan = np.zeros((1, 4, 3), np.uint8)
    pan[0, :, 0] = [3, 5, 1, 12]  # water, sky, static obstacle, a boat (thing)
    write_image(base / "panoptic_masks" / "x.png", pan)
    assert open_dataset("lars", tmp_path)[0].labels[0].tolist() == [W, S, O, O]


def test_mods_reader(tmp_path):
    seq = "kope100-00006790-00007090"
    frames = tmp_path / "sequences" / seq / "frames"
    write_image(frames / "00006790L.jpg", np.zeros((20, 30, 3), np.uint8))
    write_image(tmp_path / "sequences" / seq / "imus" / "00006790L.png", np.ones((20, 30), np.uint8))
    gt = {
        "dataset": {
            "num_seq": 1,
            "sequences": [
                {
                    "path": f"/{seq}/frames",
                    "num_frames": 1,
                    "frames": [
                        {
                            "image_file_name": "00006790L.jpg",
                            "roll": 1.5,
                            "pitch": -0.5,
                            "obstacles": [{"bbox": [11, 13, 5, 4], "area": 20, "type": "ship", "id": 1}],
                            "water_edges": [{"x_axis": [1, 30], "y_axis": [9, 9]}],
                        }
                    ],
                }
            ],
        }
    }
    (tmp_path / "mods.json").write_text(json.dumps(gt))
    ds = open_dataset("mods", tmp_path)
    s = ds[0]
    assert s.sequence == seq and s.attitude.roll_deg == pytest.approx(1.5)
    assert s.obstacles.tolist() == [[10, 12, 14, 15]]  # 1-based x, y, w, h -> 0-based inclusive box
    assert (s.labels[:8] == O).all() and (s.labels[8:12] == W).all()
    assert (s.labels[12:16, 10:15] == O).all() and s.imu_horizon_mask.all()


def test_folder_reader_with_binary_masks(tmp_path):
    write_image(tmp_path / "images" / "a.png", np.zeros((2, 2, 3), np.uint8))
    write_image(tmp_path / "masks" / "a.png", np.array([[0, 255], [255, 0]], np.uint8))
    write_image(tmp_path / "images" / "b.png", np.zeros((2, 2, 3), np.uint8))
    ds = open_dataset("folder", tmp_path)
    assert ds[0].labels.tolist() == [[O, W], [W, O]] and ds[1].labels is None


def test_corrupt_file_raises_or_is_skipped(sim_data, tmp_path):
    import shutil

    root, _ = sim_data
    copy = tmp_path / "m"
    shutil.copytree(root / "mastr", copy)
    bad = copy / "images" / "0001.jpg"
    bad.write_bytes(b"\xff\xd8 truncated")
    ds = open_dataset("mastr1325", copy)
    with pytest.raises(DataError, match="0001.jpg"):
        list(ds)
    skipped = []
    ok = list(ds.iter(skip_bad=True, on_skip=lambda rec, exc: skipped.append((rec.id, str(exc)))))
    assert [s.id for s in ok] == ["0000", "0002"] and skipped[0][0] == "0001" and "0001.jpg" in skipped[0][1]


def test_unknown_dataset_and_missing_root(tmp_path):
    with pytest.raises(ConfigError, match="unknown dataset"):
        open_dataset("coco", tmp_path)
    with pytest.raises(DataError, match="not found"):
        open_dataset("mastr1325", tmp_path / "nope")
    with pytest.raises(DataError, match="images folder not found"):
        open_dataset("mastr1325", tmp_path)
    with pytest.raises(DataError, match="mods.json"):
        open_dataset("mods", tmp_path)


def test_kitti_raw_drive(sim_data, tmp_path):
    """A KITTI raw drive folder: image_02/data, velodyne_points/data, calibration in the date folder."""
    import waterseg.calibration as cal
    from waterseg.io import write_kitti_velodyne

    _, frames = sim_data
    date = tmp_path / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    f = frames[0]
    write_image(drive / "image_02" / "data" / "0000000000.png", f.left)
    write_kitti_velodyne(drive / "velodyne_points" / "data" / "0000000000.bin", f.points)
    K = f.calibration.rectified.K
    P = np.column_stack([K, np.zeros(3)])
    camera = cal.KittiRawCamera(
        K=K,
        D=np.zeros(5),
        R=np.eye(3),
        T=np.zeros(3),
        S=(160, 120),
        S_rect=(160, 120),
        R_rect=np.eye(3),
        P_rect=P,
    )
    cal.write_kitti_raw_cam_to_cam(
        date / "calib_cam_to_cam.txt", cal.KittiRawCamToCam(cameras={0: camera, 2: camera})
    )
    cal.write_kitti_raw_rigid(
        date / "calib_velo_to_cam.txt", cal.KittiRawRigid(T=f.lidar_calibration.T_cam_lidar)
    )
    from waterseg.geometry import project_lidar

    s = open_dataset("kitti-raw", drive)[0]
    assert s.points.shape == f.points.shape and s.lidar_calibration.image_size == (160, 120)
    got = project_lidar(s.points, s.lidar_calibration)
    ref = project_lidar(f.points, f.lidar_calibration)
    assert np.array_equal(got.valid, ref.valid)
