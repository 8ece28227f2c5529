"""Configuration of the maritime simulator: scene, sensors, motion, condition, seed.

All lengths in metres, angles in degrees (config is I/O), times in seconds. Every field has a
default, and named presets (:data:`PRESETS`) set the scene kind and the condition together.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

from waterseg.errors import ConfigError

__all__ = [
    "PRESETS",
    "CameraConfig",
    "ConditionConfig",
    "LidarConfig",
    "MotionConfig",
    "SceneConfig",
    "SimConfig",
    "create_config",
]

RGB = tuple[float, float, float]


#: the largest simulated camera (a frame's ground truth and rays take about 200 bytes a pixel)
SIM_MAX_PIXELS = 1 << 24


@dataclass(frozen=True)
class CameraConfig:
    """The stereo rig: identical, rectified cameras; the right one ``baseline`` m to the right."""

    width: int = 640
    height: int = 480
    hfov_deg: float = 70.0
    baseline: float = 0.12  # ZED 2i
    height_above_water: float = 1.4  # camera height on the vessel at rest
    forward_offset: float = 1.0  # camera position ahead of the vessel's centre
    mount_pitch_deg: float = 0.0  # positive: tilted up

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16:
            raise ConfigError(f"camera size must be at least 16x16, got {self.width}x{self.height}")
        if self.width * self.height > SIM_MAX_PIXELS or max(self.width, self.height) > 16384:
            raise ConfigError(
                f"camera size {self.width}x{self.height} is beyond what the simulator renders "
                f"(16384 px a side, {SIM_MAX_PIXELS / 1e6:.0f} megapixels)"
            )
        if not 10 <= self.hfov_deg <= 150:
            raise ConfigError(f"hfov_deg must be in [10, 150], got {self.hfov_deg}")
        if self.baseline <= 0:
            raise ConfigError("baseline must be positive")

    @property
    def size(self) -> tuple[int, int]:
        return (self.width, self.height)


@dataclass(frozen=True)
class LidarConfig:
    """A spinning multi-beam LiDAR mounted above the cameras (frame: x forward, y left, z up)."""

    enabled: bool = True
    beams: int = 32
    vfov_deg: tuple[float, float] = (-25.0, 15.0)
    azimuth_step_deg: float = 0.25
    min_range: float = 1.0
    max_range: float = 120.0
    range_noise: float = 0.02
    height_above_camera: float = 0.3
    water_return_prob: float = 0.004  # a water hit far from shore, grazing incidence
    near_shore_return_prob: float = 0.25  # added at the shore, decaying with distance
    near_shore_decay: float = 8.0  # metres
    steep_return_prob: float = 0.3  # added at normal incidence (falls off as cos^8)
    intensity_noise: float = 0.03

    def __post_init__(self) -> None:
        if self.beams < 1 or self.azimuth_step_deg <= 0:
            raise ConfigError("lidar needs beams >= 1 and azimuth_step_deg > 0")
        if not self.vfov_deg[0] < self.vfov_deg[1]:
            raise ConfigError(f"vfov_deg must be (lower, upper), got {self.vfov_deg}")
        for name in ("water_return_prob", "near_shore_return_prob", "steep_return_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1]")


@dataclass(frozen=True)
class MotionConfig:
    """The vessel's path and how the sea moves it (sums of sinusoids)."""

    speed: float = 2.5  # m/s
    fps: float = 10.0
    yaw_amplitude_deg: float = 10.0  # slow turns
    yaw_period: float = 40.0
    roll_amplitudes_deg: tuple[float, ...] = (4.0, 1.0)
    roll_periods: tuple[float, ...] = (6.0, 2.3)
    pitch_amplitudes_deg: tuple[float, ...] = (2.5, 0.5)
    pitch_periods: tuple[float, ...] = (4.5, 1.7)
    heave_amplitudes: tuple[float, ...] = (0.08, 0.02)
    heave_periods: tuple[float, ...] = (5.0, 1.9)

    def __post_init__(self) -> None:
        for a, p in (
            ("roll_amplitudes_deg", "roll_periods"),
            ("pitch_amplitudes_deg", "pitch_periods"),
            ("heave_amplitudes", "heave_periods"),
        ):
            if len(getattr(self, a)) != len(getattr(self, p)):
                raise ConfigError(f"{a} and {p} must have the same length")
            if any(t <= 0 for t in getattr(self, p)):
                raise ConfigError(f"{p} must be positive")
        if self.fps <= 0:
            raise ConfigError("fps must be positive")


@dataclass(frozen=True)
class SceneConfig:
    """What is in the world. ``kind`` harbour: quays, buildings, moored boats; open-sea: none of them."""

    kind: Literal["harbour", "open-sea"] = "harbour"
    harbour_width: tuple[float, float] = (70.0, 110.0)  # range the basin width is drawn from
    boats: int = 4
    moving_boats: int = 2
    buoys: int = 5
    kayaks: int = 1
    debris: int = 4
    moored_boats: int = 6
    buildings: int = 14
    hills: bool = True
    hill_distance: float = 1800.0
    hill_height: tuple[float, float] = (20.0, 110.0)


@dataclass(frozen=True)
class ConditionConfig:
    """Light, weather, water and camera effects."""

    sun_elevation_deg: float = 35.0
    sun_azimuth_deg: float = 40.0  # relative to the vessel's initial heading (0: ahead, positive: left)
    sun_intensity: float = 1.0
    sun_color: RGB = (1.0, 0.97, 0.9)
    ambient: float = 0.45
    sky_zenith: RGB = (0.25, 0.45, 0.85)
    sky_horizon: RGB = (0.72, 0.82, 0.95)
    cloud_cover: float = 0.45
    cloud_color: RGB = (0.95, 0.95, 0.97)
    water_color: RGB = (0.05, 0.16, 0.2)
    wave_slope: float = 0.08  # RMS slope of the small waves (0: mirror)
    wave_scale: float = 1.0  # wavelength multiplier
    water_texture: float = 0.35  # body-colour variation (turbidity, foam streaks)
    glitter: float = 1.0  # specular strength
    shininess: float = 400.0
    fog_visibility: float = 0.0  # metres at which contrast falls to 5 % (0: no fog)
    fog_color: RGB = (0.75, 0.78, 0.8)
    rain: float = 0.0  # 0..1
    night: bool = False
    exposure: float = 1.0
    noise_sigma: float = 1.5  # sensor noise, in 8-bit levels
    vignetting: float = 0.25
    jpeg_quality: int = 0  # 0: no JPEG round trip in memory
    calm_spans: tuple[tuple[int, int], ...] = ()  # frame ranges [start, end) with mirror-calm water

    def __post_init__(self) -> None:
        if self.wave_slope < 0 or self.fog_visibility < 0 or self.exposure <= 0:
            raise ConfigError("wave_slope and fog_visibility must be >= 0 and exposure > 0")
        if not 0 <= self.rain <= 1 or not 0 <= self.cloud_cover <= 1:
            raise ConfigError("rain and cloud_cover must be in [0, 1]")
        if not 0 <= self.jpeg_quality <= 100:
            raise ConfigError("jpeg_quality must be in [0, 100]")


@dataclass(frozen=True)
class SimConfig:
    """Everything that decides a simulated sequence. Same config and seed: bit-identical frames."""

    preset: str = "harbour-day"
    frames: int = 50
    seed: int = 0
    scene: SceneConfig = field(default_factory=SceneConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    condition: ConditionConfig = field(default_factory=ConditionConfig)
    threads: int = 0  # render threads (0: up to 2); results do not depend on it

    def __post_init__(self) -> None:
        if self.frames < 0:
            raise ConfigError("frames must be >= 0")
        if self.threads < 0:
            raise ConfigError("threads must be >= 0")

    def replace(self, **changes: object) -> SimConfig:
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]


_HARBOUR = SceneConfig()
_OPEN_SEA = SceneConfig(
    kind="open-sea",
    boats=5,
    moving_boats=3,
    buoys=3,
    kayaks=0,
    debris=3,
    moored_boats=0,
    buildings=0,
    hill_distance=4000.0,
    hill_height=(10.0, 60.0),
)

#: Preset name -> (scene, condition). Presets differ in what matters for water segmentation.
PRESETS: dict[str, tuple[SceneConfig, ConditionConfig]] = {
    "harbour-day": (_HARBOUR, ConditionConfig()),
    "open-sea": (_OPEN_SEA, ConditionConfig(wave_slope=0.1, cloud_cover=0.35)),
    # no waves: the water is a textureless mirror of a clear, hazy sky; stereo fails on it
    "calm-mirror": (
        _HARBOUR,
        ConditionConfig(
            wave_slope=0.0,
            water_texture=0.0,
            cloud_cover=0.0,
            sky_zenith=(0.45, 0.58, 0.8),
            sky_horizon=(0.8, 0.85, 0.9),
        ),
    ),
    "glitter": (
        _OPEN_SEA,
        ConditionConfig(
            sun_elevation_deg=12.0,
            sun_azimuth_deg=5.0,
            sun_intensity=1.3,
            glitter=6.0,
            shininess=250.0,
            wave_slope=0.12,
        ),
    ),
    "overexposed": (_HARBOUR, ConditionConfig(exposure=2.6, sun_elevation_deg=50.0)),
    "fog": (
        _HARBOUR,
        ConditionConfig(
            fog_visibility=220.0,
            cloud_cover=1.0,
            sun_intensity=0.3,
            ambient=0.7,
            sky_zenith=(0.7, 0.72, 0.74),
            sky_horizon=(0.78, 0.8, 0.82),
        ),
    ),
    "rain": (
        _HARBOUR,
        ConditionConfig(
            rain=0.7,
            fog_visibility=700.0,
            cloud_cover=1.0,
            sun_intensity=0.25,
            ambient=0.6,
            sky_zenith=(0.42, 0.45, 0.5),
            sky_horizon=(0.6, 0.62, 0.66),
            noise_sigma=3.0,
            wave_slope=0.12,
        ),
    ),
    "night": (
        _HARBOUR,
        ConditionConfig(
            night=True,
            sun_elevation_deg=-20.0,
            sun_intensity=0.0,
            ambient=0.06,
            sky_zenith=(0.01, 0.015, 0.04),
            sky_horizon=(0.05, 0.05, 0.08),
            cloud_cover=0.2,
            cloud_color=(0.08, 0.08, 0.1),
            exposure=0.7,
            noise_sigma=5.0,
            glitter=0.0,
        ),
    ),
    "dusk": (
        _OPEN_SEA,
        ConditionConfig(
            sun_elevation_deg=3.0,
            sun_azimuth_deg=-35.0,
            sun_intensity=0.9,
            sun_color=(1.0, 0.55, 0.25),
            ambient=0.3,
            sky_zenith=(0.2, 0.25, 0.5),
            sky_horizon=(0.95, 0.6, 0.35),
            cloud_color=(0.9, 0.6, 0.5),
            water_color=(0.04, 0.08, 0.12),
            noise_sigma=2.5,
        ),
    ),
}


def create_config(preset: str = "harbour-day", **overrides: object) -> SimConfig:
    """A SimConfig for preset ``preset``; keyword overrides replace top-level fields (frames, seed, camera...)."""
    try:
        scene, condition = PRESETS[preset]
    except KeyError:
        raise ConfigError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}") from None
    base = SimConfig(preset=preset, scene=scene, condition=condition)
    try:
        return dataclasses.replace(base, **overrides)  # type: ignore[arg-type]
    except TypeError as exc:
        raise ConfigError(str(exc)) from None
