"""The planner outputs on hand-made frames whose answers are known: free space on a level plane, obstacles
measured from their points or their water contact, static regions, tracks across frames."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from waterseg.classes import Label
from waterseg.errors import ConfigError
from waterseg.fusion.outputs import Obstacle
from waterseg.navigation import (
    FreeSpace,
    NavigationConfig,
    Navigator,
    TrackConfig,
    Tracker,
    free_space,
    water_frame_transform,
)
from waterseg.navigation.free_space import END_EDGE, END_MAX, END_NONE, END_OBSTACLE, measured_free_space
from waterseg.navigation.measure import Evidence
from waterseg.navigation.navigator import intrinsics_from_fov
from waterseg.navigation.truth import IdentityCounter, RangeBands, free_space_errors
from waterseg.types import Plane

W, H = 320, 240
K = intrinsics_from_fov(W, H, 70.0)
PLANE = Plane.horizontal(2.0)  # a level camera 2 m above the water


def _row_of_range(r: float) -> float:
    """The image row where the water r m straight ahead is (level camera, 2 m up)."""
    return K[1, 2] + K[1, 1] * 2.0 / r


def _scene(obstacle_range: float | None = 20.0, cols=(140, 180)):
    """Water below the horizon (row cy), sky above; an obstacle standing on the water at obstacle_range."""
    labels = np.full((H, W), Label.SKY, np.uint8)
    labels[int(math.ceil(K[1, 2])) :] = Label.WATER
    if obstacle_range is not None:
        v = int(round(_row_of_range(obstacle_range)))
        labels[v - 12 : v + 1, cols[0] : cols[1]] = Label.OBSTACLE
    return labels


def test_free_space_on_a_level_plane_ends_where_an_obstacle_stands():
    labels = _scene(20.0)
    fs = free_space(labels, PLANE, K, step_deg=1.0)
    half = math.degrees(math.atan((W / 2) / K[0, 0]))
    assert fs.bearings_deg[0] >= -half and fs.bearings_deg[-1] <= half
    assert np.all(np.diff(fs.bearings_deg) == pytest.approx(1.0))
    ahead = fs.range_at(0.0)  # column 160 looks straight ahead: the obstacle is there
    assert ahead == pytest.approx(20.0, rel=0.03)
    assert fs.ends[np.argmin(np.abs(fs.bearings_deg))] == END_OBSTACLE
    # beside it the water runs to the horizon: free up to max_range
    assert math.isinf(fs.range_at(-30.0)) and fs.ends[0] == END_MAX


def test_free_space_ends_at_the_edge_of_the_water_and_round_trips_through_json():
    labels = _scene(None)
    labels[: int(round(_row_of_range(50.0)))] = Label.SKY  # the water ends 50 m out (a low fog bank)
    fs = free_space(labels, PLANE, K, step_deg=2.0, max_range_m=150.0)
    assert fs.range_at(0.0) == pytest.approx(50.0, rel=0.03)
    assert fs.ends[fs.ends.size // 2] == END_EDGE
    back = FreeSpace.from_dict(fs.as_dict())
    np.testing.assert_allclose(back.ranges_m, fs.ranges_m, rtol=1e-4)
    np.testing.assert_array_equal(back.ends, fs.ends)
    assert back.step_deg == 2.0


def _lidar_hull(range_m: float, cols: tuple[int, int], step: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """(uv, xyz) of LiDAR-like returns on a flat hull face range_m m ahead (its lower 8 rows, every
    ``step`` columns), in the level camera's frame."""
    v0 = _row_of_range(range_m)
    us, vs = np.meshgrid(np.arange(cols[0], cols[1], step, dtype=np.float64), v0 - np.arange(1.0, 9.0, 2.0))
    uv = np.stack([us.ravel(), vs.ravel()], -1)
    rays = np.stack([uv[:, 0], uv[:, 1], np.ones(len(uv))], -1) @ np.linalg.inv(K).T
    return uv, rays * range_m


def test_free_space_that_ends_at_an_obstacle_is_ranged_by_its_lidar_points():
    """A calm mirror's reflection labelled with the boat: the region reaches 14 rows below the hull's true
    waterline at 20 m, so the labels end the free space metres nearer; the LiDAR returns on the hull put it
    back at 20 m. Bearings with fewer than two returns, a region LiDAR did not hit, and ``free_space_points``
    off keep the labels' range."""
    labels = _scene(None)
    v = int(round(_row_of_range(20.0)))
    labels[v - 12 : v + 15, 120:200] = Label.OBSTACLE  # the hull and its reflection under it
    labels[v - 12 : v + 15, 40:60] = Label.OBSTACLE  # a second region LiDAR misses
    uv, xyz = _lidar_hull(20.0, (120, 160))  # only the hull's left half is hit
    mask = labels == Label.OBSTACLE
    ev = Evidence("lidar", uv=uv, xyz=xyz)
    plain = Navigator(NavigationConfig(free_space_points=False))
    base = plain.update(labels, mask, plane=PLANE, K=K, min_area=10, evidence=ev).free_space
    out = Navigator().update(labels, mask, plane=PLANE, K=K, min_area=10, evidence=ev).free_space
    assert base is not None and out is not None
    hit = out.ends == END_OBSTACLE
    bearing_u = K[0, 2] - K[0, 0] * np.tan(np.radians(out.bearings_deg))  # each bearing's column
    on_hit = hit & (bearing_u > 122) & (bearing_u < 158)
    assert on_hit.sum() >= 3
    assert np.all(base.ranges_m[on_hit] < 17.0)  # the labels': the reflection's bottom
    # a flat face 20 m ahead: 20 / cos(bearing) m along each bearing
    np.testing.assert_allclose(
        out.ranges_m[on_hit], 20.0 / np.cos(np.radians(out.bearings_deg[on_hit])), rtol=0.005
    )
    # what the overlay draws moves with it: to the hull's waterline (the row of 20 m), in each bearing's column
    assert out.pixels is not None and base.pixels is not None
    np.testing.assert_allclose(out.pixels[on_hit, 1], _row_of_range(20.0), atol=0.05)
    np.testing.assert_allclose(out.pixels[on_hit, 0], bearing_u[on_hit], atol=0.05)
    assert np.all(base.pixels[on_hit, 1] > _row_of_range(20.0) + 10)  # the labels': the reflection's bottom
    unhit = hit & ~((bearing_u > 118) & (bearing_u < 162))
    assert unhit.sum() >= 3
    np.testing.assert_array_equal(out.ranges_m[unhit], base.ranges_m[unhit])
    np.testing.assert_array_equal(out.pixels[unhit], base.pixels[unhit])


def test_measured_free_space_keeps_the_labels_range_beyond_its_bounds():
    labels = _scene(None)
    v = int(round(_row_of_range(20.0)))
    labels[v - 12 : v + 1, 120:200] = Label.OBSTACLE
    fs = free_space(labels, PLANE, K)
    comps = (labels == Label.OBSTACLE).astype(np.int32)
    ahead = int(np.argmin(np.abs(fs.bearings_deg)))
    th = np.radians(fs.bearings_deg[ahead])
    far = np.array([[60.0 * np.cos(th), 60.0 * np.sin(th), 1.0]] * 3)  # 3x the labels' range: not this region
    near = np.array([[19.0 * np.cos(th), 19.0 * np.sin(th), 0.5]] * 3)
    one = np.ones(3, np.int64)
    assert measured_free_space(fs, comps, one, far).ranges_m[ahead] == fs.ranges_m[ahead]
    assert measured_free_space(fs, comps, one, near).ranges_m[ahead] == pytest.approx(19.0)
    assert measured_free_space(fs, comps, one * 0, near).ranges_m[ahead] == fs.ranges_m[ahead]
    assert measured_free_space(fs, comps, one[:1], near[:1]).ranges_m[ahead] == fs.ranges_m[ahead]


def test_a_bearing_the_camera_does_not_see_is_nan():
    fs = free_space(_scene(None), PLANE, K)
    assert np.isnan(fs.range_at(80.0)) and END_NONE == 0


def test_contact_range_on_the_plane_and_danger():
    labels = _scene(12.0)
    nav = Navigator(NavigationConfig(danger_range_m=15.0))
    out = nav.update(labels, labels == Label.OBSTACLE, plane=PLANE, K=K, min_area=10)
    (o,) = out.obstacles
    assert o.evidence == "contact" and o.distance_m == pytest.approx(12.0, rel=0.05)
    assert o.danger and not o.static
    assert o.water_xy[0] == pytest.approx(12.0, rel=0.05) and abs(o.water_xy[1]) < 0.5
    assert o.size_m[0] == pytest.approx(40 * 12.0 / K[0, 0], rel=0.1)  # 40 px wide at 12 m
    assert out.tracks == []  # seen once: not reported yet


def test_points_measure_a_region_and_a_range_jump_splits_it():
    labels = _scene(None)
    v_near, v_far = int(round(_row_of_range(10.0))), int(round(_row_of_range(40.0)))
    labels[v_far - 20 : v_far + 1, 100:220] = Label.OBSTACLE  # a quay at 40 m ...
    labels[v_near - 30 : v_near + 1, 150:170] = Label.OBSTACLE  # ... and a boat at 10 m before it
    labels[v_far : v_near - 30, 150:170] = Label.OBSTACLE  # joined to it in the image
    points = np.full((H, W, 3), np.nan)
    vs, us = np.mgrid[0:H, 0:W]
    rays = np.stack([us, vs, np.ones_like(us)], -1) @ np.linalg.inv(K).T
    depth = np.where(labels == Label.OBSTACLE, 40.0, np.nan)
    depth[:, 150:170] = np.where(labels[:, 150:170] == Label.OBSTACLE, 10.0, np.nan)
    points = rays * depth[..., None]
    nav = Navigator()
    mask = labels == Label.OBSTACLE
    out = nav.update(
        labels, mask, plane=PLANE, K=K, min_area=10, evidence=Evidence("disparity", points=points)
    )
    ranges = sorted(o.distance_m for o in out.obstacles if o.evidence == "disparity")
    # the boat at its own range, the quay behind it (split in two by it) at its own (off-axis: a little more)
    assert ranges[0] == pytest.approx(10.0, rel=0.02)
    assert len(ranges) == 3 and all(40.0 <= r <= 42.0 for r in ranges[1:])
    assert out.points is not None and out.points.shape[1] == 3 and out.points.shape[0] > 0


def test_a_region_holding_its_reflection_is_ranged_by_its_points_not_its_lowest_pixel():
    """Calm water mirrors a hull: the region runs on below the waterline, and its lowest pixel, taken for
    the water contact, is half the range away. Where a fifth of the points lie under the water the points
    are the evidence; without them (no disparity on the reflection) the nearer contact is kept, as for a
    boat whose own points are missing in front of a quay."""
    labels = _scene(None)
    v_wl = int(round(_row_of_range(30.0)))
    labels[v_wl - 15 : v_wl + 16, 150:175] = Label.OBSTACLE  # the hull and its reflection below it
    vs, us = np.mgrid[0:H, 0:W]
    rays = np.stack([us, vs, np.ones_like(us)], -1) @ np.linalg.inv(K).T
    points = rays * np.where(labels == Label.OBSTACLE, 30.0, np.nan)[..., None]  # the mirror: at 30 m too
    got = {}
    for name, pts in (("reflection", points), ("hull only", np.where(vs[..., None] > v_wl, np.nan, points))):
        out = Navigator().update(
            labels,
            labels == Label.OBSTACLE,
            plane=PLANE,
            K=K,
            min_area=10,
            evidence=Evidence("disparity", points=pts),
        )
        (o,) = out.obstacles
        got[name] = (o.evidence, o.distance_m)
    assert got["reflection"][0] == "disparity" and got["reflection"][1] == pytest.approx(30.0, rel=0.02)
    assert got["hull only"][0] == "contact" and got["hull only"][1] < 20.0


def test_a_wide_region_is_static_and_not_tracked():
    labels = _scene(None)
    v = int(round(_row_of_range(30.0)))
    labels[v - 10 : v + 1, :] = Label.OBSTACLE  # a quay across the whole view, 30 m out
    nav = Navigator()
    for _ in range(3):
        out = nav.update(labels, labels == Label.OBSTACLE, plane=PLANE, K=K, min_area=10)
    (o,) = out.obstacles
    assert o.static and o.size_m[0] > 40
    assert out.tracks == []


def _ob(i, x, y, static=False):
    """An obstacle at (x, y) in the water frame, its image box where a camera would see it (nearer: lower)."""
    u, v = int(300 - 10 * y), int(400 - 4 * x)
    return Obstacle(
        i,
        (u - 5, v - 5, u + 5, v),
        60,
        (float(u), float(v)),
        math.hypot(x, y),
        water_xy=(x, y),
        evidence="disparity",
        static=static,
    )


def test_tracks_keep_their_ids_coast_and_are_dropped():
    tr = Tracker(TrackConfig(max_missed=2, min_hits=2, frame_interval_s=0.1))
    assert tr.update([_ob(1, 20.0, 0.0), _ob(2, 40.0, 5.0)]) == []  # new: not confirmed yet
    ids = None
    for k in range(1, 11):  # the first closes at 2 m/s, the second stays
        got = tr.update([_ob(2, 40.0, 5.0), _ob(1, 20.0 - 0.2 * k, 0.0)])
        now = {round(t.position[0] / 10): t.id for t in got}
        assert len(got) == 2
        ids = ids or now
        assert now == ids  # the same ids, whichever order the detections come in
    near = next(t for t in got if t.position[0] < 30)
    assert near.velocity[0] == pytest.approx(-2.0, abs=0.35) and near.closing_speed > 1.5
    got = tr.update([_ob(1, 40.0, 5.0)])  # the near one is missed: it coasts
    assert {t.id for t in got} == set(ids.values())
    assert next(t for t in got if t.id == ids[2]).missed == 1
    tr.update([_ob(1, 40.0, 5.0)])
    got = tr.update([_ob(1, 40.0, 5.0)])  # missed a third time: dropped
    assert {t.id for t in got} == {ids[4]}


def test_a_track_says_how_sure_its_position_and_velocity_are():
    tr = Tracker(TrackConfig(min_hits=2, frame_interval_s=0.1))
    tr.update([_ob(1, 30.0, 0.0)])
    first = tr.update([_ob(1, 30.0, 0.0)])[0]
    for _ in range(8):
        seen = tr.update([_ob(1, 30.0, 0.0)])[0]
    for cov in (first.position_cov, seen.position_cov, first.velocity_cov, seen.velocity_cov):
        xx, xy, yy = cov
        assert xx > 0 and yy > 0 and xy * xy < xx * yy
    # along the line of sight (x here) a camera's range is less sure than its bearing across it
    assert seen.position_cov[0] > 4 * seen.position_cov[2]
    assert seen.position_cov[0] < first.position_cov[0]  # more frames, surer
    assert seen.velocity_cov[0] < first.velocity_cov[0]
    coasting = tr.update([])[0]
    assert coasting.missed == 1 and coasting.position_cov[0] > seen.position_cov[0]  # unseen: less sure
    assert seen.as_dict()["position_cov"] == pytest.approx(list(seen.position_cov), abs=1e-5)


def test_a_far_track_keeps_its_identity_when_its_range_falls_back_to_a_near_reading_contact():
    """A boat at 36 m, ranged by its disparity, on some frames ranged by its water contact instead, which
    reads 22 m (its labels reach below the waterline): the contact detection, its box the same, joins the
    track (contact_iou_gate) and moves its bearing, not its range. Without the gate it is too near for the
    track and becomes a second one: the boat's identity switches between the two."""

    def det(evidence: str, rng: float) -> Obstacle:
        return Obstacle(
            1, (300, 200, 340, 215), 500, (320.0, 208.0), rng, water_xy=(rng, 2.0), evidence=evidence
        )

    def ids(gate: float) -> tuple[list[int], float]:
        tr = Tracker(TrackConfig(min_hits=2, contact_iou_gate=gate))
        seen = []
        for k in range(10):
            got = tr.update([det("contact", 22.0) if k in (3, 4, 7, 8) else det("disparity", 36.0)])
            seen += [t.id for t in got if t.obstacle_id == 1]
        far = max(got, key=lambda t: t.hits)
        return seen, far.range_m

    seen, r = ids(0.5)
    assert len(set(seen)) == 1 and len(seen) == 9  # one track, matched on every frame after the first
    assert r == pytest.approx(36.0, abs=1.5)  # the near contacts barely moved its range
    seen, _ = ids(0.0)
    assert len(set(seen)) == 2  # a second track for the contact readings
    with pytest.raises(ConfigError):
        TrackConfig(contact_iou_gate=1.5)


def test_a_region_split_in_two_is_one_track():
    """A boat whose region splits (half of it in one box, half in the one beside it, at one range) is one
    track, from its first frame on and when it splits later; without merge_fragments it is two."""

    def halves(i: int, x: float, split: bool) -> list[Obstacle]:
        left = Obstacle(i, (100, 200, 139, 230), 900, (120.0, 215.0), x, water_xy=(x, 1.0), evidence="lidar")
        if not split:
            return [left]
        right = Obstacle(
            i + 1, (141, 201, 170, 229), 600, (155.0, 215.0), x, water_xy=(x, -1.5), evidence="lidar"
        )
        return [left, right]

    tr = Tracker(TrackConfig(min_hits=2))
    tr.update(halves(1, 30.0, True))
    frames = [tr.update(halves(1, 30.0, split=k % 2 == 0)) for k in range(6)]
    assert all(len(got) == 1 for got in frames) and len({got[0].id for got in frames}) == 1
    off = Tracker(TrackConfig(min_hits=2, merge_fragments=False))
    off.update(halves(1, 30.0, True))
    assert len(off.update(halves(1, 30.0, True))) == 2
    # two boats apart at one range, or one in front of the other, are two tracks
    far = lambda i, x, y, box: Obstacle(i, box, 400, (0.0, 0.0), x, water_xy=(x, y), evidence="lidar")  # noqa: E731
    two = Tracker(TrackConfig(min_hits=2))
    for _ in range(3):
        got = two.update([far(1, 30.0, 5.0, (100, 200, 120, 230)), far(2, 30.0, -5.0, (300, 200, 320, 230))])
    assert len(got) == 2
    two = Tracker(TrackConfig(min_hits=2))
    for _ in range(3):
        got = two.update([far(1, 20.0, 0.0, (100, 210, 160, 240)), far(2, 45.0, 0.0, (161, 200, 200, 220))])
    assert len(got) == 2


def test_a_stereo_fragment_at_an_uncertain_range_starts_no_track_and_a_lidar_one_does():
    """A buoy whose stereo region splits into two touching parts ranged 19 m and 23 m (a fifth apart: what
    disparity gives at that range) is one track; measured by LiDAR the same two parts are two objects."""

    def parts(evidence: str, x2: float) -> list[Obstacle]:
        a = Obstacle(
            1, (258, 277, 274, 287), 150, (266.0, 282.0), 19.0, water_xy=(19.0, 2.2), evidence=evidence
        )
        b = Obstacle(2, (266, 255, 274, 276), 200, (270.0, 265.0), x2, water_xy=(x2, 2.3), evidence=evidence)
        return [a, b]

    tr = Tracker(TrackConfig(min_hits=2))
    tr.update(parts("disparity", 19.0)[:1])
    got = [tr.update(parts("disparity", 23.0)) for _ in range(4)]
    assert all(len(g) == 1 for g in got) and len({g[0].id for g in got}) == 1
    lidar = Tracker(TrackConfig(min_hits=2))
    lidar.update(parts("lidar", 19.0)[:1])
    got = [lidar.update(parts("lidar", 23.0)) for _ in range(4)]
    assert len(got[-1]) == 2
    narrow = Tracker(TrackConfig(min_hits=2, fragment_range_fraction=0.0))  # only within the gate
    narrow.update(parts("disparity", 19.0)[:1])
    got = [narrow.update(parts("disparity", 23.0)) for _ in range(4)]
    assert len(got[-1]) == 2


def test_a_lidar_track_is_not_taken_over_by_an_object_passing_in_front_of_it():
    """A far boat and a near kayak crossing in front of it (its box over the boat's): the boat's track keeps
    the boat however much the boxes overlap, whether LiDAR or stereo measured them (a region may merge
    with what lies behind it, test above, not with what passes in front)."""

    def frame(evidence: str, k: int) -> list[Obstacle]:
        boat = Obstacle(
            1, (300, 200, 360, 230), 1500, (330.0, 215.0), 36.0, water_xy=(30.0, 20.0), evidence=evidence
        )
        if k < 3:
            return [boat]
        kayak = Obstacle(
            2, (305, 205, 355, 235), 1200, (330.0, 220.0), 12.5, water_xy=(10.5, 6.7), evidence=evidence
        )
        return [kayak] if k == 3 else [kayak, boat]  # the boat is hidden for a frame, then seen again

    for evidence in ("lidar", "disparity"):  # a stereo range is uncertain, but not by a factor of three
        tr = Tracker(TrackConfig(min_hits=2))
        tracks = [tr.update(frame(evidence, k)) for k in range(6)]
        boat_id = tracks[2][0].id
        end = {t.id: t for t in tracks[-1]}
        assert boat_id in end and end[boat_id].obstacle_id == 1 and end[boat_id].range_m > 30, evidence
        assert len(end) == 2  # the kayak has a track of its own


def test_two_tracks_on_one_object_become_one_and_two_objects_side_by_side_stay_two():
    """Two tracks at 56 m; the first is no longer seen while the second's detections move onto where it
    coasts (a fragment's track and its object's, one of them drifting): once inside one another's gate they
    are one track, the one seen more often. Two boats that come alongside, both seen in every frame, stay
    two."""
    tr = Tracker(TrackConfig(min_hits=2))
    a = Obstacle(1, (400, 200, 430, 215), 300, (415.0, 207.0), 56.0, water_xy=(50.3, 24.2), evidence="lidar")
    b = Obstacle(2, (440, 200, 470, 215), 300, (455.0, 207.0), 56.0, water_xy=(50.3, 30.0), evidence="lidar")
    for _ in range(3):
        got = tr.update([a, b])
    first, second = sorted(t.id for t in got)
    counts = []
    for y in (29.0, 28.0, 27.2, 26.6, 26.2, 26.2):
        got = tr.update([dataclasses.replace(b, water_xy=(50.3, y))])
        counts.append(len(got))
    assert counts[0] == 2 and counts[-1] == 1  # the coasting duplicate is gone once they meet
    assert got[0].id == second and got[0].obstacle_id == 2 and got[0].missed == 0
    assert first not in {t.id for t in got}
    both = Tracker(TrackConfig(min_hits=2))
    for _ in range(3):
        both.update([a, b])
    for y in (29.0, 28.0, 27.2, 26.6, 26.2, 26.2):  # the second boat comes alongside, both seen all along
        got = both.update([a, dataclasses.replace(b, water_xy=(50.3, y))])
    assert sorted(t.id for t in got) == [first, second]


def test_static_obstacles_and_phantoms_make_no_tracks():
    tr = Tracker()
    tr.update([_ob(1, 30.0, 0.0, static=True), _ob(2, 15.0, 3.0)])
    got = tr.update([_ob(1, 30.0, 0.0, static=True)])  # the phantom is gone after one frame
    assert got == []


def test_a_coasting_track_takes_back_its_object_a_little_beyond_the_first_gate():
    """A boat missed for seven frames reappears 3.5 m farther at 28 m (its stereo range drifted): just
    outside the gate of a track seen last frame, inside the gate of one that has coasted (it grows by
    coast_gate_growth a frame), so it keeps its id; with the growth off it gets a new one."""

    def run(growth: float) -> tuple[int, int]:
        tr = Tracker(TrackConfig(coast_gate_growth=growth, iou_gate=0.0))
        for _ in range(4):
            first = tr.update([_ob(1, 28.0, -12.0)])
        for _ in range(7):
            tr.update([])
        tr.update([_ob(1, 31.5, -12.0)])
        (back,) = [t for t in tr.update([_ob(1, 31.5, -12.0)]) if t.missed == 0]
        return first[0].id, back.id

    kept, again = run(0.05)
    assert kept == again
    lost, other = run(0.0)
    assert lost != other
    with pytest.raises(ConfigError):
        TrackConfig(coast_gate_growth=-0.1)


def test_tracker_state_round_trips():
    a = Tracker()
    for k in range(3):
        a.update([_ob(1, 20.0 - k, 1.0)])
    b = Tracker()
    b.load_state_dict(a.state_dict())
    assert a.update([_ob(1, 17.0, 1.0)]) == b.update([_ob(1, 17.0, 1.0)])


def test_config_refuses_bad_values():
    with pytest.raises(ConfigError):
        NavigationConfig(bearing_step_deg=0)
    with pytest.raises(ConfigError):
        NavigationConfig(min_range_m=10, max_range_m=5)
    with pytest.raises(ConfigError):
        TrackConfig(min_hits=0)


def test_water_frame_transform_puts_the_camera_above_its_foot_point():
    T = water_frame_transform(PLANE)
    assert T[:3, 3] == pytest.approx([0.0, 0.0, 2.0])
    ahead = T[:3, :3] @ np.array([0.0, 0.0, 1.0])  # the optical axis is forward, along the water's x
    assert ahead == pytest.approx([1.0, 0.0, 0.0])


def test_scores_of_the_truth_module():
    bands = RangeBands()
    bands.add(10.5, 10.0)
    bands.add(33.0, 30.0)
    s = bands.summary()
    assert s["0-15"]["median"] == pytest.approx(0.05) and s["15-50"]["n"] == 1 and s["50+"]["n"] == 0
    assert s["0-50"]["n"] == 2 and s["0-50"]["median"] == pytest.approx(0.075)
    truth = free_space(_scene(20.0), PLANE, K)
    assert free_space_errors(truth, truth, 30.0) == [0.0] * len(free_space_errors(truth, truth, 30.0))
    assert set(free_space_errors(None, truth, 30.0)) == {1.0}
    ids = IdentityCounter()
    ids.update({7: 1})
    ids.update({7: 1})
    ids.update({7: [3, 1]})  # split in two: the track it had is kept
    assert ids.switches == 0
    ids.update({7: 2})
    assert ids.switches == 1 and ids.matches == 4


def test_the_lidar_water_plane_is_fitted_level_and_refused_when_tilted():
    from waterseg.lidar.pipeline import water_plane

    rng = np.random.default_rng(0)
    xz = rng.uniform([-10, 5], [10, 60], size=(300, 2))
    pts = np.stack([xz[:, 0], np.full(300, 1.8) + rng.normal(0, 0.02, 300), xz[:, 1]], -1)  # 1.8 m below
    plane = water_plane(pts)
    assert plane is not None and plane.d == pytest.approx(1.8, abs=0.02) and plane.normal[1] < -0.999
    wall = np.stack(
        [np.full(300, 3.0), rng.uniform(-2, 2, 300), rng.uniform(5, 60, 300)], -1
    )  # a hull's flank
    assert water_plane(wall, last=plane) is plane  # too steep for water: the last plane is kept
    assert water_plane(pts[:5]) is None  # too few points, no plane before


def test_mono_camera_settings_are_checked():
    from waterseg.mono import MonoPipelineConfig

    with pytest.raises(ConfigError, match="camera_height_m"):
        MonoPipelineConfig(camera_height_m=0.0)
    with pytest.raises(ConfigError, match="hfov_deg"):
        MonoPipelineConfig(hfov_deg=200.0)
    cfg = MonoPipelineConfig(camera_height_m=1.4, hfov_deg=70.0)
    assert cfg.navigation.danger_range_m == 15.0


def test_a_region_that_jumps_in_range_but_keeps_its_box_keeps_its_track():
    tr = Tracker(TrackConfig(min_hits=2))
    box = (100, 200, 140, 230)
    at = lambda x: Obstacle(1, box, 900, (120.0, 215.0), x, water_xy=(x, 0.0), evidence="disparity")  # noqa: E731
    tr.update([at(20.0)])
    (t,) = tr.update([at(20.0)])
    (u,) = tr.update([at(35.0)])  # merged with the quay behind: its median range jumps, its box stays
    assert u.id == t.id and u.missed == 0
    off = Tracker(TrackConfig(min_hits=2, iou_gate=0.0))
    off.update([at(20.0)])
    (t,) = off.update([at(20.0)])
    assert [x.id for x in off.update([at(35.0)]) if x.missed == 0] != [t.id]  # without it: a new track


def _rays() -> np.ndarray:
    vs, us = np.mgrid[0:H, 0:W]
    return np.stack([us, vs, np.ones_like(us)], -1) @ np.linalg.inv(K).T


def test_each_range_carries_its_uncertainty_from_its_evidence():
    """A disparity's range error grows with the square of the range (z^2 sigma_d / fB), a water contact's
    with the range over the height (r^2 sigma_v / (f h) to first order), a LiDAR range's is the config's."""
    fb = 50.0
    cfg = NavigationConfig(disparity_sigma_px=0.2, contact_sigma_px=1.5, lidar_sigma_m=0.07)
    got = {}
    for r in (10.0, 30.0):
        labels = _scene(r)
        mask = labels == Label.OBSTACLE
        pts = _rays() * np.where(mask, r, np.nan)[..., None]  # a wall at depth r ahead
        for kind, ev in (
            ("disparity", Evidence("disparity", points=pts, focal_baseline=fb)),
            ("contact", None),
            ("lidar", Evidence("lidar", uv=np.argwhere(mask)[:, ::-1] + 0.0, xyz=pts[mask])),
        ):
            (o,) = Navigator(cfg).update(labels, mask, plane=PLANE, K=K, min_area=10, evidence=ev).obstacles
            assert o.evidence == kind
            got[kind, r] = (o.distance_m, o.range_sigma_m)
            assert o.as_dict()["range_sigma_m"] == pytest.approx(o.range_sigma_m, abs=1e-3)
    for r in (10.0, 30.0):
        d, s = got["disparity", r]
        assert s == pytest.approx(d * r * 0.2 / fb, rel=0.02)
        d, s = got["contact", r]
        assert s == pytest.approx(d * d * 1.5 / (K[1, 1] * 2.0), rel=0.15)
        assert got["lidar", r][1] == pytest.approx(0.07)
    # the square law: three times the range, nine times the uncertainty
    assert got["disparity", 30.0][1] / got["disparity", 10.0][1] == pytest.approx(9.0, rel=0.05)
    with pytest.raises(ConfigError):
        NavigationConfig(disparity_sigma_px=0.0)


def test_a_far_hull_is_not_cut_by_disparity_noise_and_a_boat_before_a_quay_still_is():
    """Beyond about 25 m a share of the range is less than the disparity's noise: two halves of one hull at
    36 and 41 m (0.19 px apart on fB = 55 px m), cut apart by the range jump, are one obstacle again where
    the points say they are disparity's (rejoin_fragments), and two without that (a share of the range
    alone); a boat at 12 m before a quay at 30 m (2.7 px apart) stays split either way."""
    fb = 55.0

    def count(near: float, far: float, focal_baseline: float | None) -> int:
        labels = _scene(None)
        v = int(round(_row_of_range(near)))
        labels[v - 20 : v + 1, 120:200] = Label.OBSTACLE
        depth = np.where(labels == Label.OBSTACLE, near, np.nan)
        depth[:, 160:200] = np.where(labels[:, 160:200] == Label.OBSTACLE, far, np.nan)
        ev = Evidence("disparity", points=_rays() * depth[..., None], focal_baseline=focal_baseline)
        out = Navigator().update(labels, labels == Label.OBSTACLE, plane=PLANE, K=K, min_area=10, evidence=ev)
        return len(out.obstacles)

    assert count(36.0, 41.0, fb) == 1 and count(36.0, 41.0, None) == 2
    assert count(12.0, 30.0, fb) == 2 and count(12.0, 30.0, None) == 2
    with pytest.raises(ConfigError):
        NavigationConfig(depth_edge_px=-1.0)


def test_a_far_stereo_range_that_jumps_within_its_uncertainty_keeps_its_track():
    """A boat at 36 m whose stereo range reads 36, 44, 30, 42 m (a disparity off by 0.2-0.3 px, inside three
    of its range uncertainties, 4 m each) is taken by its track on every frame: each detection's gate along
    the line of sight is at least gate_sigmas of its own uncertainty. With the gate a fixed share of the
    range (gate_sigmas tiny) the track misses it on each jump and coasts."""

    def matched(gate_sigmas: float) -> list[tuple[int, int]]:
        tr = Tracker(TrackConfig(gate_sigmas=gate_sigmas, iou_gate=0.0))
        out = []
        for x in [36.0, 36.0, 36.0, 44.0, 30.0, 42.0, 36.0]:
            o = _ob(1, x, -x / 4)  # along one bearing: a disparity error moves it along its line of sight
            tracks = tr.update([dataclasses.replace(o, range_sigma_m=4.0)])
            out += [(t.id, t.missed) for t in tracks]
        return out

    assert matched(3.0) == [(1, 0)] * 6  # reported from the second frame on, never missed
    old = matched(0.01)
    assert {i for i, _ in old} == {1} and any(missed for _, missed in old[2:5])


def test_stable_order_and_the_region_median_match_numpy():
    """The navigator's fast paths give numpy's own answers: the stable order of region labels (radix sort
    on uint16) and a region's median disparity (one partial sort)."""
    from waterseg.navigation.measure import stable_order
    from waterseg.stereo.region_disparity import _median

    rng = np.random.default_rng(5)
    for n in (3, 300, 70000):
        ids = rng.integers(0, n, 5000).astype(np.int32)
        np.testing.assert_array_equal(stable_order(ids, n), np.argsort(ids, kind="stable"))
    for size in (1, 2, 7, 1000, 1001):
        for dtype in (np.float32, np.float64):
            a = (55.0 / rng.uniform(2, 80, size)).astype(dtype)
            assert _median(a) == np.median(a)
            assert _median(a).dtype == np.median(a).dtype


def test_points_far_nearer_than_where_the_region_meets_the_water_are_not_its_range():
    """A region whose water contact lies 40 m out cannot stand 10 m out: its points (false matches on a far
    hull's fragment) give way to its contact; points a little nearer than the contact (its bottom missed by
    the labels) are kept."""
    vs, us = np.mgrid[0:H, 0:W]
    rays = np.stack([us, vs, np.ones_like(us)], -1) @ np.linalg.inv(K).T
    for depth, evidence in ((10.0, "contact"), (30.0, "disparity")):
        labels = _scene(40.0)
        mask = labels == Label.OBSTACLE
        points = rays * np.where(mask, depth, np.nan)[..., None]
        out = Navigator().update(
            labels, mask, plane=PLANE, K=K, min_area=10, evidence=Evidence("disparity", points=points)
        )
        (o,) = out.obstacles
        assert o.evidence == evidence
        assert o.distance_m == pytest.approx(40.0 if evidence == "contact" else 30.0, rel=0.05)
