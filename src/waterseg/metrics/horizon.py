"""Horizon and attitude errors.

Horizon RMSD, the one definition waterseg reports everywhere (``eval``, the demo, the benchmarks): per
frame, the root mean square of the vertical pixel distance between the estimated horizon line and the
frame's reference points (the true horizon every 8th column where it is known, as in the simulator; else
the annotated water line, MODD2's sea edge); then the **mean of those per-frame RMSDs** over the frames of
an episode (FusedWSS's tables), and the mean over episodes. The RMSD pooled over every point of an
episode is reported beside it, always under its own name (``rmsd_pooled`` / ``horizon_rmsd_pooled``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

from waterseg.types import Attitude, HorizonLine

__all__ = [
    "angle_error_deg",
    "attitude_errors",
    "episode_horizon_rmsd",
    "horizon_reference_points",
    "horizon_rmsd",
    "horizon_sq_errors",
    "rms",
]

REFERENCE_STEP_PX = 8


def horizon_reference_points(line: HorizonLine, width: int, step: int = REFERENCE_STEP_PX) -> np.ndarray:
    """(K, 2) points (u, v) of a known true horizon every ``step`` columns of an image ``width`` wide."""
    us = np.arange(0, width, step, dtype=np.float64)
    return np.column_stack([us, np.asarray(line.v_at(us), dtype=np.float64)])


def horizon_sq_errors(line: HorizonLine, points: np.ndarray) -> np.ndarray:
    """Squared vertical distances (K,) between ``line`` and annotated points (K, 2) of (u, v)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if pts.size == 0:
        return np.zeros(0)
    v = np.asarray(line.v_at(pts[:, 0]), dtype=np.float64)
    return (v - pts[:, 1]) ** 2


def horizon_rmsd(line: HorizonLine, points: np.ndarray) -> float:
    """RMSD in pixels of one frame (NaN without annotated points)."""
    sq = horizon_sq_errors(line, points)
    return float(math.sqrt(sq.mean())) if sq.size else float("nan")


def rms(values: Iterable[float]) -> float:
    """The root mean square of ``values`` (NaN for none): e.g. per-frame horizon RMSDs pooled with every
    frame weighted alike."""
    a = np.asarray(list(values), np.float64)
    return float(math.sqrt(float(np.mean(a * a)))) if a.size else float("nan")


def episode_horizon_rmsd(
    lines: Sequence[HorizonLine | None], points: Sequence[np.ndarray]
) -> dict[str, float]:
    """Per-episode horizon RMSD. Frames without an estimate (None) are counted in ``frames_missing``."""
    per_frame, pooled = [], []
    missing = 0
    for line, pts in zip(lines, points, strict=True):
        if line is None:
            missing += 1
            continue
        sq = horizon_sq_errors(line, pts)
        if sq.size:
            per_frame.append(math.sqrt(float(sq.mean())))
            pooled.append(sq)
    allsq = np.concatenate(pooled) if pooled else np.zeros(0)
    return {
        "rmsd_frame_mean": float(np.mean(per_frame)) if per_frame else float("nan"),
        "rmsd_pooled": float(math.sqrt(allsq.mean())) if allsq.size else float("nan"),
        "frames": len(per_frame),
        "frames_missing": missing,
    }


def angle_error_deg(est: float, true: float) -> float:
    """Signed difference est - true of two angles in radians, wrapped to (-180, 180], in degrees."""
    d = (est - true + math.pi) % (2 * math.pi) - math.pi
    return math.degrees(d if d != -math.pi else math.pi)


def attitude_errors(est: Attitude, true: Attitude) -> dict[str, float]:
    """Roll and pitch errors in degrees and height error in metres (signed: estimate minus truth)."""
    return {
        "roll_deg": angle_error_deg(est.roll, true.roll),
        "pitch_deg": angle_error_deg(est.pitch, true.pitch),
        "height_m": float(est.height - true.height),
    }


def summarize(values: Iterable[float]) -> dict[str, float]:
    """Median, mean, RMS and 95th percentile of absolute values (NaN when empty)."""
    a = np.abs(np.asarray(list(values), dtype=np.float64))
    a = a[np.isfinite(a)]
    if a.size == 0:
        nan = float("nan")
        return {"median": nan, "mean": nan, "rms": nan, "p95": nan, "n": 0}
    return {
        "median": float(np.median(a)),
        "mean": float(a.mean()),
        "rms": float(np.sqrt((a**2).mean())),
        "p95": float(np.percentile(a, 95)),
        "n": int(a.size),
    }
