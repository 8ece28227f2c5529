"""Prediction writers, `waterseg.evaluation` and `waterseg eval` end to end on simulated layouts."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from waterseg import DataError
from waterseg.classes import Label
from waterseg.cli.main import main
from waterseg.data import open_dataset
from waterseg.data.predictions import (
    read_prediction,
    write_kitti_road_prediction,
    write_lars_prediction,
    write_mods_prediction,
)
from waterseg.evaluation import EvalOptions, evaluate
from waterseg.io import write_image
from waterseg.sim import create_config, generate, write_sequence

O, W, S = int(Label.OBSTACLE), int(Label.WATER), int(Label.SKY)


@pytest.fixture(scope="module")
def layouts(tmp_path_factory):
    cfg = create_config("open-sea", frames=3, seed=31)
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, width=160, height=120))
    frames = list(generate(cfg))
    root = tmp_path_factory.mktemp("layouts")
    for layout in ("waterseg", "modd2", "kitti"):
        write_sequence(root / layout, cfg, layout, frames)
    return root, frames


def test_prediction_writers_roundtrip(tmp_path):
    lab = np.array([[O, W, S], [W, W, O]], np.uint8)
    for path in (
        write_mods_prediction(tmp_path, "me", "seq1", "0001", lab),
        write_lars_prediction(tmp_path / "lars", "a", lab),
        write_lars_prediction(tmp_path / "lars_ids", "a", lab, mode="labels"),
    ):
        got, prob = read_prediction(path)
        assert np.array_equal(got, lab) and prob is None
    assert (tmp_path / "me" / "seq1" / "0001.png").is_file()
    prob = np.array([[0.0, 0.49, 0.5], [1.0, 0.7, 0.2]])
    path = write_kitti_road_prediction(tmp_path / "road", "um_road_000001", prob)
    got, p = read_prediction(path, "probability")
    assert path.name == "um_road_000001.png" and np.allclose(p, np.rint(prob * 255) / 255)
    assert got.tolist() == [[O, O, W], [W, W, O]]
    # a hard KITTI-road map (only 0 and 255) is a probability map too, as the devkit reads it: never
    # guessed to be class ids from its values
    hard = write_kitti_road_prediction(tmp_path / "road", "um_road_000002", (lab == W).astype(float))
    got, p = read_prediction(hard, "probability")
    assert p is not None and set(np.unique(p)) == {0.0, 1.0} and np.array_equal(got == W, lab == W)
    with pytest.raises(DataError, match="class id"):
        read_prediction(path)  # 0-255 values read as ids: refused, not guessed
    bad = tmp_path / "bad.png"
    write_image(bad, np.full((2, 2, 3), 77, np.uint8))
    with pytest.raises(DataError, match="palette"):
        read_prediction(bad)


def test_perfect_predictions_score_perfectly_with_horizon_log(layouts, tmp_path):
    root, frames = layouts
    ds = open_dataset("sim", root / "waterseg")
    pred = tmp_path / "pred"
    lines = []
    for s, f in zip(ds, frames, strict=True):
        write_mods_prediction(pred, "oracle", s.sequence, s.id, s.labels)
        h = f.horizon
        lines.append(
            json.dumps(
                {
                    "id": s.id,
                    "horizon": {"a": h.a, "b": h.b, "c": h.c + 2.0 * h.b},
                    "attitude": {
                        "roll_deg": f.attitude.roll_deg + 0.5,
                        "pitch_deg": f.attitude.pitch_deg,
                        "height": f.attitude.height,
                    },
                    "status": "ok",
                }
            )
        )
    (pred / "frames.jsonl").write_text("\n".join(lines) + "\n")
    r = evaluate("sim", root / "waterseg", pred)
    m = r["metrics"]
    assert m["frames_evaluated"] == 3 and m["water_miou_by_sequence"] == 1.0
    assert m["segmentation"]["miou_dataset"] == 1.0 and m["obstacles"]["FN"] == 0
    # a maritime dataset: LaRS' semantic track on the simulator's own instances, no road metrics
    assert "road" not in m and m["lars"]["miou"] == 100.0 and m["lars"]["f1"] in (0.0, 100.0)
    assert m["lars"]["fp"] == 0 and m["lars"]["fn"] == 0 and m["lars"]["instances"] == {"simulator": 3}
    assert r["schema_version"] == 2
    # the logged horizon is 2 px above the truth everywhere
    assert m["horizon_rmsd"] == pytest.approx(2.0, abs=1e-6)
    assert m["attitude"]["roll_deg"]["median"] == pytest.approx(0.5)
    assert r["waterseg_version"] and r["options"]["skip_first"] == 0
    # one record per frame, with each metric's per-frame numbers
    assert [f["id"] for f in m["per_frame"]] == [s.id for s in ds]
    for f in m["per_frame"]:
        assert f["water_iou"] == 1.0 and f["horizon_rmsd"] == pytest.approx(2.0, abs=1e-6)
        assert f["attitude_errors"]["roll_deg"] == pytest.approx(0.5) and f["status"] == "ok"


def test_a_new_metric_is_one_class(layouts, tmp_path):
    """A Metric subclass handed to evaluate_dataset sees every scored frame and adds its summary."""
    from waterseg.evaluation import EvalOptions, default_metrics, evaluate_dataset
    from waterseg.metrics.accumulators import FrameEval, Metric

    class WaterShare(Metric):
        def __init__(self) -> None:
            self.shares: list[float] = []

        def update(self, frame: FrameEval, record: dict) -> None:
            record["water_share"] = float((frame.pred == 1).mean())
            self.shares.append(record["water_share"])

        def summary(self) -> dict:
            return {"water_share": float(np.mean(self.shares))}

    root, _ = layouts
    ds = open_dataset("sim", root / "waterseg")
    pred = tmp_path / "pred"
    for s in ds:
        write_mods_prediction(pred, "oracle", s.sequence, s.id, s.labels)
    share = WaterShare()
    m = evaluate_dataset(ds, pred, metrics=[*default_metrics(EvalOptions()), share])
    truth = [float((s.labels == 1).mean()) for s in ds]
    assert m["water_share"] == pytest.approx(np.mean(truth)) and len(share.shares) == 3
    assert [f["water_share"] for f in m["per_frame"]] == pytest.approx(truth)
    share.reset()
    assert share.shares == []


def test_modd2_eval_as_the_paper_tables(layouts, tmp_path):
    root, _frames = layouts
    ds = open_dataset("modd2", root / "modd2")
    pred = tmp_path / "pred"
    for i, s in enumerate(ds):
        lab = s.labels.copy()
        if i == 0:
            lab[:] = O  # a failed first frame
        write_image(pred / s.sequence / f"{s.record.image.stem}.png", lab)
    (pred / "frames.jsonl").write_text(
        "\n".join(
            json.dumps({"id": s.id, "status": "nominal_plane" if i == 0 else "ok"}) for i, s in enumerate(ds)
        )
    )
    m = evaluate("modd2", root / "modd2", pred, EvalOptions(skip_first=1))["metrics"]
    seq = next(iter(m["sequences"].values()))
    assert seq["miou"] == pytest.approx(2 / 3)
    assert seq["miou_without_init"] == 1.0 and seq["miou_without_failed"] == 1.0 and seq["failed_frames"] == 1


def test_kitti_road_eval_with_probabilities_and_points(layouts, tmp_path):
    root, frames = layouts
    pred = tmp_path / "pred"
    for f in frames:
        write_kitti_road_prediction(pred, f"um_road_{f.index:06d}", (f.labels == W).astype(float) * 0.9)
    m = evaluate("kitti-road", root / "kitti", pred)["metrics"]
    assert m["road"]["MaxF"] == 100.0 and m["frames_evaluated"] == 3
    m2 = evaluate("kitti-object", root / "kitti", pred)["metrics"]
    assert "road_points" in m2 and m2["road_points"]["positives"] + m2["road_points"]["negatives"] > 0


def test_eval_cli_writes_json_and_handles_bad_frames(layouts, tmp_path, capsys):
    root, _ = layouts
    pred = tmp_path / "pred"
    ds = open_dataset("sim", root / "waterseg")
    for s in ds:
        write_image(pred / f"{s.id}.png", s.labels)
    (pred / "000001.png").write_bytes(b"not a png")
    out = tmp_path / "metrics.json"
    base = ["eval", "--dataset", "sim", "--root", str(root / "waterseg"), "--predictions"]
    assert main([*base, str(pred)]) == 3
    assert "000001.png" in capsys.readouterr().err
    assert main([*base, str(pred), "--skip-bad", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["metrics"]["frames_evaluated"] == 2 and len(data["metrics"]["frames_skipped"]) == 1
    assert data["metrics"]["water_miou_by_sequence"] == 1.0 and data["dataset"] == "sim"
    assert main([*base, str(tmp_path / "none")]) == 3
