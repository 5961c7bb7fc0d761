"""hoidata: the bottom layer of vaic.

Clip and motion formats, readers of real HOI mocap, rotations and frames, the robot
model, and the package's one exception base class. Nothing here imports from the
stages above (retarget, commands, sim, policy, eval, web).
"""

import importlib

_LAZY = {
    "HOIClip": "hoidata.clip",
    "ObjectTrack": "hoidata.clip",
    "ROLES": "hoidata.clip",
    "REQUIRED_ROLES": "hoidata.clip",
    "RobotMotion": "hoidata.motion",
    "VaicError": "hoidata.errors",
    "ClipError": "hoidata.errors",
    "MotionError": "hoidata.errors",
    "RobotError": "hoidata.errors",
}


def __getattr__(name: str):
    """The names below, imported on first use (so that `hoidata.errors` alone, which the
    CLI needs at start, does not import numpy)."""
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'hoidata' has no attribute {name!r}")


__all__ = [
    "HOIClip",
    "ObjectTrack",
    "ROLES",
    "REQUIRED_ROLES",
    "RobotMotion",
    "VaicError",
    "ClipError",
    "MotionError",
    "RobotError",
]
