"""The shading stage as an ONNX graph and its onnxruntime runtime (spec/onnx.md)."""
