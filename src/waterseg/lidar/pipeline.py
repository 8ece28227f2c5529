"""``LidarCameraWaterSegmenter(checkpoint, calibration).segment(image, points) -> FrameResult``.

The image is resized to the network's size, the points that project into it are sampled (evenly, so
results are repeatable) to the network's point count, the network runs, and the refined 2D water
probability is resized back to the input image; labels are water where it is at least ``threshold``,
obstacle elsewhere (the CM networks are binary). The refined 3D water probability of every input point
is in ``FrameResult.point_water_prob`` (NaN for points outside the image or not sampled).

A frame whose camera image cannot be trusted (all black, all white, flat, or the same image three times in
a row: :mod:`waterseg.stream.health`) is not given to the network, which fuses image features into
every point: it gets status ``camera_degraded``, no confident water (probability 0 everywhere, every point
NaN) and ``stages["camera"]`` says why.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np

from waterseg.classes import Label
from waterseg.errors import ConfigError
from waterseg.fusion import connected_obstacles, water_edge
from waterseg.fusion.outputs import Obstacle
from waterseg.geometry.horizon import below_horizon
from waterseg.lidar.coverage import LIDAR_MODELS, LidarCoverage, LidarRays, unreturned_regions
from waterseg.lidar.inputs import prepare_frame
from waterseg.navigation import NavigationConfig, NavigationOutputs, Navigator
from waterseg.navigation.measure import EVIDENCE_POINTS_LIDAR, Evidence
from waterseg.onnxrt import BACKENDS, choose_backend
from waterseg.results import OPTIONAL_OUTPUTS, FrameResult
from waterseg.stream.health import FrozenDetector, camera_health
from waterseg.types import Frame, LidarCameraCalibration, Plane

__all__ = [
    "LIDAR_PRESETS",
    "SHIPPED_CHECKPOINT",
    "CMNetwork",
    "LidarCameraWaterSegmenter",
    "LidarPipelineConfig",
]

#: the camera + LiDAR checkpoint shipped with waterseg (CM-UNet trained by waterseg on simulator data)
SHIPPED_CHECKPOINT = Path(__file__).resolve().parents[1] / "weights" / "cm-unet-sim.pt"


@dataclass(frozen=True)
class LidarPipelineConfig:
    """checkpoint: a ``train cm`` checkpoint or export (None: the one waterseg ships); size (width, height)
    and num_points: the network's input (None: what the checkpoint was trained with); threshold: the water
    probability from which a pixel is water."""

    checkpoint: str | None = None
    device: str = "cpu"
    size: tuple[int, int] | None = None
    num_points: int | None = None
    threshold: float = 0.5
    #: "torch", "onnx" (a file from ``waterseg export onnx --model cm-unet``, run by onnxruntime with the
    #: point branch's indices from numpy: no torch needed), or "auto" (onnx for a .onnx checkpoint)
    backend: str = "auto"
    #: the planner outputs: obstacles measured from the LiDAR points that fall on them, free space by
    #: bearing on the water plane fitted to the points the network calls water, tracks
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    #: the LiDAR's scan pattern (a name of :data:`waterseg.lidar.coverage.LIDAR_MODELS`, e.g. ``hdl-64e``,
    #: or its beams, field of view and azimuth step): the planner outputs then take as water a region its
    #: beams cross that gave none of them back (:mod:`waterseg.lidar.coverage`). None: not known, not used;
    #: the labels are the network's either way
    coverage: LidarCoverage | None = None

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold < 1.0:
            raise ConfigError(f"threshold must lie in (0, 1), got {self.threshold}")
        if self.backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")

    @property
    def uses_onnx(self) -> bool:
        """Whether the network runs on onnxruntime (:func:`waterseg.onnxrt.choose_backend`'s rule; a backend
        that does not fit the file is refused when the pipeline is built)."""
        return self.backend == "onnx" or (
            self.backend == "auto" and str(self.checkpoint or "").lower().endswith(".onnx")
        )


#: "default": the shipped checkpoint at its training size; and the same told a LiDAR's scan pattern, by the
#: LiDAR's name (:data:`waterseg.lidar.coverage.LIDAR_MODELS`: ``--preset hdl-64e`` for KITTI's,
#: ``--preset waterseg-sim`` for the simulator's)
LIDAR_PRESETS: dict[str, LidarPipelineConfig] = {
    "default": LidarPipelineConfig(),
    **{name: LidarPipelineConfig(coverage=model) for name, model in LIDAR_MODELS.items()},
}


@runtime_checkable
class CMNetwork(Protocol):
    """The camera + LiDAR network on any backend (torch, onnxruntime): its architecture name, the input
    it was trained at (``size`` (width, height), ``num_points``), whether :func:`prepare_frame` normalises
    the image for it, and ``infer``: a prepared frame -> (the (h, w) water probability at ``size``, the
    points' water probability or None), adding its seconds to ``timings["network"]``."""

    arch: str
    size: tuple[int, int]
    num_points: int
    normalise: bool

    def infer(
        self, frame: dict[str, np.ndarray], timings: dict[str, float]
    ) -> tuple[np.ndarray, np.ndarray | None]: ...


class TorchCMNetwork:
    """A CM checkpoint run by torch: ``infer(frame) -> (2D water probability at the network size, per
    sampled point water probability or None)``."""

    normalise = True  # prepare_frame normalises the image for it

    def __init__(
        self,
        checkpoint: str | Path,
        device: str = "cpu",
        size: tuple[int, int] | None = None,
        num_points: int | None = None,
    ) -> None:
        import torch

        from waterseg.models.cm import load_model

        self._torch = torch
        self.model, meta = load_model(checkpoint, device)
        cfg = self.model.config
        self.arch = ("cm-" if cfg.point_branch else "") + str(cfg.net2d)
        tc = meta.get("train_config")
        train_cfg: dict[str, Any] = tc if isinstance(tc, dict) else {}
        w, h = (int(v) for v in (size or train_cfg.get("size") or (320, 160)))
        self.size: tuple[int, int] = (w, h)
        self.num_points = int(num_points or train_cfg.get("num_points") or 4096)
        self.device = device

    def infer(
        self, frame: dict[str, np.ndarray], timings: dict[str, float]
    ) -> tuple[np.ndarray, np.ndarray | None]:
        torch = self._torch
        batch = {k: torch.from_numpy(v[None]).to(self.device) for k, v in frame.items() if k != "index"}
        t = time.perf_counter()
        with torch.no_grad():
            out = self.model(batch)
        prob = torch.softmax(out["logits_2d_refined"], 1)[0, 1].cpu().numpy().astype(np.float32)
        point_prob = None
        if "logits_3d_refined" in out:
            point_prob = torch.softmax(out["logits_3d_refined"], -1)[0, :, 1].cpu().numpy()
        timings["network"] = time.perf_counter() - t
        return prob, point_prob


def _network(
    checkpoint: str | Path, backend: str, device: str, size: tuple[int, int] | None, num_points: int | None
) -> CMNetwork:
    """The CM network (stateless between frames: one per worker in a fleet, :mod:`waterseg._shared`)."""
    from waterseg._shared import file_key, shared, worker_threads

    def build() -> CMNetwork:
        if backend == "onnx":
            from waterseg.lidar.onnx_runtime import OnnxCMNetwork

            return OnnxCMNetwork(checkpoint, size=size, num_points=num_points, threads=worker_threads())
        return TorchCMNetwork(checkpoint, device, size, num_points)

    key = ("cm", file_key(checkpoint), backend, device, None if size is None else tuple(size), num_points)
    return shared(key, build)


class LidarCameraWaterSegmenter:
    def __init__(
        self,
        checkpoint: str | Path,
        calibration: LidarCameraCalibration,
        device: str = "cpu",
        size: tuple[int, int] | None = None,
        num_points: int | None = None,
        threshold: float = 0.5,
        backend: str = "auto",
        navigation: NavigationConfig | None = None,
        coverage: LidarCoverage | None = None,
    ) -> None:
        cfg = LidarPipelineConfig(
            str(checkpoint),
            device,
            size,
            num_points,
            threshold,
            backend,
            navigation or NavigationConfig(),
            coverage,
        )
        if not isinstance(calibration, LidarCameraCalibration):
            raise ConfigError("the camera + LiDAR pipeline needs a LidarCameraCalibration")
        self.network: CMNetwork
        hint = "waterseg export onnx --model cm-unet --out cm-unet.onnx, then --checkpoint cm-unet.onnx"
        self.network = _network(
            checkpoint, choose_backend(backend, checkpoint, hint), device, size, num_points
        )
        self._arch = self.network.arch
        self.size: tuple[int, int] = (int(self.network.size[0]), int(self.network.size[1]))
        self.num_points = self.network.num_points
        self.calibration = calibration
        self.device = device
        self.threshold = threshold
        self.config = dataclasses.replace(cfg, size=self.size, num_points=self.num_points)
        self._index = 0
        self._frozen = FrozenDetector()
        self._plane: Plane | None = None
        self.navigator = Navigator(self.config.navigation)
        self._outputs = OPTIONAL_OUTPUTS
        self._rays: tuple[tuple[bytes, bytes, tuple[int, int]], LidarRays] | None = None

    def select_outputs(self, names: frozenset[str]) -> None:
        """Of the optional results (the bird's-eye grid: "bev"), compute only ``names``
        (:class:`~waterseg.pipelines.Selective`; all of them until called)."""
        self._outputs = frozenset(names) & OPTIONAL_OUTPUTS

    @property
    def model(self) -> Any:
        """The torch network (the torch backend)."""
        return getattr(self.network, "model", None)

    @classmethod
    def from_config(
        cls, config: LidarPipelineConfig, calibration: LidarCameraCalibration
    ) -> LidarCameraWaterSegmenter:
        return cls(
            config.checkpoint or SHIPPED_CHECKPOINT,
            calibration,
            device=config.device,
            size=config.size,
            num_points=config.num_points,
            threshold=config.threshold,
            backend=config.backend,
            navigation=config.navigation,
            coverage=config.coverage,
        )

    def reset(self) -> None:
        self._index = 0  # the network has no temporal state; the frozen-camera count restarts
        self._frozen.reset()
        self._plane = None  # the last water plane fitted to the LiDAR's water points
        self.navigator.reset()

    def _navigate(
        self,
        labels: np.ndarray,
        prob: np.ndarray,
        pts: np.ndarray,
        per_point: np.ndarray,
        cal: LidarCameraCalibration,
    ) -> tuple[NavigationOutputs, int]:
        """(the planner outputs: the water plane of the LiDAR's water points, the obstacles on the water (as
        :func:`obstacles_on_water` finds them) measured from the points that fall on them; the regions taken
        as water because the LiDAR's beams crossed them and came back empty)."""
        from waterseg.geometry.labels import fit_horizon_line, water_edge_points

        T = np.asarray(cal.T_cam_lidar, np.float64)
        K = np.asarray(cal.K, np.float64)
        xyz = pts[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        front = xyz[:, 2] > 0.1
        xyz, scores = xyz[front], per_point[front]
        uvw = xyz @ K.T
        uv = uvw[:, :2] / uvw[:, 2:3]
        with np.errstate(invalid="ignore"):
            wet = scores >= self.threshold
        self._plane = water_plane(xyz[wet], self._plane)
        h, w = labels.shape
        water = labels == Label.WATER
        u, v = water_edge_points(labels)
        below = below_horizon(fit_horizon_line(u, v, w, min_points=max(10, w // 20)), (h, w))
        mask = ~water & below
        cleared = 0
        if self.config.coverage is not None and self._plane is not None:
            mask, labels, cleared = self._returned(mask, labels, uv, K, cal)
        nav = self.navigator.update(
            labels,
            mask,
            plane=self._plane,
            K=K,
            min_area=30,
            evidence=Evidence(EVIDENCE_POINTS_LIDAR, uv=uv[~wet], xyz=xyz[~wet]),
            water_prob=prob,
            require_contact=True,
            grid="bev" in self._outputs,
        )
        return nav, cleared

    def _returned(
        self, mask: np.ndarray, labels: np.ndarray, uv: np.ndarray, K: np.ndarray, cal: LidarCameraCalibration
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """(the obstacle pixels, the labels, how many regions) less the regions the LiDAR's beams cross that gave none of them
        back (taken as water; ``uv``: every scan point's pixel). Each region is judged at its water contact's
        range on the plane, as the navigator ranges a region without points."""
        from waterseg.fusion.outputs import obstacle_components, obstacle_position

        assert self.config.coverage is not None and self._plane is not None
        h, w = labels.shape
        key = (np.asarray(cal.T_cam_lidar).tobytes(), K.tobytes(), (w, h))
        if self._rays is None or self._rays[0] != key:
            self._rays = (key, LidarRays(self.config.coverage, cal.T_cam_lidar, K, (w, h)))
        rows = np.flatnonzero(mask.any(axis=1))
        if not rows.size:
            return mask, labels, 0
        # the band of rows the regions span (one more each side: the water under them), as the navigator
        r0, r1 = max(0, int(rows[0]) - 1), min(h, int(rows[-1]) + 2)
        found, comps = obstacle_components(mask[r0:r1], 30, water=labels[r0:r1] == Label.WATER)
        ranges = {}
        for o in found:
            if o.contact is not None:
                r = obstacle_position(o.contact[0], o.contact[1] + r0, self._plane, K)[1]
                if r is not None:
                    ranges[o.id] = r
        columns = {o.id: (o.box[0], o.box[2]) for o in found}
        empty, _ = unreturned_regions(comps, ranges, self._rays[1], self._plane, uv, columns, r0)
        if not empty:
            return mask, labels, 0
        gone = np.zeros_like(mask)
        gone[r0:r1] = np.isin(comps, empty)
        labels = labels.copy()
        labels[gone] = Label.WATER
        return mask & ~gone, labels, len(empty)

    def step(self, frame: Frame) -> FrameResult:
        """One frame (``image`` and ``points``) -> FrameResult: the :class:`~waterseg.pipelines.Pipeline`
        protocol."""
        if frame.points is None:
            raise ValueError("a camera + LiDAR frame needs its points (Frame.points)")
        return self.segment(frame.image, frame.points, frame.id)

    def close(self) -> None:
        """Nothing to release (the network is freed with the object)."""

    def segment(self, image: np.ndarray, points: np.ndarray, id: str = "") -> FrameResult:
        """image (H, W, 3) uint8 RGB; points (N, 3+) float LiDAR frame (x, y, z[, intensity])."""
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"image must be an (H, W, 3) uint8 RGB image, got {img.shape} {img.dtype}")
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise ValueError(f"points must have shape (N, 3+), got {pts.shape}")
        h, w = img.shape[:2]
        why = camera_health(img)
        if why is None and self._frozen.update(img):
            why = "frozen"
        if why is not None:
            result = FrameResult.camera_degraded((h, w), why, self._index, id)
            result.stages["network"] = self._arch
            result.point_water_prob = np.full(pts.shape[0], np.nan, np.float32)
            self._index += 1
            return result
        timings: dict[str, float] = {}
        t = time.perf_counter()
        cal = (
            self.calibration
            if self.calibration.image_size == (w, h)
            else self.calibration.with_image_size((w, h))
        )
        frame = prepare_frame(img, pts, cal, self.size, self.num_points, normalise=self.network.normalise)
        timings["prepare"] = time.perf_counter() - t
        prob_small, point_prob = self.network.infer(frame, timings)
        t = time.perf_counter()
        prob = cv2.resize(prob_small, (w, h), interpolation=cv2.INTER_LINEAR)
        labels = np.where(prob >= self.threshold, np.uint8(Label.WATER), np.uint8(Label.OBSTACLE))
        per_point = np.full(pts.shape[0], np.nan, np.float32)
        if point_prob is not None:
            idx = frame["index"]
            ok = idx >= 0
            per_point[idx[ok]] = point_prob[ok]
        nav = None
        if self.config.navigation.enabled:
            nav, cleared = self._navigate(labels, prob, pts, per_point, cal)
            obstacles = nav.obstacles
        else:
            obstacles = obstacles_on_water(labels)
        stages = {"network": self._arch}
        if nav is not None and self.config.coverage is not None:
            stages["coverage"] = f"{cleared} cleared"
        result = FrameResult(
            labels=labels,
            water_prob=prob,
            status="ok",
            stages=stages,
            obstacles=obstacles,
            water_edge=water_edge(labels == Label.WATER),
            timings=timings,
            index=self._index,
            id=id,
        )
        result.point_water_prob = per_point
        if nav is not None:
            result.free_space, result.tracks, result.obstacle_points = nav.free_space, nav.tracks, nav.points
            result.plane, result.bev = self._plane, nav.bev
        result.cloud = np.ascontiguousarray(pts[:, :3], np.float32)
        with np.errstate(invalid="ignore"):
            result.cloud_labels = np.where(
                np.isfinite(per_point),
                np.where(per_point >= self.threshold, np.uint8(Label.WATER), np.uint8(Label.OBSTACLE)),
                np.uint8(Label.IGNORE),
            ).astype(np.uint8)
        timings["outputs"] = time.perf_counter() - t
        self._index += 1
        return result


#: the water plane fit to the LiDAR's water points: the inlier distance (m), the points it needs, and how far
#: (degrees) its normal may lean from the camera's up (a fit to a hull's flank is no water plane)
PLANE_INLIER_M = 0.15
PLANE_MIN_POINTS = 20
PLANE_MAX_TILT_DEG = 25.0


def water_plane(points_cam: np.ndarray, last: Plane | None = None) -> Plane | None:
    """The water plane in the camera frame from points (N, 3) the network calls water (RANSAC), or
    ``last`` where they are too few or the fit leans too far from level."""
    from waterseg.geometry.plane import fit_plane_ransac

    if points_cam.shape[0] < PLANE_MIN_POINTS:
        return last
    fit = fit_plane_ransac(points_cam, PLANE_INLIER_M, final_refit=True)
    if fit.plane is None or np.count_nonzero(fit.inliers) < PLANE_MIN_POINTS:
        return last
    n = np.asarray(fit.plane.normal)
    plane = fit.plane if n[1] < 0 else Plane(-n, -fit.plane.d)
    if np.degrees(np.arccos(min(1.0, -float(plane.normal[1])))) > PLANE_MAX_TILT_DEG or plane.d <= 0:
        return last
    return plane


def obstacles_on_water(labels: np.ndarray, min_area: int = 30) -> list[Obstacle]:
    """Obstacles as every pipeline means them: connected non-water regions below the horizon that sit on
    the water, each with its contact point. A binary (water / not water) network has no sky class, so the
    horizon here is a robust line along the top of the water; regions wholly above it (sky, far shore) are
    not obstacles."""
    from waterseg.geometry.labels import fit_horizon_line, water_edge_points

    h, w = labels.shape
    water = labels == Label.WATER
    u, v = water_edge_points(labels)
    top = fit_horizon_line(u, v, w, min_points=max(10, w // 20))
    below = below_horizon(top, (h, w))
    found = connected_obstacles(~water & below, min_area, water=water)
    out = [o for o in found if o.contact is not None]
    return [dataclasses.replace(o, id=i + 1) for i, o in enumerate(out)]
