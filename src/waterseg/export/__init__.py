"""Exports for deployment (the ``onnx`` extra; torch needed to export, onnxruntime or OpenVINO to run;
INT8 quantization with NNCF (``openvino`` extra) or onnxruntime's quantizer).

Layer: pipelines and tasks. It imports from its own layer and the ones below (core, building blocks, inputs
and results, algorithms); never from above (tests/test_architecture.py's LAYERS)."""

from waterseg.export.onnx import CM_MODELS, export_appearance_onnx, export_cm_onnx
from waterseg.export.quantize import QUANTIZERS, export_appearance_int8

__all__ = ["CM_MODELS", "QUANTIZERS", "export_appearance_int8", "export_appearance_onnx", "export_cm_onnx"]
