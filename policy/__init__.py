"""The VAIC two-stage policy: networks, PPO with concurrent distillation, training, export.

Layer: above sim/ (it drives the task env through rsl_rl's interface, contract C1) and
below the CLI. See docs/training.md.
"""
