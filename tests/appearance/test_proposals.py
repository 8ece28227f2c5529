"""Proposals container, horizon crop, the offline graph proposer (synthetic and real photos)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.conftest import realdata_path
from waterseg import ConfigError, HorizonLine
from waterseg.appearance import (
    GraphProposer,
    GraphProposerConfig,
    MaskProposer,
    Proposals,
    create_proposer,
    crop_rows,
    merge_regions,
)


def _label_props() -> Proposals:
    lab = np.full((6, 8), -1, np.int32)
    lab[2:4] = 0
    lab[4:, :5] = 1
    lab[4:, 5:] = 2
    return Proposals((6, 8), labels=lab)


def _mask_props() -> Proposals:
    m = np.zeros((3, 6, 8), bool)
    m[0, 2:] = True  # big
    m[1, 4:, 2:6] = True  # overlaps the big one
    m[2, 0, 0] = True
    return Proposals((6, 8), masks=m, scores=np.array([0.9, 0.8, 0.5]))


def test_label_map_proposals():
    p = _label_props()
    assert len(p) == 3
    np.testing.assert_array_equal(p.areas(), [16, 10, 6])
    plane = np.zeros((6, 8), bool)
    plane[3:] = True
    np.testing.assert_array_equal(p.overlaps(plane), [8, 10, 6])
    u = p.union(np.array([False, True, True]))
    np.testing.assert_array_equal(u, np.arange(6)[:, None] >= 4 * np.ones((1, 8)))
    np.testing.assert_array_equal(p.containing(6, 5), [False, False, True])
    assert not p.containing(0, 0).any()  # uncovered pixel
    assert not p.containing(99, 0).any()  # outside the image
    np.testing.assert_array_equal(p.touching_bottom(), [False, True, True])
    assert p.label_map() is p.labels


def test_mask_proposals_overlap():
    p = _mask_props()
    np.testing.assert_array_equal(p.areas(), [32, 8, 1])
    plane = np.zeros((6, 8), bool)
    plane[5] = True
    np.testing.assert_array_equal(p.overlaps(plane), [8, 4, 0])
    np.testing.assert_array_equal(p.containing(3, 5), [True, True, False])
    np.testing.assert_array_equal(p.touching_bottom(), [True, True, False])
    assert p.union(np.zeros(3, bool)).sum() == 0
    lm = p.label_map()
    assert lm[5, 3] == 1 and lm[2, 0] == 0 and lm[0, 0] == 2  # smaller masks painted over larger ones


@pytest.mark.parametrize("make", [_label_props, _mask_props])
def test_overlaps_of_a_mask_and_a_part_of_it(make):
    p = make()
    rng = np.random.default_rng(3)
    for _ in range(5):
        mask, part = rng.random((2, 6, 8)) < 0.6
        n, inner = p.overlaps_of(mask, part)
        np.testing.assert_array_equal(n, p.overlaps(mask))
        np.testing.assert_array_equal(inner, p.overlaps(mask & part))
        assert n.dtype == inner.dtype == np.int64


def test_proposals_validation():
    with pytest.raises(ValueError, match="exactly one"):
        Proposals((2, 2))
    with pytest.raises(ValueError, match="shape"):
        Proposals((2, 2), labels=np.zeros((3, 2), np.int32))
    with pytest.raises(ValueError, match="masks must have shape"):
        Proposals((2, 2), masks=np.zeros((2, 2), bool))
    assert len(Proposals.empty((4, 4))) == 0


def test_crop_rows():
    level = HorizonLine(0.0, 1.0, -100.0)  # v = 100
    assert crop_rows(level, (480, 640), 50) == 50
    assert crop_rows(level, (480, 640), 200) == 0  # clipped at the top
    assert crop_rows(None, (480, 640), 50) == 0
    rolled = HorizonLine.from_points((0.0, 120.0), (639.0, 80.0))
    assert crop_rows(rolled, (480, 640), 50) == 30  # the higher end of the line minus the margin
    assert crop_rows(HorizonLine(0.0, 1.0, -1000.0), (480, 640), 0) == 479  # below the image: last row


def test_merge_regions_merges_similar_neighbours_only():
    labels = np.zeros((4, 9), np.int32)
    labels[:, 3:6] = 1
    labels[:, 6:] = 2
    lab = np.zeros((4, 9, 3), np.float32)
    lab[:, 3:6] = [3.0, 0, 0]  # close to region 0
    lab[:, 6:] = [60.0, 0, 0]  # far from both
    out = merge_regions(labels, lab, threshold=10.0)
    assert out[0, 0] == out[0, 4] != out[0, 7]
    assert set(np.unique(out)) == {0, 1}
    np.testing.assert_array_equal(merge_regions(labels, lab, 0.0), labels)


def test_merge_regions_does_not_chain_a_gradient_away():
    # 12 stripes, each 4 units lighter than the last: neighbours are within the threshold, the ends are not
    labels = np.repeat(np.arange(12, dtype=np.int32)[None, :], 3, axis=0)
    lab = np.zeros((3, 12, 3), np.float32)
    lab[..., 0] = np.arange(12) * 4.0
    out = merge_regions(labels, lab, threshold=6.0)
    assert out[0, 0] != out[0, 11]


def _two_region_image(rng):
    img = np.zeros((240, 320, 3), np.uint8)
    img[:120] = (200, 200, 210)  # sky-ish
    img[120:] = (30, 90, 140)  # water-ish
    noise = rng.normal(0, 4, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def test_graph_proposer_segments_regions_and_respects_crop(rng):
    img = _two_region_image(rng)
    prop = GraphProposer(GraphProposerConfig(max_width=160))
    assert isinstance(prop, MaskProposer)
    horizon = HorizonLine(0.0, 1.0, -120.0)
    p = prop.propose(img, horizon, margin_px=20)
    assert p.labels is not None and p.labels.shape == (240, 320)
    assert (p.labels[:100] == -1).all() and (p.labels[100:] >= 0).all()
    _, counts = np.unique(p.labels[125:], return_counts=True)
    assert counts.max() / counts.sum() > 0.95  # the water region is one segment
    assert p.labels[110, 10] != p.labels[200, 10]  # sky and water apart
    assert set(p.timings) == {"resize", "segment", "merge", "upsample"}
    again = prop.propose(img, horizon, margin_px=20)
    np.testing.assert_array_equal(p.labels, again.labels)


def test_graph_proposer_slic_and_full_image(rng):
    img = _two_region_image(rng)
    p = create_proposer("graph", method="slic", slic_segments=50, max_width=160).propose(img)
    assert p.labels is not None and (p.labels >= 0).all()
    assert 2 <= len(p) <= 80


def test_graph_proposer_errors():
    with pytest.raises(ValueError, match="uint8"):
        GraphProposer().propose(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(ConfigError):
        GraphProposerConfig(max_width=4)
    with pytest.raises(ConfigError):
        GraphProposerConfig(blur=4)
    with pytest.raises(ConfigError, match="unknown proposer"):
        create_proposer("sam9")
    with pytest.raises(ConfigError, match="no_such_option"):
        create_proposer("graph", no_such_option=1)


@pytest.mark.realdata
def test_graph_proposer_on_real_photo():
    from waterseg.io import read_image

    root = realdata_path("oasis-dev")
    img = read_image(sorted((root / "type1").glob("*.jpg"))[0])
    p = GraphProposer().propose(img)
    assert p.labels is not None and p.labels.shape == img.shape[:2]
    assert (p.labels >= 0).all()
    assert 2 <= len(p) < 2000
    assert p.areas().max() > 0.05 * img.shape[0] * img.shape[1]  # merging leaves large regions


@pytest.mark.parametrize("count", [1, 7, 254, 255, 300])
def test_label_map_counts_and_unions_equal_the_plain_definitions(count):
    """The per-segment counts (one bincount over segment-and-mask keys), the unions (OpenCV's table
    lookup under 255 segments, numpy's gather above) and the segment means equal their definitions
    pixel by pixel, for maps with uncovered pixels (-1)."""
    from waterseg.fusion.select import segment_means

    rng = np.random.default_rng(count)
    lab = rng.integers(-1, count, (37, 53)).astype(np.int32)
    lab.flat[rng.choice(lab.size, count, replace=False)] = np.arange(count)  # every id present
    p = Proposals(lab.shape, labels=lab)
    assert p.count == count
    assert p.flat_ids().dtype == np.intp
    mask = rng.random(lab.shape) > 0.4
    ids = np.arange(count)
    np.testing.assert_array_equal(p.areas(), [(lab == k).sum() for k in ids])
    np.testing.assert_array_equal(p.overlaps(mask), [((lab == k) & mask).sum() for k in ids])
    assert not p.areas().flags.writeable  # computed once and shared: nobody may change it
    for sel in (rng.random(count) > 0.5, np.ones(count, bool), np.zeros(count, bool)):
        union = p.union(sel)
        assert union.dtype == bool and union.shape == lab.shape
        np.testing.assert_array_equal(union, np.isin(lab, ids[sel]))
    values = rng.random(lab.shape).astype(np.float32)
    want = [values[lab == k].astype(np.float64).sum() / max((lab == k).sum(), 1) for k in ids]
    np.testing.assert_allclose(segment_means(p, values), want, rtol=1e-12)


def test_flat_ids_needs_a_label_map():
    with pytest.raises(ValueError, match="label map"):
        _mask_props().flat_ids()


@pytest.mark.parametrize("regions", [3, 40, 3000])
def test_adjacent_pairs_are_the_unique_sorted_touching_pairs(regions):
    """The region pairs merge_regions walks: every 4-neighbour pair of different regions once, (a < b),
    in lexicographic order, whether found by counting keys (few regions) or sorting them (many)."""
    from waterseg.appearance.graph import _adjacent_pairs

    rng = np.random.default_rng(regions)
    lab = rng.integers(0, regions, (30, 41)).astype(np.int32)
    # blocks, so regions touch some neighbours, not all
    lab = cv2.resize(lab, (82, 60), interpolation=cv2.INTER_NEAREST)
    pairs = np.concatenate(
        [
            np.stack([lab[:, :-1].ravel(), lab[:, 1:].ravel()], axis=1),
            np.stack([lab[:-1].ravel(), lab[1:].ravel()], axis=1),
        ]
    )
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    want = np.unique(np.sort(pairs, axis=1), axis=0)
    np.testing.assert_array_equal(_adjacent_pairs(lab, int(lab.max()) + 1), want)
