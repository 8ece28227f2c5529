"""`waterseg run mono` end to end on an image, a folder, a video and a bag; bad input; camera health."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from waterseg import ConfigError, DataError, Label  # noqa: E402
from waterseg.cli.main import main  # noqa: E402
from waterseg.models.appearance import AppearanceNet, AppearanceNetConfig, save_appearance  # noqa: E402
from waterseg.mono import MonoPipelineConfig, MonoWaterSegmenter  # noqa: E402
from waterseg.run import mono_frames, run, run_options  # noqa: E402
from waterseg.stream.health import camera_health  # noqa: E402
from waterseg.types import HorizonLine  # noqa: E402


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("w") / "app.pt"
    save_appearance(
        AppearanceNet(AppearanceNetConfig(decoder_channels=64)), path, {"inference_size": [64, 64]}
    )
    return path


def _photo(seed: int, h: int = 48, w: int = 64) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w, 3), np.uint8)
    img[: h // 2] = (170, 190, 220)
    img[h // 2 :] = (30, 70, 120)
    return np.clip(img + rng.normal(0, 12, img.shape), 0, 255).astype(np.uint8)


def _cfg(weights):
    return MonoPipelineConfig(weights=str(weights), size=(64, 64))


def _log(out):
    return [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]


def test_single_image(tmp_path, weights):
    img = tmp_path / "shot.jpg"
    cv2.imwrite(str(img), _photo(0)[..., ::-1])
    s = run("mono", run_options("mono", input=str(img)), tmp_path / "out", _cfg(weights))
    mask = cv2.imread(str(tmp_path / "out" / "masks" / "shot.png"), cv2.IMREAD_UNCHANGED)
    assert mask.shape == (48, 64) and mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 1, 2}
    assert (tmp_path / "out" / "water_prob" / "shot.png").is_file()
    assert (tmp_path / "out" / "overlays" / "shot.jpg").is_file()
    assert s["frames"] == 1 and s["frames_succeeded"] == 1
    rec = _log(tmp_path / "out")[0]
    assert rec["status"] == "ok" and rec["stages"]["camera"] == "ok" and "horizon" in rec["stages"]


def test_folder_is_recursive_keeps_relative_paths_and_skips_label_folders(tmp_path, weights):
    root = tmp_path / "in"
    for rel in ("a/001.png", "a/002.png", "b/c/003.jpg"):
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(p), _photo(len(rel))[..., ::-1])
    (root / "a_mask").mkdir()
    cv2.imwrite(str(root / "a_mask" / "001m.png"), np.zeros((48, 64), np.uint8))
    out = tmp_path / "out"
    s = run("mono", run_options("mono", input=str(root), video="none"), out, _cfg(weights))
    assert s["frames"] == 3
    for rel in ("a/001.png", "a/002.png", "b/c/003.png"):
        assert (out / "masks" / rel).is_file(), rel
    assert not (out / "masks" / "a_mask").exists()
    # a new sub-folder is a new sequence: the temporal average starts again
    stages = {r["id"]: r["stages"]["temporal"] for r in _log(out)}
    assert stages["a/001"] == "reset" and stages["b/c/003"] == "reset"


def _write_video(path, frames, fourcc="MJPG"):
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*fourcc), 5.0, (64, 48))
    assert vw.isOpened()
    for f in frames:
        vw.write(f[..., ::-1])
    vw.release()


def test_video_frames_and_temporal_smoothing(tmp_path, weights):
    vid = tmp_path / "clip.avi"
    _write_video(vid, [_photo(0)] * 2 + [_photo(1)] * 2)
    out = tmp_path / "out"
    s = run("mono", run_options("mono", input=str(vid)), out, _cfg(weights))
    assert s["frames"] == 4 and s["layout"] == "video"
    assert sorted(p.name for p in (out / "masks").iterdir()) == [f"{i:06d}.png" for i in range(4)]
    log = _log(out)
    assert log[0]["stages"]["temporal"] == "reset" and log[1]["stages"]["temporal"] == "smoothed"
    assert (out / "video.mp4").is_file()


def test_corrupt_video_is_one_clear_error(tmp_path, weights, capsys):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"\x00\x00\x00\x18ftypmp42" + b"garbage" * 100)
    rc = main(["run", "mono", "--input", str(bad), "--out", str(tmp_path / "o"), "--weights", str(weights)])
    err = capsys.readouterr().err
    assert rc != 0 and "broken.mp4" in err and "Traceback" not in err
    with pytest.raises(DataError, match="broken.mp4"):
        list(mono_frames(bad)[1])


def test_bad_image_in_a_folder_degrades_that_frame_and_the_run_goes_on(tmp_path, weights):
    root = tmp_path / "in"
    root.mkdir()
    cv2.imwrite(str(root / "000.png"), _photo(0)[..., ::-1])
    (root / "001.png").write_bytes(b"this is not a PNG")
    cv2.imwrite(str(root / "002.png"), _photo(2)[..., ::-1])
    s = run("mono", run_options("mono", input=str(root), video="none"), tmp_path / "out", _cfg(weights))
    st = {r["id"]: r["status"] for r in _log(tmp_path / "out")}
    assert st == {"000": "ok", "001": "unreadable", "002": "ok"}
    assert s["failed_frames"] == ["001"]


def test_not_an_image_input_is_one_clear_error(tmp_path, weights, capsys):
    txt = tmp_path / "notes.txt"
    txt.write_text("hello")
    rc = main(["run", "mono", "--input", str(txt), "--out", str(tmp_path / "o"), "--weights", str(weights)])
    err = capsys.readouterr().err
    assert rc != 0 and "notes.txt" in err and "Traceback" not in err


def test_every_frame_failed_exits_non_zero(tmp_path, weights, capsys):
    root = tmp_path / "in"
    root.mkdir()
    for i in range(2):
        (root / f"{i}.png").write_bytes(b"corrupt")
    rc = main(["run", "mono", "--input", str(root), "--out", str(tmp_path / "o"), "--weights", str(weights)])
    assert rc == 1 and "every frame failed" in capsys.readouterr().err


def test_bag_input(tmp_path, weights):
    pytest.importorskip("rosbags")
    from tests.data.test_rosbag import _write

    bag = tmp_path / "bag"
    _write(bag, "mcap")
    with pytest.raises(Exception, match="--topic"):
        list(mono_frames(bag)[1])
    s = run(
        "mono",
        run_options("mono", input=str(bag), topics={"image": "/left/image_raw"}, video="none"),
        tmp_path / "out",
        _cfg(weights),
    )
    assert s["frames"] >= 3 and s["layout"] == "bag"
    assert (tmp_path / "out" / "masks" / "000000.png").is_file()


def test_camera_degraded_frames_have_no_confident_water(weights):
    seg = MonoWaterSegmenter(_cfg(weights))
    for img, why in (
        (np.zeros((48, 64, 3), np.uint8), "black"),
        (np.full((48, 64, 3), 255, np.uint8), "white"),
    ):
        r = seg.segment(img)
        assert r.status == "camera_degraded" and r.stages["camera"] == why
        assert r.water_prob.max() == 0 and not (r.labels == Label.WATER).any()
    seg.reset()
    frame = _photo(5)
    statuses = [seg.segment(frame).status for _ in range(5)]
    assert statuses[:3] == ["ok"] * 3 and statuses[-1] == "camera_degraded"  # frozen
    assert camera_health(_photo(1)) is None


def test_imu_horizon_is_used_and_reported(weights):
    seg = MonoWaterSegmenter(_cfg(weights))
    hz = HorizonLine(0.0, 1.0, -24.0)
    r = seg.segment(_photo(0), hz)
    assert r.horizon == hz and r.stages["horizon"] == "imu"
    # obstacles are below the horizon only, each with a contact point on the water when it touches water
    for o in r.obstacles:
        assert o.box[3] >= 24


@pytest.mark.realdata
def test_run_mono_on_real_usv_frames_with_imu(tmp_path, weights):
    from tests.conftest import realdata_path

    root = realdata_path("wasr-examples")
    s = run(
        "mono",
        run_options("mono", input=str(root / "images"), imu=str(root / "imus"), video="none"),
        tmp_path / "out",
        _cfg(weights),
    )
    assert s["frames"] == 6
    assert all(r["stages"]["horizon"] == "imu" for r in _log(tmp_path / "out"))


def test_prefetched_frames_give_the_same_results_and_the_worker_stops(weights):
    """prefetch() runs the network on a worker thread ahead of step(); every result is the one step()
    gives without it: frames prefetched as frames or as futures of a read, out of the run loop's order, a
    frame never stepped, a read that failed, a frame too large (processed at the work size), an IMU
    horizon, a cut and smoothing. close() stops the worker."""
    import threading
    from concurrent.futures import Future

    from waterseg.types import Frame

    cfg = dataclasses.replace(_cfg(weights), max_work_pixels=4096)  # 64x96 and larger: the work size
    hz = HorizonLine(0.0, 1.0, -24.0)
    photos = [_photo(0), _photo(0), _photo(1, 96, 128), _photo(2), _photo(3)]
    horizons = [None, None, None, hz, None]

    def frames():
        return [
            Frame(p.copy(), horizon=h, id=str(i))
            for i, (p, h) in enumerate(zip(photos, horizons, strict=True))
        ]

    plain = MonoWaterSegmenter(cfg)
    expected = [plain.step(f) for f in frames()]

    seg = MonoWaterSegmenter(cfg)
    fs = frames()
    failed: Future = Future()
    failed.set_exception(DataError("a broken file", "x.png"))
    read: Future = Future()
    seg.prefetch(fs[0])
    seg.prefetch(read)  # the future of frame 1, still being read
    seg.prefetch(failed)  # a read that failed: nothing to run
    read.set_result(fs[1])
    got = [seg.step(fs[0]), seg.step(fs[1])]
    seg.prefetch(Frame(_photo(9), id="never stepped"))
    seg.prefetch(fs[3])  # before the frame stepped next: still the same results
    seg.prefetch(fs[2])
    got += [seg.step(f) for f in fs[2:]]
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_array_equal(a.labels, b.labels)
        np.testing.assert_array_equal(a.water_prob, b.water_prob)
        assert a.horizon == b.horizon and a.stages == b.stages and a.status == b.status
    assert all("network_wait" in r.timings for r in got[:4]) and "network_wait" not in got[4].timings
    assert got[2].stages["work_size"] == "74x55"
    assert any(t.name.startswith("waterseg-network") for t in threading.enumerate())
    seg.close()
    assert not any(t.name.startswith("waterseg-network") for t in threading.enumerate())
    seg.reset()
    plain.reset()
    again = frames()[4]
    r = seg.step(again)  # stepped again after close: computed as before
    np.testing.assert_array_equal(r.labels, plain.step(again).labels)


def test_a_run_of_frames_runs_two_at_once_on_openvino_with_the_same_results(monkeypatch):
    """On OpenVINO a run of frames (``prefetch``, as the run loop hands them: the frame stepped and the
    next ``lookahead``) runs the network two frames at once from the second frame queued on; every result
    is the one frames stepped one by one get. A run of one frame never builds the two-stream network;
    torch and onnxruntime run one frame at a time; auto is 1 on one core or a one-thread worker share."""
    import threading

    pytest.importorskip("openvino")
    from waterseg import _shared
    from waterseg.sim import create_config, generate
    from waterseg.types import Frame

    photos = [f.left for f in generate(create_config("harbour-day", seed=4, frames=6))]
    plain = MonoWaterSegmenter(MonoPipelineConfig(streams=1))
    assert plain.streams == 1 and plain.lookahead == 1
    expected = [plain.step(Frame(p, id=str(i))) for i, p in enumerate(photos)]

    seg = MonoWaterSegmenter(MonoPipelineConfig(streams=2))
    assert seg.streams == 2 and seg.lookahead == 2
    frames = [Frame(p, id=str(i)) for i, p in enumerate(photos)]
    got = []
    for k, frame in enumerate(frames):
        for f in frames[k : k + 1 + seg.lookahead]:
            seg.prefetch(f)
        got.append(seg.step(frame))
        if k == 1:
            names = [t.name for t in threading.enumerate() if t.name.startswith("waterseg-network")]
            assert len(names) >= 2
    assert seg._wide is not None and seg._wide.parallel == 2
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_allclose(a.water_prob, b.water_prob, atol=1e-5)
        assert np.mean(a.labels == b.labels) > 0.9999 and a.stages == b.stages
        assert "network_wait" in a.timings
    seg.close()
    assert not any(t.name.startswith("waterseg-network") for t in threading.enumerate())

    single = MonoWaterSegmenter(MonoPipelineConfig(streams=2))
    single.prefetch(frames[0])
    np.testing.assert_array_equal(single.step(frames[0]).labels, got[0].labels)
    assert single._wide is None  # one frame: the one-stream network alone
    single.close()

    monkeypatch.setattr(_shared, "usable_cpus", lambda: 1)
    assert MonoWaterSegmenter().streams == 1
    monkeypatch.setattr(_shared, "usable_cpus", lambda: 2)
    assert MonoWaterSegmenter().streams == 2
    monkeypatch.setattr(_shared, "_threads", 1)  # a fleet worker's one-thread share
    assert MonoWaterSegmenter().streams == 1


def test_torch_runs_one_frame_at_a_time(weights):
    seg = MonoWaterSegmenter(MonoPipelineConfig(weights=str(weights), size=(64, 64), streams=2))
    assert seg.streams == 1 and seg.lookahead == 1
    with pytest.raises(ConfigError, match="streams must be 0"):
        MonoPipelineConfig(streams=-1)


def test_small_water_blobs_off_the_bottom_take_their_next_most_likely_class():
    from waterseg.mono.pipeline import _clean_labels

    rng = np.random.default_rng(3)
    prob = rng.dirichlet((1.0, 1.0, 1.0), size=(60, 80)).astype(np.float32)
    prob[..., Label.WATER] = 0.0  # no water but the blobs below
    prob /= prob.sum(-1, keepdims=True)
    blobs = {
        "small, off the bottom": (slice(10, 13), slice(10, 13)),
        "small, at the bottom": (slice(57, 60), slice(40, 43)),
    }
    blobs["large"] = (slice(20, 40), slice(50, 70))
    for rows, cols in blobs.values():
        prob[rows, cols] = prob[rows, cols] * 0.1
        prob[rows, cols, Label.WATER] = 0.9
    labels = _clean_labels(prob.copy(), min_share=0.01)  # 48 px: 9-pixel blobs are small, 400 not
    plain = prob.argmax(-1)
    keep = np.ones(plain.shape, bool)
    rows, cols = blobs["small, off the bottom"]
    keep[rows, cols] = False
    np.testing.assert_array_equal(labels[keep], plain[keep])
    other = prob[rows, cols].copy()
    other[..., Label.WATER] = -1
    np.testing.assert_array_equal(labels[rows, cols], other.argmax(-1))
    assert (labels[blobs["small, at the bottom"]] == Label.WATER).all() and (
        labels[blobs["large"]] == Label.WATER
    ).all()
    np.testing.assert_array_equal(_clean_labels(prob, 0.0), plain)
