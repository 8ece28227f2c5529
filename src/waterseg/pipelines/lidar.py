"""The ``lidar`` pipeline (CM: camera + LiDAR) in the registry; the algorithm is :mod:`waterseg.lidar`."""

from __future__ import annotations

from pathlib import Path

from waterseg.errors import ConfigError, DataError, FrameError
from waterseg.lidar.pipeline import LIDAR_PRESETS, LidarCameraWaterSegmenter, LidarPipelineConfig
from waterseg.pipelines import ConfigFlag, PipelineSpec
from waterseg.types import Frame

__all__ = ["SPEC"]


def prepare(config: object) -> None:
    """The torch backend needs the nn extra: without torch, a DependencyError naming it, first."""
    if not isinstance(config, LidarPipelineConfig):
        raise ConfigError(f"the lidar pipeline takes a LidarPipelineConfig, not {type(config).__name__}")
    if not config.uses_onnx:
        import waterseg.models  # noqa: F401


def build(config: object, calibration: object) -> LidarCameraWaterSegmenter:
    prepare(config)
    assert isinstance(config, LidarPipelineConfig)
    if calibration is None:
        raise ConfigError("no LiDAR-to-camera calibration for this frame (pass --calib FILE)")
    return LidarCameraWaterSegmenter.from_config(config, calibration)  # type: ignore[arg-type]


def check(calibration: object, frame: Frame) -> None:
    """A frame the calibration can score: it has its points, and at least one of them projects into its
    image (none, on the run's first frame, is a calibration that cannot see the scene: a set-up error)."""
    if frame.points is None:
        raise DataError(f"frame {frame.id} has no LiDAR points")
    from waterseg.geometry import project_lidar
    from waterseg.types import LidarCameraCalibration

    if isinstance(calibration, LidarCameraCalibration) and len(frame.points):
        h, w = frame.image.shape[:2]
        if not project_lidar(frame.points, calibration, (w, h)).valid.any():
            raise FrameError(
                f"frame {frame.id}: none of its {len(frame.points)} LiDAR points projects into the "
                f"{w}x{h} image with this calibration (check the LiDAR-to-camera transform, e.g. KITTI's "
                "Tr_velo_to_cam, and the projection P)"
            )


def _load_calibration(path: Path) -> object:
    from waterseg.calibration import load_lidar_camera

    return load_lidar_camera(path)


SPEC = PipelineSpec(
    name="lidar",
    summary="The camera + LiDAR network over a sequence: masks, per-frame log, overlays, video",
    config=LidarPipelineConfig,
    presets=LIDAR_PRESETS,
    build=build,
    source="lidar",
    inputs=("image", "points"),
    partner="points",
    load_calibration=_load_calibration,
    calibration_required=True,
    check=check,
    prepare=prepare,
    flags=(
        ConfigFlag(
            "--checkpoint",
            "checkpoint",
            "A checkpoint from `waterseg train cm` or an export (default: the one waterseg ships)",
            kind="path",
        ),
        ConfigFlag("--device", "device", "cpu, cuda, cuda:0, ... (device)"),
        ConfigFlag(
            "--backend",
            "backend",
            "The runtime: onnxruntime for a --checkpoint FILE.onnx from `waterseg export onnx --model "
            "cm-unet`, torch for a checkpoint (auto: by the file)",
            choices=("auto", "torch", "onnx"),
        ),
    ),
    run_defaults={"bev": False},  # no water plane, no bird's-eye view
    extra="nn",
    input_help="KITTI object / raw layout (or the simulator's kitti layout), or a ROS bag.",
)
