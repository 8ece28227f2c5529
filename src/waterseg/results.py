"""FrameResult: what every pipeline (stereo FusedWSS, camera + LiDAR CM) returns for one frame."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from waterseg.classes import Label
from waterseg.fusion.outputs import Obstacle
from waterseg.geometry.bev import BEVGrid
from waterseg.navigation.free_space import FreeSpace
from waterseg.navigation.tracking import Track
from waterseg.types import Attitude, HorizonLine, Plane

__all__ = ["FAILED_STATUSES", "OK_STATUSES", "OPTIONAL_OUTPUTS", "FrameResult"]

#: overall statuses that count as a good frame (``waterseg eval``'s "without failed frames")
OK_STATUSES = ("ok", "initialising")
#: statuses of a frame that has no answer (all obstacle): it could not be read, its size does not fit the
#: calibration, or its step raised. A run with any of them exits with the "some frames failed" code.
FAILED_STATUSES = ("unreadable", "bad_size", "failed")
#: the results a pipeline computes only where something reads them (:class:`waterseg.pipelines.Selective`):
#: "bev", the bird's-eye grid (its own cost on every frame, read by the ``--bev``, rerun and bag outputs)
OPTIONAL_OUTPUTS = frozenset({"bev"})


@dataclass
class FrameResult:
    """One frame's answer, in the input image's pixel frame.

    labels (H, W) uint8 Label (OBSTACLE, WATER, SKY); water_prob (H, W) float32; plane / horizon /
    attitude in the (rectified) left camera frame; status: "ok", "initialising", or what degraded the
    frame ("previous_plane_kept", "nominal_plane_used", "no_usable_points", "appearance_only",
    "proposer_failed", or one of :data:`FAILED_STATUSES`); stages: each stage's own status; timings in seconds.
    variants: other methods' water masks computed on the way (e.g. "rwps" = plane mask alone,
    "point" = the point-prompt baseline).
    """

    labels: np.ndarray
    water_prob: np.ndarray
    plane: Plane | None = None
    horizon: HorizonLine | None = None
    attitude: Attitude | None = None
    status: str = "ok"
    stages: dict[str, str] = field(default_factory=dict)
    obstacles: list[Obstacle] = field(default_factory=list)
    water_edge: np.ndarray | None = None
    bev: BEVGrid | None = None
    timings: dict[str, float] = field(default_factory=dict)
    variants: dict[str, np.ndarray] = field(default_factory=dict)
    error: str | None = None
    index: int = 0
    id: str = ""
    point_water_prob: np.ndarray | None = None  # (N,) per input LiDAR point (camera + LiDAR pipeline)
    #: a sample of the 3D points the frame saw (N, 3) float32 (stereo: every 4th pixel's point in the rectified
    #: left-camera frame; LiDAR: the input points in the LiDAR frame), and each one's Label (IGNORE where the
    #: pipeline did not score it): what the rerun sink draws
    cloud: np.ndarray | None = None
    cloud_labels: np.ndarray | None = None
    #: (H, W) bool where the plane and the learned appearance disagreed (the agree rule), else None
    disagreement: np.ndarray | None = None
    #: the camera mounting learned so far (stereo: height, roll_deg, pitch_deg, frames, IMU offsets)
    mounting: dict[str, Any] | None = None
    #: free space by bearing in the water frame (None without a water plane)
    free_space: FreeSpace | None = None
    #: the obstacle tracks after this frame (None where tracking is off; a sequence's first frame has none)
    tracks: list[Track] | None = None
    #: (N, 3) float32 obstacle points in the water frame (what a costmap's obstacle layer marks), or None
    obstacle_points: np.ndarray | None = None

    @property
    def water(self) -> np.ndarray:
        return np.asarray(self.labels == Label.WATER)

    @property
    def obstacle(self) -> np.ndarray:
        return np.asarray(self.labels == Label.OBSTACLE)

    @property
    def ok(self) -> bool:
        return self.status in OK_STATUSES

    def log_record(self) -> dict[str, Any]:
        """The JSON-lines log entry (the format `waterseg eval` reads from frames.jsonl)."""
        rec: dict[str, Any] = {
            "id": self.id,
            "index": self.index,
            "status": self.status,
            "stages": self.stages,
        }
        if self.plane is not None:
            rec["plane"] = {
                "normal": [round(float(x), 8) for x in self.plane.normal],
                "d": round(self.plane.d, 6),
            }
        if self.horizon is not None:
            rec["horizon"] = {"a": self.horizon.a, "b": self.horizon.b, "c": self.horizon.c}
        if self.attitude is not None:
            rec["attitude"] = {
                "roll_deg": round(self.attitude.roll_deg, 5),
                "pitch_deg": round(self.attitude.pitch_deg, 5),
                "height": round(self.attitude.height, 5),
            }
        rec["water_fraction"] = round(float(np.mean(self.labels == Label.WATER)), 6)
        rec["obstacles"] = [o.as_dict() for o in self.obstacles]
        if self.tracks is not None:
            rec["tracks"] = [t.as_dict() for t in self.tracks]
        if self.free_space is not None:
            rec["free_space"] = self.free_space.as_dict()
        rec["timings_ms"] = {k: round(v * 1000, 3) for k, v in self.timings.items()}
        if self.point_water_prob is not None:
            pp = self.point_water_prob[np.isfinite(self.point_water_prob)]
            rec["points"] = {"scored": int(pp.size), "water": int(np.count_nonzero(pp >= 0.5))}
        if self.mounting is not None:
            rec["mounting"] = self.mounting
        if self.disagreement is not None:
            rec["disagreement_fraction"] = round(float(np.mean(self.disagreement)), 6)
        if self.error:
            rec["error"] = self.error
        return rec

    def resized(self, shape: tuple[int, int]) -> FrameResult:
        """The result at another image size ``shape`` (H, W): labels and the disagreement by nearest
        neighbour, the water probability bilinearly, the horizon, obstacles (boxes, contact points) and the
        water edge in the new pixels; the plane, attitude and ranges are unchanged. A pipeline that works
        at a smaller size hands its answer back at the frame's size, and pictures are drawn smaller."""
        import dataclasses
        import math

        import cv2

        h, w = shape
        h0, w0 = self.labels.shape[:2]
        if (h, w) == (h0, w0):
            return self
        sx, sy = w / w0, h / h0

        def pt(p: tuple[float, float] | None) -> tuple[float, float] | None:
            return None if p is None else ((p[0] + 0.5) * sx - 0.5, (p[1] + 0.5) * sy - 0.5)

        obstacles = [
            dataclasses.replace(
                o,
                box=(
                    min(w - 1, int(o.box[0] * sx)),
                    min(h - 1, int(o.box[1] * sy)),
                    max(0, min(w - 1, math.ceil((o.box[2] + 1) * sx) - 1)),
                    max(0, min(h - 1, math.ceil((o.box[3] + 1) * sy) - 1)),
                ),
                area=max(1, round(o.area * sx * sy)),
                centroid=pt(o.centroid) or o.centroid,
                contact=pt(o.contact),
            )
            for o in self.obstacles
        ]
        edge = self.water_edge
        if edge is not None and len(edge) == w0:
            cols = np.minimum(((np.arange(w) + 0.5) / sx).astype(np.int64), w0 - 1)
            e = np.asarray(edge)[cols]
            edge = np.where(e >= 0, np.minimum(np.rint(e * sy), h - 1), -1).astype(np.int32)
        near = cv2.INTER_NEAREST
        fs = self.free_space
        if fs is not None and fs.pixels is not None:  # the boundary's pixels too (ranges stay)
            fs = dataclasses.replace(
                fs, pixels=((fs.pixels + 0.5) * np.array([sx, sy]) - 0.5).astype(np.float32)
            )
        return dataclasses.replace(
            self,
            free_space=fs,
            labels=cv2.resize(self.labels, (w, h), interpolation=near),
            water_prob=np.asarray(
                cv2.resize(
                    self.water_prob, (w, h), interpolation=cv2.INTER_LINEAR if sx > 1 else cv2.INTER_AREA
                ),
                np.float32,
            ),
            horizon=self.horizon.scaled(sx, sy) if self.horizon is not None else None,
            obstacles=obstacles,
            water_edge=edge,
            disagreement=None
            if self.disagreement is None
            else cv2.resize(self.disagreement.astype(np.uint8), (w, h), interpolation=near) > 0,
            variants={
                k: cv2.resize(v.astype(np.uint8), (w, h), interpolation=near) > 0
                for k, v in self.variants.items()
            },
            stages=dict(self.stages),
            timings=dict(self.timings),
        )

    @classmethod
    def camera_degraded(cls, shape: tuple[int, int], why: str, index: int = 0, id: str = "") -> FrameResult:
        """A frame whose camera image is unusable (``why``: black, white, flat, frozen): no confident water,
        everything an obstacle with probability 0, status ``camera_degraded``; every pipeline's."""
        return cls(
            np.zeros(shape, np.uint8),
            np.zeros(shape, np.float32),
            status="camera_degraded",
            stages={"camera": why},
            error=f"camera image is {why}",
            index=index,
            id=id,
        )

    @classmethod
    def failed(
        cls, shape: tuple[int, int], status: str, error: str, index: int = 0, id: str = ""
    ) -> FrameResult:
        """A frame with no answer: all obstacle (the safe choice for a boat), probability 0."""
        return cls(
            np.zeros(shape, np.uint8),
            np.zeros(shape, np.float32),
            status=status,
            error=error,
            index=index,
            id=id,
        )
