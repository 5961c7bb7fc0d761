"""A standing controller: PD-held joints with an ankle strategy that keeps the centre of mass
over the feet.

The G1's PD gains (`sim.actuation`) are soft: holding a pose with PD alone, the robot is an
inverted pendulum about its ankles with more gravitational stiffness than the ankles have,
and it falls in under 2 s (docs/sim.md). A person (or a policy) stands with an *ankle
strategy*: when the centre of mass drifts forward of the feet, the ankles push it back.
`StandingController` does exactly that on top of the PD hold, at the policy rate:

    q_target = q_stand + [dtheta_pitch on both ankle pitches, dtheta_roll on both rolls,
                          -k_hip pitch_pelvis on both hip pitches, k_waist pitch_torso on
                          the waist pitch]
    dtheta_pitch = k_p (x_com - x_feet - x_offset) + k_d xdot_com   (heading frame, rad)
    dtheta_roll  = -(k_p (y_com - y_feet) + k_d ydot_com)

(the hip and waist terms keep pelvis and torso upright: without them the soft waist
folds onto its limit and the robot stands bent over)
with the centre of mass that of the robot's bodies (from their poses and the model's masses). Everything else
is the PD of the joint actuators. It is a policy like any other: `actions(state)` gives
the (N, 23) residuals of the task's action space, so `vaic sim rollout --policy stand`
and the tests use it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from hoidata.errors import ConfigError
from hoidata.rotations_torch import projected_gravity, quat_apply, quat_apply_inverse, yaw_quat
from sim.scene import FOOT_BODIES
from sim.state import SimState

#: Height of the ankle-roll frame above the sole with the foot flat, m (the G1's foot
#: collision capsules: radius 0.01 at z = -0.025).
ANKLE_ABOVE_SOLE_M = 0.035


@dataclasses.dataclass(frozen=True)
class StandingConfig:
    """Gains of the ankle strategy."""

    k_p: float = 20.0
    """Ankle target shift per metre of centre-of-mass offset from the feet, rad/m."""
    k_d: float = 2.0
    """Ankle target shift per m/s of centre-of-mass velocity, rad s/m."""
    x_offset_m: float = 0.03
    """Where over the feet to hold the centre of mass: this far ahead of the ankles, m
    (the middle of the G1's sole is ahead of its ankle)."""
    max_shift_rad: float = 0.8
    """Clamp of the ankle target shift, rad."""
    k_hip: float = 3.0
    """Hip pitch target shift per radian of pelvis pitch (keeps the pelvis upright), rad/rad."""
    k_waist: float = 3.0
    """Waist pitch target shift per radian of torso pitch (keeps the torso upright), rad/rad."""


class StandingController:
    """Stand at `stand_joint_pos` (J,) with the ankle strategy (module doc)."""

    def __init__(
        self,
        joint_names: Sequence[str],
        action_joint_ids: Sequence[int],
        body_names: Sequence[str],
        body_mass_kg: Sequence[float],
        body_com_b_m: np.ndarray,
        robot_body_ids: Sequence[int],
        stand_joint_pos: np.ndarray | Tensor | None = None,
        cfg: StandingConfig = StandingConfig(),
    ) -> None:
        """body_mass_kg (B,) the masses of the backend's bodies (B axis), body_com_b_m
        (B, 3) their centres of mass in the body frames (MuJoCo's `body_ipos`),
        robot_body_ids indices into that axis of the robot's bodies (the object's are
        left out)."""
        names = list(joint_names)
        try:
            self._pitch = [names.index(f"{s}_ankle_pitch_joint") for s in ("left", "right")]
            self._roll = [names.index(f"{s}_ankle_roll_joint") for s in ("left", "right")]
            self._feet = [list(body_names).index(b) for b in FOOT_BODIES]
            self._hip = [names.index(f"{s}_hip_pitch_joint") for s in ("left", "right")]
            self._waist = names.index("waist_pitch_joint")
            self._torso = list(body_names).index("torso_link")
        except ValueError as exc:
            raise ConfigError(
                f"the standing controller needs the G1's ankles and feet: {exc}"
            ) from None
        self.cfg = cfg
        self._act = torch.as_tensor(list(action_joint_ids), dtype=torch.long)
        q = torch.zeros(len(names)) if stand_joint_pos is None else torch.as_tensor(stand_joint_pos)
        if q.shape != (len(names),):
            raise ConfigError(
                f"stand_joint_pos must have shape ({len(names)},), got {tuple(q.shape)}"
            )
        self.stand_joint_pos = q.float()
        ids = torch.as_tensor(list(robot_body_ids), dtype=torch.long)
        mass = torch.as_tensor(np.asarray(body_mass_kg, dtype=np.float64))[ids].float()
        self._bodies = ids
        self._com_b = torch.as_tensor(np.asarray(body_com_b_m, dtype=np.float64))[ids].float()
        self._w = mass / mass.sum()

    @classmethod
    def for_backend(cls, backend, stand_joint_pos=None, cfg: StandingConfig = StandingConfig()):
        """A controller for a backend's robot (`CpuBackend` or `WarpBackend`)."""
        scene = backend.scene
        m = scene.model
        return cls(
            backend.joint_names,
            scene.action_joint_ids,
            backend.body_names,
            m.body_mass[1:],
            m.body_ipos[1:],
            [int(b) - 1 for b in scene.robot_body_ids],
            stand_joint_pos,
            cfg,
        )

    def joint_targets(self, state: SimState) -> Tensor:
        """(N, J) absolute joint targets for the state."""
        cfg = self.cfg
        dev, dt = state.body_pos_w.device, state.body_pos_w.dtype
        w = self._w.to(dev, dt)
        bodies = self._bodies.to(dev)
        quat = state.body_quat_w[:, bodies]
        com_b = self._com_b.to(dev, dt).expand(quat.shape[:-1] + (3,))
        com_w = state.body_pos_w[:, bodies] + quat_apply(quat, com_b)
        com = (com_w * w[None, :, None]).sum(1)
        com_v = (state.body_lin_vel_w[:, bodies] * w[None, :, None]).sum(1)
        feet = state.body_pos_w[:, self._feet].mean(1)
        heading = yaw_quat(state.body_quat_w[:, 0])
        err = quat_apply_inverse(heading, com - feet)
        vel = quat_apply_inverse(heading, com_v)
        pitch = cfg.k_p * (err[:, 0] - cfg.x_offset_m) + cfg.k_d * vel[:, 0]
        roll = -(cfg.k_p * err[:, 1] + cfg.k_d * vel[:, 1])
        pitch = pitch.clamp(-cfg.max_shift_rad, cfg.max_shift_rad)
        roll = roll.clamp(-cfg.max_shift_rad, cfg.max_shift_rad)
        q = self.stand_joint_pos.to(dev, dt).expand(state.joint_pos.shape[0], -1).clone()
        q[:, self._pitch] += pitch[:, None]
        q[:, self._roll] += roll[:, None]
        q[:, self._hip] -= cfg.k_hip * _pitch(state.body_quat_w[:, 0])[:, None]
        q[:, self._waist] += cfg.k_waist * _pitch(state.body_quat_w[:, self._torso])
        return q

    def actions(self, state: SimState) -> Tensor:
        """(N, A) residual actions of the task's action space: q_target - q on the action
        joints."""
        q = self.joint_targets(state)
        act = self._act.to(q.device)
        return q[:, act] - state.joint_pos[:, act]


def _pitch(quat_w: Tensor) -> Tensor:
    """(N,) pitch of frames (N, 4) from their gravity direction, rad (nose up positive)."""
    g = projected_gravity(quat_w)
    return torch.atan2(-g[:, 0], -g[:, 2])


def standing_qpos(
    model, joint_qpos_adr: np.ndarray, joint_pos: np.ndarray, body: str = FOOT_BODIES[0]
) -> np.ndarray:
    """(nq,) qpos0 with the joints at `joint_pos` and the pelvis lowered or raised so that the
    foot `body` (flat) touches the floor."""
    import mujoco

    qpos = model.qpos0.copy()
    qpos[joint_qpos_adr] = joint_pos
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    qpos[2] -= data.xpos[model.body(body).id][2] - ANKLE_ABOVE_SOLE_M
    return qpos
