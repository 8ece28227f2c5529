"""The simulator: config + seed -> a deterministic sequence of frames with exact ground truth."""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from waterseg.classes import Label
from waterseg.geometry.horizon import attitude_from_plane, horizon_from_plane
from waterseg.geometry.transforms import invert_transform, make_transform, rotation_from_euler
from waterseg.sim._linalg import rotate
from waterseg.sim.builder import _path_xy, build_scene
from waterseg.sim.config import SimConfig
from waterseg.sim.lidar import LidarScan, scan_lidar
from waterseg.sim.noise import make_texture
from waterseg.sim.raycast import HILLS_ID, WATER_ID, Hits
from waterseg.sim.render import (
    CameraView,
    RenderContext,
    Textures,
    apply_camera_effects,
    render_view,
    sun_direction,
)
from waterseg.sim.scene import Primitives, Scene
from waterseg.types import Attitude, HorizonLine, LidarCameraCalibration, Plane, StereoCalibration

__all__ = ["InstanceInfo", "ObstacleBox", "SimFrame", "Simulator", "generate"]

# body (x forward, y left, z up) <- camera (x right, y down, z forward)
R_BODY_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class InstanceInfo:
    id: int
    kind: str
    dynamic: bool
    in_water: bool


@dataclass(frozen=True)
class ObstacleBox:
    """A visible in-water obstacle in the left image: inclusive pixel box, area in pixels, nearest depth."""

    id: int
    kind: str
    x0: int
    y0: int
    x1: int
    y1: int
    area: int
    dynamic: bool
    depth: float


@dataclass
class SimFrame:
    """One simulated frame with everything a benchmark could annotate.

    Images are (H, W, 3) uint8 RGB of rectified cameras; labels (H, W) uint8 Label; instances (H, W)
    int32 (0: water/sky); depth (H, W) float32 metres along the optical axis (inf: sky); disparity
    (H, W) float32 = f B / depth (0 for sky). plane/horizon/attitude are the truth in the left-camera
    frame. points (N, 4) float32 in the LiDAR frame with point_labels (N,) and point_instances (N,).
    water_edge (W,) float32: per column, the row where the water region connected to the image bottom
    ends (obstacles in the water count as water, as MODD2 annotates them with boxes); NaN where none.
    """

    index: int
    timestamp_ns: int
    left: np.ndarray
    right: np.ndarray
    labels: np.ndarray
    instances: np.ndarray
    depth: np.ndarray
    disparity: np.ndarray
    plane: Plane
    horizon: HorizonLine
    attitude: Attitude
    water_edge: np.ndarray
    obstacles: list[ObstacleBox]
    points: np.ndarray
    point_labels: np.ndarray
    point_instances: np.ndarray
    calibration: StereoCalibration
    lidar_calibration: LidarCameraCalibration
    T_world_cam: np.ndarray
    instance_info: dict[int, InstanceInfo] = field(default_factory=dict)
    condition: str = ""

    @property
    def dynamic_mask(self) -> np.ndarray:
        """(H, W) bool: pixels of moving obstacles."""
        ids = [i for i, info in self.instance_info.items() if info.dynamic]
        return np.isin(self.instances, ids)

    def water_edge_polylines(self, epsilon: float = 1.0) -> list[np.ndarray]:
        """The water edge as simplified polylines (K, 2) of (u, v), split where the edge is undefined."""
        return water_edge_polylines(self.water_edge, epsilon)


def water_edge_polylines(edge: np.ndarray, epsilon: float = 1.0) -> list[np.ndarray]:
    """Polylines (K, 2) of (u, v) through a per-column edge, simplified (Douglas-Peucker, ``epsilon`` px)."""
    out: list[np.ndarray] = []
    u = np.arange(edge.size)
    ok = np.isfinite(edge)
    if not ok.any():
        return out
    breaks = np.flatnonzero(np.diff(ok.astype(int)) != 0) + 1
    for seg in np.split(np.arange(edge.size), breaks):
        if not ok[seg[0]]:
            continue
        pts: np.ndarray = np.column_stack([u[seg], edge[seg]]).astype(np.float32)
        if len(pts) > 2:
            pts = np.asarray(cv2.approxPolyDP(pts.reshape(-1, 1, 2), epsilon, False)).reshape(-1, 2)
        out.append(pts.astype(np.float64))
    return out


_POOLS: dict[int, ThreadPoolExecutor] = {}


def _pool(threads: int) -> ThreadPoolExecutor | None:
    """A shared worker pool (None: render on the calling thread). threads 0 = min(2, CPUs)."""
    n = min(2, os.cpu_count() or 1) if threads == 0 else threads
    if n <= 1:
        return None
    if n not in _POOLS:
        _POOLS[n] = ThreadPoolExecutor(max_workers=n, thread_name_prefix="waterseg-sim")
    return _POOLS[n]


def _sinusoids(t: float, amps: tuple[float, ...], periods: tuple[float, ...], phases: np.ndarray) -> float:
    return float(
        sum(a * math.sin(2 * math.pi * t / p + ph) for a, p, ph in zip(amps, periods, phases, strict=False))
    )


class Simulator:
    """Random access to the frames of one simulated sequence: ``sim.frame(i)`` is deterministic."""

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        cam = config.camera
        ss = np.random.SeedSequence([config.seed, 0x5EA])
        scene_rng, tex_rng, phase_rng = (np.random.default_rng(s) for s in ss.spawn(3))
        m = config.motion
        self.duration = max(config.frames, 1) / m.fps
        self.scene: Scene = build_scene(
            config.scene, scene_rng, self.duration, m.speed, math.radians(m.yaw_amplitude_deg), m.yaw_period
        )
        self.textures = Textures(
            detail=make_texture(tex_rng, 256, 1.0, beta=1.2),
            waves_large=make_texture(tex_rng, 256, 24.0, beta=2.2, low_cut=2),
            waves_small=make_texture(tex_rng, 256, 4.0, beta=2.0, low_cut=2),
            water_body=make_texture(tex_rng, 256, 1.0, beta=1.5),
            clouds=make_texture(tex_rng, 256, 6000.0, beta=1.8),
        )
        self.phases = {k: phase_rng.uniform(0, 2 * np.pi, 8) for k in ("roll", "pitch", "heave")}
        fx = (cam.width / 2) / math.tan(math.radians(cam.hfov_deg) / 2)
        self.K = np.array([[fx, 0.0, (cam.width - 1) / 2], [0.0, fx, (cam.height - 1) / 2], [0.0, 0.0, 1.0]])
        self.calibration = StereoCalibration.from_rectified(self.K, cam.baseline, cam.size)
        # fixed mounting on the vessel body
        R_mount = rotation_from_euler(0.0, -math.radians(cam.mount_pitch_deg), 0.0) @ R_BODY_CAM
        self.T_body_cam = make_transform(
            R_mount, [cam.forward_offset, cam.baseline / 2, cam.height_above_water]
        )
        self.T_body_lidar = make_transform(
            np.eye(3),
            [cam.forward_offset - 0.1, 0.0, cam.height_above_water + config.lidar.height_above_camera],
        )
        T_cam_lidar = invert_transform(self.T_body_cam) @ self.T_body_lidar
        self.lidar_calibration = LidarCameraCalibration(
            P=np.column_stack([self.K, np.zeros(3)]), T_cam_lidar=T_cam_lidar, image_size=cam.size
        )
        self.instance_info = {
            o.id: InstanceInfo(o.id, o.kind, o.dynamic, o.in_water) for o in self.scene.objects
        }
        if self.scene.hills is not None:
            hid = self.scene.hills.object_id
            self.instance_info[hid] = InstanceInfo(hid, "hills", False, False)
        self._in_water_ids = np.array(
            [i for i, v in self.instance_info.items() if v.in_water], dtype=np.int32
        )
        self._rays_cam: np.ndarray | None = None
        self._norms: np.ndarray | None = None
        for tex in (self.textures.waves_large, self.textures.waves_small):
            tex.gradient(np.zeros(1), np.zeros(1))  # build gradient tables before any threads use them

    def __len__(self) -> int:
        return self.config.frames

    # -- poses ---------------------------------------------------------------------------------------
    def body_pose(self, t: float) -> np.ndarray:
        """(4, 4) T_world_body at time t: path, yaw, and the sea's roll, pitch and heave."""
        m = self.config.motion
        xy = _path_xy(np.array([t]), m.speed, math.radians(m.yaw_amplitude_deg), m.yaw_period)[0]
        yaw = math.radians(m.yaw_amplitude_deg) * math.sin(2 * math.pi * t / m.yaw_period)
        roll = math.radians(_sinusoids(t, m.roll_amplitudes_deg, m.roll_periods, self.phases["roll"]))
        pitch = math.radians(_sinusoids(t, m.pitch_amplitudes_deg, m.pitch_periods, self.phases["pitch"]))
        heave = _sinusoids(t, m.heave_amplitudes, m.heave_periods, self.phases["heave"])
        R = rotation_from_euler(roll, -pitch, yaw)  # pitch positive nose up
        return make_transform(R, [xy[0], xy[1], heave])

    def wave_gain(self, index: int) -> float:
        """1 normally, 0 inside the condition's calm spans (with 5-frame ramps)."""
        gain = 1.0
        for a, b in self.config.condition.calm_spans:
            if a <= index < b:
                return 0.0
            ramp = 5.0
            dist = a - index if index < a else index - (b - 1)
            gain = min(gain, float(np.clip(dist / ramp, 0.0, 1.0)))
        return gain

    # -- rendering -----------------------------------------------------------------------------------
    def frame(self, index: int) -> SimFrame:
        cfg = self.config
        cam = cfg.camera
        if not 0 <= index < max(cfg.frames, 1):
            raise IndexError(f"frame {index} outside 0..{cfg.frames - 1}")
        t = index / cfg.motion.fps
        rngs = [np.random.default_rng(s) for s in np.random.SeedSequence([cfg.seed, index, 0xF0]).spawn(3)]
        T_wb = self.body_pose(t)
        T_wc = T_wb @ self.T_body_cam
        T_wl = T_wb @ self.T_body_lidar
        prims = self.scene.primitives(t)
        ctx = RenderContext(
            self.scene,
            prims,
            cfg.condition,
            self.textures,
            t,
            sun_direction(cfg.condition),
            self.wave_gain(index),
        )
        R_wc, C = T_wc[:3, :3], T_wc[:3, 3]
        rays, norms = self._rays()
        dirs = rotate(rays, R_wc)
        left_view = CameraView(R_wc, C, self.K, cam.size)
        right_view = CameraView(R_wc, C + R_wc @ np.array([cam.baseline, 0.0, 0.0]), self.K, cam.size)

        (left, hits), (right, _), scan = self._sense(ctx, (left_view, right_view), dirs, norms, T_wl, rngs)
        labels, instances = self._truth_maps(hits, prims)
        depth = hits.t.astype(np.float32)
        fB = np.float32(self.K[0, 0] * cam.baseline)
        with np.errstate(divide="ignore"):
            disparity = np.where(np.isfinite(depth), fB / depth, np.float32(0.0)).astype(np.float32)
        T_cw = invert_transform(T_wc)
        plane = Plane(np.array([0.0, 0.0, 1.0]), 0.0).transformed(T_cw)
        if plane.d < 0:
            plane = Plane(-plane.normal, -plane.d)
        waterlike = (labels == Label.WATER) | np.isin(instances, self._in_water_ids)
        obstacles = self._boxes(instances, depth)
        if scan is not None:
            points, plabels, pinst = scan.points, scan.labels, scan.instances
        else:
            points, plabels, pinst = (
                np.zeros((0, 4), np.float32),
                np.zeros(0, np.uint8),
                np.zeros(0, np.int32),
            )
        return SimFrame(
            index=index,
            timestamp_ns=round(t * 1e9),
            left=left,
            right=right,
            labels=labels,
            instances=instances,
            depth=depth,
            disparity=disparity,
            plane=plane,
            horizon=horizon_from_plane(plane, self.K),
            attitude=attitude_from_plane(plane),
            water_edge=_water_edge(waterlike),
            obstacles=obstacles,
            points=points,
            point_labels=plabels,
            point_instances=pinst,
            calibration=self.calibration,
            lidar_calibration=self.lidar_calibration,
            T_world_cam=T_wc,
            instance_info=self.instance_info,
            condition=cfg.preset,
        )

    def _sense(
        self,
        ctx: RenderContext,
        views: tuple[CameraView, CameraView],
        dirs: np.ndarray,
        norms: np.ndarray,
        T_wl: np.ndarray,
        rngs: list[np.random.Generator],
    ) -> tuple[tuple[np.ndarray, Hits], tuple[np.ndarray, Hits], LidarScan | None]:
        """The left and right images (with what each pixel's ray hit) and the LiDAR scan of one instant."""
        cfg = self.config

        def camera(view: CameraView, rng: np.random.Generator) -> tuple[np.ndarray, Hits]:
            rad, cam_hits = render_view(ctx, view, dirs, norms)
            return apply_camera_effects(rad, cfg.condition, rng), cam_hits

        def lidar() -> LidarScan | None:
            if not cfg.lidar.enabled:
                return None
            return scan_lidar(
                self.scene, ctx.prims, cfg.lidar, cfg.condition, T_wl[:3, :3], T_wl[:3, 3], rngs[2]
            )

        # the three sensors are independent: render them on two threads (numpy and OpenCV release the GIL)
        pool = _pool(cfg.threads)
        if pool is None:
            return camera(views[0], rngs[0]), camera(views[1], rngs[1]), lidar()
        fut_r = pool.submit(camera, views[1], rngs[1])
        fut_s = pool.submit(lidar)
        left = camera(views[0], rngs[0])
        return left, fut_r.result(), fut_s.result()

    def _rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Each pixel's ray in the camera frame (H, W, 3) float32 (z = 1) and its length, computed once."""
        cam = self.config.camera
        if self._rays_cam is None:
            Kinv = np.linalg.inv(self.K)
            u, v = np.meshgrid(
                np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64)
            )
            self._rays_cam = rotate(np.stack([u, v, np.ones_like(u)], axis=-1), Kinv).astype(np.float32)
        if self._norms is None:
            self._norms = np.sqrt(np.einsum("...i,...i->...", self._rays_cam, self._rays_cam))
        return self._rays_cam, self._norms

    def _truth_maps(self, hits: Hits, prims: Primitives) -> tuple[np.ndarray, np.ndarray]:
        """The left view's labels (obstacle, water, sky) and object ids from what each ray hit."""
        prim = hits.prim
        labels = np.full(prim.shape, int(Label.OBSTACLE), np.uint8)
        labels[prim == -1] = int(Label.SKY)
        labels[prim == WATER_ID] = int(Label.WATER)
        instances = np.zeros(prim.shape, np.int32)
        objs = prim >= 0
        if len(prims):
            instances[objs] = prims.object_id[prim[objs]]
        if self.scene.hills is not None:
            instances[prim == HILLS_ID] = self.scene.hills.object_id
        return labels, instances

    def _boxes(self, instances: np.ndarray, depth: np.ndarray) -> list[ObstacleBox]:
        from scipy import ndimage

        ids = [int(i) for i in self._in_water_ids]
        if not ids:
            return []
        top = max(ids)
        inst = np.where(instances <= top, instances, 0)
        slices = ndimage.find_objects(inst, max_label=top)
        areas = np.bincount(inst.ravel(), minlength=top + 1)
        out = []
        for oid in ids:
            sl = slices[oid - 1]
            if sl is None or areas[oid] < 4:
                continue
            mask = inst[sl] == oid
            info = self.instance_info[oid]
            ys, xs = sl
            out.append(
                ObstacleBox(
                    oid,
                    info.kind,
                    int(xs.start),
                    int(ys.start),
                    int(xs.stop - 1),
                    int(ys.stop - 1),
                    int(areas[oid]),
                    info.dynamic,
                    float(depth[sl][mask].min()),
                )
            )
        return out

    def __iter__(self) -> Iterator[SimFrame]:
        for i in range(self.config.frames):
            yield self.frame(i)


def _water_edge(waterlike: np.ndarray) -> np.ndarray:
    """Per column, the first row of the water region connected to the bottom edge (NaN where none)."""
    H, _W = waterlike.shape
    notwater = ~waterlike
    rows = np.arange(H)[:, None]
    last_not = np.where(notwater, rows, -1).max(axis=0)
    edge = (last_not + 1).astype(np.float32)
    edge[edge >= H] = np.nan
    return edge


def generate(config: SimConfig) -> Iterator[SimFrame]:
    """Yield ``config.frames`` frames; the same config and seed give bit-identical frames."""
    yield from Simulator(config)
