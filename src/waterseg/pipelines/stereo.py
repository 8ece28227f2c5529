"""The ``stereo`` pipeline (FusedWSS) in the registry; the algorithm is :mod:`waterseg.stereo`."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

from waterseg.appearance import PROPOSERS
from waterseg.errors import ConfigError, DataError, FrameError
from waterseg.fusion.select import FUSION_RULES
from waterseg.pipelines import ConfigFlag, PipelineSpec
from waterseg.run_config import RunOptions
from waterseg.stereo.pipeline import (
    PIPELINE_PRESETS,
    StereoPipelineConfig,
    StereoWaterSegmenter,
    default_preset,
)
from waterseg.types import Frame, StereoCalibration

__all__ = ["SPEC"]


def build(config: object, calibration: object) -> StereoWaterSegmenter:
    if not isinstance(config, StereoPipelineConfig):
        raise ConfigError(f"the stereo pipeline takes a StereoPipelineConfig, not {type(config).__name__}")
    if not isinstance(calibration, StereoCalibration):
        raise ConfigError("no stereo calibration for this frame (pass --calib FILE)")
    return StereoWaterSegmenter(calibration, config)


def check(calibration: object, frame: Frame) -> None:
    """Before the pipeline (and its rectification maps) is built: the frame fits the calibration."""
    if frame.right is None:
        raise DataError(f"frame {frame.id} has no right image")
    if not isinstance(calibration, StereoCalibration):
        return  # build() says so
    want = tuple(calibration.image_size)
    for side, img in (("left", frame.image), ("right", frame.right)):
        got = (img.shape[1], img.shape[0])
        if want != got:  # this frame's failure; on the run's first frame, a set-up error
            raise FrameError(
                f"the calibration is for {want[0]}x{want[1]} images but the {side} image of frame {frame.id} "
                f"is {got[0]}x{got[1]}; pass the calibration of this camera (--calib)",
                status="bad_size",
            )


def adapt(config: object, options: RunOptions) -> object:
    """The variant masks (RWPS alone, point prompt) are computed only when the run writes them."""
    assert isinstance(config, StereoPipelineConfig)
    if config.variants == options.variants:
        return config
    return dataclasses.replace(config, variants=options.variants)


def summarize(records: list[dict[str, Any]]) -> dict[str, Any]:
    """The camera mounting as learned by the end of the run (the last frame's that has one)."""
    mounting = next((r["mounting"] for r in reversed(records) if r.get("mounting")), None)
    return {"mounting": mounting} if mounting is not None else {}


def _proposer_weights(config: object, value: object) -> object:
    """``--proposer-weights FILE``: the weights of whichever proposer the config runs."""
    from waterseg.config import apply_overrides

    assert isinstance(config, StereoPipelineConfig)
    section = getattr(config, config.proposer, None) if config.proposer != "none" else None
    if section is None or "weights" not in {f.name for f in dataclasses.fields(section)}:
        raise ConfigError(
            f"--proposer-weights: the proposer this run uses ({config.proposer!r}) takes no weights file; "
            "add --proposer fastsam (a .safetensors from `waterseg convert fastsam`) or --proposer learned "
            "(an appearance .pt or .onnx)"
        )
    return apply_overrides(config, {config.proposer: {"weights": str(value)}}, "--proposer-weights")


def _load_calibration(path: Path) -> object:
    from waterseg.sources.stereo import load_stereo_calibration

    return load_stereo_calibration(path)


def _from_camera_info(infos: Mapping[str, object]) -> object:
    from waterseg.calibration.ros import stereo_from_ros

    return stereo_from_ros(cast(Any, infos["left_info"]), cast(Any, infos["right_info"]))


SPEC = PipelineSpec(
    name="stereo",
    summary="FusedWSS over a stereo sequence: masks, per-frame log, overlays, video, bird's-eye views",
    config=StereoPipelineConfig,
    presets=PIPELINE_PRESETS,
    build=build,
    source="stereo",
    inputs=("left", "right", "left_info", "right_info"),
    partner="right",
    load_calibration=_load_calibration,
    calibration_required=True,
    calibration_from_camera_info=_from_camera_info,
    check=check,
    adapt=adapt,
    summarize=summarize,
    default_preset=lambda: default_preset()[0],
    flags=(
        ConfigFlag(
            "--proposer",
            "proposer",
            "The mask proposer (the config's proposer)",
            choices=(*PROPOSERS, "none"),
        ),
        ConfigFlag("--rule", "fusion.rule", "The fusion rule (fusion.rule)", choices=tuple(FUSION_RULES)),
        ConfigFlag(
            "--camera-height",
            "rwps.nominal_height",
            "Nominal camera height above the water, m (rwps.nominal_height)",
            kind="float",
        ),
        ConfigFlag(
            "--mounting",
            "mounting_file",
            "A JSON file with the camera mounting (height, roll, pitch) learned before: read at the start "
            "when it exists, the run's estimate written back at the end (mounting_file)",
            kind="path",
        ),
        ConfigFlag(
            "--proposer-weights",
            "<proposer>.weights",
            "Local weights of the proposer (FastSAM .safetensors from `waterseg convert fastsam`, "
            "appearance .pt)",
            kind="path",
            apply=_proposer_weights,
        ),
    ),
    run_flags=("bev", "variants"),
    input_help="Sequence: MODD2 / simulator / left+right folders, or a ROS bag.",
)
