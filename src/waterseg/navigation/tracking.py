"""Obstacle tracks: stable ids across the frames of a sequence, with a position and a velocity in the water
frame (relative to the own ship, whose frame it is).

One constant-velocity Kalman filter a track (state x, y, vx, vy; white-noise acceleration), detections
assigned to the predicted tracks by scipy's ``linear_sum_assignment`` on their distance, within a gate that
grows with the range, narrower across the line of sight than along it (a camera's bearing is better than
its range: ``gate_fraction`` of the range radially, ``bearing_gate_fraction`` across). A new track is reported once seen in ``min_hits`` frames; a track coasts on its
prediction while missed (its gate growing by ``coast_gate_growth`` a frame) and is dropped after
``max_missed`` frames in a row without a detection.

Why not a tracking library: norfair pins numpy below 2 (waterseg runs numpy 2), supervision's ByteTrack
matches image boxes by their overlap (not metric positions, and it brings video and plotting
dependencies), and filterpy (unmaintained since 2018) would supply only the twenty lines of the filter.
The assignment, the part worth a library, is scipy's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from waterseg.fusion.outputs import Obstacle
from waterseg.navigation.config import TrackConfig
from waterseg.navigation.measure import EVIDENCE_POINTS_LIDAR, EVIDENCE_POINTS_STEREO

__all__ = ["Track", "Tracker"]

#: a position measured from the water contact (no 3D points) is this many times less certain
CONTACT_SIGMA_FACTOR = 2.0
MIN_SIGMA_M = 0.2
#: the bearing gate's floor, as a share of gate_m
BEARING_GATE_SHARE = 0.5
INITIAL_SPEED_SIGMA = 3.0  # m/s: what a new track's velocity may be before it has been seen twice


@dataclass(frozen=True)
class Track:
    """A tracked obstacle in the water frame: position (m), velocity (m/s, relative to the own ship),
    hits (frames seen), missed (frames in a row not seen: > 0 while it coasts), obstacle_id (the id of this
    frame's obstacle it was matched to, None while coasting), size_m of its last detection."""

    id: int
    position: tuple[float, float]
    velocity: tuple[float, float]
    hits: int
    missed: int
    age: int
    obstacle_id: int | None
    size_m: tuple[float, float] | None = None
    position_cov: tuple[float, float, float] | None = None
    velocity_cov: tuple[float, float, float] | None = None

    @property
    def range_m(self) -> float:
        return math.hypot(*self.position)

    @property
    def bearing_deg(self) -> float:
        return math.degrees(math.atan2(self.position[1], self.position[0]))

    @property
    def closing_speed(self) -> float:
        """m/s towards the own ship (positive: approaching)."""
        r = self.range_m
        if r < 1e-9:
            return 0.0
        return -(self.position[0] * self.velocity[0] + self.position[1] * self.velocity[1]) / r

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "position": [round(self.position[0], 3), round(self.position[1], 3)],
            "velocity": [round(self.velocity[0], 3), round(self.velocity[1], 3)],
            "range_m": round(self.range_m, 3),
            "bearing_deg": round(self.bearing_deg, 3),
            "closing_speed": round(self.closing_speed, 3),
            "hits": self.hits,
            "missed": self.missed,
            "age": self.age,
            "obstacle_id": self.obstacle_id,
            "size_m": None if self.size_m is None else [round(float(c), 3) for c in self.size_m],
            "position_cov": None
            if self.position_cov is None
            else [round(float(c), 5) for c in self.position_cov],
            "velocity_cov": None
            if self.velocity_cov is None
            else [round(float(c), 5) for c in self.velocity_cov],
        }


def _box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) IoU of inclusive pixel boxes (x0, y0, x1, y1); an empty box (x1 < x0) has none."""
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0 + 1, 0, None) * np.clip(y1 - y0 + 1, 0, None)
    area_a = np.clip(a[:, 2] - a[:, 0] + 1, 0, None) * np.clip(a[:, 3] - a[:, 1] + 1, 0, None)
    area_b = np.clip(b[:, 2] - b[:, 0] + 1, 0, None) * np.clip(b[:, 3] - b[:, 1] + 1, 0, None)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-9), 0.0)


def _cov2(P: np.ndarray, k: int) -> tuple[float, float, float]:
    """(xx, xy, yy) of the 2 x 2 block of covariance P at state index k."""
    return float(P[k, k]), float(P[k, k + 1]), float(P[k + 1, k + 1])


#: boxes this far apart (px) or closer, at one range, are parts of one object (merge_fragments)
FRAGMENT_GAP_PX = 3
#: the evidence whose position is trusted over the image: LiDAR points. A detection ranged from stereo
#: disparity or its water contact may join a track by image overlap (``iou_gate``), and a fragment of it is
#: looked for within ``fragment_range_fraction`` of its range; a LiDAR one by its position alone
METRIC_EVIDENCE = (EVIDENCE_POINTS_LIDAR,)
#: the evidence that measured a position from 3D points (else the water contact, or nothing)
POINT_EVIDENCE = (EVIDENCE_POINTS_STEREO, EVIDENCE_POINTS_LIDAR)


class Tracker:
    """``update(obstacles, dt)`` -> the reported tracks after this frame; ``reset()`` at a cut."""

    def __init__(self, config: TrackConfig | None = None) -> None:
        self.config = config or TrackConfig()
        self._next_id = 1
        self.reset()

    def reset(self) -> None:
        """Forget every track (a new sequence, a cut); ids keep counting, so they stay unique in a run."""
        self._ids = np.zeros(0, np.int64)
        self._x = np.zeros((0, 4))
        self._P = np.zeros((0, 4, 4))
        self._hits = np.zeros(0, np.int64)
        self._missed = np.zeros(0, np.int64)
        self._age = np.zeros(0, np.int64)
        self._size: dict[int, tuple[float, float] | None] = {}
        self._box: dict[int, tuple[int, int, int, int]] = {}  # each track's last image box
        self._by_disparity: set[int] = set()  # the tracks a stereo disparity has measured

    def state_dict(self) -> dict[str, np.ndarray]:
        return {
            "next_id": np.array(self._next_id),
            "ids": self._ids.copy(),
            "x": self._x.copy(),
            "P": self._P.copy(),
            "hits": self._hits.copy(),
            "missed": self._missed.copy(),
            "age": self._age.copy(),
        }

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self._next_id = int(state["next_id"])
        self._ids = np.array(state["ids"], np.int64).reshape(-1)
        n = self._ids.size
        self._x = np.array(state["x"], np.float64).reshape(n, 4)
        self._P = np.array(state["P"], np.float64).reshape(n, 4, 4)
        self._hits = np.array(state["hits"], np.int64).reshape(n)
        self._missed = np.array(state["missed"], np.int64).reshape(n)
        self._age = np.array(state["age"], np.int64).reshape(n)
        self._size = {}
        self._box = {}
        self._by_disparity = set()

    def _range_sigmas(self, dets: list[Obstacle], rng: np.ndarray, contact: np.ndarray) -> np.ndarray:
        """Each detection's range uncertainty from its evidence (Obstacle.range_sigma_m), at least a share
        of its range (``contact``: the detections without points, CONTACT_SIGMA_FACTOR times it): where
        on the object it was measured moves its position too (LiDAR's returns sample a hull differently
        each frame, a region's centroid moves as its pixels do)."""
        floor = np.maximum(MIN_SIGMA_M, self.config.range_sigma_fraction * rng) * np.where(
            contact, CONTACT_SIGMA_FACTOR, 1.0
        )
        own = np.array([np.nan if o.range_sigma_m is None else o.range_sigma_m for o in dets], np.float64)
        return np.maximum(floor, np.where(np.isfinite(own), own, 0.0))

    def _predict(self, dt: float) -> None:
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        G = np.array([[dt * dt / 2, 0], [0, dt * dt / 2], [dt, 0], [0, dt]])
        Q = self.config.accel_sigma**2 * (G @ G.T)
        self._x = self._x @ F.T
        self._P = F @ self._P @ F.T + Q

    def _gate_cost(
        self,
        positions: np.ndarray,
        z: np.ndarray,
        rng: np.ndarray,
        radial: np.ndarray,
        tangent: np.ndarray,
        missed: np.ndarray | None = None,
        sigma: np.ndarray | None = None,
    ) -> np.ndarray:
        """(len(positions), len(z)) distance of each position to each detection, each axis over its gate
        (along and across the detection's line of sight): 1 is the gate's edge. ``missed``: the frames each
        position's track has coasted (its gate grows by ``coast_gate_growth`` of itself a frame);
        ``sigma``: each detection's range uncertainty (its gate along the line of sight is at least
        ``gate_sigmas`` of it)."""
        cfg = self.config
        diff = positions[:, None, :2] - z[None, :, :]
        gate_r = self._radial_gate(rng, sigma)[None, :]
        gate_t = np.maximum(cfg.gate_m * BEARING_GATE_SHARE, cfg.bearing_gate_fraction * rng)[None, :]
        d = np.hypot(
            np.einsum("tdk,dk->td", diff, radial) / gate_r, np.einsum("tdk,dk->td", diff, tangent) / gate_t
        )
        if missed is not None and cfg.coast_gate_growth > 0:
            d = d / (1.0 + cfg.coast_gate_growth * np.maximum(missed, 0))[:, None]
        return d

    def _radial_gate(self, rng: np.ndarray, sigma: np.ndarray | None) -> np.ndarray:
        """The gate along the line of sight of detections at ``rng`` with range uncertainty ``sigma``."""
        cfg = self.config
        gate = np.maximum(cfg.gate_m, cfg.gate_fraction * rng)
        return gate if sigma is None else np.maximum(gate, cfg.gate_sigmas * sigma)

    def _associate(
        self,
        z: np.ndarray,
        rng: np.ndarray,
        radial: np.ndarray,
        tangent: np.ndarray,
        boxes: np.ndarray,
        uncertain: np.ndarray,
        sigma: np.ndarray | None = None,
        contact: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(detection of each track, track of each detection; -1: none; the cost): scipy's optimal assignment on the
        distance to the predicted positions, each axis over its gate (along and across the line of sight);
        a detection whose image box overlaps a track's last one by ``iou_gate`` or more may join it however
        far across the line of sight its position jumped (its region merged with a neighbour's for a frame),
        at cost 1 - IoU, where its range is not LiDAR's (``uncertain``; a LiDAR position jumps only when it is
        another object) and is not nearer than such a range's error allows (``fragment_range_fraction``: a
        region merges with what lies behind it, not with what passes in front)."""
        from scipy.optimize import linear_sum_assignment

        cfg = self.config
        matched_det = np.full(len(z), -1)
        matched_trk = np.full(self._ids.size, -1)
        cost = self._gate_cost(self._x, z, rng, radial, tangent, self._missed, sigma)
        if cfg.iou_gate > 0:
            last = np.array([self._box.get(int(i), (0, 0, -1, -1)) for i in self._ids], np.float64).reshape(
                -1, 4
            )
            iou = _box_iou(last, boxes)
            # a region may merge with what lies behind it (its range grows however far), but a detection
            # nearer than its range error allows is something in front (a kayak passing a far boat's box)
            r_trk = np.hypot(self._x[:, 0], self._x[:, 1])[:, None]
            tol = np.maximum(self._radial_gate(rng, sigma), cfg.fragment_range_fraction * rng)
            plausible = r_trk - rng[None, :] <= tol[None, :]
            if contact is not None and cfg.contact_iou_gate > 0:  # a contact's range may read far too near
                by_disparity = np.array([int(i) in self._by_disparity for i in self._ids], bool)
                plausible |= by_disparity[:, None] & contact[None, :] & (iou >= cfg.contact_iou_gate)
            joins = (iou >= cfg.iou_gate) & uncertain[None, :] & plausible
            cost = np.where(joins, np.minimum(cost, 1.0 - iou), cost)
        rows, cols = linear_sum_assignment(np.where(cost <= 1.0, cost, 1e6))
        for r, c in zip(rows, cols, strict=True):
            if cost[r, c] <= 1.0:
                matched_trk[r], matched_det[c] = c, r
        return matched_trk, matched_det, cost

    def _new_objects(
        self,
        unmatched: np.ndarray,
        matched: np.ndarray,
        cost: np.ndarray,
        z: np.ndarray,
        rng: np.ndarray,
        radial: np.ndarray,
        tangent: np.ndarray,
        dets: list[Obstacle],
        uncertain: np.ndarray,
        sigma: np.ndarray | None = None,
    ) -> np.ndarray:
        """The unmatched detections that start a track. Not a fragment of an object tracked already (its
        region split and the track took the other part): inside a track's gate, or at the range of a
        detection with a track (within the gate along the line of sight) with boxes that overlap or touch.
        Of new detections that are fragments of one another in this frame (or inside one another's gate), only
        the largest. "At the range" is within ``fragment_range_fraction`` of the nearer range where neither
        range is LiDAR's (a stereo range at 25 m is uncertain by a fifth), else within the gate."""
        if not self.config.merge_fragments or unmatched.size == 0:
            return unmatched
        if cost.size:
            unmatched = unmatched[~(cost[:, unmatched] <= 1.0).any(axis=0)]
        boxes = np.array([d.box for d in dets], np.float64).reshape(-1, 4)
        areas = (boxes[:, 2] - boxes[:, 0] + 1) * (boxes[:, 3] - boxes[:, 1] + 1)
        gate_r = self._radial_gate(rng, sigma)
        owners = [int(i) for i in matched]
        keep: list[int] = []
        for c in unmatched[np.argsort(-areas[unmatched], kind="stable")]:
            if keep:  # inside the gate of a larger new detection
                near = self._gate_cost(
                    z[keep],
                    z[c : c + 1],
                    rng[c : c + 1],
                    radial[c : c + 1],
                    tangent[c : c + 1],
                    sigma=None if sigma is None else sigma[c : c + 1],
                )
                if (near <= 1.0).any():
                    continue
            others = np.array(owners + keep, np.int64)
            if others.size:
                b = boxes[others]
                touch = (
                    (b[:, 0] <= boxes[c, 2] + FRAGMENT_GAP_PX)
                    & (boxes[c, 0] <= b[:, 2] + FRAGMENT_GAP_PX)
                    & (b[:, 1] <= boxes[c, 3] + FRAGMENT_GAP_PX)
                    & (boxes[c, 1] <= b[:, 3] + FRAGMENT_GAP_PX)
                )
                near = np.minimum(rng[others], rng[c])
                wide = uncertain[others] & uncertain[c]
                tol = np.where(
                    wide, np.maximum(gate_r[c], self.config.fragment_range_fraction * near), gate_r[c]
                )
                if (touch & (np.abs(rng[others] - rng[c]) <= tol)).any():
                    continue
            keep.append(int(c))
        return np.array(sorted(keep), np.int64)

    def _spawn(
        self,
        new: np.ndarray,
        z: np.ndarray,
        sigma: np.ndarray,
        dets: list[Obstacle],
        obstacle_of: dict[int, int],
    ) -> None:
        """Start a track at each detection ``new`` matched to none."""
        if new.size:
            ids = np.arange(self._next_id, self._next_id + new.size)
            self._next_id += int(new.size)
            x = np.zeros((new.size, 4))
            x[:, :2] = z[new]
            P = np.zeros((new.size, 4, 4))
            P[:, 0, 0] = P[:, 1, 1] = sigma[new] ** 2
            P[:, 2, 2] = P[:, 3, 3] = INITIAL_SPEED_SIGMA**2
            self._ids = np.concatenate([self._ids, ids])
            self._x = np.concatenate([self._x, x])
            self._P = np.concatenate([self._P, P])
            self._hits = np.concatenate([self._hits, np.ones(new.size, np.int64)])
            self._missed = np.concatenate([self._missed, np.zeros(new.size, np.int64)])
            self._age = np.concatenate([self._age, np.ones(new.size, np.int64)])
            for i, c in zip(ids, new, strict=True):
                obstacle_of[int(i)] = dets[c].id
                self._size[int(i)] = dets[c].size_m
                self._box[int(i)] = dets[c].box
                if dets[c].evidence == EVIDENCE_POINTS_STEREO:
                    self._by_disparity.add(int(i))

    def _coalesce(self, obstacle_of: dict[int, int]) -> None:
        """Two tracks inside one another's gate, one of them coasting, are one object tracked twice (a
        fragment that started a track of its own drifted onto it): the one seen more often stays, and takes
        the other's measurement where only the other was seen this frame."""
        n = self._ids.size
        if n < 2 or not self.config.merge_fragments:
            return
        pos = self._x[:, :2]
        rng = np.hypot(pos[:, 0], pos[:, 1])
        radial = pos / np.maximum(rng, 1e-9)[:, None]
        tangent = np.stack([-radial[:, 1], radial[:, 0]], -1)
        cost = self._gate_cost(self._x, pos, rng, radial, tangent)  # [i, j]: track i to track j over j's gate
        near = (cost <= 1.0) & (cost.T <= 1.0)
        order = sorted(range(n), key=lambda t: (-int(self._hits[t]), int(self._ids[t])))
        drop = np.zeros(n, bool)
        for k in order:
            if drop[k]:
                continue
            for j in order:
                if j == k or drop[j] or not near[k, j] or (self._missed[k] == 0 and self._missed[j] == 0):
                    continue
                drop[j] = True
                if self._missed[j] == 0:  # only the other was seen: the kept track takes its measurement
                    self._x[k], self._P[k], self._missed[k] = self._x[j], self._P[j], 0
                    kid, jid = int(self._ids[k]), int(self._ids[j])
                    if jid in obstacle_of:
                        obstacle_of[kid] = obstacle_of.pop(jid)
                    self._box[kid] = self._box.get(jid, self._box.get(kid, (0, 0, -1, -1)))
                    self._size[kid] = self._size.get(jid)
                    if jid in self._by_disparity:
                        self._by_disparity.add(kid)
        if drop.any():
            keep = ~drop
            self._ids, self._x, self._P = self._ids[keep], self._x[keep], self._P[keep]
            self._hits, self._missed, self._age = self._hits[keep], self._missed[keep], self._age[keep]

    def _correct(
        self,
        matched_trk: np.ndarray,
        dets: list[Obstacle],
        z: np.ndarray,
        rng: np.ndarray,
        sigma: np.ndarray,
        sigma_t: np.ndarray,
        radial: np.ndarray,
        tangent: np.ndarray,
        contact: np.ndarray,
    ) -> None:
        """The Kalman correction of each track by the detection it was matched to (its uncertainty along
        and across its line of sight), and the track's hits, box and size from it."""
        H = np.zeros((2, 4))
        H[0, 0] = H[1, 1] = 1.0
        for t in np.flatnonzero(matched_trk >= 0):
            c = matched_trk[t]
            U = np.stack([radial[c], tangent[c]], -1)
            s_r = sigma[c]
            gap = abs(float(np.hypot(*self._x[t, :2])) - float(rng[c]))
            if contact[c] and gap > float(self._radial_gate(rng[c : c + 1], sigma[c : c + 1])[0]):
                s_r = max(s_r, gap)  # a contact joined by its box beyond the gate: it moves the bearing
            Rm = U @ np.diag([s_r**2, (sigma_t[c]) ** 2]) @ U.T
            P = self._P[t]
            S = H @ P @ H.T + Rm
            Kg = P @ H.T @ np.linalg.inv(S)
            self._x[t] = self._x[t] + Kg @ (z[c] - H @ self._x[t])
            self._P[t] = (np.eye(4) - Kg @ H) @ P
            self._hits[t] += 1
            self._missed[t] = 0
            self._size[int(self._ids[t])] = dets[c].size_m
            self._box[int(self._ids[t])] = dets[c].box
            if dets[c].evidence == EVIDENCE_POINTS_STEREO:
                self._by_disparity.add(int(self._ids[t]))

    def update(self, obstacles: list[Obstacle], dt: float | None = None) -> list[Track]:
        """Advance by ``dt`` seconds (None: ``frame_interval_s``) and take this frame's obstacles (those on
        the water with a position; static ones are not tracked)."""
        cfg = self.config
        dt = cfg.frame_interval_s if dt is None or not dt > 0 else float(dt)
        dets = [o for o in obstacles if not o.static and o.water_xy is not None]
        z = np.array([o.water_xy for o in dets], np.float64).reshape(-1, 2)
        rng = np.hypot(z[:, 0], z[:, 1])
        contact = np.array([o.evidence not in POINT_EVIDENCE for o in dets], bool)
        sigma = self._range_sigmas(dets, rng, contact)
        sigma_t = np.maximum(MIN_SIGMA_M, cfg.bearing_sigma_fraction * rng)
        self._predict(dt)
        self._age += 1
        matched_det = np.full(len(dets), -1)
        matched_trk = np.full(self._ids.size, -1)
        cost = np.zeros((self._ids.size, len(dets)))
        # polar frames of the detections: a camera's bearing is far better than its range
        radial = z / np.maximum(rng, 1e-9)[:, None]
        tangent = np.stack([-radial[:, 1], radial[:, 0]], -1)
        # ranges from disparity or the water contact are uncertain; LiDAR positions are trusted over boxes
        uncertain = np.array([o.evidence not in METRIC_EVIDENCE for o in dets], bool)
        if dets and self._ids.size:
            boxes = np.array([o.box for o in dets], np.float64).reshape(-1, 4)
            matched_trk, matched_det, cost = self._associate(
                z, rng, radial, tangent, boxes, uncertain, sigma, contact
            )
        self._correct(matched_trk, dets, z, rng, sigma, sigma_t, radial, tangent, contact)
        self._missed[matched_trk < 0] += 1
        keep = self._missed <= cfg.max_missed
        # a track that was never confirmed is dropped at its first miss: a phantom does not coast
        keep &= (self._hits >= cfg.min_hits) | (self._missed == 0)
        obstacle_of = {int(self._ids[t]): dets[matched_trk[t]].id for t in np.flatnonzero(matched_trk >= 0)}
        new = self._new_objects(
            np.flatnonzero(matched_det < 0),
            np.flatnonzero(matched_det >= 0),
            cost,
            z,
            rng,
            radial,
            tangent,
            dets,
            uncertain,
            sigma,
        )
        self._ids, self._x, self._P = self._ids[keep], self._x[keep], self._P[keep]
        self._hits, self._missed, self._age = self._hits[keep], self._missed[keep], self._age[keep]
        self._spawn(new, z, sigma, dets, obstacle_of)
        self._coalesce(obstacle_of)
        live = set(int(i) for i in self._ids)
        self._size = {k: v for k, v in self._size.items() if k in live}
        self._box = {k: v for k, v in self._box.items() if k in live}
        self._by_disparity &= live
        return [
            Track(
                int(self._ids[t]),
                (float(self._x[t, 0]), float(self._x[t, 1])),
                (float(self._x[t, 2]), float(self._x[t, 3])),
                int(self._hits[t]),
                int(self._missed[t]),
                int(self._age[t]),
                obstacle_of.get(int(self._ids[t])),
                self._size.get(int(self._ids[t])),
                _cov2(self._P[t], 0),
                _cov2(self._P[t], 2),
            )
            for t in range(self._ids.size)
            if self._hits[t] >= cfg.min_hits
        ]
