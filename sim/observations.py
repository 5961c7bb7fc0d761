"""Observation terms of the tracking task: pure torch functions on batched state.

Each term maps tensors with a leading env axis N to an (N, D) tensor (its width D in the
docstring); `sim.task` concatenates them into the observation groups (see docs/task.md).
Frames: "root frame" is the pelvis frame (position and full orientation), "heading frame"
the pelvis position with only its yaw; world z up, metres, seconds, quaternions wxyz.
"""

from __future__ import annotations

import torch
from torch import Tensor

from hoidata.rotations_torch import (
    projected_gravity,
    quat_apply,
    quat_apply_inverse,
    quat_conj,
    quat_mul,
    quat_to_rot6d,
)


def proprioception(
    joint_pos: Tensor, joint_vel: Tensor, root_quat_w: Tensor, default_joint_pos: Tensor
) -> Tensor:
    """[q - q_default (J), qdot (J), gravity in the root frame (3)]: (N, 2J + 3).

    joint_pos, joint_vel (N, J) rad, rad/s; root_quat_w (N, 4); default_joint_pos (J,)."""
    return torch.cat([joint_pos - default_joint_pos, joint_vel, projected_gravity(root_quat_w)], -1)


def root_velocity_b(root_quat_w: Tensor, root_lin_vel_w: Tensor, root_ang_vel_w: Tensor) -> Tensor:
    """[linear (3), angular (3)] root velocity in the root frame: (N, 6)."""
    return torch.cat(
        [
            quat_apply_inverse(root_quat_w, root_lin_vel_w),
            quat_apply_inverse(root_quat_w, root_ang_vel_w),
        ],
        -1,
    )


def body_velocities_b(
    root_quat_w: Tensor, body_lin_vel_w: Tensor, body_ang_vel_w: Tensor
) -> Tensor:
    """Every body's [linear (3), angular (3)] velocity in the root frame, flattened: (N, 6B).

    body_lin_vel_w, body_ang_vel_w (N, B, 3) world."""
    q = root_quat_w[:, None, :].expand(-1, body_lin_vel_w.shape[1], -1)
    v = torch.cat(
        [quat_apply_inverse(q, body_lin_vel_w), quat_apply_inverse(q, body_ang_vel_w)], -1
    )
    return v.reshape(v.shape[0], -1)


def relative_pose(
    root_pos_w: Tensor, root_quat_w: Tensor, pos_w: Tensor, quat_w: Tensor
) -> tuple[Tensor, Tensor]:
    """(position (..., 3), orientation (..., 4)) of frames (pos_w, quat_w) in the root frame.

    root_* (N, 3) / (N, 4); pos_w, quat_w (N, ..., 3) / (N, ..., 4), broadcast over the
    middle axes."""
    extra = pos_w.ndim - root_pos_w.ndim
    rp = root_pos_w.reshape(root_pos_w.shape[:1] + (1,) * extra + (3,))
    rq = root_quat_w.reshape(root_quat_w.shape[:1] + (1,) * extra + (4,)).expand(quat_w.shape)
    return quat_apply_inverse(rq, pos_w - rp), quat_mul(quat_conj(rq), quat_w)


def future_reference(
    root_pos_w: Tensor,
    root_quat_w: Tensor,
    ref_root_pos_w: Tensor,
    ref_root_quat_w: Tensor,
    ref_root_lin_vel_w: Tensor,
    ref_joint_pos: Tensor,
) -> Tensor:
    """The future reference root states and joint positions, relative to the robot now.

    For each of K future frames: the reference root position (3) and orientation (6D, 6)
    in the current root frame, the reference root linear velocity in the current root
    frame (3), and the reference joint positions (J): (N, K (12 + J)).
    ref_root_pos_w (N, K, 3), ref_root_quat_w (N, K, 4), ref_root_lin_vel_w (N, K, 3),
    ref_joint_pos (N, K, J)."""
    pos_b, quat_b = relative_pose(root_pos_w, root_quat_w, ref_root_pos_w, ref_root_quat_w)
    rq = root_quat_w[:, None, :].expand(ref_root_quat_w.shape)
    vel_b = quat_apply_inverse(rq, ref_root_lin_vel_w)
    per = torch.cat([pos_b, quat_to_rot6d(quat_b), vel_b, ref_joint_pos], -1)
    return per.reshape(per.shape[0], -1)


def object_state_b(
    root_pos_w: Tensor,
    root_quat_w: Tensor,
    object_pos_w: Tensor,
    object_quat_w: Tensor,
    object_lin_vel_w: Tensor,
    object_ang_vel_w: Tensor,
) -> Tensor:
    """The object's position (3), orientation (6D, 6), linear (3) and angular (3) velocity
    in the root frame: (N, 15)."""
    pos_b, quat_b = relative_pose(root_pos_w, root_quat_w, object_pos_w, object_quat_w)
    return torch.cat(
        [
            pos_b,
            quat_to_rot6d(quat_b),
            quat_apply_inverse(root_quat_w, object_lin_vel_w),
            quat_apply_inverse(root_quat_w, object_ang_vel_w),
        ],
        -1,
    )


def points_b(root_pos_w: Tensor, root_quat_w: Tensor, points_w: Tensor) -> Tensor:
    """Points (N, P, 3) world in the root frame, flattened: (N, 3P)."""
    q = root_quat_w[:, None, :].expand(points_w.shape[:-1] + (4,))
    p = quat_apply_inverse(q, points_w - root_pos_w[:, None, :])
    return p.reshape(p.shape[0], -1)


def object_fixed_points_w(
    object_pos_w: Tensor,
    object_quat_w: Tensor,
    ref_object_pos_w: Tensor,
    ref_object_quat_w: Tensor,
    ref_points_w: Tensor,
) -> Tensor:
    """Reference points carried from the reference object onto the actual object: (N, P, 3).

    A point p of the reference (e.g. where a hand holds the object) is expressed in the
    reference object's frame and mapped back out through the actual object's pose, so
    "the hand at its contact" means the same place on the object wherever the object is.
    object_* and ref_object_* (N, 3) / (N, 4); ref_points_w (N, P, 3)."""
    q_ref = ref_object_quat_w[:, None, :].expand(ref_points_w.shape[:-1] + (4,))
    local = quat_apply_inverse(q_ref, ref_points_w - ref_object_pos_w[:, None, :])
    q = object_quat_w[:, None, :].expand(q_ref.shape)
    return quat_apply(q, local) + object_pos_w[:, None, :]


def forces_b(root_quat_w: Tensor, forces_w: Tensor) -> Tensor:
    """Forces (N, K, 3) world in the root frame (axes only), flattened: (N, 3K)."""
    q = root_quat_w[:, None, :].expand(forces_w.shape[:-1] + (4,))
    return quat_apply_inverse(q, forces_w).reshape(forces_w.shape[0], -1)


def uniform_noise(x: Tensor, scale: float, generator: torch.Generator | None) -> Tensor:
    """x + U(-scale, scale) elementwise (x unchanged when scale is 0). The noise is drawn
    on the generator's device (the task's generator is a CPU one, whatever the task's
    device) and moved to x's."""
    if scale == 0.0:
        return x
    gen_device = generator.device if generator is not None else x.device
    u = torch.rand(x.shape, generator=generator, dtype=x.dtype, device=gen_device)
    return x + (2.0 * u.to(x.device) - 1.0) * scale
