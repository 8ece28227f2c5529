"""LaRS' semantic track: hand-computed fixtures (a perfect copy, a water edge 8 px low, a missed boat and a
phantom blob), the proxy instances, and ``waterseg eval --dataset lars`` on LaRS-format data (panoptic
masks and COCO annotations) against a reference written step by step from the evaluator's definition."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from waterseg.classes import Label
from waterseg.metrics.lars import LarsCounts, LarsInstances, instances_from_ids, proxy_instances

O, W, S = int(Label.OBSTACLE), int(Label.WATER), int(Label.SKY)


def _scene(h=100, w=100):
    """Rows 0-29 sky, 30-49 shore (a static obstacle), 50-99 water."""
    gt = np.full((h, w), W, np.uint8)
    gt[:30] = S
    gt[30:50] = O
    return gt


def _with_boats(gt, boats):
    gt = gt.copy()
    ids = np.zeros(gt.shape, np.int32)
    for k, (y, x, size) in enumerate(boats, start=1):
        gt[y : y + size, x : x + size] = O
        ids[y : y + size, x : x + size] = k
    return gt, ids


def test_a_perfect_copy_scores_100_everywhere():
    gt, ids = _with_boats(_scene(), [(70, 20, 6), (70, 40, 6)])
    inst = instances_from_ids(gt, ids, [1, 2], source="test")
    c = LarsCounts()
    c.update(gt, gt, inst)
    s = c.summary()
    assert s["iou"] == {"obstacle": 100.0, "water": 100.0, "sky": 100.0} and s["miou"] == 100.0
    assert (s["tp"], s["fp"], s["fn"]) == (2, 0, 0) and s["f1"] == 100.0 and s["q"] == 100.0
    assert s["we_acc"] == 100.0 and s["we_iou"] == 100.0 and s["instances"] == {"test": 1}


def test_a_water_edge_8_px_low():
    gt = _scene()
    pred = gt.copy()
    pred[50:58] = O  # the shore predicted 8 rows into the water
    c = LarsCounts()
    frame = c.update(pred, gt, instances_from_ids(gt, np.zeros(gt.shape, np.int32), []))
    s = c.summary()
    # the band: shore dilated 11x11 reaches rows 25-54, water rows 45-99: rows 45-54, all shore or water
    # (1000 px); the prediction is wrong on rows 50-54 of it: 500 right
    assert s["we_acc"] == pytest.approx(50.0) and frame["we_acc"] == pytest.approx(50.0)
    # WE IoU as the evaluator defines it: i_obstacle 500 (rows 45-49), i_water 0 -> 0 / (1000 - 500)
    assert s["we_iou"] == pytest.approx(0.0)
    # obstacle 2000 of 2800, water 4200 of 5000, sky exact
    assert s["iou"]["obstacle"] == pytest.approx(100 * 2000 / 2800)
    assert s["iou"]["water"] == pytest.approx(84.0) and s["iou"]["sky"] == 100.0
    assert s["miou"] == pytest.approx((100 * 2000 / 2800 + 84 + 100) / 3)
    # the water eroded by 21x21 starts at row 60: the low edge is no false positive; no boat: F1 0, Q 0
    assert (s["tp"], s["fp"], s["fn"]) == (0, 0, 0) and s["f1"] == 0.0 and s["q"] == 0.0


def test_a_missed_boat_and_a_phantom_blob():
    gt, ids = _with_boats(_scene(), [(70, 20, 6), (70, 40, 6)])
    pred = gt.copy()
    pred[70:76, 40:46] = W  # the second boat missed
    pred[80:84, 70:74] = O  # a 4x4 obstacle on open water
    c = LarsCounts()
    frame = c.update(pred, gt, instances_from_ids(gt, ids, [1, 2]))
    s = c.summary()
    assert (frame["tp"], frame["fp"], frame["fn"]) == (1, 1, 1)
    assert s["precision"] == 50.0 and s["recall"] == 50.0 and s["f1"] == pytest.approx(50.0)
    obstacle = 100 * (2000 + 36) / (2000 + 72 + 16)  # shore + the found boat, of all obstacle
    water = 100 * (5000 - 72 - 16) / (5000 - 72 + 36)  # water minus the blob, of water and the missed boat
    miou = (obstacle + water + 100) / 3
    assert s["iou"]["obstacle"] == pytest.approx(obstacle) and s["iou"]["water"] == pytest.approx(water)
    assert s["q"] == pytest.approx(miou * 50.0 / 100)
    assert s["fp_water_share"] > 0
    # the same boats as the proxy finds them (components on the water, off the bottom row): same numbers
    c2 = LarsCounts()
    c2.update(pred, gt)
    assert {k: v for k, v in c2.summary().items() if k not in ("instances", "counts")} == {
        k: v for k, v in s.items() if k not in ("instances", "counts")
    }
    assert c2.summary()["instances"] == {"proxy": 1}


def test_a_boat_is_found_above_70_percent_and_its_dilation_counts():
    gt, ids = _with_boats(_scene(), [(70, 20, 10)])
    inst = instances_from_ids(gt, ids, [1])
    for rows, found in ((7, False), (8, True)):  # 70 px of 100 is not more than 70 %; 80 is
        pred = gt.copy()
        pred[70:80, 20:30] = W
        pred[70 : 70 + rows, 20:30] = O
        c = LarsCounts()
        c.update(pred, gt, inst)
        assert c.tp == int(found) and c.fn == int(not found)
    # predicted obstacle beside the boat, within its 7x7 dilation (3 px), counts towards it
    pred = gt.copy()
    pred[70:80, 20:30] = W
    pred[70:80, 17:25] = O  # 3 columns outside, 5 of the boat's 10 inside: 80 px near it
    c = LarsCounts()
    c.update(pred, gt, inst)
    assert c.tp == 1
    # but not predicted obstacle on a static obstacle next to it
    gt2 = gt.copy()
    gt2[70:80, 10:20] = O
    static = np.zeros(gt.shape, bool)
    static[30:50] = True
    static[70:80, 10:20] = True
    inst2 = instances_from_ids(gt2, ids, [1], static=static)
    pred2 = gt2.copy()
    pred2[70:80, 20:30] = W
    pred2[70:80, 17:25] = O
    c = LarsCounts()
    c.update(pred2, gt2, inst2)
    assert c.tp == 0 and c.fn == 1


def test_the_proxy_splits_obstacles_into_static_and_dynamic():
    gt = _scene()
    gt[60:63, 10:13] = O  # 9 px: too small to be an obstacle of its own
    gt[60:64, 30:34] = O  # 16 px on the water: dynamic
    gt[95:100, 50:60] = O  # touches the bottom row (the vessel's own bow): static
    gt[20:35, 80:84] = O  # reaches into the sky band: static (it touches sky)
    inst = proxy_instances(gt)
    assert inst.source == "proxy" and inst.count == 1
    assert inst.dynamic[61, 31] > 0 and inst.dynamic[61, 11] == 0
    assert inst.static[61, 11] and inst.static[97, 55] and inst.static[40, 50] and not inst.static[61, 31]
    assert not (inst.static & (inst.dynamic > 0)).any()
    assert (inst.static | (inst.dynamic > 0)).sum() == (gt == O).sum()


def test_counts_pool_and_survive_a_round_trip():
    gt, ids = _with_boats(_scene(), [(70, 20, 6)])
    a, b = LarsCounts(), LarsCounts()
    a.update(gt, gt, instances_from_ids(gt, ids, [1]))
    pred = gt.copy()
    pred[70:76, 20:26] = W
    b.update(pred, gt, instances_from_ids(gt, ids, [1]))
    pooled = a.merge(b)
    assert (pooled.tp, pooled.fn, pooled.frames) == (1, 1, 2)
    again = LarsCounts.from_counts(json.loads(json.dumps(pooled.summary()["counts"])))
    assert again.summary() == pooled.summary()


# -- a reference, step by step as the evaluator's definition reads, on random scenes -------------------------
def _reference(frames):
    """LaRS semantic-track numbers, computed the plain way: full-image uint8 masks, every dilation over the
    whole image, the evaluator's operations in its order."""
    inter = np.zeros(3)
    union = np.zeros(3)
    tp = fn = fp = 0
    we_area = we_correct = we_i = we_u = 0
    for pred, gt, static, dyn_masks in frames:
        for c in (0, 1, 2):
            p = np.logical_and(pred == c, gt != 255)
            g = gt == c
            inter[c] += np.logical_and(p, g).sum()
            union[c] += np.logical_or(p, g).sum()
        water = (gt == 1).astype(np.uint8)
        stat = static.astype(np.uint8)
        valid = np.logical_and(pred == 0, stat == 0)
        near = np.zeros(gt.shape, np.uint8)
        for m in dyn_masks:
            md = cv2.dilate(m.astype(np.uint8), np.ones((7, 7), np.uint8))
            near |= md
            if np.logical_and(valid, md > 0).sum() > 0.7 * m.sum():
                tp += 1
            else:
                fn += 1
        band = (
            cv2.dilate(stat, np.ones((11, 11), np.uint8))
            & cv2.dilate(water, np.ones((11, 11), np.uint8))
            & (stat | water)
        )
        band = np.logical_and(band > 0, near == 0)
        we_area += band.sum()
        we_correct += np.logical_and(gt == pred, band).sum()
        io = np.logical_and.reduce([gt == 0, pred == 0, band]).sum()
        iw = np.logical_and.reduce([gt == 1, pred == 1, band]).sum()
        we_i += min(io, iw)
        we_u += band.sum() - max(io, iw)
        water_e = cv2.erode(water, np.ones((21, 21), np.uint8))
        blobs = np.logical_and(pred == 0, water_e > 0).astype(np.uint8)
        fp += cv2.connectedComponents(blobs, connectivity=8)[0] - 1
    ious = 100 * inter / union
    pr = tp / (tp + fp) if tp + fp else 0.0
    re = tp / (tp + fn) if tp + fn else 0.0
    f1 = 100 * 2 * pr * re / (pr + re) if pr + re else 0.0
    miou = ious.mean()
    return {
        "miou": miou,
        "water_iou": ious[1],
        "we_acc": 100 * we_correct / we_area,
        "we_iou": 100 * we_i / we_u,
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "f1": f1,
        "q": miou * f1 / 100,
    }


def _random_scene(rng, h=96, w=128):
    gt = np.full((h, w), W, np.uint8)
    edge = int(rng.integers(25, 45))
    gt[:edge] = S
    shore = edge + rng.integers(3, 15, size=w)
    for x in range(w):
        gt[edge : shore[x], x] = O
    static = gt == O
    masks = []
    for _ in range(int(rng.integers(0, 6))):
        y, x = int(rng.integers(edge + 12, h - 4)), int(rng.integers(0, w - 8))
        hh, ww = int(rng.integers(2, 8)), int(rng.integers(2, 10))
        m = np.zeros((h, w), bool)
        m[y : y + hh, x : x + ww] = True
        m &= ~static
        for prev in masks:
            m &= ~prev
        if m.sum() >= 4:
            masks.append(m)
            gt[m] = O
    gt[rng.random((h, w)) < 0.003] = 255
    pred = gt.copy()
    pred[rng.random((h, w)) < 0.02] = O  # speckles, some on open water
    for m in masks:
        if rng.random() < 0.4:
            pred[m] = W  # a missed boat
    shift = int(rng.integers(-4, 5))
    pred = np.where((np.arange(h)[:, None] >= edge) & (pred != 255), np.roll(pred, shift, axis=0), pred)
    pred[pred == 255] = W
    return pred, gt, static, masks


def test_lars_counts_equal_the_reference_on_random_scenes():
    rng = np.random.default_rng(7)
    frames = [_random_scene(rng) for _ in range(30)]
    c = LarsCounts()
    for pred, gt, static, masks in frames:
        ids = np.zeros(gt.shape, np.int32)
        for k, m in enumerate(masks, start=1):
            ids[m] = k
        c.update(pred, gt, LarsInstances(static=static, dynamic=ids, source="test"))
    s, ref = c.summary(), _reference(frames)
    assert ref["tp"] + ref["fn"] > 20 and ref["fp"] > 5  # the scenes exercise every count
    for key, value in ref.items():
        assert s[key] == pytest.approx(value, abs=0.01), key


# -- waterseg eval --dataset lars on LaRS-format data ------------------------------------------------------
_PAN = {"static": 1, "water": 3, "sky": 5}
_COLORS = {0: (247, 195, 37), 1: (41, 167, 224), 2: (90, 75, 164)}


def _lars_dataset(root, frames):
    """LaRS' val layout: images/, semantic_masks/ (0 obstacle, 1 water, 2 sky, 255 ignore), panoptic_masks/
    (class in R; a thing's segment id R + 256 G + 65536 B), panoptic_annotations.json, image_list.txt."""
    for d in ("images", "semantic_masks", "panoptic_masks"):
        (root / d).mkdir(parents=True)
    images, annotations = [], []
    names = []
    for i, (_pred, gt, static, masks) in enumerate(frames):
        name = f"frame_{i:03d}"
        names.append(name)
        cv2.imwrite(str(root / "images" / f"{name}.jpg"), np.full((*gt.shape, 3), 128, np.uint8))
        cv2.imwrite(str(root / "semantic_masks" / f"{name}.png"), gt)
        pan = np.zeros((*gt.shape, 3), np.uint8)
        pan[..., 0] = np.where(gt == W, _PAN["water"], np.where(gt == S, _PAN["sky"], 0))
        pan[static, 0] = _PAN["static"]
        segments = []
        for k, m in enumerate(masks, start=1):
            cat = 11 if k % 2 else 12  # boat, buoy: dynamic categories
            pan[m] = (cat, k, 0)  # R = category, id = R + 256 G
            segments.append(
                {"id": cat + 256 * k, "category_id": cat, "area": int(m.sum()), "bbox": [0, 0, 1, 1]}
            )
        # a static segment too, whose category is no dynamic one
        segments.append(
            {"id": _PAN["static"], "category_id": 1, "area": int(static.sum()), "bbox": [0, 0, 1, 1]}
        )
        cv2.imwrite(str(root / "panoptic_masks" / f"{name}.png"), cv2.cvtColor(pan, cv2.COLOR_RGB2BGR))
        images.append({"id": i, "file_name": f"{name}.jpg"})
        annotations.append({"image_id": i, "file_name": f"{name}.png", "segments_info": segments})
    (root / "panoptic_annotations.json").write_text(
        json.dumps({"images": images, "annotations": annotations})
    )
    (root / "image_list.txt").write_text("\n".join(names) + "\n")
    return names


def test_eval_lars_equals_the_reference_on_lars_format_data(tmp_path):
    from waterseg.cli.main import main

    rng = np.random.default_rng(11)
    frames = [_random_scene(rng) for _ in range(12)]
    names = _lars_dataset(tmp_path / "LaRS" / "val", frames)
    pred_dir = tmp_path / "pred"
    pred_dir.mkdir()
    for name, (pred, *_rest) in zip(names, frames, strict=True):
        rgb = np.zeros((*pred.shape, 3), np.uint8)
        for c, col in _COLORS.items():
            rgb[pred == c] = col
        cv2.imwrite(str(pred_dir / f"{name}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))  # LaRS' colours
    out = tmp_path / "m.json"
    args = ["eval", "--dataset", "lars", "--root", str(tmp_path / "LaRS"), "--predictions", str(pred_dir)]
    assert main([*args, "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["schema_version"] == 2
    m = result["metrics"]
    assert "road" not in m and m["lars"]["instances"] == {"panoptic": 12}
    ref = _reference(frames)
    for key, value in ref.items():
        assert m["lars"][key] == pytest.approx(value, abs=0.01), key
