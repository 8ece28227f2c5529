"""waterseg: navigable water, obstacles, horizon and attitude for unmanned surface vessels.

Fuses 3D geometry (stereo or LiDAR) with image appearance, after FusedWSS (stereo) and the
camera-LiDAR cross-modality method (CM). The core install needs no torch.
"""

from waterseg._version import __version__
from waterseg.classes import Label
from waterseg.errors import CalibrationError, ConfigError, DataError, DependencyError, WatersegError
from waterseg.types import (
    Attitude,
    CameraIntrinsics,
    HorizonLine,
    LidarCameraCalibration,
    Plane,
    StereoCalibration,
)

__all__ = [
    "Attitude",
    "CalibrationError",
    "CameraIntrinsics",
    "ConfigError",
    "DataError",
    "DependencyError",
    "FrameResult",
    "HorizonLine",
    "Label",
    "LidarCameraCalibration",
    "LidarCameraWaterSegmenter",
    "Plane",
    "StereoCalibration",
    "StereoWaterSegmenter",
    "WatersegError",
    "__version__",
]


def __getattr__(name: str) -> object:  # the pipelines load lazily: `import waterseg` stays light
    if name == "StereoWaterSegmenter":
        from waterseg.stereo.pipeline import StereoWaterSegmenter

        return StereoWaterSegmenter
    if name == "LidarCameraWaterSegmenter":
        from waterseg.lidar.pipeline import LidarCameraWaterSegmenter

        return LidarCameraWaterSegmenter
    if name == "FrameResult":
        from waterseg.results import FrameResult

        return FrameResult
    raise AttributeError(f"module 'waterseg' has no attribute {name!r}")
