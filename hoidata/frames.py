"""Frames and units at the input boundary: convert a source's axes and units to vaic's
world (z up, metres)."""

from __future__ import annotations

import numpy as np

from hoidata.errors import ConfigError

#: Metres per unit of each accepted length unit.
UNIT_SCALE_M: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
UP_AXES: tuple[str, ...] = ("z", "y")

#: Rotation taking y-up coordinates (x right/forward, y up) to z up: +90 deg about x.
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def unit_scale(unit: str) -> float:
    """Metres per `unit`; ConfigError listing the valid units otherwise."""
    try:
        return UNIT_SCALE_M[unit]
    except KeyError:
        raise ConfigError(
            f"unknown length unit '{unit}'; valid units: {', '.join(UNIT_SCALE_M)}"
        ) from None


def up_axis_rotation(up_axis: str) -> np.ndarray:
    """3x3 rotation from a source frame with the given up axis to vaic's z-up world."""
    if up_axis == "z":
        return np.eye(3)
    if up_axis == "y":
        return _Y_UP_TO_Z_UP.copy()
    raise ConfigError(f"unknown up axis '{up_axis}'; valid up axes: {', '.join(UP_AXES)}")


def points_to_world(points: np.ndarray, *, up_axis: str = "z", unit: str = "m") -> np.ndarray:
    """Points (..., 3) in a source's axes and unit -> vaic world (z up, metres)."""
    rot = up_axis_rotation(up_axis)
    return (np.asarray(points, dtype=np.float64) @ rot.T) * unit_scale(unit)


def rotations_to_world(mats: np.ndarray, *, up_axis: str = "z") -> np.ndarray:
    """Orientation matrices (..., 3, 3) in a source's axes -> vaic world (R' = A R A^T)."""
    a = up_axis_rotation(up_axis)
    return a @ np.asarray(mats, dtype=np.float64) @ a.T
