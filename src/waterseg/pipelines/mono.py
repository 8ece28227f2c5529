"""The ``mono`` pipeline in the registry; the algorithm is :mod:`waterseg.mono`."""

from __future__ import annotations

from waterseg.errors import ConfigError
from waterseg.mono.pipeline import MONO_PRESETS, MonoPipelineConfig, MonoWaterSegmenter
from waterseg.onnxrt import APPEARANCE_BACKENDS
from waterseg.pipelines import ConfigFlag, PipelineSpec

__all__ = ["SPEC"]


def _build(config: object, calibration: object) -> MonoWaterSegmenter:
    if not isinstance(config, MonoPipelineConfig):
        raise ConfigError(f"the mono pipeline takes a MonoPipelineConfig, not {type(config).__name__}")
    return MonoWaterSegmenter(config)


SPEC = PipelineSpec(
    name="mono",
    summary="The learned obstacle / water / sky network on a single camera: masks, water probability, "
    "overlays, horizon, obstacles",
    config=MonoPipelineConfig,
    presets=MONO_PRESETS,
    build=_build,
    source="mono",
    inputs=("image",),
    flags=(
        ConfigFlag(
            "--weights",
            "weights",
            "Appearance weights (default: the weights waterseg ships)",
            kind="path",
        ),
        ConfigFlag("--size", "size", "WIDTHxHEIGHT the network runs at, multiples of 32 (size)", kind="size"),
        ConfigFlag(
            "--smoothing",
            "smoothing",
            "Weight of the new frame, 0-1 (1: no temporal smoothing)",
            kind="float",
        ),
        ConfigFlag("--device", "device", "cpu, cuda, cuda:0, ... (device)"),
        ConfigFlag(
            "--backend",
            "backend",
            "The runtime: torch for a checkpoint, onnxruntime for an .onnx from `waterseg export onnx`, openvino "
            "for an export or IR (auto: by the file; without --weights the shipped INT8 network on OpenVINO where "
            "the openvino extra is installed, else torch)",
            choices=APPEARANCE_BACKENDS,
        ),
    ),
    run_flags=("imu",),
    run_defaults={"bev": False, "water_prob": True, "mask_dir": "masks"},
    extra="nn|openvino",  # torch for the float network, or OpenVINO for its INT8 graph (no torch)
    input_help="An image, a folder of images (recursive), a video file or a ROS bag.",
)
