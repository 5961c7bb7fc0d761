"""`SimState`: the batched simulation state every backend provides, as torch tensors.

Observations, rewards, terminations and resets (`sim.task`) are written once on this
state; the CPU backend (`sim.cpu_backend`) fills it from numpy (zero-copy where it can),
the GPU backend (`sim.warp_backend`) from MuJoCo Warp arrays on the device. Shapes: N envs,
nq / nv the scene's qpos / qvel sizes, J = 29 robot joints (model order), B bodies (MuJoCo
order without the world body; `backend.body_names`). Frames follow docs/conventions.md:
world z up, metres, seconds, quaternions wxyz (body to world).
"""

from __future__ import annotations

import dataclasses

from torch import Tensor


@dataclasses.dataclass(frozen=True)
class SimState:
    """One snapshot of N environments after a policy step (or a reset)."""

    qpos: Tensor
    """(N, nq) MuJoCo qpos: root pos, root quat wxyz, 29 joints, then the object's free joint."""
    qvel: Tensor
    """(N, nv) MuJoCo qvel: root linear velocity (world), root angular velocity (body), joints, object."""
    joint_pos: Tensor
    """(N, J) joint positions, rad."""
    joint_vel: Tensor
    """(N, J) joint velocities, rad/s."""
    joint_targets: Tensor
    """(N, J) the PD targets held during the last step, rad."""
    joint_torque: Tensor
    """(N, J) actuator torques of the last physics substep, N m (clipped to the effort limits)."""
    body_pos_w: Tensor
    """(N, B, 3) body frame origins, world, m."""
    body_quat_w: Tensor
    """(N, B, 4) body orientations, world, wxyz."""
    body_lin_vel_w: Tensor
    """(N, B, 3) linear velocities of the body frame origins, world, m/s."""
    body_ang_vel_w: Tensor
    """(N, B, 3) body angular velocities, world axes, rad/s."""
    contact_force_w: Tensor
    """(N, B, 3) net contact force on each body, world, N."""
    time_s: Tensor
    """(N,) simulated time since each env's reset, s."""
