"""Reward terms (sim/rewards.py) against hand computations of `tab:rewards` on known states."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from hoidata.errors import ConfigError
from sim import rewards as R

D = torch.float64
P = R.RewardParams()
#: tab:rewards as printed: term -> weight (penalties as magnitudes).
PAPER = {
    "lin_vel": 1.0,
    "yaw_vel": 1.0,
    "object_pos": 1.0,
    "object_ori": 1.0,
    "phase_contact": 1.0,
    "joint_pos": 0.3,
    "joint_vel": 0.3,
    "upper_body_pos": 0.5,
    "lower_body_pos": 0.5,
    "root_pos": 0.5,
    "root_ori": 0.5,
    "feet_air_time": 0.5,
    "feet_slip": 0.5,
    "feet_contact": 0.5,
    "feet_air_lift": 0.5,
    "impact_force": 1.0,
    "action_rate": 0.1,
    "joint_vel_l2": 5e-4,
    "joint_limits": 10.0,
    "torque_limits": 0.01,
    "survival": 1.0,
}


def t(x):
    return torch.tensor(x, dtype=D)


def _yaw_quat(yaw):
    return t([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def test_every_table_term_is_declared_once_with_the_table_weight():
    assert list(R.REWARD_TERMS) == list(PAPER)
    assert [f.name for f in dataclasses.fields(R.RewardWeights)] == list(PAPER)
    w2 = R.stage_weights(2)
    assert {k: getattr(w2, k) for k in PAPER} == PAPER
    w1 = R.stage_weights(1)
    for k, (_, section, paper) in R.REWARD_TERMS.items():
        assert paper == PAPER[k]
        # stage 1: the imitation prior (c) at full weight, everything else as the table
        assert getattr(w1, k) == (1.0 if section == "c" else PAPER[k])
    with pytest.raises(ConfigError):
        R.stage_weights(3)
    with pytest.raises(ConfigError, match="magnitude"):
        R.RewardWeights(action_rate=-0.1)


def test_command_tracking_by_hand():
    # heading 90 deg: world velocity (0, 1) is forward (1, 0) in the heading frame
    q = _yaw_quat(math.pi / 2)[None]
    v_w = t([0.0, 1.0, 0.0])[None]
    r = R.lin_vel(v_w, q, t([0.5, 0.2])[None], 0.25)
    assert float(r) == pytest.approx(math.exp(-(0.5**2 + 0.2**2) / 0.25))
    r = R.yaw_vel(t([0.0, 0.0, 0.7])[None], t(0.2)[None], 0.25)
    assert float(r) == pytest.approx(math.exp(-(0.5**2) / 0.25))


def test_object_terms_are_global_by_hand():
    p, p_ref = t([1.0, 2.0, 0.5])[None], t([1.1, 2.0, 0.3])[None]
    assert float(R.object_pos(p, p_ref, 0.09)) == pytest.approx(math.exp(-0.05 / 0.09))
    a = 0.3  # orientation error about z, global: a yaw of the object counts
    r = R.object_ori(_yaw_quat(0.0)[None], _yaw_quat(a)[None], 0.16)
    assert float(r) == pytest.approx(math.exp(-(a**2) / 0.16))
    assert float(R.object_ori(_yaw_quat(0.4)[None], -_yaw_quat(0.4)[None], 0.16)) == pytest.approx(
        1
    )


def test_phase_contact_by_hand():
    # two effectors in reference contact (hands), two not (feet)
    ind = t([1.0, 1.0, 0.0, 0.0])[None]
    pos = torch.zeros(1, 4, 3, dtype=D)
    target = torch.zeros(1, 4, 3, dtype=D)
    target[0, 0, 0] = 0.1  # left hand 10 cm off its contact point
    target[0, 2, 0] = 5.0  # a foot far off: not in contact in the reference, ignored
    force = torch.zeros(1, 4, 3, dtype=D)
    force[0, 0, 2] = 10.0
    force[0, 1, 1] = 20.0
    r_pos = [math.exp(-0.01 / P.sigma_contact_pos), 1.0]
    r_force = [1 - math.exp(-10.0 / P.contact_force_n), 1 - math.exp(-20.0 / P.contact_force_n)]
    expected = (r_pos[0] * r_force[0] + r_pos[1] * r_force[1]) / 2
    args = (ind, pos, target, force, P.sigma_contact_pos, P.contact_force_n)
    assert float(R.phase_contact(t(1.0)[None], *args)) == pytest.approx(expected)
    assert float(R.phase_contact(t(0.0)[None], *args)) == 0.0  # gated by c_t
    # feet on a skateboard: the same term with the feet in contact
    feet = t([0.0, 0.0, 1.0, 1.0])[None]
    f = torch.zeros(1, 4, 3, dtype=D)
    f[0, 2:, 2] = 1e4
    r = R.phase_contact(t(1.0)[None], feet, pos, torch.zeros_like(pos), f, 0.01, 10.0)
    assert float(r) == pytest.approx(1.0)
    # nobody in reference contact: 0, not NaN
    none = R.phase_contact(t(1.0)[None], torch.zeros(1, 4, dtype=D), *args[1:])
    assert float(none) == 0.0


def test_imitation_terms_by_hand():
    q, q_ref = torch.zeros(1, 29, dtype=D), torch.zeros(1, 29, dtype=D)
    q_ref[0, 3] = 0.5
    assert float(R.joint_pos(q, q_ref, 2.0)) == pytest.approx(math.exp(-0.25 / 2.0))
    assert float(R.joint_vel(q, 2 * q_ref, 29.0)) == pytest.approx(math.exp(-1.0 / 29.0))
    b = torch.zeros(1, 2, 3, dtype=D)
    b_ref = b.clone()
    b_ref[0, 0] = t([0.3, 0.0, 0.0])  # mean over 2 bodies of 0.09
    for fn in (R.upper_body_pos, R.lower_body_pos):
        assert float(fn(b, b_ref, 0.09)) == pytest.approx(math.exp(-0.045 / 0.09))
    p = t([0.0, 0.0, 0.8])[None]
    assert float(R.root_pos(p, p + t([0.1, 0.2, 0.0]), 0.09)) == pytest.approx(
        math.exp(-0.05 / 0.09)
    )
    # full orientation: yaw counts too (the table's theta_root (-) theta_ref)
    r = R.root_ori(_yaw_quat(0.0)[None], _yaw_quat(0.2)[None], 0.16)
    assert float(r) == pytest.approx(math.exp(-0.04 / 0.16))


def test_feet_terms_by_hand():
    contact = torch.tensor([[True, False]])
    air = t([0.3, 0.5])[None]  # left lands after 0.3 + dt, right still in the air
    cmd = t([0.5, 0.0])[None]
    r = R.feet_air_time(contact, air, 0.02, cmd, 0.4, 0.1, 0.1)
    assert float(r) == pytest.approx(math.exp((0.32 - 0.4) / 0.1))
    long = R.feet_air_time(contact, t([0.6, 0.0])[None], 0.02, cmd, 0.4, 0.1, 0.1)
    assert float(long) == pytest.approx(1.0)  # clipped at t_thr
    assert float(R.feet_air_time(contact, air, 0.02, t([0.0, 0.0])[None], 0.4, 0.1, 0.1)) == 0
    upd = R.update_air_time(air, contact, 0.02)
    assert upd.tolist() == [[0.0, pytest.approx(0.52)]]

    v = torch.zeros(1, 2, 3, dtype=D)
    v[0, 0] = t([0.3, 0.4, 9.0])  # grounded: |v_xy| = 0.5 (z ignored)
    v[0, 1] = t([1.0, 0.0, 0.0])  # in the air: ignored
    assert float(R.feet_slip(v, contact)) == pytest.approx(-0.5)

    real, ref = torch.tensor([[True, False]]), t([1.0, 1.0])[None]
    assert float(R.feet_contact(real, ref, 1.0)) == pytest.approx(math.exp(-1.0))

    h = t([0.02, 0.02])[None]  # both feet low; only the right one should swing
    assert float(R.feet_air_lift(h, t([1.0, 0.0])[None], 0.08)) == -1.0

    w = 350.0
    f = torch.zeros(1, 2, 3, dtype=D)
    f[0, 0, 2] = 2.0 * w  # 2 body weights on the left foot: 0.5 beyond 1.5
    f[0, 1, 2] = 1.0 * w
    assert float(R.impact_force(f, w, 1.5)) == pytest.approx(-0.25)


def test_regularization_by_hand():
    a, a_prev = t([1.0, -1.0, 0.0])[None], t([0.5, 0.0, 0.0])[None]
    assert float(R.action_rate(a, a_prev)) == pytest.approx(-(0.25 + 1.0))
    assert float(R.joint_vel_l2(t([1.0, 2.0])[None])) == pytest.approx(-5.0)
    lo, hi = R.soft_limits(t([-1.0, 0.0]), t([1.0, 2.0]), 0.9)
    assert lo.tolist() == pytest.approx([-0.9, 0.1]) and hi.tolist() == pytest.approx([0.9, 1.9])
    q = t([1.0, 0.0])[None]  # 0.1 beyond the first's soft upper, 0.1 below the second's lower
    assert float(R.joint_limits(q, lo, hi)) == pytest.approx(-0.2)
    # the PD torque before clipping: 30 N m against a 25 N m limit, -40 against 88
    tau = t([30.0, -40.0, -100.0])[None]
    lim = t([25.0, 88.0, 88.0])
    assert float(R.torque_limits(tau, lim)) == pytest.approx(-(5.0 + 12.0))
    assert R.survival(torch.tensor([False, True])).tolist() == [1.0, 0.0]


def test_torque_limit_sees_the_pd_torque_before_clipping():
    """The env's torque_limits term uses k_p (q_target - q) - k_d qdot, not the actuator's
    clipped force (which never exceeds the limit)."""
    from sim.actuation import ActuationTable

    act = ActuationTable.for_joints(["left_knee_joint", "left_ankle_pitch_joint"])
    kp, kd = torch.as_tensor(act.stiffness), torch.as_tensor(act.damping)
    q_target, q, qd = t([2.0, 2.0])[None], torch.zeros(1, 2, dtype=D), torch.zeros(1, 2, dtype=D)
    tau_pd = kp * (q_target - q) - kd * qd
    clipped = torch.as_tensor(act.torque(q_target.numpy(), q.numpy(), qd.numpy()))
    lim = torch.as_tensor(act.effort_limit)
    assert float(R.torque_limits(clipped, lim)) == 0.0
    expected = -float(torch.clamp(tau_pd.abs() - lim, min=0).sum())
    assert expected < 0
    assert float(R.torque_limits(tau_pd, lim)) == pytest.approx(expected)


def test_kernels_are_one_at_perfect_tracking_with_finite_gradients():
    x = torch.randn(3, 29, dtype=D, requires_grad=True)
    for fn, s in ((R.joint_pos, 2.0), (R.joint_vel, 29.0)):
        r = fn(x, x.detach(), s)
        assert torch.allclose(r, torch.ones(3, dtype=D))
        (g,) = torch.autograd.grad(r.sum(), x)
        assert torch.isfinite(g).all()
    q = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=D, requires_grad=True)
    r = R.root_ori(q, q.detach(), 0.16)
    (g,) = torch.autograd.grad(r.sum(), q)
    assert torch.isfinite(g).all() and float(r.detach()) == pytest.approx(1.0)


@settings(max_examples=20, deadline=None)
@given(st.lists(st.floats(0.0, 10.0), min_size=3, max_size=3), st.integers(0, 1000))
def test_compute_rewards_sums_weighted_terms_exactly(ws, seed):
    g = torch.Generator().manual_seed(seed)
    names = ["lin_vel", "action_rate", "survival"]
    weights = R.RewardWeights(**dict(zip(names, ws, strict=True)))
    terms = {k: torch.randn(4, generator=g, dtype=D) for k in names}
    total, weighted = R.compute_rewards(terms, weights)
    expected = sum(w * terms[k] for k, w in zip(names, ws, strict=True))
    torch.testing.assert_close(total, expected)
    assert set(weighted) == set(names)


def test_compute_rewards_errors_and_table():
    with pytest.raises(ConfigError, match="unknown reward term"):
        R.compute_rewards({"alive": torch.ones(2)}, R.RewardWeights())
    with pytest.raises(ConfigError, match="shape"):
        R.compute_rewards({"lin_vel": torch.ones(2, 1)}, R.RewardWeights())
    with pytest.raises(ConfigError):
        R.compute_rewards({}, R.RewardWeights())
    table = R.reward_table(R.stage_weights(2), P)
    assert {k: v["weight"] for k, v in table.items()} == PAPER
    assert table["lin_vel"]["params"] == {"sigma_lin_vel": 0.25}
    with pytest.raises(ConfigError):
        R.RewardParams(sigma_pos=0.0)
