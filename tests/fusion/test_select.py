"""Selection rules, fallbacks and temporal filtering on hand-made masks."""

from __future__ import annotations

import numpy as np
import pytest

from waterseg import ConfigError, HorizonLine
from waterseg.appearance import Proposals
from waterseg.fusion import FusionConfig, FusionStatus, TemporalFilter, below_horizon, fuse, point_prompt

H, W = 40, 60
LEVEL = HorizonLine(0.0, 1.0, -10.0)  # horizon at v = 10


def _scene():
    """Water below row 10, a boat at rows 14-25, cols 20-34. The plane mask has a hole (stereo failed,
    rows 30-39 cols 0-9) and leaks into the bottom of the boat (rows 22-25)."""
    water = np.zeros((H, W), bool)
    water[11:] = True
    water[14:26, 20:35] = False
    plane = water.copy()
    plane[30:, :10] = False
    plane[22:26, 20:35] = True
    labels = np.full((H, W), -1, np.int32)
    labels[:11] = 2  # sky/shore segment reaching above the horizon
    labels[11:] = 0  # water
    labels[14:26, 20:35] = 1  # boat
    return water, plane, Proposals((H, W), labels=labels)


def test_iou_rule_fills_holes_and_cuts_leaks():
    water, plane, props = _scene()
    r = fuse(plane, props, LEVEL, config=FusionConfig(rule="iou"))
    assert r.status is FusionStatus.FUSED
    np.testing.assert_array_equal(r.water, water)
    assert list(r.water_ids) == [0] and sorted(r.obstacle_ids) == [1, 2]
    assert r.obstacle_segments[20, 25] and not r.obstacle_segments[35, 5]


def test_iou_threshold_is_strict():
    plane = np.zeros((H, W), bool)
    plane[30:] = True  # 600 px
    lab = np.full((H, W), -1, np.int32)
    lab[20:30, :] = 0  # 600 px, disjoint: IoU 0
    lab[30:, :6] = 1  # 60 px inside the plane: IoU 60 / 600 = 0.1 exactly
    lab[30:, 6:] = 2
    props = Proposals((H, W), labels=lab)
    r = fuse(plane, props, LEVEL, config=FusionConfig(rule="iou", iou_threshold=0.1))
    assert r.scores[1] == pytest.approx(0.1)
    assert 1 in r.obstacle_ids and 1 not in r.water_ids  # at the threshold: obstacle
    assert 2 in r.water_ids


def test_coverage_rule_handles_over_segmentation_and_missing_3d():
    water, plane, _ = _scene()
    lab = np.full((H, W), -1, np.int32)
    lab[11:] = np.arange(W)[None, :] // 6  # water in 10 vertical strips
    lab[14:26, 20:35] = 20  # boat
    props = Proposals((H, W), labels=lab)
    valid = np.ones((H, W), bool)
    valid[30:, :10] = False  # no 3D where the plane mask has its hole
    plane[22:24, 20:35] = False  # the leak covers 2 of the boat's 12 rows: coverage 1/6, an obstacle
    iou = fuse(plane, props, LEVEL, valid, FusionConfig(rule="iou"))
    cov = fuse(plane, props, LEVEL, valid, FusionConfig(rule="coverage"))
    assert cov.status is FusionStatus.FUSED
    np.testing.assert_array_equal(cov.water, water)
    assert 20 in cov.obstacle_ids
    assert iou.water.sum() < cov.water.sum()  # each strip has IoU < 0.1 with the whole plane mask
    # a segment with no 3D at all is undecided: neither water nor obstacle
    valid2 = valid.copy()
    valid2[11:, :6] = False
    cov2 = fuse(plane, props, LEVEL, valid2, FusionConfig(rule="coverage", bottom_prior=False))
    assert 0 not in cov2.water_ids and 0 not in cov2.obstacle_ids
    np.testing.assert_array_equal(cov2.water[11:, :6], plane[11:, :6])
    # with the bottom prior the boat floats on it: an undecided bottom-touching segment is water
    cov3 = fuse(plane, props, LEVEL, valid2, FusionConfig(rule="coverage"))
    assert 0 in cov3.water_ids and cov3.water[11:, :6].all()
    # ... but not one the 3D points call an obstacle
    plane2 = plane.copy()
    plane2[11:, :6] = False
    cov4 = fuse(plane2, props, LEVEL, valid, FusionConfig(rule="coverage"))
    assert 0 in cov4.obstacle_ids and not cov4.water[11:, :6].any()


def test_coverage_rule_leaves_mixed_segments_and_ignores_the_sky_part():
    _, plane, _ = _scene()
    lab = np.full((H, W), -1, np.int32)
    lab[11:] = 0
    lab[14:26, 20:35] = 1  # the boat, a third of whose rows the plane mask leaks into: mixed
    lab[:11, :30] = 2
    lab[30:, 30:] = 3  # bottom right water ...
    lab[2:11, 30:] = 3  # ... merged with a strip of sky above the horizon (no 3D on the plane there)
    props = Proposals((H, W), labels=lab)
    r = fuse(plane, props, LEVEL, None, FusionConfig(rule="coverage", obstacle_threshold=0.2))
    assert 1 not in r.water_ids and 1 not in r.obstacle_ids  # coverage 1/3: undecided
    np.testing.assert_array_equal(r.water[14:26, 20:35], plane[14:26, 20:35])  # the plane mask decides there
    assert 3 in r.water_ids  # judged by its part below the horizon only
    assert not r.water[:11].any()
    strict = fuse(plane, props, LEVEL, None, FusionConfig(rule="coverage", obstacle_threshold=0.5))
    assert 1 in strict.obstacle_ids and not strict.water[14:26, 20:35].any()
    with pytest.raises(ConfigError):
        FusionConfig(obstacle_threshold=0.7)


def test_no_water_segment_gives_the_plane_mask_alone():
    _, plane, _ = _scene()
    lab = np.full((H, W), -1, np.int32)
    lab[:5] = 0  # only a sky segment, far from the plane
    r = fuse(plane, Proposals((H, W), labels=lab), LEVEL, config=FusionConfig(rule="iou"))
    assert r.status is FusionStatus.PLANE_ONLY
    np.testing.assert_array_equal(r.water, plane)


def test_no_plane_uses_bottom_touching_segments_below_the_horizon():
    water, _, props = _scene()
    r = fuse(None, props, LEVEL)
    assert r.status is FusionStatus.APPEARANCE_ONLY
    np.testing.assert_array_equal(r.water, water)
    sparse = np.zeros((H, W), bool)
    sparse[35, 30] = True  # a plane mask covering < 5 % of the image below the horizon is no plane
    assert fuse(sparse, props, LEVEL).status is FusionStatus.APPEARANCE_ONLY
    r2 = fuse(sparse, props, LEVEL, config=FusionConfig(fallback="plane"))
    assert r2.status is FusionStatus.PLANE_ONLY
    np.testing.assert_array_equal(r2.water, sparse)


def test_mirrored_points_make_segments_water_without_a_plane():
    lab = np.full((H, W), -1, np.int32)
    lab[11:] = 0
    lab[14:26, 20:35] = 1  # a reflection of a building, not touching the bottom
    props = Proposals((H, W), labels=lab)
    mirrored = np.zeros((H, W), bool)
    mirrored[14:26, 20:35] = True  # its stereo points lie under the water plane
    plain = fuse(None, props, LEVEL)
    assert not plain.water[20, 25]
    r = fuse(None, props, LEVEL, None, None, mirrored)
    assert r.status is FusionStatus.APPEARANCE_ONLY and set(r.water_ids) == {0, 1}
    assert r.water[11:].all()


def test_missing_inputs():
    _, plane, _ = _scene()
    r = fuse(plane, None, LEVEL)
    assert r.status is FusionStatus.NO_PROPOSALS
    np.testing.assert_array_equal(r.water, plane)
    assert fuse(plane, Proposals.empty((H, W)), LEVEL).status is FusionStatus.NO_PROPOSALS
    assert fuse(None, Proposals.empty((H, W)), LEVEL).status is FusionStatus.NOTHING
    with pytest.raises(ValueError):
        fuse(None, None, LEVEL)


def test_point_prompt_baseline():
    _, plane, props = _scene()
    np.testing.assert_array_equal(point_prompt(props), props.labels == 0)
    r = fuse(plane, props, LEVEL, config=FusionConfig(rule="point"))
    assert r.status is FusionStatus.POINT
    np.testing.assert_array_equal(r.water, props.labels == 0)
    masks = np.zeros((2, H, W), bool)
    masks[0, 30:, 20:40] = True
    masks[1, 35:, 25:35] = True  # both contain the prompt (30, 35): their union
    mp = Proposals((H, W), masks=masks)
    np.testing.assert_array_equal(point_prompt(mp), masks[0])
    assert fuse(plane, None, LEVEL, config=FusionConfig(rule="point")).status is FusionStatus.NOTHING


def test_fastsam_style_overlapping_masks_with_iou_rule():
    water, plane, _ = _scene()
    masks = np.stack([water, np.zeros((H, W), bool)])
    masks[1, 14:26, 20:35] = True  # the boat, whose bottom the plane mask leaks into
    r = fuse(plane, Proposals((H, W), masks=masks), LEVEL, config=FusionConfig(rule="iou"))
    np.testing.assert_array_equal(r.water, water)


def test_below_horizon_and_config_checks():
    b = below_horizon(LEVEL, (H, W))
    assert not b[10].any() and b[11].all()
    assert below_horizon(None, (H, W)).all()
    with pytest.raises(ConfigError):
        FusionConfig(rule="union")
    with pytest.raises(ConfigError):
        FusionConfig(iou_threshold=1.5)
    with pytest.raises(ConfigError):
        FusionConfig(temporal_frames=0)


def test_temporal_majority_vote_and_reset():
    f = TemporalFilter(3)
    a = np.zeros((2, 2), bool)
    b = np.ones((2, 2), bool)
    m, p = f(a)
    assert not m.any() and p.dtype == np.float32
    f(b)
    m, p = f(b)
    assert m.all() and p[0, 0] == pytest.approx(2 / 3)
    m, _ = f(a)  # history b, b, a
    assert m.all()
    m, _ = f(a)  # b, a, a
    assert not m.any()
    f.reset()
    m, p = f(b)
    assert m.all() and p[0, 0] == 1.0
    m, _ = f(np.zeros((3, 3), bool))  # a new image size restarts the history
    assert m.shape == (3, 3)
    with pytest.raises(ValueError):
        TemporalFilter(0)


# -- the agree rule: plane support and learned water probability, each where it is sure ------------------
def _agree_scene():
    """Water below row 10 with a boat (segment 1) and a far strip (segment 3, rows 11-13) with no 3D
    points (beyond stereo range); segment 0 the near water, 2 the sky."""
    water, _plane, _ = _scene()
    labels = np.full((H, W), -1, np.int32)
    labels[:11] = 2
    labels[11:] = 0
    labels[11:14] = 3
    labels[14:26, 20:35] = 1
    valid = np.ones((H, W), bool)
    valid[:14] = False  # no disparity up there
    plane = water.copy()
    plane[:14] = False
    return water, plane, valid, Proposals((H, W), labels=labels)


def test_agree_rule_plane_decides_where_sure_appearance_elsewhere():
    water, plane, valid, props = _agree_scene()
    cfg = FusionConfig(rule="agree")
    prob = water.astype(np.float32) * 0.9  # appearance right everywhere
    r = fuse(plane, props, LEVEL, valid, cfg, water_prob=prob)
    assert r.status is FusionStatus.AGREED
    np.testing.assert_array_equal(r.water, water)  # the far strip (no 3D) comes from appearance
    assert r.disagreement is not None and not r.disagreement.any()
    # appearance calls the near water obstacle and the boat water: the confirmed plane overrules both,
    # and the frame's disagreement is exactly those two segments
    wrong = prob.copy()
    wrong[labels_of(props, 0)] = 0.1
    wrong[labels_of(props, 1)] = 0.95
    r = fuse(plane, props, LEVEL, valid, cfg, water_prob=wrong)
    np.testing.assert_array_equal(r.water[14:], water[14:])
    np.testing.assert_array_equal(
        r.disagreement, (labels_of(props, 0) | labels_of(props, 1)) & below_horizon(LEVEL, (H, W))
    )


def labels_of(props, k):
    return props.labels == k


def test_agree_rule_survives_a_wrong_appearance_mask_where_the_plane_is_confirmed():
    _water, plane, valid, props = _agree_scene()
    cov = fuse(plane, props, LEVEL, valid, FusionConfig(rule="coverage", bottom_prior=False))
    rng = np.random.default_rng(0)
    for corrupt in (
        np.zeros((H, W), np.float32),
        np.ones((H, W), np.float32),
        rng.random((H, W)).astype(np.float32),
    ):
        r = fuse(plane, props, LEVEL, valid, FusionConfig(rule="agree"), water_prob=corrupt)
        # every segment with 3D points is the plane's, as the coverage rule has it; only the strip without
        # 3D follows the (corrupted) appearance
        np.testing.assert_array_equal(r.water[14:], cov.water[14:])


def test_agree_rule_without_a_plane_follows_appearance_and_reflections():
    water, _plane, valid, props = _agree_scene()
    prob = np.zeros((H, W), np.float32)
    prob[labels_of(props, 3)] = 0.8  # appearance sees only the far strip as water
    mirrored = np.zeros((H, W), bool)
    mirrored[26:] = True  # stereo matched reflections in the near water: geometry says water there
    r = fuse(None, props, LEVEL, valid, FusionConfig(rule="agree"), mirrored, water_prob=prob)
    assert r.status is FusionStatus.APPEARANCE_ONLY
    assert r.water[12, 5] and r.water[35, 5] and not r.water[20, 25]
    assert r.disagreement is not None and r.disagreement[35, 5] and not r.disagreement[12, 5]
    r = fuse(None, None, LEVEL, valid, FusionConfig(rule="agree"), water_prob=water.astype(np.float32))
    np.testing.assert_array_equal(r.water, water)  # no segments: appearance per pixel


def test_agree_rule_needs_the_water_probability():
    _water, plane, valid, props = _agree_scene()
    with pytest.raises(ConfigError, match="learned"):
        fuse(plane, props, LEVEL, valid, FusionConfig(rule="agree"))
    with pytest.raises(ConfigError):
        FusionConfig(rule="agree", appearance_threshold=1.5)


def test_agree_rule_per_pixel_splits_merged_segments():
    """appearance_pixels: a graph segment that merges the near water with a fogged shore band (rows 14-15,
    3D points off the plane, the network: not water) is split there; the far strip (no 3D) follows the
    network per pixel; pixels on the confirmed plane stay water whatever the network says."""
    water, plane, valid, props = _agree_scene()
    labels = props.labels.copy()
    labels[11:14] = 0  # the far strip merges into the near water's segment: the plane decides it
    band = np.zeros((H, W), bool)
    band[14:16, :20] = True
    truth = water & ~band
    pl = plane & ~band  # the band's 3D points are not on the water plane
    props = Proposals((H, W), labels=labels)
    prob = truth.astype(np.float32) * 0.9
    prob[30:, :5] = 0.2  # the network misses a patch of near water that the plane holds
    seg = fuse(pl, props, LEVEL, valid, FusionConfig(rule="agree"), water_prob=prob)
    px = fuse(pl, props, LEVEL, valid, FusionConfig(rule="agree", appearance_pixels=True), water_prob=prob)
    assert seg.water[band].all()  # segment by segment: the band is water with the rest
    assert not px.water[band].any() and px.obstacle_segments[band].all()  # per pixel: split off
    assert px.water[30:, :5].all()  # on the plane: water, though the network says not
    assert px.water[11:14].all()  # the far strip: the network's water
    np.testing.assert_array_equal(px.water & ~band, seg.water & ~band)
    # no plane: every segment is the network's, pixel by pixel
    r = fuse(None, props, LEVEL, valid, FusionConfig(rule="agree", appearance_pixels=True), water_prob=prob)
    np.testing.assert_array_equal(r.water, (prob >= 0.5) & below_horizon(LEVEL, (H, W)))


def test_a_guessed_horizon_does_not_cut_the_networks_water():
    """No confirmed plane and no IMU (horizon_guessed): the fallback horizon, here 6 rows too low, cuts
    neither the network's water above it nor water outside every segment; a known horizon still does,
    and a plane that holds makes the horizon a known one whatever the flag says."""
    water, plane, valid, props = _agree_scene()
    low = HorizonLine(0.0, 1.0, -16.5)  # the truth lies at row 10.5
    labels = props.labels.copy()
    labels[:17] = -1  # the graph proposer crops above its horizon: no segments up there
    props = Proposals((H, W), labels=labels)
    prob = water.astype(np.float32) * 0.9
    cfg = FusionConfig(rule="agree", appearance_pixels=True)
    known = fuse(None, props, low, valid, cfg, water_prob=prob)
    guessed = fuse(None, props, low, valid, cfg, water_prob=prob, horizon_guessed=True)
    assert not known.water[11:17].any()
    np.testing.assert_array_equal(guessed.water, water)
    assert not (guessed.water & guessed.obstacle_segments).any()
    no_segments = fuse(None, None, low, valid, cfg, water_prob=prob, horizon_guessed=True)
    np.testing.assert_array_equal(no_segments.water, water)
    held = fuse(plane, props, low, valid, cfg, water_prob=prob, horizon_guessed=True)
    assert not held.water[11:17].any()
    # the segment-mean rule (appearance_pixels off) keeps its horizon
    seg = fuse(None, props, low, valid, FusionConfig(rule="agree"), water_prob=prob, horizon_guessed=True)
    assert not seg.water[11:17].any()
