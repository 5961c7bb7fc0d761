"""Policies of the VAIC two-stage method and the one policy file format vaic loads.

`policy.files`: ONNX policy files (contract C2, docs/security.md): checked before anything is
loaded, run with onnxruntime; formats that can run code on load (torch.export, TorchScript,
pickle) are refused.
"""
