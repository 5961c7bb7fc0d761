"""Reward terms of the VAIC teacher: pure torch functions on batched state.

Each term is a function of tensors (shapes in its docstring) and returns an (N,) tensor of
per-env values; nothing is global and nothing is stateful (buffers such as the feet air
time are inputs; `update_air_time` advances that buffer). Tracking terms are kernels
`exp(-err^2 / sigma^2)` in (0, 1], 1.0 at perfect tracking; penalty terms return a
non-negative magnitude and carry a negative weight in `RewardWeights`.

`compute_rewards(terms, weights)` weights and sums the terms: `total = sum_k w_k r_k`
(no dt scaling). See docs/rewards.md for the table of terms and formulas. Frames follow
docs/conventions.md: world z up, metres, quaternions wxyz mapping body to world.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor

from hoidata.errors import ConfigError
from hoidata.rotations_torch import (
    projected_gravity,
    quat_apply,
    quat_apply_inverse,
    tilt_angle,
)

# Default kernel widths (sigma), in the units of the error.
#: Heading-frame linear velocity tracking, m/s.
SIGMA_LIN_VEL = 0.5
#: Yaw rate tracking, rad/s.
SIGMA_YAW_RATE = 0.5
#: Object position in the robot frame, m.
SIGMA_OBJECT_POS = 0.1
#: Object orientation (geodesic angle), rad.
SIGMA_OBJECT_ORI = 0.5
#: Hand to reference contact position, m.
SIGMA_CONTACT = 0.1
#: Joint position prior (root mean square over joints), rad: loose.
SIGMA_JOINT_POS = 0.5
#: Root height, m.
SIGMA_ROOT_HEIGHT = 0.1
#: Root roll/pitch (tilt angle between gravity directions), rad.
SIGMA_ROOT_TILT = 0.3
#: Default minimum air time of a rewarded step, s.
MIN_AIR_TIME_S = 0.4
#: Default fraction of a joint's range inside which the limit penalty is zero.
SOFT_LIMIT_FRACTION = 0.9
#: Default command speed (m/s) below which the air time reward is off.
AIR_TIME_COMMAND_THRESHOLD = 0.1

_EPS_SQ = 1e-24  # clamp of squared norms before sqrt: finite gradients at zero


# ---------------------------------------------------------------------------------------
# Helpers (quaternions wxyz, body -> world: `hoidata.rotations_torch`)


def _heading_cos_sin(root_quat_wxyz: Tensor) -> tuple[Tensor, Tensor]:
    """cos and sin (...,) of the heading psi: the yaw of the root's rotated x axis."""
    ex = torch.zeros_like(root_quat_wxyz[..., 1:])
    ex[..., 0] = 1.0
    x_axis = quat_apply(root_quat_wxyz, ex)
    xy = x_axis[..., :2]
    norm = torch.sqrt(torch.clamp((xy * xy).sum(-1), min=_EPS_SQ))
    return xy[..., 0] / norm, xy[..., 1] / norm


def _safe_norm(v: Tensor) -> Tensor:
    return torch.sqrt(torch.clamp((v * v).sum(-1), min=_EPS_SQ))


def _kernel(err_sq: Tensor, sigma: float) -> Tensor:
    return torch.exp(-err_sq / (sigma * sigma))


def heading_lin_vel_xy(root_lin_vel_w: Tensor, root_quat_wxyz: Tensor) -> Tensor:
    """[v_x, v_y] (N, 2) of the root in the heading frame: R_z(-psi) v_w[:2].

    root_lin_vel_w (N, 3) world; root_quat_wxyz (N, 4); psi the heading of the root's x axis
    (the same heading frame as `commands.velocity`).
    """
    c, s = _heading_cos_sin(root_quat_wxyz)
    vx, vy = root_lin_vel_w[..., 0], root_lin_vel_w[..., 1]
    return torch.stack([c * vx + s * vy, -s * vx + c * vy], dim=-1)


def quat_geodesic_angle(a_wxyz: Tensor, b_wxyz: Tensor) -> Tensor:
    """Geodesic angle (...,) in [0, pi] between rotations a and b (..., 4) wxyz.

    angle = 2 atan2(|vec(a^* b)|, |w(a^* b)|); sign-invariant (q and -q are one rotation);
    the norm is clamped at 1e-12 so that the gradient is finite at zero angle.
    """
    aw, av = a_wxyz[..., :1], a_wxyz[..., 1:]
    bw, bv = b_wxyz[..., :1], b_wxyz[..., 1:]
    w = (aw * bw + (av * bv).sum(-1, keepdim=True))[..., 0]
    v = aw * bv - bw * av - torch.cross(av, bv, dim=-1)
    return 2.0 * torch.atan2(_safe_norm(v), torch.abs(w))


# ---------------------------------------------------------------------------------------
# Command tracking


def track_lin_vel_xy(
    root_lin_vel_w: Tensor,
    root_quat_wxyz: Tensor,
    command_lin_vel: Tensor,
    sigma: float = SIGMA_LIN_VEL,
) -> Tensor:
    """exp(-||v_h - v_cmd||^2 / sigma^2), (N,): heading-frame [v_x, v_y] vs the command.

    root_lin_vel_w (N, 3) world m/s; root_quat_wxyz (N, 4); command_lin_vel (N, 2) heading
    frame m/s. Invariant to a yaw of the world applied to velocity and root together.
    """
    err = heading_lin_vel_xy(root_lin_vel_w, root_quat_wxyz) - command_lin_vel
    return _kernel((err * err).sum(-1), sigma)


def track_yaw_rate(
    root_ang_vel_w: Tensor, command_yaw_rate: Tensor, sigma: float = SIGMA_YAW_RATE
) -> Tensor:
    """exp(-(omega_z - cmd)^2 / sigma^2), (N,): yaw rate vs the command.

    root_ang_vel_w (N, 3) world rad/s (the heading frame's z is the world's, so its z
    component is the yaw rate); command_yaw_rate (N,) rad/s.
    """
    err = root_ang_vel_w[..., 2] - command_yaw_rate
    return _kernel(err * err, sigma)


# ---------------------------------------------------------------------------------------
# Object tracking


def object_pos_tracking(
    root_pos_w: Tensor,
    root_quat_wxyz: Tensor,
    object_pos_w: Tensor,
    ref_object_pos_b: Tensor,
    sigma: float = SIGMA_OBJECT_POS,
) -> Tensor:
    """exp(-||p_b - p_ref||^2 / sigma^2), (N,): object position in the root frame.

    p_b = R_root^T (object_pos_w - root_pos_w). root_pos_w (N, 3), root_quat_wxyz (N, 4),
    object_pos_w (N, 3) world; ref_object_pos_b (N, 3) the reference in the root frame, m.
    """
    p_b = quat_apply_inverse(root_quat_wxyz, object_pos_w - root_pos_w)
    err = p_b - ref_object_pos_b
    return _kernel((err * err).sum(-1), sigma)


def object_ori_tracking(
    object_quat_wxyz: Tensor, ref_object_quat_wxyz: Tensor, sigma: float = SIGMA_OBJECT_ORI
) -> Tensor:
    """exp(-theta^2 / sigma^2), (N,): theta the geodesic angle between the object's
    orientation and the reference, both (N, 4) wxyz in the same frame."""
    theta = quat_geodesic_angle(object_quat_wxyz, ref_object_quat_wxyz)
    return _kernel(theta * theta, sigma)


# ---------------------------------------------------------------------------------------
# Phase-gated contact


def contact_proximity(
    hand_pos_w: Tensor,
    ref_contact_pos_w: Tensor,
    contact_phase: Tensor,
    sigma: float = SIGMA_CONTACT,
) -> Tensor:
    """c * mean_h exp(-||p_h - p_ref_h||^2 / sigma^2), (N,): hands near their contacts.

    hand_pos_w (N, H, 3) hand points; ref_contact_pos_w (N, H, 3) the reference contact
    positions, world m; contact_phase (N,) c_t in {0, 1} (float or bool). Zero when c = 0.
    """
    d = hand_pos_w - ref_contact_pos_w
    k = _kernel((d * d).sum(-1), sigma).mean(-1)
    return contact_phase.to(k.dtype) * k


def contact_outside_phase(hand_object_contact: Tensor, contact_phase: Tensor) -> Tensor:
    """(1 - c) * mean_h contact_h, (N,) in [0, 1]: hand-object contact while c = 0.

    hand_object_contact (N, H) flags (bool or float in [0, 1]) of each hand touching the
    object; contact_phase (N,) c_t. A penalty (negative weight); zero when c = 1.
    """
    contact = hand_object_contact.to(torch.get_default_dtype()).mean(-1)
    return (1.0 - contact_phase.to(contact.dtype)) * contact


# ---------------------------------------------------------------------------------------
# Relaxed imitation priors


def joint_pos_prior(
    joint_pos: Tensor, ref_joint_pos: Tensor, sigma: float = SIGMA_JOINT_POS
) -> Tensor:
    """exp(-mean_j (q_j - q_ref_j)^2 / sigma^2), (N,): joints vs the reference (loose).

    joint_pos, ref_joint_pos (N, J) rad.
    """
    err = joint_pos - ref_joint_pos
    return _kernel((err * err).mean(-1), sigma)


def root_height_prior(
    root_pos_w: Tensor, ref_root_height_m: Tensor, sigma: float = SIGMA_ROOT_HEIGHT
) -> Tensor:
    """exp(-(z - z_ref)^2 / sigma^2), (N,): root height. root_pos_w (N, 3), ref (N,) m."""
    err = root_pos_w[..., 2] - ref_root_height_m
    return _kernel(err * err, sigma)


def root_roll_pitch_prior(
    root_quat_wxyz: Tensor, ref_root_quat_wxyz: Tensor, sigma: float = SIGMA_ROOT_TILT
) -> Tensor:
    """exp(-alpha^2 / sigma^2), (N,): root roll/pitch vs the reference, yaw ignored.

    alpha is the angle between the gravity direction in the root frame, g_b = R^T [0, 0, -1],
    and the reference's: alpha = atan2(|g_b x g_ref|, g_b . g_ref). root_quat_wxyz,
    ref_root_quat_wxyz (N, 4). Invariant to a heading change (a yaw about world z,
    q -> q_z(psi) q) of either quaternion.
    """
    alpha = tilt_angle(root_quat_wxyz, ref_root_quat_wxyz)
    return _kernel(alpha * alpha, sigma)


# ---------------------------------------------------------------------------------------
# Feet


def update_air_time(air_time_s: Tensor, foot_contact: Tensor, dt_s: float) -> Tensor:
    """The air time buffer after one step, (N, F): (t + dt) where the foot is in the air,
    0 where it is in contact. air_time_s (N, F) s; foot_contact (N, F) bool."""
    return torch.where(foot_contact.bool(), torch.zeros_like(air_time_s), air_time_s + dt_s)


def feet_air_time(
    foot_contact: Tensor,
    air_time_s: Tensor,
    dt_s: float,
    command_lin_vel: Tensor,
    min_air_time_s: float = MIN_AIR_TIME_S,
    command_threshold: float = AIR_TIME_COMMAND_THRESHOLD,
) -> Tensor:
    """sum_f first_contact_f * (t_f + dt - t_min), gated by ||v_cmd|| > threshold, (N,).

    legged_gym's feet air time: at a foot's first contact (in contact now, with air time
    t_f > 0 in the buffer, i.e. in the air at the previous step) the step's air time
    t_f + dt minus the minimum `min_air_time_s` is added: positive for steps longer than
    the minimum, negative for shorter ones. Zero when the commanded speed is at most
    `command_threshold` (standing). foot_contact (N, F) bool; air_time_s (N, F) s, the
    buffer before this step's `update_air_time`; command_lin_vel (N, 2) m/s.
    """
    first_contact = (foot_contact.bool() & (air_time_s > 0.0)).to(air_time_s.dtype)
    r = ((air_time_s + dt_s - min_air_time_s) * first_contact).sum(-1)
    moving = torch.linalg.vector_norm(command_lin_vel, dim=-1) > command_threshold
    return r * moving.to(r.dtype)


def foot_slip(foot_lin_vel_w: Tensor, foot_contact: Tensor) -> Tensor:
    """sum_f contact_f * ||v_f,xy||^2, (N,): horizontal foot speed while in contact.

    foot_lin_vel_w (N, F, 3) world m/s; foot_contact (N, F) bool. A penalty.
    """
    v = foot_lin_vel_w[..., :2]
    return ((v * v).sum(-1) * foot_contact.to(v.dtype)).sum(-1)


def foot_orientation(foot_quat_wxyz: Tensor) -> Tensor:
    """sum_f ||g_f,xy||^2, (N,): sole tilt, g_f = R_f^T [0, 0, -1] gravity in the foot frame.

    foot_quat_wxyz (N, F, 4) world orientations of frames whose z axis is the sole normal
    when the foot is flat (the G1's ankle-roll links at q0). Zero for flat soles at any yaw;
    sin^2 of the tilt otherwise. A penalty.
    """
    g = projected_gravity(foot_quat_wxyz)[..., :2]
    return (g * g).sum(-1).sum(-1)


# ---------------------------------------------------------------------------------------
# Regularization


def action_rate(action: Tensor, last_action: Tensor) -> Tensor:
    """sum_i (a_i - a_prev_i)^2, (N,). action, last_action (N, A). A penalty."""
    d = action - last_action
    return (d * d).sum(-1)


def joint_torques(torque: Tensor) -> Tensor:
    """sum_j tau_j^2, (N,). torque (N, J) N m. A penalty."""
    return (torque * torque).sum(-1)


def joint_acc(joint_acc: Tensor) -> Tensor:
    """sum_j qdd_j^2, (N,). joint_acc (N, J) rad/s^2 (e.g. (qdot - qdot_prev) / dt).
    A penalty."""
    return (joint_acc * joint_acc).sum(-1)


def joint_limits(
    joint_pos: Tensor,
    lower: Tensor,
    upper: Tensor,
    soft_fraction: float = SOFT_LIMIT_FRACTION,
) -> Tensor:
    """sum_j max(0, lo_j - q_j) + max(0, q_j - hi_j), (N,): beyond the soft limits.

    The soft range is the central `soft_fraction` of [lower, upper]: mid -+ soft_fraction *
    (upper - lower) / 2. joint_pos (N, J) rad; lower, upper (J,) or (N, J). A penalty.
    """
    mid = 0.5 * (lower + upper)
    half = 0.5 * soft_fraction * (upper - lower)
    below = torch.clamp(mid - half - joint_pos, min=0.0)
    above = torch.clamp(joint_pos - (mid + half), min=0.0)
    return (below + above).sum(-1)


# ---------------------------------------------------------------------------------------
# Survival


def alive(terminated: Tensor) -> Tensor:
    """1 where the env is alive (not terminated this step), else 0, (N,). terminated (N,)."""
    return (~terminated.bool()).to(torch.get_default_dtype())


# ---------------------------------------------------------------------------------------
# Weights and the sum


@dataclasses.dataclass(frozen=True)
class RewardWeights:
    """One weight per term (placeholders: to be checked against the paper's table).

    Tracking terms have positive weights; penalties negative ones.
    """

    track_lin_vel_xy: float = 1.0
    """Heading-frame [v_x, v_y] tracking kernel (`track_lin_vel_xy`)."""
    track_yaw_rate: float = 0.5
    """Yaw rate tracking kernel (`track_yaw_rate`)."""
    object_pos_tracking: float = 1.0
    """Object position in the root frame kernel (`object_pos_tracking`)."""
    object_ori_tracking: float = 0.5
    """Object orientation geodesic kernel (`object_ori_tracking`)."""
    contact_proximity: float = 1.0
    """Hands near reference contacts while c = 1 (`contact_proximity`)."""
    contact_outside_phase: float = -0.5
    """Hand-object contact while c = 0 (`contact_outside_phase`), penalty."""
    joint_pos_prior: float = 0.5
    """Loose joint position prior kernel (`joint_pos_prior`)."""
    root_height_prior: float = 0.5
    """Root height prior kernel (`root_height_prior`)."""
    root_roll_pitch_prior: float = 0.5
    """Root roll/pitch prior kernel (`root_roll_pitch_prior`)."""
    feet_air_time: float = 1.0
    """Feet air time at first contact (`feet_air_time`)."""
    foot_slip: float = -0.1
    """Foot horizontal speed in contact (`foot_slip`), penalty."""
    foot_orientation: float = -0.5
    """Sole tilt (`foot_orientation`), penalty."""
    action_rate: float = -0.01
    """Squared action change (`action_rate`), penalty."""
    joint_torques: float = -1e-5
    """Squared joint torques (`joint_torques`), penalty."""
    joint_acc: float = -2.5e-7
    """Squared joint accelerations (`joint_acc`), penalty."""
    joint_limits: float = -5.0
    """Joint positions beyond the soft limits (`joint_limits`), penalty."""
    alive: float = 0.5
    """Constant per step while alive (`alive`)."""


#: Term name -> function, in the order of `RewardWeights`.
TERMS = {
    "track_lin_vel_xy": track_lin_vel_xy,
    "track_yaw_rate": track_yaw_rate,
    "object_pos_tracking": object_pos_tracking,
    "object_ori_tracking": object_ori_tracking,
    "contact_proximity": contact_proximity,
    "contact_outside_phase": contact_outside_phase,
    "joint_pos_prior": joint_pos_prior,
    "root_height_prior": root_height_prior,
    "root_roll_pitch_prior": root_roll_pitch_prior,
    "feet_air_time": feet_air_time,
    "foot_slip": foot_slip,
    "foot_orientation": foot_orientation,
    "action_rate": action_rate,
    "joint_torques": joint_torques,
    "joint_acc": joint_acc,
    "joint_limits": joint_limits,
    "alive": alive,
}


def compute_rewards(
    terms: dict[str, Tensor], weights: RewardWeights | None = None
) -> tuple[Tensor, dict[str, Tensor]]:
    """Weighted sum of computed terms: (total (N,), {name: w_name * r_name (N,)}).

    terms maps term names (fields of `RewardWeights`) to (N,) values; any subset may be
    given (absent terms contribute nothing). total is exactly the sum of the weighted
    terms, in the order given. An unknown name or a shape other than (N,) is a ConfigError.
    """
    weights = RewardWeights() if weights is None else weights
    valid = [f.name for f in dataclasses.fields(RewardWeights)]
    if not terms:
        raise ConfigError("compute_rewards: expected at least one term, got none")
    weighted: dict[str, Tensor] = {}
    total: Tensor | None = None
    n: int | None = None
    for name, value in terms.items():
        if name not in valid:
            raise ConfigError(f"unknown reward term '{name}'; valid terms: {', '.join(valid)}")
        if value.ndim != 1 or (n is not None and value.shape[0] != n):
            raise ConfigError(
                f"reward term '{name}': expected shape ({n if n is not None else 'N'},), "
                f"got {tuple(value.shape)}"
            )
        n = value.shape[0]
        weighted[name] = getattr(weights, name) * value
        total = weighted[name] if total is None else total + weighted[name]
    assert total is not None
    return total, weighted
