"""PD gains, armature and limits of the G1's 29 joints, from the motors' reflected inertia.

The motors, their armature and effort limits are `hoidata.motors`' table (mjlab's Unitree
G1 constants, with their source; the quality report needs the limits too).

Gains follow mjlab: a second-order joint with natural frequency f = 10 Hz and damping
ratio zeta = 2 about the reflected inertia (the armature):

    k_p = armature * (2 pi f)^2,    k_d = 2 zeta armature (2 pi f).

The PD law is tau = clip(k_p (q_target - q) - k_d qdot, -effort, effort).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from hoidata.errors import ConfigError
from hoidata.motors import (  # noqa: F401  (re-exported)
    G1_JOINT_MOTORS,
    MOTOR_4010,
    MOTOR_5020,
    MOTOR_7520_14,
    MOTOR_7520_22,
    Motor,
    g1_motor,
)

NATURAL_FREQ_HZ = 10.0
DAMPING_RATIO = 2.0
OMEGA = 2.0 * math.pi * NATURAL_FREQ_HZ


def pd_gains(armature: float) -> tuple[float, float]:
    """(k_p, k_d) for a joint of reflected inertia `armature` (10 Hz, damping ratio 2)."""
    return armature * OMEGA**2, 2.0 * DAMPING_RATIO * armature * OMEGA


@dataclasses.dataclass(frozen=True)
class JointActuation:
    """Actuation of one joint."""

    name: str
    motor: str
    """Motor type, e.g. '7520_22'; 'ankle' joints: '5020x2'."""
    armature: float
    """kg m^2 (motor armature times the number of motors)."""
    stiffness: float
    """k_p, N m / rad."""
    damping: float
    """k_d, N m s / rad."""
    effort_limit: float
    """N m."""
    velocity_limit: float
    """rad/s (documented; not enforced by the simulation)."""


def joint_actuation(name: str) -> JointActuation:
    """The actuation of one G1 joint by its name."""
    known = g1_motor(name)
    if known is None:
        raise ConfigError(f"no G1 motor known for joint '{name}'")
    motor, count = known
    armature = motor.armature * count
    kp, kd = pd_gains(armature)
    return JointActuation(
        name=name,
        motor=motor.name if count == 1 else f"{motor.name}x{count}",
        armature=armature,
        stiffness=kp,
        damping=kd,
        effort_limit=motor.effort_limit * count,
        velocity_limit=motor.velocity_limit,
    )


@dataclasses.dataclass(frozen=True)
class ActuationTable:
    """Actuation of a robot's joints, in model (qpos) order."""

    joints: tuple[JointActuation, ...]

    @classmethod
    def for_joints(cls, joint_names: Sequence[str]) -> ActuationTable:
        """The table for these joint names (model order, free joint excluded)."""
        return cls(tuple(joint_actuation(n) for n in joint_names))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    def __len__(self) -> int:
        return len(self.joints)

    def __getitem__(self, name: str) -> JointActuation:
        for j in self.joints:
            if j.name == name:
                return j
        raise ConfigError(
            f"no joint '{name}' in the actuation table; joints: {', '.join(self.names)}"
        )

    def _array(self, field: str) -> np.ndarray:
        return np.array([getattr(j, field) for j in self.joints], dtype=np.float64)

    @property
    def armature(self) -> np.ndarray:
        """(J,) kg m^2."""
        return self._array("armature")

    @property
    def stiffness(self) -> np.ndarray:
        """(J,) k_p."""
        return self._array("stiffness")

    @property
    def damping(self) -> np.ndarray:
        """(J,) k_d."""
        return self._array("damping")

    @property
    def effort_limit(self) -> np.ndarray:
        """(J,) N m."""
        return self._array("effort_limit")

    @property
    def velocity_limit(self) -> np.ndarray:
        """(J,) rad/s."""
        return self._array("velocity_limit")

    def torque(self, q_target: np.ndarray, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """The PD law tau = clip(k_p (q_target - q) - k_d qd, +-effort); arrays (..., J)."""
        tau = self.stiffness * (q_target - q) - self.damping * qd
        return np.clip(tau, -self.effort_limit, self.effort_limit)

    def markdown(self) -> str:
        """The table as Markdown (docs/sim.md)."""
        rows = [
            "| joint | motor | armature (kg m^2) | k_p (N m/rad) | k_d (N m s/rad) "
            "| effort (N m) | velocity (rad/s) |",
            "|---|---|---|---|---|---|---|",
        ]
        for j in self.joints:
            rows.append(
                f"| {j.name} | {j.motor} | {j.armature:.9g} | {j.stiffness:.3f} "
                f"| {j.damping:.3f} | {j.effort_limit:g} | {j.velocity_limit:g} |"
            )
        return "\n".join(rows)
