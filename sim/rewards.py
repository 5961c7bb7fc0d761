"""Reward terms of the VAIC task (the paper's `tab:rewards`): pure torch functions.

Every term of the table is one function here, named as the table names it in snake_case
(`lin_vel`, `yaw_vel`, ..., `survival`), and one weight in `RewardWeights`. A term returns
an (N,) tensor of the table's *expression*: the tracking kernels `exp(-err^2 / sigma)` in
(0, 1] (sigma in the squared unit of the error, exactly the table's form), the penalties as
the table writes them, with their minus sign (`-||a_t - a_{t-1}||^2` <= 0). Weights are
therefore magnitudes, as in the table, and the reward is `sum_k w_k r_k` (no dt scaling).

Every sigma and threshold the table leaves open is a field of `RewardParams`, chosen once
with its source (docs/rewards.md has the table and the sources). `REWARD_TERMS` declares the
terms (name -> function); adding a term is one function, one entry there and one weight.

Stages (`stage_weights(stage)`): stage 2 (student exploration) is the table as printed;
stage 1 (the teacher, dense tracking) has the motion-imitation terms (c) at weight 1.0
instead of their relaxed 0.3 / 0.5 (the paper: "during the student fine-tuning phase, the
dense motion tracking rewards are relaxed"; it gives only the relaxed values).

Frames follow docs/conventions.md: world z up, metres, seconds, quaternions wxyz.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor

from hoidata.errors import ConfigError
from hoidata.rotations_torch import quat_apply

_EPS_SQ = 1e-24  # clamp of squared norms before sqrt: finite gradients at zero


@dataclasses.dataclass(frozen=True)
class RewardParams:
    """The sigmas and thresholds `tab:rewards` leaves open, in one place (docs/rewards.md
    cites each source). Kernels are `exp(-err^2 / sigma)`, sigma in the error's unit squared."""

    sigma_lin_vel: float = 0.25
    """(m/s)^2, `lin_vel`. legged_gym / mjlab velocity tracking: tracking_sigma 0.25."""
    sigma_yaw_vel: float = 0.25
    """(rad/s)^2, `yaw_vel`. legged_gym / mjlab: tracking_sigma 0.25."""
    sigma_pos: float = 0.09
    """m^2, `object_pos`, `upper_body_pos`, `lower_body_pos`, `root_pos` (the table's one
    sigma_p). BeyondMimic: body / anchor position std 0.3 m (0.3^2)."""
    sigma_ori: float = 0.16
    """rad^2, `object_ori`, `root_ori` (the table's sigma_theta). BeyondMimic: orientation
    std 0.4 rad (0.4^2)."""
    sigma_joint_pos: float = 2.0
    """rad^2 summed over the 29 joints, `joint_pos`: e^-1 at 0.26 rad RMS per joint. Our
    choice (a loose prior)."""
    sigma_joint_vel: float = 29.0
    """(rad/s)^2 summed over the 29 joints, `joint_vel`: e^-1 at 1 rad/s RMS per joint.
    Our choice."""
    sigma_contact_pos: float = 0.01
    """m^2, the position factor of `phase_contact`: e^-1 at 0.1 m from the contact point.
    HDMI's contact-position kernel scale (0.1 m); our reading."""
    contact_force_n: float = 10.0
    """N, the force factor of `phase_contact`: r_force = 1 - exp(-|F| / this)
    (0.63 at 10 N). Our choice."""
    air_time_threshold_s: float = 0.4
    """s, t_thr of `feet_air_time`. mjlab velocity task: feet air time threshold 0.4 s."""
    sigma_air_time: float = 0.1
    """s, sigma of `feet_air_time`: exp(clip(t_air - t_thr, -t_thr, 0) / sigma). Our choice."""
    air_time_command_mps: float = 0.1
    """m/s: `feet_air_time` counts only while the commanded speed exceeds this (legged_gym's
    0.1 m/s gate)."""
    sigma_feet_contact: float = 1.0
    """(count)^2, `feet_contact`: exp(-n_mismatched_feet / sigma). Our choice."""
    foot_lift_min_m: float = 0.08
    """m, h_min of `feet_air_lift`: a swing foot's ankle-roll origin below this height over
    the terrain drags (the origin is 0.035 m above the sole at stance). Our choice."""
    impact_force_bw: float = 1.5
    """Body weights: `impact_force` penalizes the foot contact force beyond this, in body
    weights (legged_gym's feet_contact_forces, with its 100 N threshold expressed in body
    weights). Our choice of 1.5."""
    soft_joint_limit: float = 0.9
    """Fraction of each joint's range inside which `joint_limits` is zero (legged_gym
    soft_dof_pos_limit 0.9)."""
    foot_contact_force_n: float = 5.0
    """N: a foot with a vertical contact force above this is in contact (the real
    I_con^real). Our choice."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, float | int) and v > 0):
                raise ConfigError(f"RewardParams.{f.name} must be > 0, got {v!r}")


# ---------------------------------------------------------------------------------------
# helpers


def _safe_norm(v: Tensor) -> Tensor:
    return torch.sqrt(torch.clamp((v * v).sum(-1), min=_EPS_SQ))


def kernel(err_sq: Tensor, sigma: float) -> Tensor:
    """exp(-err_sq / sigma): the table's tracking kernel."""
    return torch.exp(-err_sq / sigma)


def _heading_cos_sin(root_quat_wxyz: Tensor) -> tuple[Tensor, Tensor]:
    ex = torch.zeros_like(root_quat_wxyz[..., 1:])
    ex[..., 0] = 1.0
    xy = quat_apply(root_quat_wxyz, ex)[..., :2]
    norm = torch.sqrt(torch.clamp((xy * xy).sum(-1), min=_EPS_SQ))
    return xy[..., 0] / norm, xy[..., 1] / norm


def heading_lin_vel_xy(root_lin_vel_w: Tensor, root_quat_wxyz: Tensor) -> Tensor:
    """[v_x, v_y] (N, 2) of the root in the heading frame (the frame of `commands.velocity`)."""
    c, s = _heading_cos_sin(root_quat_wxyz)
    vx, vy = root_lin_vel_w[..., 0], root_lin_vel_w[..., 1]
    return torch.stack([c * vx + s * vy, -s * vx + c * vy], dim=-1)


def quat_geodesic_angle(a_wxyz: Tensor, b_wxyz: Tensor) -> Tensor:
    """The angle (...,) in [0, pi] of a^-1 b (the table's theta_a (-) theta_b), sign-invariant."""
    aw, av = a_wxyz[..., :1], a_wxyz[..., 1:]
    bw, bv = b_wxyz[..., :1], b_wxyz[..., 1:]
    w = (aw * bw + (av * bv).sum(-1, keepdim=True))[..., 0]
    v = aw * bv - bw * av - torch.cross(av, bv, dim=-1)
    return 2.0 * torch.atan2(_safe_norm(v), torch.abs(w))


# ---------------------------------------------------------------------------------------
# (a) decoupled command tracking


def lin_vel(root_lin_vel_w: Tensor, root_quat_wxyz: Tensor, cmd_lin_vel: Tensor, sigma: float):
    """exp(-||v_xy - v_cmd||^2 / sigma), (N,). root_lin_vel_w (N, 3) world; cmd (N, 2)
    heading-frame m/s."""
    err = heading_lin_vel_xy(root_lin_vel_w, root_quat_wxyz) - cmd_lin_vel
    return kernel((err * err).sum(-1), sigma)


def yaw_vel(root_ang_vel_w: Tensor, cmd_yaw_vel: Tensor, sigma: float) -> Tensor:
    """exp(-(omega_z - omega_cmd)^2 / sigma), (N,). root_ang_vel_w (N, 3) world rad/s."""
    err = root_ang_vel_w[..., 2] - cmd_yaw_vel
    return kernel(err * err, sigma)


# ---------------------------------------------------------------------------------------
# (b) object interaction


def object_pos(object_pos_w: Tensor, ref_object_pos_w: Tensor, sigma: float) -> Tensor:
    """exp(-||p_obj - p_ref||^2 / sigma), (N,): the object's global position. (N, 3) m."""
    d = object_pos_w - ref_object_pos_w
    return kernel((d * d).sum(-1), sigma)


def object_ori(object_quat_w: Tensor, ref_object_quat_w: Tensor, sigma: float) -> Tensor:
    """exp(-angle(q_obj^-1 q_ref)^2 / sigma), (N,): the object's global orientation."""
    a = quat_geodesic_angle(object_quat_w, ref_object_quat_w)
    return kernel(a * a, sigma)


def phase_contact(
    contact_phase: Tensor,
    ref_contact: Tensor,
    effector_pos_w: Tensor,
    contact_target_w: Tensor,
    effector_force_w: Tensor,
    sigma_pos: float,
    force_n: float,
) -> Tensor:
    """c_t * E_e[I_e r_pos^e r_force^e], (N,), the expectation over the effectors in
    reference contact (0 where none is).

    contact_phase (N,) c_t; ref_contact (N, E) I_{o,e}: effector e touches the object in the
    reference; effector_pos_w (N, E, 3); contact_target_w (N, E, 3) the reference contact
    point carried onto the actual object; effector_force_w (N, E, 3) net contact force, N.
    r_pos = exp(-||p_e - p_target||^2 / sigma_pos); r_force = 1 - exp(-||F_e|| / force_n).
    """
    d = effector_pos_w - contact_target_w
    r_pos = kernel((d * d).sum(-1), sigma_pos)
    r_force = 1.0 - torch.exp(-_safe_norm(effector_force_w) / force_n)
    ind = ref_contact.to(r_pos.dtype)
    mean = (ind * r_pos * r_force).sum(-1) / ind.sum(-1).clamp(min=1.0)
    return contact_phase.to(mean.dtype) * mean


# ---------------------------------------------------------------------------------------
# (c) motion imitation prior


def joint_pos(q: Tensor, ref_q: Tensor, sigma: float) -> Tensor:
    """exp(-||q - q_ref||^2 / sigma), (N,). (N, J) rad."""
    d = q - ref_q
    return kernel((d * d).sum(-1), sigma)


def joint_vel(qd: Tensor, ref_qd: Tensor, sigma: float) -> Tensor:
    """exp(-||qdot - qdot_ref||^2 / sigma), (N,). (N, J) rad/s."""
    d = qd - ref_qd
    return kernel((d * d).sum(-1), sigma)


def body_pos(body_pos_b: Tensor, ref_body_pos_b: Tensor, sigma: float) -> Tensor:
    """exp(-mean_b ||p_b - p_ref_b||^2 / sigma), (N,): body positions (N, K, 3), each in its
    own root frame (robot / reference), so that root drift is `root_pos`'s alone
    (BeyondMimic's relative body positions). `upper_body_pos` and `lower_body_pos`."""
    d = body_pos_b - ref_body_pos_b
    return kernel((d * d).sum(-1).mean(-1), sigma)


def upper_body_pos(body_pos_b: Tensor, ref_body_pos_b: Tensor, sigma: float) -> Tensor:
    """`body_pos` over the upper body (waist up: torso, arms, hands). (N, K, 3)."""
    return body_pos(body_pos_b, ref_body_pos_b, sigma)


def lower_body_pos(body_pos_b: Tensor, ref_body_pos_b: Tensor, sigma: float) -> Tensor:
    """`body_pos` over the lower body (hips, knees, ankles). (N, K, 3)."""
    return body_pos(body_pos_b, ref_body_pos_b, sigma)


def root_pos(root_pos_w: Tensor, ref_root_pos_w: Tensor, sigma: float) -> Tensor:
    """exp(-||p_root - p_ref||^2 / sigma), (N,): the global root (pelvis) position."""
    d = root_pos_w - ref_root_pos_w
    return kernel((d * d).sum(-1), sigma)


def root_ori(root_quat_w: Tensor, ref_root_quat_w: Tensor, sigma: float) -> Tensor:
    """exp(-angle(q^-1 q_ref)^2 / sigma), (N,): the full root orientation (yaw included)."""
    a = quat_geodesic_angle(root_quat_w, ref_root_quat_w)
    return kernel(a * a, sigma)


# ---------------------------------------------------------------------------------------
# (d) foot constraints


def update_air_time(air_time_s: Tensor, foot_contact: Tensor, dt_s: float) -> Tensor:
    """The air time buffer after one step, (N, F): t + dt in the air, 0 in contact."""
    return torch.where(foot_contact.bool(), torch.zeros_like(air_time_s), air_time_s + dt_s)


def feet_air_time(
    foot_contact: Tensor,
    air_time_s: Tensor,
    dt_s: float,
    cmd_lin_vel: Tensor,
    threshold_s: float,
    sigma_s: float,
    command_mps: float,
) -> Tensor:
    """sum_f I_step,f exp(clip(t_air,f - t_thr, -t_thr, 0) / sigma), (N,).

    I_step,f: foot f touches down now (in contact, with air time t_f > 0 in the buffer before
    this step's `update_air_time`) while the commanded speed exceeds `command_mps`; its
    step's air time is t_f + dt. 1 for a swing of at least t_thr, less for shorter ones.
    foot_contact (N, F) bool; air_time_s (N, F) s; cmd_lin_vel (N, 2)."""
    touch = foot_contact.bool() & (air_time_s > 0.0)
    t_air = air_time_s + dt_s
    r = torch.exp(torch.clamp(t_air - threshold_s, min=-threshold_s, max=0.0) / sigma_s)
    moving = torch.linalg.vector_norm(cmd_lin_vel, dim=-1) > command_mps
    return (r * touch.to(r.dtype)).sum(-1) * moving.to(r.dtype)


def feet_slip(foot_lin_vel_w: Tensor, foot_contact: Tensor) -> Tensor:
    """-sum_f ||v_f,xy|| I_ground,f, (N,). foot_lin_vel_w (N, F, 3); foot_contact (N, F)."""
    return -(_safe_norm(foot_lin_vel_w[..., :2]) * foot_contact.to(foot_lin_vel_w.dtype)).sum(-1)


def feet_contact(foot_contact: Tensor, ref_foot_contact: Tensor, sigma: float) -> Tensor:
    """exp(-||I_real - I_ref||^2 / sigma), (N,). (N, F) bool / {0, 1}."""
    d = foot_contact.float() - ref_foot_contact.float()
    return kernel((d * d).sum(-1), sigma)


def feet_air_lift(foot_height_m: Tensor, ref_foot_contact: Tensor, min_height_m: float) -> Tensor:
    """-sum_f (h_f < h_min) I_swing,f, (N,): a foot that should swing (not in contact in
    the reference) is below h_min over the terrain. foot_height_m (N, F) m."""
    low = (foot_height_m < min_height_m).to(foot_height_m.dtype)
    return -(low * (1.0 - ref_foot_contact.to(low.dtype))).sum(-1)


def impact_force(foot_force_w: Tensor, weight_n: float | Tensor, threshold_bw: float) -> Tensor:
    """-sum_f F_impact,f^2, (N,): F_impact = max(||F_f|| / (m g) - threshold, 0), the foot
    contact force beyond `threshold_bw` body weights. foot_force_w (N, F, 3) N; weight_n
    (N,) or scalar m g."""
    w = torch.as_tensor(weight_n, dtype=foot_force_w.dtype, device=foot_force_w.device)
    w = w.reshape(-1, 1) if w.ndim else w
    excess = torch.clamp(_safe_norm(foot_force_w) / w - threshold_bw, min=0.0)
    return -(excess * excess).sum(-1)


# ---------------------------------------------------------------------------------------
# (e) regularization


def action_rate(action: Tensor, last_action: Tensor) -> Tensor:
    """-||a_t - a_{t-1}||^2, (N,). (N, A)."""
    d = action - last_action
    return -(d * d).sum(-1)


def joint_vel_l2(qd: Tensor) -> Tensor:
    """-||qdot||^2, (N,). (N, J) rad/s."""
    return -(qd * qd).sum(-1)


def soft_limits(lower: Tensor, upper: Tensor, fraction: float) -> tuple[Tensor, Tensor]:
    """The central `fraction` of [lower, upper]."""
    mid, half = 0.5 * (lower + upper), 0.5 * fraction * (upper - lower)
    return mid - half, mid + half


def joint_limits(q: Tensor, lower: Tensor, upper: Tensor) -> Tensor:
    """-sum_j clip(q - q_hi, 0, inf) + clip(q_lo - q, 0, inf), (N,) rad. lower / upper
    (J,) or (N, J): the (soft) limits."""
    return -(torch.clamp(q - upper, min=0.0) + torch.clamp(lower - q, min=0.0)).sum(-1)


def torque_limits(tau_pd: Tensor, tau_limit: Tensor) -> Tensor:
    """-sum_j clip(|tau_j| - tau_lim_j, 0, inf), (N,) N m. tau_pd (N, J): the PD torque
    k_p (q_target - q) - k_d qdot *before* the actuator clips it to +-tau_lim (J,)."""
    return -torch.clamp(tau_pd.abs() - tau_limit, min=0.0).sum(-1)


def survival(terminated: Tensor) -> Tensor:
    """1.0 while the episode goes on (not terminated this step), (N,)."""
    return (~terminated.bool()).to(torch.get_default_dtype())


# ---------------------------------------------------------------------------------------
# declaration, weights, sum

#: Every term of `tab:rewards`: name -> (function, table section, table weight).
REWARD_TERMS: dict[str, tuple[object, str, float]] = {
    "lin_vel": (lin_vel, "a", 1.0),
    "yaw_vel": (yaw_vel, "a", 1.0),
    "object_pos": (object_pos, "b", 1.0),
    "object_ori": (object_ori, "b", 1.0),
    "phase_contact": (phase_contact, "b", 1.0),
    "joint_pos": (joint_pos, "c", 0.3),
    "joint_vel": (joint_vel, "c", 0.3),
    "upper_body_pos": (upper_body_pos, "c", 0.5),
    "lower_body_pos": (lower_body_pos, "c", 0.5),
    "root_pos": (root_pos, "c", 0.5),
    "root_ori": (root_ori, "c", 0.5),
    "feet_air_time": (feet_air_time, "d", 0.5),
    "feet_slip": (feet_slip, "d", 0.5),
    "feet_contact": (feet_contact, "d", 0.5),
    "feet_air_lift": (feet_air_lift, "d", 0.5),
    "impact_force": (impact_force, "d", 1.0),
    "action_rate": (action_rate, "e", 0.1),
    "joint_vel_l2": (joint_vel_l2, "e", 5e-4),
    "joint_limits": (joint_limits, "e", 10.0),
    "torque_limits": (torque_limits, "e", 0.01),
    "survival": (survival, "e", 1.0),
}
SECTIONS = {
    "a": "decoupled command tracking",
    "b": "object interaction",
    "c": "motion imitation prior (relaxed)",
    "d": "foot constraints",
    "e": "regularization",
}


@dataclasses.dataclass(frozen=True)
class RewardWeights:
    """One weight per term of `tab:rewards` (magnitudes: penalty terms carry their sign).
    The defaults are the table's (= stage 2); `stage_weights(1)` is the teacher's set."""

    lin_vel: float = 1.0
    """Linear velocity command tracking (a)."""
    yaw_vel: float = 1.0
    """Yaw velocity command tracking (a)."""
    object_pos: float = 1.0
    """Global object position (b)."""
    object_ori: float = 1.0
    """Global object orientation (b)."""
    phase_contact: float = 1.0
    """Contact of the reference's effectors, gated by c_t (b)."""
    joint_pos: float = 0.3
    """Joint position prior (c)."""
    joint_vel: float = 0.3
    """Joint velocity prior (c)."""
    upper_body_pos: float = 0.5
    """Upper-body position prior (c)."""
    lower_body_pos: float = 0.5
    """Lower-body position prior (c)."""
    root_pos: float = 0.5
    """Root position prior (c)."""
    root_ori: float = 0.5
    """Root orientation prior (c)."""
    feet_air_time: float = 0.5
    """Swing duration (d)."""
    feet_slip: float = 0.5
    """Sliding of grounded feet (d)."""
    feet_contact: float = 0.5
    """Foot contacts vs the reference's (d)."""
    feet_air_lift: float = 0.5
    """Swing feet too low (d)."""
    impact_force: float = 1.0
    """Foot impact force (d)."""
    action_rate: float = 0.1
    """Action change (e)."""
    joint_vel_l2: float = 5e-4
    """Joint speed (e)."""
    joint_limits: float = 10.0
    """Joint positions beyond the soft limits (e)."""
    torque_limits: float = 0.01
    """PD torque beyond the effort limits (e)."""
    survival: float = 1.0
    """Constant while alive (e)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, float | int) and v >= 0):
                raise ConfigError(
                    f"reward weight '{f.name}' must be a magnitude >= 0 (penalty terms carry "
                    f"their sign), got {v!r}"
                )


#: Stage 1 (teacher) raises the relaxed imitation terms (c) to this weight.
STAGE1_IMITATION_WEIGHT = 1.0


def stage_weights(stage: int) -> RewardWeights:
    """The weight set of a training stage: 2 = `tab:rewards` as printed; 1 = the same with the
    motion imitation terms (c) at `STAGE1_IMITATION_WEIGHT` (dense tracking)."""
    if stage == 2:
        return RewardWeights()
    if stage == 1:
        return RewardWeights(
            **{k: STAGE1_IMITATION_WEIGHT for k, (_, sec, _) in REWARD_TERMS.items() if sec == "c"}
        )
    raise ConfigError(f"stage must be 1 or 2, got {stage!r}")


def compute_rewards(
    terms: dict[str, Tensor], weights: RewardWeights
) -> tuple[Tensor, dict[str, Tensor]]:
    """(total (N,), {name: w_name * r_name (N,)}) of computed terms (any subset of
    `REWARD_TERMS`); total is exactly the sum of the weighted terms, in the order given."""
    if not terms:
        raise ConfigError("compute_rewards: expected at least one term, got none")
    weighted: dict[str, Tensor] = {}
    total: Tensor | None = None
    n: int | None = None
    for name, value in terms.items():
        if name not in REWARD_TERMS:
            raise ConfigError(
                f"unknown reward term '{name}'; valid terms: {', '.join(REWARD_TERMS)}"
            )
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


def compute_rewards_stacked(
    terms: dict[str, Tensor], weights: RewardWeights
) -> tuple[Tensor, dict[str, Tensor]]:
    """`compute_rewards` in a few torch ops: the terms stacked (T, N), weighted by one
    multiply, summed by one reduction (the same values up to float rounding of the sum).
    The weighted dict's values are rows of one (T, N) tensor."""
    names = tuple(terms)
    w = weight_vector(weights, names)
    values = torch.stack([terms[k] for k in names])
    weighted = values * w.to(dtype=values.dtype, device=values.device)[:, None]
    return weighted.sum(0), dict(zip(names, weighted.unbind(0), strict=True))


_WEIGHT_VECTORS: dict[tuple, Tensor] = {}


def term_names(with_object: bool = True) -> tuple[str, ...]:
    """The reward terms a task computes, in `REWARD_TERMS` order: the object-interaction
    terms (section b) only where there is an object."""
    return tuple(k for k, (_, sec, _) in REWARD_TERMS.items() if with_object or sec != "b")


def weight_vector(weights: RewardWeights, names: tuple[str, ...]) -> Tensor:
    """(T,) the weights of terms `names` (cached: do not modify it)."""
    key = (weights, names)
    if key not in _WEIGHT_VECTORS:
        bad = [k for k in names if k not in REWARD_TERMS]
        if bad or not names:
            raise ConfigError(
                f"unknown reward terms {bad} (or none given); valid terms: {', '.join(REWARD_TERMS)}"
            )
        _WEIGHT_VECTORS[key] = torch.tensor([float(getattr(weights, k)) for k in names])
    return _WEIGHT_VECTORS[key]


def reward_table(weights: RewardWeights, params: RewardParams) -> dict[str, dict]:
    """{term: {"weight", "paper_weight", "section", "params"}} for `vaic sim config`."""
    used = {
        "lin_vel": ["sigma_lin_vel"],
        "yaw_vel": ["sigma_yaw_vel"],
        "object_pos": ["sigma_pos"],
        "object_ori": ["sigma_ori"],
        "phase_contact": ["sigma_contact_pos", "contact_force_n"],
        "joint_pos": ["sigma_joint_pos"],
        "joint_vel": ["sigma_joint_vel"],
        "upper_body_pos": ["sigma_pos"],
        "lower_body_pos": ["sigma_pos"],
        "root_pos": ["sigma_pos"],
        "root_ori": ["sigma_ori"],
        "feet_air_time": ["air_time_threshold_s", "sigma_air_time", "air_time_command_mps"],
        "feet_slip": ["foot_contact_force_n"],
        "feet_contact": ["sigma_feet_contact", "foot_contact_force_n"],
        "feet_air_lift": ["foot_lift_min_m"],
        "impact_force": ["impact_force_bw"],
        "joint_limits": ["soft_joint_limit"],
    }
    return {
        name: {
            "weight": float(getattr(weights, name)),
            "paper_weight": paper,
            "section": SECTIONS[sec],
            "params": {k: float(getattr(params, k)) for k in used.get(name, [])},
        }
        for name, (_, sec, paper) in REWARD_TERMS.items()
    }
