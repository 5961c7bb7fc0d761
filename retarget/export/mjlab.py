"""The mjlab / BeyondMimic motion npz: a motion resampled to the policy rate with
finite-difference velocities of every body (see docs/exports.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hoidata.atomic import atomic_path
from hoidata.errors import MotionError
from hoidata.motion import RobotMotion
from hoidata.resample import (
    angular_velocity_w,
    joint_velocity,
    linear_velocity,
    resample_motion,
)

MJLAB_FPS = 50.0
"""mjlab's and BeyondMimic's motion rate (the policy runs at 50 Hz)."""


def _fps_array(fps: float) -> np.ndarray:
    # mjlab's converter writes `fps` as [50] (an int); keep an int when the rate is one.
    if float(fps).is_integer():
        return np.array([int(fps)], dtype=np.int64)
    return np.array([float(fps)], dtype=np.float64)


def mjlab_arrays(motion: RobotMotion, fps: float = MJLAB_FPS) -> dict[str, np.ndarray]:
    """The arrays of the mjlab motion npz (float32, names as unicode arrays)."""
    if motion.num_frames < 2:
        raise MotionError(
            f"expected at least two frames to compute velocities, got {motion.num_frames}",
            field="qpos",
        )
    m = resample_motion(motion, fps)
    f32 = np.float32
    arrays: dict[str, np.ndarray] = {
        "fps": _fps_array(m.fps),
        "joint_pos": m.joint_pos.astype(f32),
        "joint_vel": joint_velocity(m.joint_pos, m.fps).astype(f32),
        "joint_names": np.array(m.joint_names, dtype=np.str_),
        "body_pos_w": m.body_pos_w.astype(f32),
        "body_quat_w": m.body_quat_w.astype(f32),
        "body_lin_vel_w": linear_velocity(m.body_pos_w, m.fps).astype(f32),
        "body_ang_vel_w": angular_velocity_w(m.body_quat_w, m.fps).astype(f32),
        "body_names": np.array(m.body_names, dtype=np.str_),
    }
    if m.has_object:
        arrays["object_name"] = np.array(m.object_name, dtype=np.str_)
        arrays["object_pos_w"] = m.object_pos_w.astype(f32)
        arrays["object_quat_w"] = m.object_quat_w.astype(f32)
        arrays["object_lin_vel_w"] = linear_velocity(m.object_pos_w, m.fps).astype(f32)
        arrays["object_ang_vel_w"] = angular_velocity_w(m.object_quat_w, m.fps).astype(f32)
    return arrays


def write_mjlab_npz(motion: RobotMotion, path: str | Path, fps: float = MJLAB_FPS) -> Path:
    """Write the mjlab motion npz of `motion` resampled to `fps`, atomically."""
    path = Path(path)
    arrays = mjlab_arrays(motion, fps)
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)
    return path
