"""The camera + LiDAR pipeline: `waterseg train cm`, `waterseg run lidar`, `waterseg eval` end to end, and
the real KITTI frames through `run lidar` with a randomly initialised model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from tests.conftest import realdata_path  # noqa: E402
from tests.models.conftest import tiny_config  # noqa: E402
from waterseg import ConfigError, DataError, LidarCameraWaterSegmenter  # noqa: E402
from waterseg.cli.main import main  # noqa: E402
from waterseg.io import read_image  # noqa: E402
from waterseg.models import CMNet  # noqa: E402
from waterseg.train import save_model  # noqa: E402

pytestmark = pytest.mark.slow


def _run(input, out, checkpoint, *extra):
    return main(
        ["run", "lidar", "--input", str(input), "--out", str(out), "--checkpoint", str(checkpoint), *extra]
    )


def _eval(root, pred, *extra):
    return main(
        ["eval", "--dataset", "kitti-object", "--root", str(root), "--predictions", str(pred), *extra]
    )


@pytest.fixture(scope="module")
def random_model(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("model") / "random-cm-unet.pt"
    # enough points for a whole KITTI scan inside image_2, so the projection can be checked exactly
    save_model(CMNet(tiny_config()), path, {"train_config": {"size": [160, 48], "num_points": 24000}})
    return path


@pytest.mark.realdata
def test_real_kitti_frames_through_run_lidar(random_model, tmp_path):
    root = realdata_path("kitti-object")
    out = tmp_path / "out"
    assert _run(root, out, random_model, "--video", "none") == 0
    log = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    assert [r["id"] for r in log] == ["000000", "000001", "000002"]
    # every point inside image_2 was scored: the checked counts of the real data README
    assert [r["points"]["scored"] for r in log] == [20285, 18630, 20210]
    for r in log:
        assert r["status"] == "ok"
        img = read_image(root / "image_2" / f"{r['id']}.png")
        mask = read_image(out / "kitti" / f"{r['id']}.png")
        assert mask.shape == img.shape[:2] and set(np.unique(mask)) <= {0, 1}
        assert r["stages"]["network"] == "cm-unet"  # an architecture name, not an internal class
        h, w = img.shape[:2]
        for o in r["obstacles"]:  # regions that sit on the water (road), never one box over the image
            x0, y0, x1, y1 = o["box"]
            assert o["contact"] is not None
            assert (x1 - x0 + 1) * (y1 - y0 + 1) < 0.5 * w * h


@pytest.mark.realdata
def test_real_kitti_obstacles_are_regions_on_the_road_from_the_shipped_model(tmp_path):
    """The shipped CM-UNet on the real KITTI frames: no obstacle spans the whole image (it used to)."""
    from waterseg.lidar import LidarCameraWaterSegmenter
    from waterseg.lidar.pipeline import obstacles_on_water

    root = realdata_path("kitti-object")
    import waterseg.calibration as cal
    from waterseg.io import read_kitti_velodyne

    seg = LidarCameraWaterSegmenter(
        Path(__file__).resolve().parents[2] / "src" / "waterseg" / "weights" / "cm-unet-sim.pt",
        cal.load(root / "calib" / "000000.txt").lidar_camera(2),
    )
    img = read_image(root / "image_2" / "000000.png")
    r = seg.segment(img, read_kitti_velodyne(root / "velodyne" / "000000.bin"))
    h, w = img.shape[:2]
    assert all((o.box[2] - o.box[0]) * (o.box[3] - o.box[1]) < 0.5 * w * h for o in r.obstacles)
    # a synthetic check of the rule: sky / far shore above the water is not an obstacle, a hull on it is
    lab = np.zeros((60, 80), np.uint8)
    lab[30:] = 1
    lab[22:36, 30:45] = 0
    obs = obstacles_on_water(lab, min_area=10)
    assert len(obs) == 1 and obs[0].box == (30, 30, 44, 35) and obs[0].contact == (37.0, 35.0)


def test_segmenter_step_and_errors(random_model):
    from waterseg.sim import create_config, generate

    frame = next(iter(generate(create_config("harbour-day", frames=1, seed=4))))
    seg = LidarCameraWaterSegmenter(random_model, frame.lidar_calibration, num_points=2048)
    r = seg.segment(frame.left, frame.points)
    assert r.labels.shape == frame.labels.shape and r.water_prob.dtype == np.float32
    assert r.point_water_prob is not None and r.point_water_prob.shape == (frame.points.shape[0],)
    ok = np.isfinite(r.point_water_prob)
    assert 0 < ok.sum() <= 2048 and ((r.point_water_prob[ok] >= 0) & (r.point_water_prob[ok] <= 1)).all()
    assert {"prepare", "network", "outputs"} <= set(r.timings)
    again = seg.segment(frame.left, frame.points)
    np.testing.assert_array_equal(r.water_prob, again.water_prob)  # deterministic
    with pytest.raises(ValueError, match="points"):
        seg.segment(frame.left, frame.points[:, :2])
    with pytest.raises(ConfigError):
        LidarCameraWaterSegmenter(random_model, frame.calibration)  # a stereo calibration
    with pytest.raises(DataError):
        LidarCameraWaterSegmenter(random_model.parent / "missing.pt", frame.lidar_calibration)


def test_dead_camera_is_camera_degraded_with_no_water(random_model):
    from waterseg.sim import create_config, generate

    frames = list(generate(create_config("harbour-day", frames=2, seed=4)))
    seg = LidarCameraWaterSegmenter(random_model, frames[0].lidar_calibration, num_points=2048)
    assert seg.segment(frames[0].left, frames[0].points).status == "ok"
    for img, why in ((np.zeros_like(frames[0].left), "black"), (np.full_like(frames[0].left, 255), "white")):
        r = seg.segment(img, frames[0].points)
        assert r.status == "camera_degraded" and r.stages["camera"] == why
        assert r.water_prob.max() == 0 and not r.water.any() and r.obstacles == []
        assert r.point_water_prob.shape == (len(frames[0].points),) and np.isnan(r.point_water_prob).all()
    seg.reset()
    statuses = [seg.segment(frames[1].left, frames[1].points).status for _ in range(4)]  # a frozen camera
    assert statuses[:3] == ["ok"] * 3 and statuses[-1] == "camera_degraded"


def test_train_run_and_eval_cli(cm_data, tmp_path):
    run = tmp_path / "train"
    model = tmp_path / "model.pt"
    assert (
        main(
            [
                "train",
                "cm",
                "--data",
                str(cm_data),
                "--out",
                str(run),
                "--preset",
                "cpu-tiny",
                "--epochs",
                "1",
                "--export",
                str(model),
                "--device",
                "cpu",
                "--set",
                "augment.degrade=0.5",
                "--set",
                "augment.degrade_kinds=[haze, blur]",
                "--set",
                "model.image_fusion=sum",
                "--half",
            ]
        )
        == 0
    )
    assert model.is_file() and model.stat().st_size < 10e6
    stored = torch.load(model, weights_only=True)["model"]
    assert {v.dtype for v in stored.values() if v.is_floating_point()} == {torch.float16}
    used = json.loads((run / "train_config.json").read_text())
    assert used["augment"]["degrade"] == 0.5 and used["augment"]["degrade_kinds"] == ["haze", "blur"]
    assert used["model"]["image_fusion"] == "sum" and used["epochs"] == 1
    out = tmp_path / "pred"
    val = cm_data / "val"
    assert _run(val, out, model, "--video", "gif") == 0
    assert (out / "video.gif").is_file()
    js = tmp_path / "eval.json"
    assert _eval(val, out, "--json", str(js)) == 0
    m = json.loads(js.read_text())["metrics"]
    assert m["frames_evaluated"] == 2
    for k in ("MaxF", "AvgPrec", "PRE", "REC", "FPR", "FNR", "Acc"):
        assert k in m["road"]
    assert "road_points" in m and "MaxF" in m["road_points"]
    assert main(["train", "cm", "--data", str(cm_data), "--out", str(run), "--preset", "nope"]) == 2
    for bad in ("augment.degrade", "augment.degrade=3", "augment.sepia=1", ".x=1"):
        assert main(["train", "cm", "--data", str(cm_data), "--out", str(run), "--set", bad]) == 2, bad
    # --config: a run's own train_config.json trains the same config again (here: checked, then refused
    # for an unknown key, naming it)
    from waterseg.config import load_yaml
    from waterseg.train import TrainConfig

    assert load_yaml(TrainConfig, run / "train_config.json").epochs == 1
    bad_cfg = tmp_path / "bad.yaml"
    bad_cfg.write_text("epochs: 1\nsepia: 2\n")
    assert (
        main(["train", "cm", "--data", str(cm_data), "--out", str(tmp_path / "r2"), "--config", str(bad_cfg)])
        == 2
    )


def test_eval_uses_the_networks_point_predictions(cm_data, random_model, tmp_path):
    out = tmp_path / "pred"
    val = cm_data / "val"
    assert _run(val, out, random_model, "--video", "none", "--no-overlays") == 0
    files = sorted((out / "points").rglob("*.bin"))
    assert len(files) == 2
    js = tmp_path / "e.json"
    assert _eval(val, out, "--json", str(js)) == 0
    m = json.loads(js.read_text())["metrics"]
    assert m["road_points_frames_by_source"] == {"network": 2, "pixels": 0}
    files[0].write_bytes(b"\x00" * 12)  # a truncated file names itself
    assert _eval(val, out) == 3


def test_ablation_grid_writes_its_table(cm_data, tmp_path):
    from waterseg.train.ablate import TABLES, ablate

    res = ablate(4, cm_data, tmp_path, "cpu-tiny", epochs=1, size=(64, 32), num_points=256)
    assert [r["row"] for r in res["rows"]] == [t[0] for t in TABLES[4]]
    md = (tmp_path / "table4" / "table.md").read_text()
    assert "prediction uncertainty" in md and "2D MaxF" in md
    for r in res["rows"]:
        assert r["2d"]["MaxF"] is not None and r["3d"]["MaxF"] is not None
    again = ablate(4, cm_data, tmp_path, "cpu-tiny", epochs=1, size=(64, 32), num_points=256)
    assert again["rows"] == res["rows"]  # results are kept: nothing retrains
    # a config file that says the same (ablate --config) is the same runs: kept, not retrained
    from waterseg.config import dump_yaml
    from waterseg.train.loop import create_train_config

    cfg_file = tmp_path / "base.yaml"
    cfg_file.write_text(dump_yaml(create_train_config("cpu-tiny", epochs=1, size=(64, 32), num_points=256)))
    argv = [
        "ablate",
        "--table",
        "4",
        "--data",
        str(cm_data),
        "--out",
        str(tmp_path),
        "--config",
        str(cfg_file),
    ]
    assert main(argv) == 0
    assert json.loads((tmp_path / "table4" / "table.json").read_text())["rows"] == res["rows"]
    # a run kept before a config field existed (that field at its default) is still the same run
    kept = tmp_path / "table4" / "prediction-max" / "result.json"
    row = json.loads(kept.read_text())
    sig = json.loads(row["signature"])
    del sig["model"]["image_context"], sig["augment"]["degrade_kinds"]
    row["signature"] = json.dumps(sig)
    kept.write_text(json.dumps(row))
    assert ablate(4, cm_data, tmp_path, "cpu-tiny", epochs=1, size=(64, 32), num_points=256)["rows"][0] == row
    with pytest.raises(ConfigError, match="another configuration"):  # a stale row is never passed off
        ablate(4, cm_data, tmp_path, "cpu-tiny", epochs=2, size=(64, 32), num_points=256)
    assert main(["ablate", "--table", "9", "--data", str(cm_data), "--out", str(tmp_path)]) == 2


def test_ablation_over_seeds_reports_mean_and_spread(cm_data, tmp_path):
    from waterseg.train.ablate import _slug, ablate

    kw = dict(epochs=1, size=(64, 32), num_points=256)
    res = ablate(2, cm_data, tmp_path, "cpu-tiny", seeds=[0, 1], **kw)
    rows = res["rows"]
    assert len(rows) == 5
    for r in rows:
        assert r["seeds"] == [0, 1] and [x["seed"] for x in r["runs"]] == [0, 1]
        per_seed = [
            json.loads((tmp_path / "table2" / _slug(r["row"]) / f"seed-{s}" / "result.json").read_text())
            for s in (0, 1)
        ]
        assert [p["seed"] for p in per_seed] == [0, 1]
        vals = [p["2d"]["MaxF"] for p in per_seed]
        assert r["2d"]["MaxF"] == pytest.approx(sum(vals) / 2)
        assert r["2d_std"]["MaxF"] == pytest.approx(abs(vals[0] - vals[1]) / 2)
    assert rows[0]["3d"] is None and rows[0]["3d_std"] is None  # image-only row
    assert rows[2]["3d_unrefined"]["MaxF"] is not None
    assert rows[2]["last3"]["3d_unrefined_MaxF"] is not None and rows[0]["last3"]["3d_MaxF"] is None
    # seeds really differ (different initialisation and data order)
    assert rows[1]["runs"][0] != rows[1]["runs"][1]
    md = (tmp_path / "table2" / "table.md").read_text()
    assert "mean ± std over seeds 0, 1" in md and " ± " in md and "3D MaxF unrefined" in md
    again = ablate(2, cm_data, tmp_path, "cpu-tiny", seeds=[0, 1], **kw)  # kept: nothing retrains
    assert again["rows"] == rows
    out = tmp_path / "cli"
    args = ["ablate", "--table", "4", "--data", str(cm_data), "--out", str(out), "--preset", "cpu-tiny"]
    assert main([*args, "--epochs", "1", "--seeds", "0,x"]) == 2


def test_run_lidar_from_a_ros2_bag(cm_data, random_model, tmp_path):
    pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags) is not installed")
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from tests.data.test_rosbag import _cloud_msg
    from waterseg.io import read_kitti_velodyne

    base = cm_data / "val" / "training"
    ts = get_typestore(Stores.ROS2_HUMBLE)
    Image = ts.types["sensor_msgs/msg/Image"]
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]

    def header(t):
        return Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="x")

    bag = tmp_path / "bag"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        c_img = w.add_connection("/camera/image", "sensor_msgs/msg/Image", typestore=ts)
        c_pts = w.add_connection("/lidar/points", "sensor_msgs/msg/PointCloud2", typestore=ts)
        for i in range(2):
            t = 10**9 + i * 10**8
            img = read_image(base / "image_2" / f"{i:06d}.png")
            h, w_ = img.shape[:2]
            msg = Image(
                header=header(t),
                height=h,
                width=w_,
                encoding="rgb8",
                is_bigendian=0,
                step=3 * w_,
                data=img.reshape(-1),
            )
            w.write(c_img, t, ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
            pts = np.ascontiguousarray(read_kitti_velodyne(base / "velodyne" / f"{i:06d}.bin"), "<f4")
            cloud = _cloud_msg(ts, t + 5_000_000, pts)
            w.write(c_pts, t + 5_000_000, ts.serialize_cdr(cloud, "sensor_msgs/msg/PointCloud2"))
    out = tmp_path / "out"
    assert _run(bag, out, random_model, "--video", "none") == 2  # a bag has no LiDAR calibration: --calib
    assert _run(bag, out, random_model, "--video", "none", "--calib", str(base / "calib" / "000000.txt")) == 0
    log = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    assert len(log) == 2 and all(r["status"] == "ok" and r["points"]["scored"] > 0 for r in log)


def test_run_lidar_writes_kitti_road_submissions(cm_data, random_model, tmp_path):
    val = cm_data / "val"
    out = tmp_path / "kitti"
    assert _run(val, out, random_model, "--video", "none", "--no-overlays", "--mask-format", "kitti") == 0
    files = sorted(p.name for p in out.glob("um_road_*.png"))
    assert files == ["um_road_000000.png", "um_road_000001.png"]
    prob = read_image(out / files[0])
    assert prob.ndim == 2 and prob.dtype == np.uint8
    js = tmp_path / "e.json"
    assert _eval(val, out, "--json", str(js)) == 0  # the devkit names are found
    assert json.loads(js.read_text())["metrics"]["frames_evaluated"] == 2
    assert (
        _run(val, out, random_model, "--video", "none", "--no-overlays", "--mask-format", "kitti", "--resume")
        == 0
    )
    assert json.loads((out / "summary.json").read_text())["frames_processed_this_run"] == 0
