"""Training data in chosen shares: source specs, MaSTr1325 read as it is stored (aspect restored, split
files, exclusions), the sampler's per-batch shares, and exact resume of a mixed run."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from waterseg.errors import ConfigError, DataError
from waterseg.train.mix import (
    MixSampler,
    build_pools,
    mix_weights,
    parse_sim_spec,
    parse_source,
    restore_aspect,
)


def test_source_specs():
    s = parse_source("mastr1325:/data/MaSTr 1325@0.4?split=train&exclude=0757,0570")
    assert (s.layout, s.path, s.weight, s.split) == ("mastr1325", "/data/MaSTr 1325", 0.4, "train")
    assert s.exclude == ("0757", "0570") and s.aspect == (4, 3)  # MaSTr1325's camera aspect by default
    o = parse_source("oasis:data/oasis@2?groups=equal&aspect=16:9")
    assert o.weight == 2.0 and o.equal_groups and o.aspect == (16, 9)
    assert parse_source("folder:some@where/x").path == "some@where/x"  # an @ inside the path stays
    assert parse_source("folder:x").weight is None and parse_source("folder:x").aspect is None
    for bad, why in (
        ("nocolon", "LAYOUT:PATH"),
        ("oasis:x@-1", "positive"),
        ("oasis:x@abc", "number"),
        ("oasis:x?colour=red", "unknown option"),
        ("oasis:x?aspect=4x3", "W:H"),
        ("oasis:@0.5", "no path"),
    ):
        with pytest.raises(ConfigError, match=why):
            parse_source(bad)
    assert parse_sim_spec("200@0.1") == (200, 0.1) and parse_sim_spec(50) == (50, None)
    with pytest.raises(ConfigError, match="N@WEIGHT"):
        parse_sim_spec("many")


def test_shares_normalise_and_fill_the_rest_by_frames():
    assert mix_weights([("a", 0.5, 100), ("b", 0.4, 1000), ("s", 0.1, 200)]) == pytest.approx(
        {"a": 0.5, "b": 0.4, "s": 0.1}
    )
    assert mix_weights([("a", 2.0, 10), ("b", 2.0, 90)]) == pytest.approx({"a": 0.5, "b": 0.5})
    assert mix_weights([("a", None, 30), ("b", None, 90)]) == pytest.approx({"a": 0.25, "b": 0.75})
    assert mix_weights([("a", 0.5, 10), ("b", None, 30), ("c", None, 10)]) == pytest.approx(
        {"a": 0.5, "b": 0.375, "c": 0.125}
    )
    with pytest.raises(ConfigError, match="leaving nothing"):
        mix_weights([("a", 3.0, 10), ("b", None, 10)])


def test_every_batch_holds_each_source_within_one_frame_of_its_share():
    sources = ["oasis"] * 120 + ["mastr"] * 1200 + ["sim"] * 200
    groups = ["night"] * 36 + ["adverse"] * 20 + ["day"] * 64 + ["m"] * 1200 + ["s"] * 200
    shares = {"oasis": 0.5, "mastr": 0.4, "sim": 0.1}
    pools, pool_shares, parents = build_pools(sources, groups, shares, equal_groups=["oasis"])
    assert len(pools) == 5 and pool_shares == pytest.approx([0.5 / 3] * 3 + [0.4, 0.1])
    assert parents == [0, 0, 0, 1, 2]
    sampler = MixSampler(pools, pool_shares, 1000, seed=3, parents=parents)
    seq = sampler.sequence()
    assert len(seq) == 1000 and len(sampler) == 1000
    src = np.array(sources)[seq]
    for b in range(0, 1000, 8):  # batch 8: 4 oasis, 3.2 mastr, 0.8 sim
        batch = src[b : b + 8]
        for name, share in shares.items():
            assert abs(np.sum(batch == name) - 8 * share) <= 1.0 + 1e-9
    grp = np.array(groups)[seq]
    for g in ("night", "adverse", "day"):  # equal parts of oasis's share, whatever their sizes
        assert np.sum(grp == g) == pytest.approx(1000 * 0.5 / 3, abs=1.5)
    night = seq[grp == "night"]
    assert len(set(night.tolist())) == 36  # every night photo drawn before any is drawn again
    # seeded by (seed, epoch): the same epoch again is the same draw, another epoch another one
    assert np.array_equal(MixSampler(pools, pool_shares, 1000, seed=3, parents=parents).sequence(), seq)
    sampler.set_epoch(1)
    assert not np.array_equal(sampler.sequence(), seq)
    # two ranks take alternate frames of the same sequence
    r0, r1 = (list(MixSampler(pools, pool_shares, 10, seed=3, rank=r, world=2)) for r in (0, 1))
    full = MixSampler(pools, pool_shares, 10, seed=3).sequence().tolist()
    assert r0 == full[0::2] and r1 == full[1::2]


def test_aspect_is_restored_before_any_crop():
    img = np.zeros((256, 256, 3), np.uint8)
    img[:, 128:] = 200
    lab = np.zeros((256, 256), np.uint8)
    lab[128:] = 1
    i2, l2 = restore_aspect(img, lab, (4, 3))
    assert i2.shape == (256, 341, 3) and l2.shape == (256, 341)
    assert set(np.unique(l2)) == {0, 1} and (l2[128:] == 1).all()
    same_i, _ = restore_aspect(i2, l2, (4, 3))
    assert same_i is i2  # already 4:3: untouched


def _tiny_dataset(root: Path, n: int, split: list[str] | None = None, size=(64, 64)) -> Path:
    (root / "images").mkdir(parents=True)
    (root / "masks").mkdir()
    rng = np.random.default_rng(0)
    for i in range(n):
        img = rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)
        lab = np.zeros((size[1], size[0]), np.uint8)
        lab[size[1] // 2 :] = 1
        lab[: size[1] // 4] = 2
        cv2.imwrite(str(root / "images" / f"{i:04d}.png"), img)
        cv2.imwrite(str(root / "masks" / f"{i:04d}m.png"), lab)
    if split is not None:
        (root / "splits").mkdir()
        (root / "splits" / "train.txt").write_text("\n".join(split) + "\n")
    return root


def test_load_labelled_applies_split_exclude_and_aspect(tmp_path):
    pytest.importorskip("torch")
    from waterseg.train.appearance import load_labelled

    root = _tiny_dataset(tmp_path / "m", 5, split=["0000", "0001", "0002"])
    items = load_labelled([f"mastr1325:{root}@0.4?split=train&exclude=0001"])
    assert [it.id for it in items] == ["mastr1325:0000", "mastr1325:0002"]
    assert all(it.labels.shape == (64, 85) and it.image.shape == (64, 85, 3) for it in items)  # 4:3 again
    assert {it.source for it in items} == {f"mastr1325:{root}@0.4?split=train&exclude=0001"}
    with pytest.raises(DataError, match="no split file 'val'"):
        load_labelled([f"mastr1325:{root}?split=val"])
    with pytest.raises(DataError, match="no frames left"):
        load_labelled([f"mastr1325:{root}?split=train&exclude=0000,0001,0002"])


@pytest.mark.realdata
def test_the_shared_mastr1325_copy_reads_at_4_to_3_with_its_splits():
    pytest.importorskip("torch")
    from tests.conftest import realdata_path
    from waterseg.train.appearance import load_labelled

    MASTR = realdata_path("mastr1325")

    val = load_labelled([f"mastr1325:{MASTR}?split=val"])
    assert len(val) == 38
    assert all(it.labels.shape == (256, 341) for it in val)
    assert all(set(np.unique(it.labels)) <= {0, 1, 2} for it in val)
    names = {it.id.split(":", 1)[1] for it in val}
    train_ids = set((MASTR / "splits" / "train.txt").read_text().split())
    assert len(train_ids) == 1154 and not names & train_ids  # the republisher's split, disjoint


def test_a_mixed_run_resumes_exactly_and_records_its_shares(tmp_path):
    torch = pytest.importorskip("torch")
    from waterseg.train.appearance import create_appearance_config, load_labelled, train_appearance

    items = load_labelled([f"mastr1325:{_tiny_dataset(tmp_path / 'a', 4)}"])
    for i, it in enumerate(items):
        it.source = "few" if i < 1 else "many"
    shares = {"few": 0.5, "many": 0.5}
    cfg = create_appearance_config("tiny", epochs=3, epoch_frames=6, batch_size=2)

    class Killed(Exception):
        pass

    def kill_after_two(stage, i, n, info):
        if stage == "epoch" and i == 2:
            raise Killed

    train_appearance(cfg, items, tmp_path / "full", shares=shares)
    with pytest.raises(Killed):
        train_appearance(cfg, items, tmp_path / "part", shares=shares, progress=kill_after_two)
    train_appearance(cfg, items, tmp_path / "part", shares=shares, resume=True)
    x = torch.load(tmp_path / "full" / "last.pt", weights_only=True)["model"]
    y = torch.load(tmp_path / "part" / "last.pt", weights_only=True)["model"]
    assert all(torch.equal(x[k], y[k]) for k in x)
    mix = json.loads((tmp_path / "full" / "data_mix.json").read_text())
    assert mix["shares"] == shares and mix["frames"] == {"few": 1, "many": 3}
    log = [json.loads(line) for line in (tmp_path / "full" / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == [0, 1, 2]


def test_train_appearance_command_mixes_sources_and_simulator_frames(tmp_path):
    pytest.importorskip("torch")
    from waterseg.cli.main import main

    a = _tiny_dataset(tmp_path / "a", 3)
    b = _tiny_dataset(tmp_path / "b", 6)
    out = tmp_path / "run"
    args = ["train", "appearance", "--preset", "tiny", "--out", str(out), "--epochs", "1"]
    rc = main(
        [*args, "--data", f"mastr1325:{a}@0.6", "--data", f"mastr1325:{b}@0.3", "--sim-frames", "2@0.1"]
    )
    assert rc == 0
    mix = json.loads((out / "data_mix.json").read_text())
    assert mix["shares"] == pytest.approx({f"mastr1325:{a}@0.6": 0.6, f"mastr1325:{b}@0.3": 0.3, "sim": 0.1})
    assert mix["frames"] == {f"mastr1325:{a}@0.6": 3, f"mastr1325:{b}@0.3": 6, "sim": 2}
    assert main([*args, "--data", f"mastr1325:{a}@x"]) == 2
    assert main([*args, "--data", f"mastr1325:{a}", "--sim-frames", "lots"]) == 2
