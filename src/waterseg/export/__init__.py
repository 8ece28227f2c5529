"""Exports for deployment (the ``onnx`` extra; torch needed to export, onnxruntime to run)."""

from waterseg.export.onnx import export_appearance_onnx

__all__ = ["export_appearance_onnx"]
