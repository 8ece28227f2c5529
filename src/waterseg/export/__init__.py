"""Exports for deployment (the ``onnx`` extra; torch needed to export, onnxruntime to run)."""

from waterseg.export.onnx import CM_MODELS, export_appearance_onnx, export_cm_onnx

__all__ = ["CM_MODELS", "export_appearance_onnx", "export_cm_onnx"]
