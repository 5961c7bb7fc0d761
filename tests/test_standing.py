"""A PD-held G1 stands: the joints' PD (MuJoCo position actuators, mjlab gains) holds the
pose and the ankle strategy of `sim.standing` keeps the centre of mass over the feet."""

from __future__ import annotations

import numpy as np
import pytest

from hoidata.errors import ConfigError
from hoidata.rotations_torch import tilt_angle
from sim.cpu_backend import CpuBackend
from sim.standing import StandingConfig, StandingController, standing_qpos


def _stand(backend, controller, seconds, push_at=None, push=None):
    steps = int(round(seconds / backend.step_dt_s))
    heights = []
    for k in range(steps):
        if push_at is not None and k == push_at:
            backend.apply_push(np.arange(backend.num_envs), push)
        backend.step(controller.actions(backend.state()).numpy())
        heights.append(backend.qpos[:, 2])
    return np.array(heights)


def test_pd_held_robot_stands_ten_seconds_and_takes_a_push():
    b = CpuBackend(3)
    try:
        c = StandingController.for_backend(b)
        q0 = standing_qpos(b.model, b.scene.joint_qpos_adr, np.zeros(29))
        b.reset(qpos=q0)
        start = b.state()
        # env 0 unpushed; envs 1, 2 pushed forward by 0.3 m/s and sideways by 0.2 m/s after 2 s
        push = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.0, 0.2, 0.0]])
        z = _stand(b, c, 10.0, push_at=100, push=push)
        s = b.state()
        assert np.all(z > q0[2] - 0.03), z.min(axis=0)  # never sags more than 3 cm
        assert (tilt_angle(s.body_quat_w[:, 0], start.body_quat_w[:, 0]) < 0.1).all()
        drift = np.linalg.norm(b.qpos[:, :2] - q0[:2], axis=1)
        assert np.all(drift < 0.1), drift
        # the feet stay where they were
        feet = [b.body_index("left_ankle_roll_link"), b.body_index("right_ankle_roll_link")]
        moved = (s.body_pos_w[:, feet] - start.body_pos_w[:, feet]).norm(dim=-1)
        assert (moved < 0.05).all(), moved
    finally:
        b.close()


def test_without_the_ankle_strategy_the_soft_pd_falls():
    b = CpuBackend(1)
    try:
        c = StandingController.for_backend(b, cfg=StandingConfig(k_p=0.0, k_d=0.0, x_offset_m=0.0))
        b.reset(qpos=standing_qpos(b.model, b.scene.joint_qpos_adr, np.zeros(29)))
        z = _stand(b, c, 3.0)
        assert z[-1, 0] < 0.4  # down (docs/sim.md: the ankles are softer than the pendulum)
    finally:
        b.close()


def test_standing_controller_checks_its_pose():
    b = CpuBackend(1)
    try:
        with pytest.raises(ConfigError, match=r"shape \(29,\)"):
            StandingController.for_backend(b, stand_joint_pos=np.zeros(23))
    finally:
        b.close()
