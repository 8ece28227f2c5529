"""A stereo frame's outputs, once its labels are fused: the labels, probability and variant masks in the
frame the caller asked for (the raw input image's, mapped back from the rectified one, or the rectified
one), the obstacles (measured by the planner outputs, or ranged on the plane), the point-cloud sample, the
bird's-eye grid, free space and the water's edge."""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import cv2
import numpy as np

from waterseg.classes import Label
from waterseg.fusion import (
    FusionStatus,
    Obstacle,
    below_horizon,
    connected_obstacles,
    obstacle_position,
    water_edge,
)
from waterseg.geometry.bev import bev_grid
from waterseg.geometry.stereo import create_sgbm_config
from waterseg.geometry.transforms import finite_rows
from waterseg.navigation import NavigationOutputs, Navigator
from waterseg.navigation.measure import EVIDENCE_POINTS_STEREO, Evidence
from waterseg.navigation.navigator import free_space_points
from waterseg.stereo.config import StereoPipelineConfig
from waterseg.stereo.region_disparity import RegionDisparity
from waterseg.stereo.rwps import RWPSResult, RWPSStatus
from waterseg.types import Plane, StereoCalibration

__all__ = ["CLOUD_STRIDE", "StereoOutputs", "checked_image", "checked_pair", "overall_status"]


class StereoOutputs:
    """Held by a :class:`~waterseg.stereo.StereoWaterSegmenter`: :meth:`build` turns one frame's fused
    labels into its outputs. ``rectify``: the input pairs are raw (their masks can be mapped back)."""

    def __init__(
        self,
        config: StereoPipelineConfig,
        calibration: StereoCalibration,
        navigator: Navigator,
        rectify: bool,
    ) -> None:
        self.config = config
        self.calibration = calibration
        self.navigator = navigator
        self.rectify = rectify
        #: for every raw left pixel its place in the rectified image (computed at the first need)
        self.unmaps: tuple[np.ndarray, np.ndarray] | None = None
        #: the bird's-eye grid is computed (the config's ``bev``; off where nothing reads it)
        self.grid = True
        self._min_disparity: float | None = None

    def build(
        self,
        labels: np.ndarray,
        prob: np.ndarray,
        variants: dict[str, np.ndarray],
        disagreement: np.ndarray | None,
        rw: RWPSResult,
        input_shape: tuple[int, int] | None,
        worker: ThreadPoolExecutor | None,
        pair: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> dict[str, Any]:
        """The frame's outputs (``worker``: the pipeline's idle thread, or None): the point cloud sample and
        the bird's-eye grid (rectified frame) on the worker thread; labels, probability, variants and
        disagreement mapped back to the input frame when asked, obstacles (with their range on the plane,
        or measured: ``pair``, the rectified pair, refines their disparity), and the water edge of the
        labels returned."""
        cfg = self.config
        K = self.calibration.rectified.K
        remap = input_shape is not None and self.rectify and cfg.output_frame == "input"
        obstacle_mask = (labels == Label.OBSTACLE) & below_horizon(rw.horizon, labels.shape)

        def side() -> dict[str, Any]:
            plane = self._ranging_plane(labels, obstacle_mask, rw)  # the worker alone keeps its state
            cloud, cloud_labels = _cloud_sample(rw.points, labels, CLOUD_STRIDE)
            out = {
                "cloud": cloud,
                "cloud_labels": cloud_labels,
                "bev": bev_grid(labels, plane, K, cfg.bev) if cfg.bev is not None and self.grid else None,
                # free space needs only the rectified labels and the plane: here, beside the obstacles
                "free_space": self.navigator.free_space(labels, plane, K) if cfg.navigation.enabled else None,
            }
            if not remap:  # the labels are returned as they are: their water's edge here too
                out["edge"] = water_edge(labels == Label.WATER)
            return out

        # the point sample, the bird's-eye grid and the water's edge (all from the rectified labels) on the
        # worker thread, idle by now, while this one finds the obstacles
        pending = worker.submit(side) if worker is not None else None
        try:
            out = self._frame_outputs(labels, prob, variants, disagreement, rw, remap, pair, obstacle_mask)
        except BaseException:
            if pending is not None:
                pending.exception()  # never leave the worker running past this step
            raise
        out |= pending.result() if pending is not None else side()
        if out["obstacle_points"] is not None and not out["obstacle_points"].size and out["free_space"]:
            out["obstacle_points"] = free_space_points(out["free_space"])
        if remap:  # the water's edge of the labels in the input frame
            out["edge"] = water_edge(out["labels"] == Label.WATER)
        return out

    def _frame_outputs(
        self,
        labels: np.ndarray,
        prob: np.ndarray,
        variants: dict[str, np.ndarray],
        disagreement: np.ndarray | None,
        rw: RWPSResult,
        remap: bool,
        pair: tuple[np.ndarray, np.ndarray] | None,
        obstacle_mask: np.ndarray,
    ) -> dict[str, Any]:
        """Labels, probability, variants and disagreement in the frame the caller asked for (``remap``: the
        input frame) and the obstacles (the free space comes from the worker's side outputs)."""
        cfg = self.config
        K = self.calibration.rectified.K
        rectified = labels
        if remap:
            extra = {"_disagreement": disagreement} if disagreement is not None else {}
            labels, prob, variants = self._to_input_frame(labels, prob, variants | extra)
            disagreement = variants.pop("_disagreement", None)
            obstacle_mask = self._to_input_frame(obstacle_mask, prob, {})[0]
            assert self.unmaps is not None
        nav = None
        if cfg.navigation.enabled:
            nav = self._navigate(labels, obstacle_mask, prob, rw, rectified if remap else None, pair)
            obstacles = nav.obstacles
        elif remap:
            assert self.unmaps is not None
            obstacles = connected_obstacles(obstacle_mask, cfg.fusion.min_obstacle_area)
            obstacles = [_with_distance(o, rw.plane, K, self.unmaps) for o in obstacles]
        else:
            obstacles = connected_obstacles(obstacle_mask, cfg.fusion.min_obstacle_area, rw.plane, K)
        return {
            "tracks": nav.tracks if nav is not None else None,
            "obstacle_points": nav.points if nav is not None else None,
            "labels": labels,
            "prob": prob,
            "variants": variants,
            "disagreement": disagreement,
            "obstacles": obstacles,
        }

    def _navigate(
        self,
        labels: np.ndarray,
        obstacle_mask: np.ndarray,
        prob: np.ndarray,
        rw: RWPSResult,
        rectified: np.ndarray | None,
        pair: tuple[np.ndarray, np.ndarray] | None,
    ) -> NavigationOutputs:
        """The planner outputs: obstacles measured from their own stereo points (mapped into the input
        frame with the labels when ``rectified``, the rectified labels, is given; their disparity refined
        against ``pair``, the rectified pair, where given), free space on the rectified labels."""
        points = rw.points
        shape = labels.shape
        if points is not None and rectified is not None:
            assert self.unmaps is not None
            mx, my = self.unmaps
            points = cv2.remap(
                np.ascontiguousarray(points, np.float32),
                mx,
                my,
                cv2.INTER_NEAREST,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=(np.nan, np.nan, np.nan, np.nan),
            )
        evidence = None
        fb = float(self.calibration.rectified.K[0, 0] * self.calibration.baseline)
        if points is not None and points.shape[:2] == shape:
            refine = None
            if pair is not None and self.config.refine_ranges.enabled:
                refine = RegionDisparity(
                    *pair,
                    fb,
                    self.config.refine_ranges,
                    self.unmaps if rectified is not None else None,
                    self.calibration.rectified.K,
                    create_sgbm_config(self.config.sgbm, pair[0].shape[1]).min_disparity,
                )
            evidence = Evidence(EVIDENCE_POINTS_STEREO, points=points, refine=refine, focal_baseline=fb)
        return self.navigator.update(
            labels,
            obstacle_mask,
            plane=rw.plane,
            K=self.calibration.rectified.K,
            min_area=self.config.fusion.min_obstacle_area,
            evidence=evidence,
            water_prob=prob,
            pixel_map=self.unmaps if rectified is not None else None,
            free=False,  # on the worker, beside this (side())
        )

    def _ranging_plane(self, labels: np.ndarray, obstacle_mask: np.ndarray, rw: RWPSResult) -> Plane:
        """The plane the free space and the bird's-eye grid are ranged on (rectified frame): RWPS's,
        corrected at the obstacles' waterlines (:meth:`WaterlineCorrection.plane_for`: a fit updates the
        sequence's correction, a kept fit takes it, a nominal or assumed plane this frame's own). The
        obstacles are measured on RWPS's own plane: their ranges are their disparity's, and their water
        contacts (the fallback) read near by the labels' low bottoms, which its long ranges offset (on the
        corrected plane the simulator's ranges within 50 m got worse, 4.8 -> 5.1 %, and the fused preset's
        identity switches doubled)."""
        nav = self.config.navigation
        if not (nav.enabled and nav.waterline_correction):
            return rw.plane
        if self._min_disparity is None:
            self._min_disparity = float(create_sgbm_config(self.config.sgbm, labels.shape[1]).min_disparity)
        K = self.calibration.rectified.K
        return self.navigator.waterline.plane_for(
            rw.source,
            obstacle_mask,
            labels == Label.WATER,
            rw.points,
            rw.plane,
            K,
            float(K[0, 0] * self.calibration.baseline),
            self._min_disparity,
        )

    def _to_input_frame(
        self, labels: np.ndarray, prob: np.ndarray, variants: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        if self.unmaps is None:
            self.unmaps = _unrectify_maps(self.calibration)
        mx, my = self.unmaps

        def back(a: np.ndarray, border: float) -> np.ndarray:
            src = a.astype(np.uint8) if a.dtype == bool else a
            out = cv2.remap(
                src, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=border
            )
            return out.astype(bool) if a.dtype == bool else out

        return (
            back(labels, float(Label.OBSTACLE)),
            back(prob, 0.0),
            {k: back(v, 0.0) for k, v in variants.items()},
        )


def _unrectify_maps(calib: StereoCalibration) -> tuple[np.ndarray, np.ndarray]:
    """For every raw left pixel, its position in the rectified left image (for mapping masks back)."""
    w, h = calib.left.image_size
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
    pts = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
    dist = calib.left.distortion if calib.left.has_distortion else np.zeros(5)
    assert calib.R1 is not None and calib.P1 is not None
    rect = cv2.undistortPoints(pts, calib.left.K, dist, R=calib.R1, P=calib.P1).reshape(h, w, 2)
    return rect[..., 0].astype(np.float32), rect[..., 1].astype(np.float32)


def _with_distance(
    o: Obstacle, plane: Plane, K: np.ndarray, unmaps: tuple[np.ndarray, np.ndarray]
) -> Obstacle:
    """Distance of a raw-frame obstacle: its bottom-centre pixel mapped into the rectified frame."""
    x0, _, x1, y1 = o.box
    u, v = (x0 + x1) // 2, y1
    ur, vr = float(unmaps[0][v, u]), float(unmaps[1][v, u])
    pos, r = obstacle_position(ur, vr, plane, K)
    return dataclasses.replace(o, distance_m=r, position=pos)


#: every how many pixels (in u and v) a stereo point goes into ``FrameResult.cloud``
CLOUD_STRIDE = 4


def _cloud_sample(
    points: np.ndarray | None, labels: np.ndarray, stride: int
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The finite points of every ``stride``-th pixel of an (H, W, 3) point image, with the label of their
    pixel (both in the rectified frame)."""
    if points is None or points.shape[:2] != labels.shape:
        return None, None
    pts = points[::stride, ::stride].reshape(-1, 3)
    lab = labels[::stride, ::stride].reshape(-1)
    keep = finite_rows(pts)
    return np.ascontiguousarray(pts[keep], np.float32), np.ascontiguousarray(lab[keep], np.uint8)


def checked_image(image: np.ndarray, name: str) -> np.ndarray:
    """``image`` as (H, W, 3) uint8 RGB (a grey one repeated), or a ValueError naming it."""
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"{name} must be an (H, W, 3) uint8 RGB image, got {img.shape} {img.dtype}")
    return img


def checked_pair(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both images :func:`checked_image`, or a ValueError where they differ in size."""
    left, right = checked_image(left, "left"), checked_image(right, "right")
    if left.shape != right.shape:
        raise ValueError(f"left and right images differ in size: {left.shape} vs {right.shape}")
    return left, right


def overall_status(rwps: RWPSStatus, fusion: FusionStatus, error: str | None) -> str:
    """A frame's status from RWPS's, the fusion's and a proposer error."""
    if error is not None:
        return "proposer_failed"
    if rwps not in (RWPSStatus.OK, RWPSStatus.INITIALISING):
        return rwps.value
    if fusion in (FusionStatus.APPEARANCE_ONLY, FusionStatus.NOTHING):
        return fusion.value
    return rwps.value if rwps == RWPSStatus.INITIALISING else "ok"
