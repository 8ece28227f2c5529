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

import io
import warnings
from pathlib import Path

from waterseg._version import __version__
from waterseg.errors import ConfigError, DependencyError
from waterseg.io import atomic_write_bytes

__all__ = ["OPSET", "export_appearance_onnx"]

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
        import onnx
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
    buf = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)  # the shape checks are constants here
        torch.onnx.export(
            wrapper,
            args,
            buf,  # type: ignore[arg-type]  # a file-like object is accepted (and documented)
            opset_version=OPSET,
            input_names=names,
            output_names=["probabilities"],
            dynamo=False,
        )
    proto = onnx.load_from_string(buf.getvalue())
    if simplify:
        try:
            import onnxslim

            proto = onnxslim.slim(proto)
        except ImportError:
            pass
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
    }
    for k, v in meta.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.checker.check_model(proto)
    if any(
        n.op_type == "Resize" and any(a.name == "antialias" and a.i for a in n.attribute)
        for n in proto.graph.node
    ):
        raise ConfigError("the exported graph holds an antialiased resize, which runtimes do not agree on")
    out = Path(out)
    atomic_write_bytes(out, proto.SerializeToString())
    return out
