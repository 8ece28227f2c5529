"""FrameResult: what every pipeline (stereo FusedWSS, camera + LiDAR CM) returns for one frame."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from waterseg.classes import Label
from waterseg.fusion.outputs import Obstacle
from waterseg.geometry.bev import BEVGrid
from waterseg.types import Attitude, HorizonLine, Plane

__all__ = ["OK_STATUSES", "FrameResult"]

#: overall statuses that count as a good frame (``waterseg eval``'s "without failed frames")
OK_STATUSES = ("ok", "initialising")


@dataclass
class FrameResult:
    """One frame's answer, in the input image's pixel frame.

    labels (H, W) uint8 Label (OBSTACLE, WATER, SKY); water_prob (H, W) float32; plane / horizon /
    attitude in the (rectified) left camera frame; status: "ok", "initialising", or what degraded the
    frame ("previous_plane_kept", "nominal_plane_used", "no_usable_points", "appearance_only",
    "proposer_failed", "failed", "unreadable"); stages: each stage's own status; timings in seconds.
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
