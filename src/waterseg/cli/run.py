"""``waterseg run stereo | lidar | mono``: a pipeline over a sequence, its config from ``--preset`` /
``--config`` / ``--set`` (the convenience flags are named keys of the same config)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from waterseg.appearance import PROPOSERS
from waterseg.cli._common import (
    ConfigOpt,
    MaskFormatOpt,
    MaxFramesOpt,
    NoOverlaysOpt,
    OutBagOpt,
    OverwriteOpt,
    RerunOpt,
    ResumeOpt,
    SetOpt,
    VideoOpt,
    build_config,
    choices,
    handle_errors,
    parse_size,
    run_app,
    run_with_progress,
)
from waterseg.fusion.select import FUSION_RULES
from waterseg.lidar.pipeline import LIDAR_PRESETS, LidarPipelineConfig
from waterseg.pipelines.mono import MONO_PRESETS, MonoPipelineConfig
from waterseg.sources import source_names
from waterseg.stereo.pipeline import PIPELINE_PRESETS, StereoPipelineConfig, default_preset

__all__ = ["run_lidar_cmd", "run_mono_cmd", "run_stereo_cmd"]


def _outputs(
    mask_format: str,
    no_overlays: bool,
    video: str,
    resume: bool,
    overwrite: bool,
    max_frames: int | None,
    out_bag: Path | None = None,
    rerun: Path | None = None,
) -> dict[str, Any]:
    """The run options every ``run`` command shares, as the runner takes them."""
    from waterseg.sinks import create_sink

    sinks = [create_sink("ros-bag", path=out_bag)] if out_bag is not None else []
    sinks += [create_sink("rerun", path=rerun)] if rerun is not None else []
    return {
        "sinks": sinks,
        "mask_format": mask_format,
        "overlays": not no_overlays,
        "video": "none" if no_overlays else video,
        "resume": resume,
        "overwrite": overwrite,
        "max_frames": max_frames,
    }


@run_app.command("stereo")
@handle_errors
def run_stereo_cmd(
    input: Annotated[
        Path, typer.Option("--input", help="Sequence: MODD2 / simulator / left+right folders, or a ROS bag.")
    ],
    out: Annotated[Path, typer.Option("--out", help="Output folder.")],
    calib: Annotated[
        Path | None, typer.Option("--calib", help="Stereo calibration (default: the one in the layout).")
    ] = None,
    preset: Annotated[
        str | None,
        typer.Option(
            "--preset",
            help=f"Pipeline preset: {choices(PIPELINE_PRESETS)} (default: fused with the nn extra, else "
            "waterseg; `waterseg info` says which).",
        ),
    ] = None,
    config: ConfigOpt = None,
    sets: SetOpt = None,
    proposer: Annotated[
        str | None,
        typer.Option("--proposer", help=f"{choices((*PROPOSERS, 'none'))} (the config's proposer)."),
    ] = None,
    proposer_weights: Annotated[
        Path | None,
        typer.Option(
            "--proposer-weights",
            help="Local weights of the proposer (FastSAM .safetensors from `waterseg convert fastsam`, "
            "appearance .pt).",
        ),
    ] = None,
    rule: Annotated[
        str | None, typer.Option("--rule", help=f"Fusion rule: {choices(FUSION_RULES)} (fusion.rule).")
    ] = None,
    camera_height: Annotated[
        float | None,
        typer.Option(
            "--camera-height", help="Nominal camera height above the water, m (rwps.nominal_height)."
        ),
    ] = None,
    layout: Annotated[str, typer.Option("--layout", help=choices(source_names("stereo")) + ".")] = "auto",
    mask_format: MaskFormatOpt = "ids",
    video: VideoOpt = "mp4",
    no_overlays: NoOverlaysOpt = False,
    no_bev: Annotated[bool, typer.Option("--no-bev", help="Skip bird's-eye views.")] = False,
    variants: Annotated[
        bool, typer.Option("--variants", help="Also write the RWPS-alone and point-prompt masks.")
    ] = False,
    mounting: Annotated[
        Path | None,
        typer.Option(
            "--mounting",
            help="A JSON file with the camera mounting (height, roll, pitch) learned before: read at the "
            "start when it exists, the run's estimate written back at the end.",
        ),
    ] = None,
    resume: ResumeOpt = False,
    overwrite: OverwriteOpt = False,
    max_frames: MaxFramesOpt = None,
    out_bag: OutBagOpt = None,
    rerun: RerunOpt = None,
    left_topic: Annotated[str | None, typer.Option("--left-topic", help="Bag: left image topic.")] = None,
    right_topic: Annotated[str | None, typer.Option("--right-topic", help="Bag: right image topic.")] = None,
) -> None:
    """FusedWSS over a stereo sequence: masks, per-frame log, overlays, video, bird's-eye views, summary."""
    from waterseg.config import apply_overrides
    from waterseg.errors import ConfigError
    from waterseg.runner import run_stereo

    if preset is None and config is None:  # the best measured preset for what is installed
        preset = default_preset()[0]
    cfg = build_config(
        StereoPipelineConfig,
        PIPELINE_PRESETS,
        preset,
        config,
        sets,
        {
            "proposer": proposer,
            "fusion.rule": rule,
            "rwps.nominal_height": camera_height,
        },
        kind="pipeline",
    )
    if proposer_weights is not None:  # the weights of whichever proposer the config runs
        import dataclasses

        section = getattr(cfg, cfg.proposer, None) if cfg.proposer != "none" else None
        if section is None or "weights" not in {f.name for f in dataclasses.fields(section)}:
            raise ConfigError(
                f"--proposer-weights: the proposer this run uses ({cfg.proposer!r}) takes no weights file; "
                "add --proposer fastsam (a .safetensors from `waterseg convert fastsam`) or --proposer learned "
                "(an appearance .pt or .onnx)"
            )
        cfg = apply_overrides(cfg, {cfg.proposer: {"weights": str(proposer_weights)}}, "--proposer-weights")
    run_with_progress(
        "run stereo",
        run_stereo,
        out,
        input,
        out,
        cfg,
        layout=layout,
        calib=calib,
        topics={"left": left_topic, "right": right_topic},
        bev=not no_bev,
        variants=variants,
        mounting=mounting,
        **_outputs(mask_format, no_overlays, video, resume, overwrite, max_frames, out_bag, rerun),
    )


@run_app.command("lidar")
@handle_errors
def run_lidar_cmd(
    input: Annotated[
        Path,
        typer.Option(
            "--input", help="KITTI object / raw layout (or the simulator's kitti layout), or a ROS bag."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", help="Output folder.")],
    checkpoint: Annotated[
        Path | None,
        typer.Option(
            "--checkpoint",
            help="A checkpoint from `waterseg train cm` or an export (default: the one waterseg ships).",
        ),
    ] = None,
    calib: Annotated[
        Path | None, typer.Option("--calib", help="LiDAR-to-camera calibration (default: the layout's).")
    ] = None,
    preset: Annotated[
        str | None, typer.Option("--preset", help=f"Pipeline preset: {choices(LIDAR_PRESETS)}.")
    ] = None,
    config: ConfigOpt = None,
    sets: SetOpt = None,
    layout: Annotated[str, typer.Option("--layout", help=choices(source_names("lidar")) + ".")] = "auto",
    device: Annotated[str | None, typer.Option("--device", help="cpu, cuda, cuda:0, ... (device).")] = None,
    backend: Annotated[
        str | None,
        typer.Option(
            "--backend",
            help="auto, torch or onnx (a --checkpoint FILE.onnx from `waterseg export onnx --model cm-unet`).",
        ),
    ] = None,
    mask_format: MaskFormatOpt = "ids",
    video: VideoOpt = "mp4",
    no_overlays: NoOverlaysOpt = False,
    resume: ResumeOpt = False,
    overwrite: OverwriteOpt = False,
    max_frames: MaxFramesOpt = None,
    out_bag: OutBagOpt = None,
    rerun: RerunOpt = None,
    image_topic: Annotated[str | None, typer.Option("--image-topic", help="Bag: image topic.")] = None,
    points_topic: Annotated[
        str | None, typer.Option("--points-topic", help="Bag: PointCloud2 topic.")
    ] = None,
) -> None:
    """The camera + LiDAR network over a sequence: masks, per-frame log, overlays, video, summary."""
    from waterseg.runner import run_lidar

    cfg = build_config(
        LidarPipelineConfig,
        LIDAR_PRESETS,
        preset,
        config,
        sets,
        {
            "checkpoint": str(checkpoint) if checkpoint is not None else None,
            "device": device,
            "backend": backend,
        },
        kind="pipeline",
    )
    run_with_progress(
        "run lidar",
        run_lidar,
        out,
        input,
        out,
        cfg,
        layout=layout,
        calib=calib,
        topics={"left": image_topic, "points": points_topic},
        **_outputs(mask_format, no_overlays, video, resume, overwrite, max_frames, out_bag, rerun),
    )


@run_app.command("mono")
@handle_errors
def run_mono_cmd(
    input: Annotated[
        Path,
        typer.Option("--input", help="An image, a folder of images (recursive), a video file or a ROS bag."),
    ],
    out: Annotated[Path, typer.Option("--out", help="Output folder.")],
    weights: Annotated[
        Path | None,
        typer.Option("--weights", help="Appearance checkpoint (default: the weights waterseg ships)."),
    ] = None,
    preset: Annotated[
        str | None, typer.Option("--preset", help=f"Pipeline preset: {choices(MONO_PRESETS)}.")
    ] = None,
    config: ConfigOpt = None,
    sets: SetOpt = None,
    layout: Annotated[str, typer.Option("--layout", help=choices(source_names("mono")) + ".")] = "auto",
    topic: Annotated[str | None, typer.Option("--topic", help="Bag: the image topic.")] = None,
    imu: Annotated[
        Path | None,
        typer.Option("--imu", help="Folder of IMU horizon masks by image stem (non-zero below the horizon)."),
    ] = None,
    size: Annotated[
        str | None, typer.Option("--size", help="WIDTHxHEIGHT the network runs at, multiples of 32 (size).")
    ] = None,
    smoothing: Annotated[
        float | None,
        typer.Option(
            "--smoothing", min=0.0, max=1.0, help="Weight of the new frame (1: no temporal smoothing)."
        ),
    ] = None,
    device: Annotated[str | None, typer.Option("--device", help="cpu, cuda, cuda:0, ... (device).")] = None,
    backend: Annotated[
        str | None,
        typer.Option(
            "--backend",
            help="auto, torch or onnx (an .onnx from `waterseg export onnx`, run by onnxruntime).",
        ),
    ] = None,
    mask_format: MaskFormatOpt = "ids",
    video: VideoOpt = "mp4",
    no_overlays: NoOverlaysOpt = False,
    resume: ResumeOpt = False,
    overwrite: OverwriteOpt = False,
    max_frames: MaxFramesOpt = None,
    out_bag: OutBagOpt = None,
    rerun: RerunOpt = None,
) -> None:
    """The learned obstacle / water / sky network on a single camera: masks, water probability, overlays,
    horizon, obstacles, per-frame log, video, summary."""
    from waterseg.runner import run_mono

    cfg = build_config(
        MonoPipelineConfig,
        MONO_PRESETS,
        preset,
        config,
        sets,
        {
            "weights": str(weights) if weights is not None else None,
            "device": device,
            "backend": backend,
            "size": list(parse_size(size)) if size is not None else None,
            "smoothing": smoothing,
        },
        kind="pipeline",
    )
    run_with_progress(
        "run mono",
        run_mono,
        out,
        input,
        out,
        cfg,
        layout=layout,
        topic=topic,
        imu=imu,
        **_outputs(mask_format, no_overlays, video, resume, overwrite, max_frames, out_bag, rerun),
    )
