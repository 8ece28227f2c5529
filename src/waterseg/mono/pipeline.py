"""The single-camera pipeline (``waterseg run mono``): the learned appearance network on one image stream.

Per frame: a camera-health check (all-black, all-white, flat or frozen frames get ``camera_degraded`` and
no confident water), the network's class probabilities (with the IMU horizon as its prior when one is
given), temporal smoothing of the probabilities (an exponential average, reset at a cut or a new
sequence), labels, the horizon (the IMU's when given; else a robust line fit to where water meets sky,
else to a straight far shore line; the stage says which, or ``hidden`` when neither holds), obstacles as connected non-water regions below the
horizon with their contact point on the water edge, and the water edge per column.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from waterseg._checks import MAX_IMAGE_PIXELS
from waterseg.appearance.base import Segmenter
from waterseg.classes import Label, argmax_labels
from waterseg.errors import ConfigError
from waterseg.fusion.outputs import Obstacle, connected_obstacles, water_edge
from waterseg.geometry.horizon import below_horizon
from waterseg.geometry.labels import horizon_from_labels, shore_line_from_labels
from waterseg.navigation import NavigationConfig, NavigationOutputs, Navigator
from waterseg.navigation.navigator import camera_plane
from waterseg.results import OPTIONAL_OUTPUTS, FrameResult
from waterseg.stream.ahead import NetworkAhead as _Ahead
from waterseg.stream.health import camera_health
from waterseg.types import Frame, HorizonLine

__all__ = [
    "MONO_PRESETS",
    "MonoPipelineConfig",
    "MonoWaterSegmenter",
]


#: the largest network input ``size`` may ask for (16 megapixels: 4096x4096, eight times the shipped 512x384's
#: side; the network's activations take about 1 kB a pixel)
MAX_NETWORK_PIXELS = 1 << 24


@dataclass(frozen=True)
class MonoPipelineConfig:
    """weights: an appearance checkpoint (None: the shipped one); size: (width, height) the network runs at
    (None: the checkpoint's); smoothing: weight of the new frame in the probability average (1: none);
    cut_threshold: mean absolute thumbnail change (0-255) that resets the average; min_obstacle_area in px."""

    weights: str | None = None
    #: torch (a waterseg checkpoint), onnx (a file from `waterseg export onnx`, run by onnxruntime) or
    #: openvino (an export or IR; no weights: the shipped INT8 network); auto: by the file, and without one
    #: the shipped INT8 network on OpenVINO where it is installed, else torch (:func:`create_segmenter`)
    backend: str = "auto"
    device: str = "cpu"
    size: tuple[int, int] | None = None
    #: torch on the CPU runs the traced, frozen network (about twice eager's speed); False: eager torch
    optimize: bool = True
    #: average with the network's output for the mirror image (twice the time; a little more accurate)
    tta: bool = False
    smoothing: float = 0.6
    cut_threshold: float = 20.0
    min_obstacle_area: int = 30
    dark_level: float = 8.0
    bright_level: float = 247.0
    flat_std: float = 2.0
    frozen_frames: int = 3
    use_prior: bool = True
    min_water_blob: float = 0.001  # water blobs smaller than this share of the image, off the bottom edge,
    # take their next most likely class (speckles on hulls and along ridges)
    #: a frame of more pixels is processed at a size of about this many (aspect kept; the network runs at
    #: ``size`` anyway) and its labels, probabilities, horizon, obstacles and water edge are brought back
    #: to the frame's own size: memory stays bounded (an 8000x6000 photo: 1.8 GB in all, torch included)
    max_work_pixels: int = 4_000_000
    #: how many frames the network runs at once in a run of frames (``prefetch``: ``waterseg run``), on
    #: OpenVINO: 2 runs two frames side by side, each on half the cores (on 2 cores 1.4x the frames a
    #: second, the same probabilities, each frame taking longer); 1: one at a time, on every core; 0
    #: (auto): 2 where the process has at least 2 cores and its worker share is not 1 thread. Frames
    #: stepped one by one (a live camera, :meth:`MonoWaterSegmenter.segment`) run one at a time, the
    #: lowest latency, and so does a run of a single frame
    streams: int = 0
    #: the camera's height above the water (m) and its horizontal field of view (degrees): with both, each
    #: obstacle gets its range from where it meets the water (on the plane that the horizon and the height
    #: give) and the frame gets free space by bearing; without them, neither
    camera_height_m: float | None = None
    hfov_deg: float | None = None
    #: the planner outputs: danger range, free-space bearings, the obstacle tracker
    navigation: NavigationConfig = field(default_factory=NavigationConfig)

    def __post_init__(self) -> None:
        if self.size is not None:
            w, h = self.size
            if w < 32 or h < 32 or w % 32 or h % 32:
                raise ConfigError(
                    f"size must be WIDTHxHEIGHT in multiples of 32, at least 32x32, got {w}x{h}"
                )
            if w * h > MAX_NETWORK_PIXELS:
                raise ConfigError(
                    f"size {w}x{h} is beyond the largest network input ({MAX_NETWORK_PIXELS / 1e6:.0f} "
                    "megapixels): the network's memory grows with it"
                )
        if not 0.0 < self.smoothing <= 1.0:
            raise ConfigError(f"smoothing must be in (0, 1] (1: no temporal smoothing), got {self.smoothing}")
        if not 0.0 <= self.cut_threshold <= 255.0 or not 0.0 <= self.flat_std <= 255.0:
            raise ConfigError("cut_threshold and flat_std are grey levels: in [0, 255]")
        if not 0.0 <= self.dark_level < self.bright_level <= 255.0:
            raise ConfigError("dark_level < bright_level, both grey levels in [0, 255], are required")
        if not 0.0 <= self.min_water_blob < 1.0 or self.min_obstacle_area < 0 or self.frozen_frames < 0:
            raise ConfigError("min_water_blob in [0, 1), min_obstacle_area >= 0 and frozen_frames >= 0")
        if self.max_work_pixels > MAX_IMAGE_PIXELS:
            raise ConfigError(f"max_work_pixels must be at most {MAX_IMAGE_PIXELS}")
        if self.max_work_pixels < 4096:
            raise ConfigError(f"max_work_pixels must be at least 4096, got {self.max_work_pixels}")
        if self.streams < 0:
            raise ConfigError(f"streams must be 0 (auto) or at least 1, got {self.streams}")
        if self.camera_height_m is not None and not 0.0 < self.camera_height_m <= 100.0:
            raise ConfigError(f"camera_height_m must be in (0, 100] m, got {self.camera_height_m}")
        if self.hfov_deg is not None and not 1.0 <= self.hfov_deg <= 179.0:
            raise ConfigError(f"hfov_deg must be in [1, 179] degrees, got {self.hfov_deg}")


#: "default": the shipped weights at the checkpoint's inference size with temporal smoothing; "fast": a
#: smaller input (384x288) for small computers; "single-frame": no temporal smoothing (frames scored alone);
#: "accurate": each frame averaged with its mirror image (test-time augmentation, twice the network's time)
MONO_PRESETS: dict[str, MonoPipelineConfig] = {
    "default": MonoPipelineConfig(),
    "fast": MonoPipelineConfig(size=(384, 288)),
    "single-frame": MonoPipelineConfig(smoothing=1.0),
    "accurate": MonoPipelineConfig(tta=True),
}


class MonoWaterSegmenter:
    """``step(Frame(image, horizon=...))`` or ``segment(image, imu_horizon=None, id="")`` -> FrameResult;
    ``reset()`` at a new sequence."""

    def __init__(self, config: MonoPipelineConfig | None = None) -> None:
        self.config = config or MonoPipelineConfig()
        self.segmenter = self._network()
        # OpenVINO alone runs several frames at once (its segmenter says how many threads may call it);
        # torch and onnxruntime run one at a time
        self._can_stream = hasattr(self.segmenter, "parallel")
        self._ahead: _Ahead | None = None
        self._wide: Segmenter | None = None  # the network that runs ``streams`` frames at once, once built
        self.navigator = Navigator(self.config.navigation)
        self._outputs = OPTIONAL_OUTPUTS
        self.reset()

    def select_outputs(self, names: frozenset[str]) -> None:
        """Of the optional results (the bird's-eye grid: "bev"), compute only ``names``
        (:class:`~waterseg.pipelines.Selective`; all of them until called)."""
        self._outputs = frozenset(names) & OPTIONAL_OUTPUTS

    @property
    def streams(self) -> int:
        """How many frames the network runs at once in a run of frames (the config's, auto resolved; 1 on a
        backend that runs one at a time: torch, onnxruntime)."""
        if not self._can_stream:
            return 1
        if self.config.streams:
            return self.config.streams
        from waterseg._shared import auto_streams

        return auto_streams()

    @property
    def lookahead(self) -> int:
        """How many frames after the one it steps the run loop hands :meth:`prefetch` (``streams`` of them):
        with two frames at once, this frame's post-processing and outputs overlap the next two frames'
        network."""
        return max(1, self.streams)

    def reset(self) -> None:
        """Forget the temporal state (a new sequence); frames prefetched stay (the network has no state)."""
        self._prob: np.ndarray | None = None
        self._thumb: np.ndarray | None = None
        self._same = 0
        self.navigator.reset()

    def state_dict(self) -> dict[str, np.ndarray]:
        """The temporal state (the probability average, the last thumbnail, the frozen-frame count) as
        arrays: :class:`~waterseg.pipelines.Checkpointable`, for an exact ``--resume``."""
        state = {"same": np.array(self._same, np.int64)}
        state |= self.navigator.state_dict()
        if self._prob is not None:
            state["prob"] = np.array(self._prob, copy=True)
        if self._thumb is not None:
            state["thumb"] = np.array(self._thumb, copy=True)
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore :meth:`state_dict`'s state (a ValueError for one of another shape or kind)."""
        unknown = {k for k in state if not k.startswith("track_")} - {"same", "prob", "thumb"}
        if unknown or "same" not in state:
            raise ValueError(f"not a mono pipeline state (keys {sorted(state)})")
        same = np.asarray(state["same"])
        prob = state.get("prob")
        thumb = state.get("thumb")
        if same.shape != () or same.dtype.kind not in "iu" or int(same) < 0:
            raise ValueError("mono state: 'same' must be a count")
        for name, arr, ndim in (("prob", prob, 3), ("thumb", thumb, 3)):
            if arr is not None and (arr.dtype.kind != "f" or arr.ndim != ndim or not np.isfinite(arr).all()):
                raise ValueError(f"mono state: {name!r} must be a finite float array of {ndim} dimensions")
        if thumb is not None and thumb.shape != (24, 32, 3):
            raise ValueError("mono state: 'thumb' must be 24x32x3")
        self._same = int(same)
        self._prob = None if prob is None else np.array(prob, copy=True)
        self._thumb = None if thumb is None else np.array(thumb, np.float32, copy=True)
        self.navigator.load_state_dict(state)

    def step(self, frame: Frame) -> FrameResult:
        """One frame (``image``, and ``horizon``: an IMU horizon, optional) -> FrameResult: the
        :class:`~waterseg.pipelines.Pipeline` protocol. A frame given to :meth:`prefetch` before has its
        network's probabilities under way already (the same ones)."""
        ahead = self._ahead.take(frame) if self._ahead is not None else None
        return self._segment(frame.image, frame.horizon, frame.id, ahead)

    def prefetch(self, frame: Frame | Future[Frame]) -> None:
        """Start the network on a frame that a later :meth:`step` will get (a Frame, or the future of one
        being read): it runs on a worker thread while this frame's post-processing and outputs go on, so
        a run keeps both cores busy. The results are the same as without it; the run loop calls it for
        the frame it is about to step and the ``lookahead`` ones after. From the second frame queued on, the
        network runs ``streams`` frames at once (a network built for that, once: a run of one frame never
        builds it)."""
        if self._ahead is None:
            self._ahead = _Ahead(self._predict)
            if self._wide is not None:
                self._widen(self._ahead, self._wide)
        elif self._wide is None and self.streams > 1 and self._ahead.queued():
            self._wide = self._network(self.streams)
            self._widen(self._ahead, self._wide)
        self._ahead.start(frame, self._network_input)

    def _network(self, streams: int = 1) -> Segmenter:
        """The config's appearance network, built to run ``streams`` frames at once."""
        from waterseg.appearance.learned import segmenter_for

        return segmenter_for(self.config, streams=streams)

    def _widen(self, ahead: _Ahead, wide: Segmenter) -> None:
        use_prior = self.config.use_prior

        def predict(img: np.ndarray, hz: HorizonLine | None) -> np.ndarray:
            return wide.predict(img, hz if use_prior else None)

        ahead.widen(predict, max(1, int(getattr(wide, "parallel", 1))))

    def close(self) -> None:
        """Stop the prefetching worker thread, if there is one (it starts again when needed)."""
        if self._ahead is not None:
            self._ahead.close()
            self._ahead = None

    def segment(self, image: np.ndarray, imu_horizon: HorizonLine | None = None, id: str = "") -> FrameResult:
        return self._segment(image, imu_horizon, id, None)

    def _work_size(self, h: int, w: int) -> tuple[int, int] | None:
        """The (width, height) a frame of more than ``max_work_pixels`` is processed at, else None."""
        if h * w <= self.config.max_work_pixels:
            return None
        k = math.sqrt(self.config.max_work_pixels / (h * w))
        return max(32, round(w * k)), max(32, round(h * k))

    def _to_work(
        self, img: np.ndarray, horizon: HorizonLine | None
    ) -> tuple[np.ndarray, HorizonLine | None, tuple[int, int] | None]:
        """(the image and horizon at the work size, that size): the frame itself below ``max_work_pixels``
        (size None), else resized (aspect kept) with its horizon scaled alike."""
        h, w = img.shape[:2]
        work = self._work_size(h, w)
        if work is None:
            return img, horizon, None
        sx, sy = w / work[0], h / work[1]
        small = cv2.resize(img, work, interpolation=cv2.INTER_AREA)
        return small, horizon.scaled(1 / sx, 1 / sy) if horizon is not None else None, work

    def _network_input(self, frame: Frame) -> tuple[np.ndarray, HorizonLine | None] | None:
        """What the network is given for a frame, as :meth:`_segment` gives it (None: it is not run)."""
        img = np.asarray(frame.image)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            return None
        small, hz, _ = self._to_work(img, frame.horizon)
        return small, hz

    def _predict(self, img: np.ndarray, imu_horizon: HorizonLine | None) -> np.ndarray:
        return self.segmenter.predict(img, imu_horizon if self.config.use_prior else None)

    def _segment(
        self, image: np.ndarray, imu_horizon: HorizonLine | None, id: str, ahead: Future[Any] | None
    ) -> FrameResult:
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
        t0 = time.perf_counter()
        small, hz, work = self._to_work(img, imu_horizon)
        if work is None:
            return self._step(img, imu_horizon, id, ahead)
        res = self._step(small, hz, id, ahead)
        out = res.resized(img.shape[:2])
        out.stages["work_size"] = f"{work[0]}x{work[1]}"
        net = res.timings.get("network", 0.0) if ahead is None else res.timings.get("network_wait", 0.0)
        for key in ("network", "network_wait"):
            if key in res.timings:
                out.timings[key] = res.timings[key]
        out.timings["post"] = time.perf_counter() - t0 - net  # resizing both ways included
        return out

    def _obstacles(
        self, labels: np.ndarray, below: np.ndarray, horizon: HorizonLine | None, prob: np.ndarray
    ) -> tuple[list[Obstacle], NavigationOutputs | None]:
        """The obstacles below the horizon, with the planner outputs where navigation is on (ranges and free
        space where the camera's height and field of view are known)."""
        cfg = self.config
        mask = (labels == Label.OBSTACLE) & below
        if not cfg.navigation.enabled:
            return connected_obstacles(mask, cfg.min_obstacle_area, water=labels == Label.WATER), None
        plane, K = camera_plane(horizon, labels.shape[:2], cfg.camera_height_m, cfg.hfov_deg)
        wp, area = prob[..., Label.WATER], cfg.min_obstacle_area
        grid = "bev" in self._outputs
        nav = self.navigator.update(labels, mask, plane=plane, K=K, min_area=area, water_prob=wp, grid=grid)
        return nav.obstacles, nav

    def _step(
        self, img: np.ndarray, imu_horizon: HorizonLine | None, id: str, ahead: Future[Any] | None
    ) -> FrameResult:
        cfg = self.config
        t0 = time.perf_counter()
        h, w = img.shape[:2]
        stages: dict[str, str] = {}
        thumb = cv2.resize(img, (32, 24), interpolation=cv2.INTER_AREA).astype(np.float32)
        change = float(np.abs(thumb - self._thumb).mean()) if self._thumb is not None else None
        cut = (
            change is None
            or change > cfg.cut_threshold
            or self._prob is None
            or self._prob.shape[:2] != (h, w)
        )
        self._same = self._same + 1 if change is not None and change < 0.05 else 0
        self._thumb = thumb
        why = camera_health(img, cfg.dark_level, cfg.bright_level, cfg.flat_std)
        if why is None and self._same >= cfg.frozen_frames:
            why = "frozen"
        if why is not None:  # no confident water: everything is an obstacle, probability 0
            self._prob = None
            res = FrameResult.camera_degraded((h, w), why, id=id)
            res.horizon = imu_horizon
            res.timings["network"] = 0.0
            return res
        stages["camera"] = "ok"
        t1 = time.perf_counter()
        if ahead is not None:  # under way on the worker since the frame was prefetched
            prob, t_own = ahead.result()
        elif self._ahead is not None:  # through the worker: one thread uses the backend
            prob, t_own = self._ahead.predict(img, imu_horizon)
        else:
            prob, t_own = self._predict(img, imu_horizon), None
        t_net = time.perf_counter() - t1  # the step's wait for the network
        if cut:
            stages["temporal"] = "reset"
            self.navigator.reset()
        else:
            assert self._prob is not None
            a = cfg.smoothing
            prob = a * prob + (1 - a) * self._prob
            stages["temporal"] = "smoothed"
        self._prob = prob
        labels = _clean_labels(prob, cfg.min_water_blob)
        if imu_horizon is not None:
            horizon: HorizonLine | None = imu_horizon
            stages["horizon"] = "imu"
        else:
            horizon = horizon_from_labels(labels)
            stages["horizon"] = "water_sky_boundary"
            if horizon is None:  # shore hides the sea horizon: a straight, far shore line is close to it
                horizon = shore_line_from_labels(labels)
                stages["horizon"] = "shore_line" if horizon is not None else "hidden"
        below = below_horizon(horizon, (h, w))
        water = labels == Label.WATER
        obstacles, nav = self._obstacles(labels, below, horizon, prob)
        # the edge of the water body: thin threads (anti-aliased ridges read as water) do not carry it
        body = cv2.morphologyEx(water.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0
        edge = water_edge(body & below)
        res = FrameResult(
            labels,
            np.ascontiguousarray(prob[..., Label.WATER], np.float32),
            horizon=horizon,
            status="ok",
            stages=stages,
            obstacles=obstacles,
            water_edge=edge,
            id=id,
        )
        if nav is not None:
            res.free_space, res.tracks, res.obstacle_points = nav.free_space, nav.tracks, nav.points
            res.plane, res.bev = nav.plane, nav.bev
        res.timings["network"] = t_net if t_own is None else t_own
        if ahead is not None:
            res.timings["network_wait"] = t_net
        res.timings["post"] = time.perf_counter() - t0 - t_net
        return res


def _clean_labels(prob: np.ndarray, min_share: float) -> np.ndarray:
    """argmax labels, with small water blobs that do not reach the bottom of the image given their next most
    likely class."""
    labels = argmax_labels(prob)
    if min_share <= 0:
        return labels
    water = (labels == Label.WATER).astype(np.uint8)
    n, comp = cv2.connectedComponents(water, connectivity=4)  # the areas by one count: half the stats' time
    if n <= 1:
        return labels
    h, w = labels.shape
    bottom = np.zeros(n, bool)
    bottom[comp[-1]] = True
    small = (np.bincount(comp.ravel(), minlength=n) < min_share * h * w) & ~bottom
    small[0] = False
    if small.any():
        drop = small[comp]
        other = prob[drop]  # the dropped pixels' scores alone (a copy)
        other[:, Label.WATER] = -1.0
        labels[drop] = other.argmax(axis=1).astype(np.uint8)
    return labels
