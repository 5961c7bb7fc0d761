"""Observation terms of the tracking task: pure torch functions on batched state.

Each term maps tensors with a leading env axis N to an (N, D) tensor (its width D in the
docstring); `sim.task` concatenates them into the observation groups (see docs/task.md).
Frames: "root frame" is the pelvis frame (position and full orientation), "heading frame"
the pelvis position with only its yaw; world z up, metres, seconds, quaternions wxyz.
"""

from __future__ import annotations

import dataclasses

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


def gaussian_noise(x: Tensor, sigma: float, generator: torch.Generator | None) -> Tensor:
    """x + N(0, sigma^2) elementwise (`tab:obs_space`'s noise; x unchanged when sigma is 0).
    Drawn on the generator's device (a CPU one in the task) and moved to x's."""
    if sigma == 0.0:
        return x
    gen_device = generator.device if generator is not None else x.device
    n = torch.randn(x.shape, generator=generator, dtype=x.dtype, device=gen_device)
    return x + n.to(x.device) * sigma


def height_scan_points_b(
    length_m: float = 1.0, width_m: float = 0.6, spacing_m: float = 0.1
) -> Tensor:
    """(G, 2) the scan grid in the heading frame: x in [-length/2, length/2], y in
    [-width/2, width/2] every `spacing_m` (11 x 7 = 77 points by default)."""
    nx = int(round(length_m / spacing_m)) + 1
    ny = int(round(width_m / spacing_m)) + 1
    x = torch.linspace(-length_m / 2, length_m / 2, nx)
    y = torch.linspace(-width_m / 2, width_m / 2, ny)
    gx, gy = torch.meshgrid(x, y, indexing="ij")
    return torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)


def heading_points_w(root_pos_w: Tensor, root_quat_w: Tensor, points_b: Tensor) -> Tensor:
    """(N, G, 2) world xy of heading-frame points (G, 2) around each root."""
    ex = torch.zeros_like(root_pos_w)
    ex[:, 0] = 1.0
    fwd = quat_apply(root_quat_w, ex)[:, :2]
    fwd = fwd / torch.linalg.vector_norm(fwd, dim=-1, keepdim=True).clamp(min=1e-9)
    c, s = fwd[:, 0:1], fwd[:, 1:2]
    px, py = points_b[None, :, 0], points_b[None, :, 1]
    return torch.stack(
        [root_pos_w[:, 0:1] + c * px - s * py, root_pos_w[:, 1:2] + s * px + c * py], -1
    )


@dataclasses.dataclass(frozen=True)
class ObsTerm:
    """One declared observation term: its group, name, width and noise."""

    group: str
    name: str
    width: int
    noise_sigma: float = 0.0
    """Gaussian sigma (`tab:obs_space`), 0: clean."""
    description: str = ""


@dataclasses.dataclass(frozen=True)
class ObsDims:
    """The sizes the observation terms' widths follow from."""

    num_joints: int
    num_actions: int
    num_bodies: int
    num_future: int
    num_points: int
    history_steps: int
    action_history: int
    num_effectors: int
    num_dynamics: int
    num_scan: int


#: Effectors of the contact observations and rewards, in `commands.contacts.EFFECTORS` order.
NUM_EFFECTORS = 4


def observation_terms(
    d: ObsDims,
    *,
    student_proprio_sigma: float,
    student_ang_vel_sigma: float,
    teacher_object_sigma: float,
    teacher_contact_sigma: float,
) -> tuple[ObsTerm, ...]:
    """Every observation term of the task, in each group's order (docs/task.md)."""
    j, a, k, p, e = d.num_joints, d.num_actions, d.num_future, d.num_points, d.num_effectors
    prop = d.history_steps * (2 * j + 3)
    return (
        # teacher: privileged (tab:obs_space, Teacher rows)
        ObsTerm(
            "teacher",
            "proprio_history",
            prop,
            0.0,
            "clean history (newest first) of [q - q0, qdot, gravity_b]",
        ),
        ObsTerm("teacher", "root_velocity", 6, 0.0, "root [linear, angular] velocity, root frame"),
        ObsTerm(
            "teacher",
            "body_velocity",
            6 * d.num_bodies,
            0.0,
            "every robot body's [linear, angular] velocity, root frame",
        ),
        ObsTerm(
            "teacher",
            "reference",
            k * (12 + j),
            0.0,
            "future reference root pos, rot6d, lin vel (root frame) and joint positions",
        ),
        ObsTerm("teacher", "motion_phase", 1, 0.0, "phi = frame / (clip frames - 1)"),
        ObsTerm(
            "teacher",
            "object_state",
            15,
            teacher_object_sigma,
            "object pos, rot6d, lin and ang vel in the root frame",
        ),
        ObsTerm(
            "teacher",
            "object_points",
            3 * p,
            0.0,
            "s_geo: the (scaled) object's template points in the root frame",
        ),
        ObsTerm(
            "teacher",
            "contact_positions",
            k * e * 3,
            teacher_contact_sigma,
            "future reference effector contact points carried onto the object, root frame",
        ),
        ObsTerm(
            "teacher",
            "contact_indicators",
            k * e,
            0.0,
            "future reference effector-object contact flags I_{o,e}",
        ),
        ObsTerm("teacher", "contact_phase", 1, 0.0, "c_t"),
        ObsTerm(
            "teacher", "applied_actions", a, 0.0, "the actions applied this step (after the delay)"
        ),
        ObsTerm("teacher", "joint_torques", j, 0.0, "actuator torques of the last substep, N m"),
        ObsTerm(
            "teacher", "effector_forces", 3 * e, 0.0, "hands' and feet's contact forces, root axes"
        ),
        ObsTerm("teacher", "push_velocity", 3, 0.0, "this step's push velocity change, root axes"),
        ObsTerm(
            "teacher",
            "height_scan",
            d.num_scan,
            0.0,
            "root height above the terrain at a heading-frame grid",
        ),
        ObsTerm(
            "teacher",
            "dynamics",
            d.num_dynamics,
            0.0,
            "the randomized dynamics (names in env.dynamics_names)",
        ),
        # student: deployable
        ObsTerm(
            "student",
            "proprio_history",
            prop,
            student_proprio_sigma,
            "noisy history (newest first) of [q - q0, qdot, gravity_b]",
        ),
        ObsTerm(
            "student", "base_ang_vel", 3, student_ang_vel_sigma, "root angular velocity, root frame"
        ),
        ObsTerm(
            "student", "previous_actions", d.action_history * a, 0.0, "last actions, newest first"
        ),
        ObsTerm("student", "velocity_command", 3, 0.0, "v_t = [v_x, v_y, v_yaw], quantized"),
        ObsTerm("student", "contact_phase", 1, 0.0, "c_t"),
        ObsTerm("student", "object_template", 3 * p, 0.0, "the canonical template P, object frame"),
        # clean supervision targets
        ObsTerm(
            "object_state",
            "object_state",
            15,
            0.0,
            "s_obj: object pos, rot6d, lin and ang vel in the root frame, noise-free",
        ),
    )


def layout_of(terms: tuple[ObsTerm, ...]) -> dict[str, dict[str, slice]]:
    """{group: {term: slice}} of consecutive terms per group."""
    out: dict[str, dict[str, slice]] = {}
    ends: dict[str, int] = {}
    for t in terms:
        start = ends.get(t.group, 0)
        out.setdefault(t.group, {})[t.name] = slice(start, start + t.width)
        ends[t.group] = start + t.width
    return out
