"""Termination terms of the tracking task: pure torch functions returning (N,) bool."""

from __future__ import annotations

import torch
from torch import Tensor

from hoidata.rotations_torch import tilt_angle

#: Default |z - z_ref| of the pelvis beyond which the robot has fallen, m.
FALL_HEIGHT_ERROR_M = 0.25
#: Default roll/pitch difference to the reference beyond which the robot has fallen, rad.
FALL_TILT_RAD = 1.0
#: Default object position error (in the root frame) beyond which the object is lost, m.
OBJECT_LOST_M = 0.3


def fell(
    root_pos_w: Tensor,
    root_quat_w: Tensor,
    ref_root_pos_w: Tensor,
    ref_root_quat_w: Tensor,
    height_error_m: float = FALL_HEIGHT_ERROR_M,
    tilt_rad: float = FALL_TILT_RAD,
) -> Tensor:
    """The pelvis is more than `height_error_m` above or below the reference's, or tilted
    more than `tilt_rad` from it (yaw ignored). root_* (N, 3) / (N, 4)."""
    dz = torch.abs(root_pos_w[:, 2] - ref_root_pos_w[:, 2])
    return (dz > height_error_m) | (tilt_angle(root_quat_w, ref_root_quat_w) > tilt_rad)


def object_lost(
    object_pos_b: Tensor,
    ref_object_pos_b: Tensor,
    contact_phase: Tensor,
    max_error_m: float = OBJECT_LOST_M,
) -> Tensor:
    """While the reference holds the object (c = 1), the object is more than `max_error_m`
    from where the reference has it, both in their root frames. (N, 3), (N, 3), (N,)."""
    err = torch.linalg.vector_norm(object_pos_b - ref_object_pos_b, dim=-1)
    return (contact_phase > 0.5) & (err > max_error_m)


def clip_end(frame: Tensor, num_frames: Tensor) -> Tensor:
    """The reference frame index has reached the clip's last frame. (N,) long, (N,) long."""
    return frame >= num_frames - 1
