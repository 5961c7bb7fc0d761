"""The VAIC two-stage policy: networks, PPO with concurrent distillation, training, export,
and the one policy file format vaic loads.

Layer: above sim/ (it drives the task env through rsl_rl's interface, contract C1) and
below the CLI. See docs/training.md.

`policy.files`: ONNX policy files (docs/security.md): checked before anything is loaded, run
with onnxruntime; formats that can run code on load (torch.export, TorchScript, pickle) are
refused.
"""
