"""Exports for deployment (the ``onnx`` extra; torch needed to export, onnxruntime or OpenVINO to run;
INT8 quantization with NNCF (``openvino`` extra) or onnxruntime's quantizer)."""

from waterseg.export.onnx import CM_MODELS, export_appearance_onnx, export_cm_onnx
from waterseg.export.quantize import QUANTIZERS, export_appearance_int8

__all__ = ["CM_MODELS", "QUANTIZERS", "export_appearance_int8", "export_appearance_onnx", "export_cm_onnx"]
