"""``waterseg export onnx --model appearance``: the appearance network as an ONNX file.

Opset 17, one static input size, the input normalisation inside the graph (the model's own buffers), no
antialiased resize (the network has none; resizing to the input size is the caller's, with OpenCV, as in
:func:`waterseg.appearance.learned.network_inputs`), softmax probabilities out, simplified with onnxslim
when it is installed. Inputs: ``image`` (1, 3, H, W) float32 RGB in [0, 1] and, for a network with the
horizon prior, ``prior`` (1, 1, H, W): +1 below the horizon, -1 above, 0 unknown. Output:
``probabilities`` (1, 3, H, W) in waterseg's Label order. The file's metadata records the model, classes,
input size, normalisation, the prior and the waterseg version.
"""

from __future__ import annotations

import hashlib
import io
import warnings
from pathlib import Path
from typing import Any

from waterseg._version import __version__
from waterseg.errors import ConfigError, DependencyError
from waterseg.io import atomic_write_bytes

__all__ = ["CM_MODELS", "OPSET", "export_appearance_onnx", "export_cm_onnx"]

OPSET = 17


def export_appearance_onnx(
    out: str | Path,
    weights: str | Path | None = None,
    size: tuple[int, int] | None = None,
    simplify: bool = True,
) -> Path:
    """Export the appearance network (``weights``: a checkpoint; None: the shipped one) at ``size``
    (width, height; default: its inference size) to ``out``; returns the path."""
    try:
        import onnx  # noqa: F401 - checked here: a DependencyError naming the extra
        import torch
    except ImportError as exc:
        raise DependencyError(exc.name or "onnx", "nn,onnx", "ONNX export") from None
    from waterseg.appearance.learned import LearnedSegmenter

    seg = LearnedSegmenter(weights, size=size)
    w, h = seg.size
    model = seg.model.eval()

    class Probabilities(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = model

        def forward(self, image: torch.Tensor, prior: torch.Tensor | None = None) -> torch.Tensor:
            batch = {"image": image} if prior is None else {"image": image, "prior": prior}
            return torch.softmax(self.net(batch)["logits"], 1)

    wrapper = Probabilities().eval()
    image = torch.rand(1, 3, h, w)
    args: tuple[torch.Tensor, ...] = (image, torch.zeros(1, 1, h, w)) if seg.uses_prior else (image,)
    names = ["image", "prior"] if seg.uses_prior else ["image"]
    proto = _trace(wrapper, args, names, ["probabilities"], simplify)
    cfg = seg.config
    meta = {
        "waterseg_model": "appearance",
        "waterseg_version": __version__,
        "classes": "obstacle,water,sky",
        "input_size": f"{w}x{h}",
        "inputs": "image: (1, 3, H, W) float32 RGB in [0, 1]"
        + ("; prior: (1, 1, H, W) +1 below the horizon, -1 above, 0 unknown" if seg.uses_prior else ""),
        "normalisation": f"inside the graph: (image - {list(cfg.mean)}) / {list(cfg.std)}",
        "output": "probabilities: (1, 3, H, W) softmax over obstacle, water, sky",
        "source_weights": str(seg.path.name),
        "source_weights_sha256": hashlib.sha256(seg.path.read_bytes()).hexdigest(),
    }
    return _write(proto, meta, out)


#: the names ``--model`` takes for the CM family (only cm-unet has weights that ship; the others need a
#: checkpoint from ``waterseg train cm``)
CM_MODELS = ("cm-unet", "cm-fcn", "cm-deeplabv3plus", "unet", "fcn", "deeplabv3plus")


def _trace(
    wrapper: Any, args: tuple[Any, ...], input_names: list[str], output_names: list[str], simplify: bool
) -> Any:
    """Trace ``wrapper`` on ``args`` to an opset-17 ONNX model, simplified with onnxslim when it is
    installed, checked, and refused when it holds an antialiased resize."""
    import onnx
    import torch

    buf = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)  # the shape checks are constants here
        torch.onnx.export(
            wrapper,
            args,
            buf,  # type: ignore[arg-type]  # a file-like object is accepted (and documented)
            opset_version=OPSET,
            input_names=input_names,
            output_names=output_names,
            dynamo=False,
        )
    proto = onnx.load_from_string(buf.getvalue())
    if simplify:
        try:
            import onnxslim

            proto = onnxslim.slim(proto)
        except ImportError:
            pass
    onnx.checker.check_model(proto)
    if any(
        n.op_type == "Resize" and any(a.name == "antialias" and a.i for a in n.attribute)
        for n in proto.graph.node
    ):
        raise ConfigError("the exported graph holds an antialiased resize, which runtimes do not agree on")
    return proto


def _write(proto: Any, meta: dict[str, str], out: str | Path) -> Path:
    """Record ``meta`` in the model's metadata and write it to ``out`` atomically."""
    for k, v in meta.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = k, v
    path = Path(out)
    atomic_write_bytes(path, proto.SerializeToString())
    return path


def export_cm_onnx(
    out: str | Path,
    checkpoint: str | Path | None = None,
    size: tuple[int, int] | None = None,
    num_points: int | None = None,
    simplify: bool = True,
) -> Path:
    """Export a CM network (``checkpoint``: a ``train cm`` checkpoint or export; None: the shipped CM-UNet)
    at ``size`` (width, height) and ``num_points`` (default: what it was trained with) to ``out``.

    The graph is split: everything learned (the image stem, 2D -> 3D gathers, PointNet++'s MLPs and
    propagation, CEN fusion, the 2D network, both prediction fusions) is in the ONNX file; the indices the
    point branch gathers through (farthest-point centres, k-nearest neighbours, the scatter index maps),
    which come from the points alone, are its inputs, computed by :mod:`waterseg.lidar.neighbourhoods` in
    numpy. Inputs: ``image`` (1, 3, H, W) float32 RGB in [0, 1] (normalised inside), ``points`` (1, N, 4)
    float32 camera frame + intensity, ``pixels`` (1, N, 2) int64, ``valid`` (1, N) bool, then the index
    inputs named in the metadata. Outputs: ``probabilities_2d`` (1, 2, H, W) and, with a point branch,
    ``probabilities_3d`` (1, N, 2): softmax over (not water, water), refined."""
    try:
        import onnx  # noqa: F401 - checked here: a DependencyError naming the extra
        import torch
    except ImportError as exc:
        raise DependencyError(exc.name or "onnx", "nn,onnx", "ONNX export") from None

    from waterseg.lidar.inputs import IMAGENET_MEAN, IMAGENET_STD
    from waterseg.lidar.pipeline import SHIPPED_CHECKPOINT
    from waterseg.models.cm import load_model

    path = Path(checkpoint) if checkpoint is not None else SHIPPED_CHECKPOINT
    model, meta = load_model(path)
    cfg = model.config
    tc_raw = meta.get("train_config")
    tc: dict[str, Any] = tc_raw if isinstance(tc_raw, dict) else {}
    w, h = tuple(size or tc.get("size") or (320, 160))
    n = int(num_points or tc.get("num_points") or 4096)
    names = model.neighbourhood_names()
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)

    class Probabilities(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = model

        def forward(self, image: torch.Tensor, *rest: torch.Tensor) -> tuple[torch.Tensor, ...]:
            batch = {"image": (image - mean) / std}
            if cfg.point_branch:
                batch |= dict(zip(["points", "pixels", "valid", *names], rest, strict=True))
            o = self.net(batch)
            p2 = torch.softmax(o["logits_2d_refined"], 1)
            return (p2, torch.softmax(o["logits_3d_refined"], -1)) if cfg.point_branch else (p2,)

    wrapper = Probabilities().eval()
    gen = torch.Generator().manual_seed(0)
    image = torch.rand(1, 3, h, w, generator=gen)
    args: tuple[torch.Tensor, ...] = (image,)
    input_names = ["image"]
    output_names = ["probabilities_2d"]
    if cfg.point_branch:
        pts = torch.randn(1, n, 4, generator=gen) * 5
        pts[..., 2] = pts[..., 2].abs() + 2
        pix = torch.stack(
            [torch.randint(0, w, (1, n), generator=gen), torch.randint(0, h, (1, n), generator=gen)], -1
        )
        valid = torch.ones(1, n, dtype=torch.bool)
        inputs = {"image": image, "points": pts, "pixels": pix, "valid": valid}
        nb = model.neighbourhoods(inputs)
        args = (image, pts, pix, valid, *[nb[k] for k in names])
        input_names += ["points", "pixels", "valid", *names]
        output_names.append("probabilities_3d")
    proto = _trace(wrapper, args, input_names, output_names, simplify)
    info = _cm_metadata(model, (w, h), n, output_names, path.name)
    return _write(proto, info, out)


def _cm_metadata(
    model: Any, size: tuple[int, int], n: int, output_names: list[str], source: str
) -> dict[str, str]:
    """The CM export's metadata: what the network is and how to feed it (the index inputs' names and
    levels, the point sampling), for :mod:`waterseg.lidar.onnx_runtime`."""
    import json

    from waterseg.config import to_dict
    from waterseg.lidar.inputs import IMAGENET_MEAN, IMAGENET_STD

    cfg = model.config
    w, h = size
    names = model.neighbourhood_names()
    arch = ("cm-" if cfg.point_branch else "") + str(cfg.net2d)
    return {
        "waterseg_model": "cm",
        "waterseg_version": __version__,
        "architecture": arch,
        "model_config": json.dumps(to_dict(cfg)),
        "classes": "not_water,water",
        "input_size": f"{w}x{h}",
        "num_points": str(n),
        "levels": json.dumps([[int(a), int(b)] for a, b, _ in cfg.point_levels] if cfg.point_branch else []),
        "image_stride": str(cfg.image_stride),
        "dilation": str(cfg.dilation),
        "fps_candidates": str(model.points.sa[0].fps_candidates if cfg.point_branch else 0),
        "index_inputs": ",".join(names),
        "normalisation": f"inside the graph: (image - {IMAGENET_MEAN.tolist()}) / {IMAGENET_STD.tolist()}",
        "inputs": "image: (1, 3, H, W) float32 RGB in [0, 1]"
        + (
            "; points (1, N, 4) float32; pixels (1, N, 2) int64; valid (1, N) bool; index inputs: waterseg.lidar.neighbourhoods"
            if cfg.point_branch
            else ""
        ),
        "outputs": ", ".join(output_names),
        "source_weights": source,
    }
