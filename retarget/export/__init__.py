"""Exports of a robot motion to other tools' formats (see docs/exports.md).

- `mjlab`: the mjlab / BeyondMimic motion npz, resampled to 50 fps with velocities.
- `gmr`: a GMR-style pickle (root xyzw) at the motion's frame rate.
- `usd`: a USD stage with the robot's visual meshes and the object, animated.

`pxr` (usd-core) is imported only when a USD file is written.
"""

from __future__ import annotations

from pathlib import Path

from hoidata.errors import ConfigError
from hoidata.motion import RobotMotion
from hoidata.resample import (
    angular_velocity_w,
    joint_velocity,
    linear_velocity,
    resample_motion,
)
from hoidata.robot import RobotSource
from retarget.export.gmr import write_gmr_pickle
from retarget.export.mjlab import MJLAB_FPS, write_mjlab_npz
from retarget.export.usd import write_usd

EXPORT_FORMATS = ("mjlab", "gmr", "usd")
_SUFFIXES = {"mjlab": "npz", "gmr": "pkl", "usd": "usd"}

__all__ = [
    "EXPORT_FORMATS",
    "MJLAB_FPS",
    "angular_velocity_w",
    "default_suffix",
    "export_motion",
    "joint_velocity",
    "linear_velocity",
    "resample_motion",
    "write_gmr_pickle",
    "write_mjlab_npz",
    "write_usd",
]


def _check_format(fmt: str) -> str:
    if fmt not in EXPORT_FORMATS:
        raise ConfigError(
            f"unknown export format '{fmt}'; valid formats: {', '.join(EXPORT_FORMATS)}"
        )
    return fmt


def default_suffix(fmt: str) -> str:
    """The file extension (without the dot) of a format: npz, pkl or usd."""
    return _SUFFIXES[_check_format(fmt)]


def export_motion(
    motion: RobotMotion,
    fmt: str,
    out_path: str | Path,
    *,
    fps: float = MJLAB_FPS,
    robot: RobotSource = RobotSource(),
) -> Path:
    """Write `motion` to `out_path` in format `fmt` (one of EXPORT_FORMATS).

    `fps` is the mjlab output rate; GMR and USD keep the motion's own rate. `robot` is
    the model whose visual meshes go into a USD stage."""
    fmt = _check_format(fmt)
    if fmt == "mjlab":
        return write_mjlab_npz(motion, out_path, fps=fps)
    if fmt == "gmr":
        return write_gmr_pickle(motion, out_path)
    return write_usd(motion, out_path, robot)
