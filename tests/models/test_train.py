"""Training: the loss, overfitting one batch, exact resume, DDP on 2 CPU processes, safe checkpoints."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

torch = pytest.importorskip("torch")

from tests.models.conftest import tiny_batch, tiny_config  # noqa: E402
from waterseg import DataError  # noqa: E402
from waterseg.models import CMNet  # noqa: E402
from waterseg.train import (  # noqa: E402
    CMFrames,
    class_weights,
    cm_loss,
    create_train_config,
    load_checkpoint,
    train,
)

pytestmark = pytest.mark.slow


def test_tiny_model_overfits_one_batch():
    torch.manual_seed(0)
    cfg = create_train_config("cpu-tiny", model=dict(tiny_config().__dict__), cen_l1=0.0)
    model = CMNet(cfg.model).train()
    from waterseg.train.loop import _optimizer

    opt = _optimizer(model, cfg.__class__(**{**cfg.__dict__, "lr": 0.01, "optimizer": "radam-lookahead"}))
    batch = tiny_batch(b=2, n=128, h=24, w=32)
    batch["target_2d"] = (batch["image"][:, 0] > 0).long()  # learnable from the inputs
    batch["target_3d"] = torch.where(batch["valid"], (batch["points"][..., 0] > 0).long(), 255)
    first = None
    for _ in range(120):
        loss, terms = cm_loss(model(batch), batch, cfg, model)
        first = first if first is not None else float(loss.detach())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert set(terms) == {"2d", "2d_refined", "3d", "3d_refined"}
    assert float(loss.detach()) < first / 5  # the loss falls by a large factor


def test_loss_terms_weights_and_cen_penalty():
    cfg = create_train_config(
        "cpu-tiny", model=dict(tiny_config().__dict__), loss_weights=(1.0, 0.0, 0.0, 0.0)
    )
    model = CMNet(cfg.model)
    batch = tiny_batch(b=1, n=64, h=16, w=16)
    loss, terms = cm_loss(model(batch), batch, cfg, model)
    assert "cen_l1" in terms
    assert float(loss.detach()) == pytest.approx(terms["2d"] + cfg.cen_l1 * terms["cen_l1"], rel=1e-5)
    only_2d = create_train_config("cpu-tiny", arch="unet", model={"unet_widths": (8, 16)})
    m2 = CMNet(only_2d.model)
    _, t2 = cm_loss(m2(batch), batch, only_2d, m2)
    assert set(t2) == {"2d", "2d_refined"}


def test_class_weights_favour_the_rare_class(cm_data):
    frames = CMFrames(cm_data / "train", "kitti-object", (64, 32), 256)
    w2 = class_weights(frames, "target_2d")
    w3 = class_weights(frames, "target_3d")
    assert all(v > 0 for v in w2 + w3)
    assert w3[1] > w3[0]  # the LiDAR sees little water: water points weigh more


def test_counts_of_parts_pool_to_the_whole_and_match_evaluate(cm_data):
    from waterseg.metrics import road_metrics
    from waterseg.train import evaluate_model, model_counts

    torch.manual_seed(0)
    model = CMNet(tiny_config())
    whole = CMFrames(cm_data / "train", "kitti-object", (64, 32), 256)
    metrics = evaluate_model(model, whole)
    counts = model_counts(model, whole, batch_size=3)  # another batching: same counts
    for key in ("2d", "2d_refined", "3d", "3d_refined"):
        assert road_metrics(counts[key]).as_dict(percent=True) == pytest.approx(metrics[key])
    # two halves of the set (frames 0-1 and 2-3 by index), pooled, give the whole set's counts
    halves = []
    for idx in ([0, 1], [2, 3]):
        part = CMFrames(cm_data / "train", "kitti-object", (64, 32), 256)
        part.index = [part.index[i] for i in idx]
        halves.append(model_counts(model, part))
    for key in counts:
        pooled = halves[0][key] + halves[1][key]
        assert pooled.positives == counts[key].positives and pooled.negatives == counts[key].negatives
        assert road_metrics(pooled).max_f == pytest.approx(road_metrics(counts[key]).max_f)


def _cfg(**kw):
    return create_train_config(
        "cpu-tiny", **{"size": (64, 32), "num_points": 256, "epochs": 2, "batch_size": 2, **kw}
    )


def test_train_writes_checkpoints_log_and_resumes_exactly(cm_data, tmp_path):
    full = tmp_path / "full"
    rec = train(_cfg(), cm_data, full)
    assert rec["epoch"] == 1 and {"2d", "2d_refined", "3d", "3d_refined"} <= set(rec["val"])
    for k in ("MaxF", "AvgPrec", "PRE", "REC", "FPR", "FNR", "Acc"):
        assert k in rec["val"]["2d_refined"]
    log = [json.loads(line) for line in (full / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == [0, 1] and log[0]["train_frames_per_s"] > 0
    for name in ("last.pt", "best.pt", "epoch_000.pt", "epoch_001.pt", "train_config.json"):
        assert (full / name).is_file()
    # one epoch, then resume for the second: the same weights as the uninterrupted run
    part = tmp_path / "part"
    train(_cfg(epochs=1), cm_data, part)
    # killed between the next epoch's log line and its checkpoint: the log runs one epoch ahead
    with (part / "log.jsonl").open("a") as fh:
        fh.write(json.dumps({"epoch": 1, "train": {}}) + "\n")
    rec2 = train(_cfg(), cm_data, part, resume=True)
    assert rec2["epoch"] == 1
    a = load_checkpoint(full / "last.pt")["model"]
    b = load_checkpoint(part / "last.pt")["model"]
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert [json.loads(line)["epoch"] for line in (part / "log.jsonl").read_text().splitlines()] == [0, 1]


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_checkpoints_never_unpickle_objects(tmp_path):
    import pickle

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    bad = tmp_path / "evil.pt"
    with bad.open("wb") as fh:
        pickle.dump({"model": Evil()}, fh)
    with pytest.raises(DataError, match="evil.pt"):
        load_checkpoint(bad)
    with pytest.raises(DataError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")


def test_ddp_two_cpu_processes(cm_data, tmp_path):
    script = tmp_path / "ddp_train.py"
    script.write_text(
        "import sys\n"
        "from waterseg.train import create_train_config, train\n"
        "cfg = create_train_config('cpu-tiny', size=(64, 32), num_points=256, epochs=1, batch_size=1, device='cpu')\n"
        "train(cfg, sys.argv[1], sys.argv[2])\n"
    )
    out = tmp_path / "ddp"
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_"))
    }
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            "2",
            str(script),
            str(cm_data),
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert len(log) == 1 and (out / "last.pt").is_file()  # rank 0 alone writes
