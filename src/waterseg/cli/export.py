"""The deployment commands: ``export onnx`` (fp32 or INT8) and ``convert fastsam``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from waterseg.cli._common import console, convert_app, export_app, handle_errors, parse_size

__all__ = ["convert_fastsam_cmd", "export_onnx_cmd"]


@export_app.command("onnx")
@handle_errors
def export_onnx_cmd(
    out: Annotated[Path, typer.Option("--out", help="The .onnx file to write.")],
    model: Annotated[
        str,
        typer.Option(
            "--model",
            help="appearance (the obstacle / water / sky network), cm-unet (the camera + LiDAR network "
            "waterseg ships), cm-fcn, cm-deeplabv3plus, unet, fcn, deeplabv3plus (with --weights), or a "
            "checkpoint file.",
        ),
    ] = "appearance",
    weights: Annotated[
        Path | None, typer.Option("--weights", help="A checkpoint (default: the weights waterseg ships).")
    ] = None,
    size: Annotated[
        str | None,
        typer.Option("--size", help="WIDTHxHEIGHT the model runs at (default: its inference size)."),
    ] = None,
    num_points: Annotated[
        int | None, typer.Option("--num-points", min=1, help="CM: LiDAR points per frame (default: trained).")
    ] = None,
    int8: Annotated[
        bool,
        typer.Option(
            "--int8",
            help="Appearance: static INT8 quantization calibrated on --calibration photos (the "
            "convolutions in int8, the stem, first block and head in fp32).",
        ),
    ] = False,
    calibration: Annotated[
        list[str] | None,
        typer.Option(
            "--calibration",
            help="With --int8 (repeatable): a folder of photos from your camera, an image, or a labelled "
            "dataset LAYOUT:PATH[?split=train&exclude=ID,..] (e.g. mastr1325:data/mastr1325?split=train). "
            "Never a frame you score on.",
        ),
    ] = None,
    calibration_frames: Annotated[
        int, typer.Option("--calibration-frames", min=1, help="With --int8: frames, evenly spaced.")
    ] = 64,
    quantizer: Annotated[
        str | None,
        typer.Option(
            "--quantizer",
            help="With --int8: nncf (for OpenVINO; the default with the openvino extra) or onnxruntime "
            "(for onnxruntime).",
        ),
    ] = None,
) -> None:
    """Export a network to ONNX (opset 17, normalisation inside, metadata): run it with `run mono --weights
    FILE.onnx` or `run lidar --checkpoint FILE.onnx` (onnxruntime or OpenVINO, no torch needed)."""
    dims = parse_size(size) if size else None
    path = _export(
        model, out, weights, dims, num_points, int8, calibration or [], calibration_frames, quantizer
    )
    console.print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")


def _export(
    model: str,
    out: Path,
    weights: Path | None,
    dims: tuple[int, int] | None,
    num_points: int | None,
    int8: bool,
    calibration: list[str],
    frames: int,
    quantizer: str | None,
) -> Path:
    """The flags checked together, then the export they ask for."""
    from waterseg.errors import ConfigError
    from waterseg.export import (
        CM_MODELS,
        QUANTIZERS,
        export_appearance_int8,
        export_appearance_onnx,
        export_cm_onnx,
    )

    if quantizer is not None and quantizer not in QUANTIZERS:
        raise ConfigError(f"--quantizer {quantizer!r}: choose {' or '.join(QUANTIZERS)}")
    if (calibration or quantizer) and not int8:
        raise ConfigError("--calibration and --quantizer go with --int8")
    if int8 and model != "appearance":
        raise ConfigError("--int8 quantizes the appearance network (--model appearance)")
    if model == "appearance" and int8:
        return export_appearance_int8(out, calibration, weights, dims, frames, quantizer)
    if model == "appearance":
        return export_appearance_onnx(out, weights, dims)
    if model in CM_MODELS or Path(model).is_file():
        checkpoint = weights if weights is not None else (Path(model) if Path(model).is_file() else None)
        if checkpoint is None and model != "cm-unet":
            raise ConfigError(
                f"--model {model}: waterseg ships no weights for it; pass --weights CHECKPOINT from "
                "`waterseg train cm`"
            )
        return export_cm_onnx(out, checkpoint, dims, num_points)
    raise ConfigError(f"--model {model!r}: choose appearance, {', '.join(CM_MODELS)} or a checkpoint file")


@convert_app.command("fastsam")
@handle_errors
def convert_fastsam_cmd(
    src: Annotated[Path, typer.Argument(help="An original ultralytics FastSAM checkpoint (FastSAM-s.pt).")],
    dst: Annotated[Path, typer.Argument(help="The .safetensors file to write.")],
    trust_weights: Annotated[
        bool,
        typer.Option(
            "--trust-weights",
            help="Required: converting unpickles SRC, which runs any code it holds. Only for a file whose "
            "source you trust.",
        ),
    ] = False,
) -> None:
    """Convert a FastSAM checkpoint once into safetensors, which `run stereo --proposer-weights` loads
    without running anything from the file."""
    from waterseg.appearance.fastsam import convert_fastsam_checkpoint

    info = convert_fastsam_checkpoint(src, dst, trust_weights=trust_weights)
    console.print(
        f"wrote {info['output']} ({info['architecture']}, {info['classes']} classes, {info['tensors']} "
        f"tensors; source sha256 {info['source_sha256'][:16]}...)"
    )
