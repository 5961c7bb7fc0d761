"""The G1's motors and the torque limit of each joint.

The numbers are mjlab's Unitree G1 constants (`mjlab/asset_zoo/robots/unitree_g1/
g1_constants.py`, the same values BeyondMimic uses); vaic does not depend on mjlab, the
values are written here with that source:

| motor   | armature (kg m^2) | effort (N m) | velocity (rad/s) |
|---------|-------------------|--------------|------------------|
| 5020    | 0.003609725       | 25           | 37               |
| 7520-14 | 0.010177520       | 88           | 32               |
| 7520-22 | 0.025101925       | 139          | 20               |
| 4010    | 0.00425           | 5            | 22               |

Ankles and the waist roll/pitch are driven by two 5020 motors through a linkage; mjlab
models each such joint as one actuator with twice the armature and twice the effort.

The menagerie's `g1_mjlab.xml` has no actuators (so no force ranges): `joint_effort_limits`
takes a joint's limit from the MJCF where it has one (`actuatorfrcrange` on the joint, or an
actuator's `forcerange` times its gear) and from this table otherwise.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence

import mujoco
import numpy as np

from hoidata.errors import RobotError


@dataclasses.dataclass(frozen=True)
class Motor:
    """A Unitree motor type (per joint: `count` motors through a linkage)."""

    name: str
    armature: float
    """Reflected rotor inertia at the joint, kg m^2."""
    effort_limit: float
    """N m."""
    velocity_limit: float
    """rad/s."""


MOTOR_5020 = Motor("5020", 0.003609725, 25.0, 37.0)
MOTOR_7520_14 = Motor("7520_14", 0.010177520, 88.0, 32.0)
MOTOR_7520_22 = Motor("7520_22", 0.025101925, 139.0, 20.0)
MOTOR_4010 = Motor("4010", 0.00425, 5.0, 22.0)

# (pattern on the joint name, motor, number of motors per joint); first match wins.
G1_JOINT_MOTORS: tuple[tuple[str, Motor, int], ...] = (
    (r"_hip_pitch_joint$", MOTOR_7520_14, 1),
    (r"_hip_yaw_joint$", MOTOR_7520_14, 1),
    (r"_hip_roll_joint$", MOTOR_7520_22, 1),
    (r"_knee_joint$", MOTOR_7520_22, 1),
    (r"_ankle_(pitch|roll)_joint$", MOTOR_5020, 2),
    (r"^waist_yaw_joint$", MOTOR_7520_14, 1),
    (r"^waist_(roll|pitch)_joint$", MOTOR_5020, 2),
    (r"_shoulder_(pitch|roll|yaw)_joint$", MOTOR_5020, 1),
    (r"_elbow_joint$", MOTOR_5020, 1),
    (r"_wrist_roll_joint$", MOTOR_5020, 1),
    (r"_wrist_(pitch|yaw)_joint$", MOTOR_4010, 1),
)


def g1_motor(name: str) -> tuple[Motor, int] | None:
    """(motor, motors per joint) of a G1 joint by its name; None if no pattern matches."""
    for pattern, motor, count in G1_JOINT_MOTORS:
        if re.search(pattern, name):
            return motor, count
    return None


def joint_effort_limits(model: mujoco.MjModel, joint_names: Sequence[str]) -> np.ndarray:
    """(J,) torque limit (N m; N for slide joints) of each named 1-DoF joint: the MJCF's
    own (joint `actuatorfrcrange`, else the largest `forcerange * gear` of an actuator on
    the joint), else the G1 motor table by the joint's name. RobotError naming the joint
    when neither knows it."""
    out = np.empty(len(joint_names))
    # each force-limited joint actuator's limit at its joint: forcerange * gear
    on_joint = (model.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT) & (
        model.actuator_forcelimited != 0
    )
    act_joint = model.actuator_trnid[:, 0]
    act_limit = np.max(np.abs(model.actuator_forcerange), axis=1) * np.abs(
        model.actuator_gear[:, 0]
    )
    for k, name in enumerate(joint_names):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j < 0:
            raise RobotError(f"the robot has no joint '{name}'", field="joint_names")
        limit = np.inf
        if model.jnt_actfrclimited[j]:
            limit = float(np.max(np.abs(model.jnt_actfrcrange[j])))
        else:
            mine = on_joint & (act_joint == j)
            if mine.any():
                limit = float(act_limit[mine].max())
        if not np.isfinite(limit):
            known = g1_motor(name)
            if known is None:
                raise RobotError(
                    f"no torque limit for joint '{name}': the MJCF gives none (actuatorfrcrange "
                    "or an actuator's forcerange) and it is not a G1 joint",
                    field="joint_names",
                )
            limit = known[0].effort_limit * known[1]
        out[k] = limit
    return out
