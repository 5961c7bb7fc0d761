"""The default robot's names, importable without MuJoCo (the CLI's option defaults)."""

DEFAULT_ROBOT = "unitree_g1"
"""mujoco-menagerie robot name."""
DEFAULT_ENTRY = "g1_mjlab"
"""Entry point of that robot."""
