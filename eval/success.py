"""Success of an episode (the paper's SR): the robot "maintains dynamic balance, executes the
decoupled command (v_t, c_t), and avoids losing control of the object".

The paper gives no thresholds; each is a typed setting of `SuccessConfig` with its source
(docs/eval.md lists them). An episode is successful when none of the failures below holds:

- `fell`: the episode ended by the task's fall termination (pelvis height error > 0.25 m or
  roll/pitch error > 1.0 rad to the reference: sim.terminations, docs/task.md);
- `terminated`: it ended by another termination of the env;
- `object lost`: it ended by the task's object-lost termination (while c = 1 the object more
  than 0.3 m from the reference's, both in their root frames);
- `velocity command`: the mean planar velocity error to the command v_t (heading frame) over
  the episode exceeds `max_lin_vel_error_mps`, or the mean yaw-rate error exceeds
  `max_yaw_rate_error_radps`;
- `interaction`: at some step with c_t = 1 the object is more than `max_effector_object_m`
  from where the reference has it relative to the hands (the midpoint of the two wrist
  links, in the root frame): the object did not stay with the effectors.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class SuccessConfig:
    """Thresholds of a successful episode."""

    max_lin_vel_error_mps: float = 0.3
    """Mean ||v_xy - v_cmd_xy|| over the episode, m/s, heading frame. Source: the commands are
    quantized to 0.2 m/s (docs/commands.md), so a tracker that holds the command's bin is
    within 0.2 * sqrt(2) / 2 = 0.14 m/s of the command; 0.3 m/s allows one bin of lag plus it."""
    max_yaw_rate_error_radps: float = 0.5
    """Mean |w_z - v_yaw_cmd| over the episode, rad/s. Source: 2.5 quantization bins (0.2 rad/s)."""
    max_effector_object_m: float = 0.2
    """Largest error of the object's position relative to the hands' midpoint (root frame)
    while c = 1, m. Source: below the task's object-lost distance (0.3 m, sim.terminations),
    about a hand's span on the paper's boxes."""
    min_contact_steps: int = 1
    """Steps with c = 1 needed for the interaction test to apply (none: it passes)."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _yaw(quat_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = (quat_wxyz[..., i] for i in range(4))
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _rotate_inverse(quat_wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    """q^-1 v for unit quaternions wxyz (..., 4), vectors (..., 3)."""
    w = quat_wxyz[..., :1]
    u = -quat_wxyz[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def velocity_command_errors(
    root_quat_w: np.ndarray,
    root_lin_vel_w: np.ndarray,
    root_ang_vel_w: np.ndarray,
    command_v: np.ndarray,
) -> tuple[float, float]:
    """(mean planar velocity error m/s, mean yaw-rate error rad/s) of T steps against the
    commands v_t = [v_x, v_y, v_yaw] (T, 3) in the heading frame (yaw of the root)."""
    yaw = _yaw(root_quat_w)
    c, s = np.cos(yaw), np.sin(yaw)
    vx, vy = root_lin_vel_w[:, 0], root_lin_vel_w[:, 1]
    v_heading = np.stack([c * vx + s * vy, -s * vx + c * vy], -1)
    lin = np.linalg.norm(v_heading - command_v[:, :2], axis=-1).mean()
    yaw_rate = np.abs(root_ang_vel_w[:, 2] - command_v[:, 2]).mean()
    return float(lin), float(yaw_rate)


def effector_object_error(
    root_pos_w: np.ndarray,
    root_quat_w: np.ndarray,
    hands_pos_w: np.ndarray,
    object_pos_w: np.ndarray,
    ref_root_pos_w: np.ndarray,
    ref_root_quat_w: np.ndarray,
    ref_hands_pos_w: np.ndarray,
    ref_object_pos_w: np.ndarray,
) -> np.ndarray:
    """(T,) ||(o - h)_sim - (o - h)_ref|| with h the hands' midpoint (T, 2, 3), both in their
    root frames, m."""
    rel = _rotate_inverse(root_quat_w, object_pos_w - hands_pos_w.mean(-2))
    rel_ref = _rotate_inverse(ref_root_quat_w, ref_object_pos_w - ref_hands_pos_w.mean(-2))
    return np.linalg.norm(rel - rel_ref, axis=-1)


def judge(
    ended_by: str,
    sim: dict,
    ref: dict,
    cfg: SuccessConfig = SuccessConfig(),
) -> tuple[bool, list[str], dict[str, float | None]]:
    """(success, failures, the measured quantities) of one episode. `ended_by`: 'fell',
    'object lost', 'clip end' or 'step limit'; `sim`, `ref`: the episode's arrays over its T
    steps (`root_*`, `hands_pos_w` (T, 2, 3), `object_pos_w` or None); `ref` also holds
    `command_v` (T, 3) and `contact_phase` (T,)."""
    failures: list[str] = []
    if ended_by == "fell":
        failures.append("fell")
    if ended_by == "object lost":
        failures.append("object lost")
    if ended_by == "terminated":
        failures.append("terminated")
    lin, yaw = velocity_command_errors(
        sim["root_quat_w"], sim["root_lin_vel_w"], sim["root_ang_vel_w"], ref["command_v"]
    )
    if lin > cfg.max_lin_vel_error_mps or yaw > cfg.max_yaw_rate_error_radps:
        failures.append("velocity command")
    effector = None
    contact = np.asarray(ref["contact_phase"]) > 0.5
    if sim.get("object_pos_w") is not None and int(contact.sum()) >= cfg.min_contact_steps:
        err = effector_object_error(
            sim["root_pos_w"],
            sim["root_quat_w"],
            sim["hands_pos_w"],
            sim["object_pos_w"],
            ref["root_pos_w"],
            ref["root_quat_w"],
            ref["hands_pos_w"],
            ref["object_pos_w"],
        )[contact]
        effector = float(err.max()) if err.size else None
        if effector is not None and effector > cfg.max_effector_object_m:
            failures.append("interaction")
    measured = {
        "lin_vel_command_error_mps": lin,
        "yaw_rate_command_error_radps": yaw,
        "max_effector_object_error_m": effector,
    }
    return not failures, failures, measured
