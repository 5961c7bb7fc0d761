"""Reward terms (sim/rewards.py): maxima, monotonicity, shapes, gating, invariances, signs."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from hoidata.errors import ConfigError
from hoidata.rotations_torch import quat_apply, quat_mul
from sim import rewards as R

N = 5
D = torch.float64


def _rand(*shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, generator=g, dtype=D)


def _rand_quat(n, seed=0):
    q = _rand(n, 4, seed=seed)
    return q / q.norm(dim=-1, keepdim=True)


def _yaw_quat(yaw):
    yaw = torch.as_tensor(yaw, dtype=D)
    z = torch.zeros_like(yaw)
    return torch.stack([torch.cos(yaw / 2), z, z, torch.sin(yaw / 2)], dim=-1)


def _axis_quat(axis, angle):
    axis = torch.as_tensor(axis, dtype=D)
    axis = axis / axis.norm()
    angle = torch.as_tensor(angle, dtype=D)
    return torch.cat([torch.cos(angle / 2)[..., None], torch.sin(angle / 2)[..., None] * axis], -1)


def _rotz(v, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    out = v.clone()
    out[..., 0] = c * v[..., 0] - s * v[..., 1]
    out[..., 1] = s * v[..., 0] + c * v[..., 1]
    return out


def _assert_decreasing(values):
    vals = torch.stack(values)
    assert torch.all(vals[1:] < vals[:-1]), vals


# ---------------------------------------------------------------------------------------
# Command tracking


def test_track_lin_vel_xy_max_shape_and_monotonic():
    q = _rand_quat(N)
    v_w = _rand(N, 3)
    cmd = R.heading_lin_vel_xy(v_w, q)
    r = R.track_lin_vel_xy(v_w, q, cmd)
    assert r.shape == (N,)
    torch.testing.assert_close(r, torch.ones(N, dtype=D))
    _assert_decreasing([R.track_lin_vel_xy(v_w, q, cmd + e) for e in (0.0, 0.1, 0.3, 1.0)])


def test_heading_velocity_frame():
    # Facing +y (yaw 90 deg) and moving along +y is forward; along -x is leftward.
    q = _yaw_quat(torch.full((2,), math.pi / 2, dtype=D))
    v = torch.tensor([[0.0, 1.0, 0.3], [-1.0, 0.0, 0.0]], dtype=D)
    torch.testing.assert_close(
        R.heading_lin_vel_xy(v, q), torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=D)
    )
    # A pitched root keeps its heading.
    q_pitch = quat_mul(_yaw_quat(torch.tensor(0.7)), _axis_quat([0, 1, 0], 0.4))[None]
    v = _rotz(torch.tensor([[1.0, 0.0, 0.0]], dtype=D), 0.7)
    torch.testing.assert_close(
        R.heading_lin_vel_xy(v, q_pitch), torch.tensor([[1.0, 0.0]], dtype=D)
    )


@settings(max_examples=25, deadline=None)
@given(yaw=st.floats(-math.pi, math.pi), seed=st.integers(0, 1000))
def test_track_lin_vel_xy_global_yaw_invariance(yaw, seed):
    q = _rand_quat(N, seed)
    v_w = _rand(N, 3, seed=seed + 1)
    cmd = _rand(N, 2, seed=seed + 2)
    r0 = R.track_lin_vel_xy(v_w, q, cmd)
    q_rot = quat_mul(_yaw_quat(torch.full((N,), yaw, dtype=D)), q)
    r1 = R.track_lin_vel_xy(_rotz(v_w, yaw), q_rot, cmd)
    torch.testing.assert_close(r0, r1)


def test_track_yaw_rate():
    w = _rand(N, 3)
    r = R.track_yaw_rate(w, w[:, 2])
    assert r.shape == (N,)
    torch.testing.assert_close(r, torch.ones(N, dtype=D))
    _assert_decreasing([R.track_yaw_rate(w, w[:, 2] + e) for e in (0.0, 0.2, 0.5)])
    # Roll/pitch rates do not matter.
    w2 = w.clone()
    w2[:, :2] += 3.0
    torch.testing.assert_close(R.track_yaw_rate(w2, w[:, 2]), r)


# ---------------------------------------------------------------------------------------
# Object tracking


def test_object_pos_tracking():
    root_pos, q = _rand(N, 3), _rand_quat(N)
    ref_b = _rand(N, 3, seed=3)
    # Place the object at the reference in the root frame: p_w = p_root + R p_b.
    obj = root_pos + quat_apply(q, ref_b)
    r = R.object_pos_tracking(root_pos, q, obj, ref_b)
    assert r.shape == (N,)
    torch.testing.assert_close(r, torch.ones(N, dtype=D))
    dx = torch.tensor([1.0, 0.0, 0.0], dtype=D)
    _assert_decreasing(
        [R.object_pos_tracking(root_pos, q, obj + e * dx, ref_b) for e in (0, 0.05, 0.2)]
    )
    # A rigid motion of root and object together changes nothing.
    g = _yaw_quat(torch.full((N,), 1.1, dtype=D))
    r2 = R.object_pos_tracking(
        quat_apply(g, root_pos) + 2.0, quat_mul(g, q), quat_apply(g, obj) + 2.0, ref_b
    )
    torch.testing.assert_close(r2, r)


def test_object_ori_tracking_and_geodesic_angle():
    q = _rand_quat(N)
    r = R.object_ori_tracking(q, q)
    assert r.shape == (N,)
    torch.testing.assert_close(r, torch.ones(N, dtype=D))
    torch.testing.assert_close(R.object_ori_tracking(q, -q), r)  # double cover
    angles = [0.0, 0.2, 0.8, 2.0, 3.0]
    vals = []
    for a in angles:
        dq = _axis_quat([1.0, 2.0, -0.5], torch.full((N,), a, dtype=D))
        q2 = quat_mul(q, dq)
        torch.testing.assert_close(R.quat_geodesic_angle(q, q2), torch.full((N,), a, dtype=D))
        vals.append(R.object_ori_tracking(q, q2))
    _assert_decreasing(vals)


# ---------------------------------------------------------------------------------------
# Contact


def test_contact_proximity_gating_and_max():
    hands = _rand(N, 2, 3)
    c = torch.tensor([1.0, 0.0, 1.0, 0.0, 1.0], dtype=D)
    r = R.contact_proximity(hands, hands, c)
    assert r.shape == (N,)
    torch.testing.assert_close(r, c)
    far = R.contact_proximity(hands, hands + 10.0, torch.ones(N, dtype=D))
    assert torch.all(far < 1e-6)
    off = R.contact_proximity(hands, hands + _rand(N, 2, 3, seed=1), torch.zeros(N, dtype=D))
    assert torch.all(off == 0.0)
    _assert_decreasing(
        [R.contact_proximity(hands, hands + e, torch.ones(N, dtype=D)) for e in (0.0, 0.03, 0.1)]
    )
    # bool phase works as float
    torch.testing.assert_close(R.contact_proximity(hands, hands, c.bool()), c)


def test_contact_outside_phase():
    contact = torch.tensor([[1, 0], [1, 1], [0, 0], [1, 1], [1, 0]], dtype=torch.bool)
    c = torch.tensor([0, 0, 0, 1, 1], dtype=D)
    p = R.contact_outside_phase(contact, c)
    assert p.shape == (N,)
    torch.testing.assert_close(p, torch.tensor([0.5, 1.0, 0.0, 0.0, 0.0], dtype=p.dtype))
    assert torch.all(R.RewardWeights().contact_outside_phase * p <= 0)


# ---------------------------------------------------------------------------------------
# Priors


def test_joint_pos_prior():
    q = _rand(N, 29)
    r = R.joint_pos_prior(q, q)
    assert r.shape == (N,)
    torch.testing.assert_close(r, torch.ones(N, dtype=D))
    _assert_decreasing([R.joint_pos_prior(q + e, q) for e in (0.0, 0.1, 0.5)])
    # Loose: 0.1 rad on every joint keeps most of the reward.
    assert torch.all(R.joint_pos_prior(q + 0.1, q) > 0.95)


def test_root_height_prior():
    p = _rand(N, 3)
    r = R.root_height_prior(p, p[:, 2])
    assert r.shape == (N,)
    torch.testing.assert_close(r, torch.ones(N, dtype=D))
    _assert_decreasing([R.root_height_prior(p, p[:, 2] + e) for e in (0.0, 0.05, 0.2)])


def test_root_roll_pitch_prior_ignores_yaw():
    q = _rand_quat(N)
    r = R.root_roll_pitch_prior(q, q)
    assert r.shape == (N,)
    torch.testing.assert_close(r, torch.ones(N, dtype=D))
    # A heading change (yaw about world z, left-multiplied) of either changes nothing.
    yq = _yaw_quat(torch.full((N,), 2.0, dtype=D))
    torch.testing.assert_close(R.root_roll_pitch_prior(quat_mul(yq, q), q), r)
    torch.testing.assert_close(
        R.root_roll_pitch_prior(q, quat_mul(_yaw_quat(torch.full((N,), -0.7, dtype=D)), q)), r
    )
    up = _yaw_quat(torch.zeros(N))
    _assert_decreasing(
        [
            R.root_roll_pitch_prior(_axis_quat([1, 1, 0], torch.full((N,), a, dtype=D)), up)
            for a in (0.0, 0.1, 0.4, 1.0)
        ]
    )


# ---------------------------------------------------------------------------------------
# Feet


def test_update_air_time():
    t = torch.tensor([[0.0, 0.3]], dtype=D)
    contact = torch.tensor([[False, True]])
    torch.testing.assert_close(
        R.update_air_time(t, contact, 0.02), torch.tensor([[0.02, 0.0]], dtype=D)
    )


def test_feet_air_time():
    dt = 0.02
    cmd = torch.tensor([[0.5, 0.0]] * 3, dtype=D)
    contact = torch.tensor([[True, False], [True, True], [False, False]])
    air = torch.tensor([[0.6, 0.3], [0.0, 0.0], [0.8, 0.8]], dtype=D)
    r = R.feet_air_time(contact, air, dt, cmd, min_air_time_s=0.4)
    assert r.shape == (3,)
    # Env 0: first contact of foot 0 after 0.6 + dt s; env 1 already standing; env 2 in the air.
    torch.testing.assert_close(r, torch.tensor([0.6 + dt - 0.4, 0.0, 0.0], dtype=D))
    # Short steps are penalized, longer steps rewarded more.
    vals = [
        R.feet_air_time(contact[:1], torch.tensor([[t, 0.0]], dtype=D), dt, cmd[:1])
        for t in (0.1, 0.4, 0.8)
    ]
    assert vals[0] < 0 < vals[1] < vals[2]
    # Standing command: zero.
    assert torch.all(R.feet_air_time(contact, air, dt, torch.zeros(3, 2, dtype=D)) == 0)


def test_foot_slip():
    v = _rand(N, 2, 3)
    contact = torch.tensor([[True, False]] * N)
    p = R.foot_slip(v, contact)
    assert p.shape == (N,)
    torch.testing.assert_close(p, (v[:, 0, :2] ** 2).sum(-1))
    # Vertical speed and feet in the air do not count.
    v2 = v.clone()
    v2[..., 2] += 5.0
    v2[:, 1] += 3.0
    torch.testing.assert_close(R.foot_slip(v2, contact), p)
    assert torch.all(R.foot_slip(torch.zeros(N, 2, 3, dtype=D), contact) == 0)
    assert torch.all(R.RewardWeights().foot_slip * p <= 0)


def test_foot_orientation():
    flat = _yaw_quat(_rand(N, 2))  # flat soles at any yaw
    torch.testing.assert_close(R.foot_orientation(flat), torch.zeros(N, dtype=D))
    vals = [
        R.foot_orientation(_axis_quat([1, 0, 0], torch.full((N, 2), a, dtype=D)))
        for a in (0.0, 0.1, 0.5)
    ]
    assert vals[0].shape == (N,)
    assert torch.all(vals[1] > vals[0]) and torch.all(vals[2] > vals[1])
    torch.testing.assert_close(vals[2], torch.full((N,), 2 * math.sin(0.5) ** 2, dtype=D))


# ---------------------------------------------------------------------------------------
# Regularization and survival


def test_regularization_terms():
    a, b = _rand(N, 23), _rand(N, 23, seed=1)
    torch.testing.assert_close(R.action_rate(a, b), ((a - b) ** 2).sum(-1))
    assert torch.all(R.action_rate(a, a) == 0)
    tau = _rand(N, 29)
    torch.testing.assert_close(R.joint_torques(tau), (tau**2).sum(-1))
    torch.testing.assert_close(R.joint_acc(tau), (tau**2).sum(-1))
    w = R.RewardWeights()
    for weight, p in (
        (w.action_rate, R.action_rate(a, b)),
        (w.joint_torques, R.joint_torques(tau)),
        (w.joint_acc, R.joint_acc(tau)),
    ):
        assert p.shape == (N,)
        assert torch.all(weight * p <= 0)


def test_joint_limits():
    lower = torch.tensor([-1.0, 0.0], dtype=D)
    upper = torch.tensor([1.0, 2.0], dtype=D)
    # soft range at 0.9: [-0.9, 0.9] and [0.1, 1.9]
    q = torch.tensor([[0.0, 1.0], [0.95, 1.0], [-1.2, 0.0], [0.9, 1.9]], dtype=D)
    p = R.joint_limits(q, lower, upper, soft_fraction=0.9)
    torch.testing.assert_close(p, torch.tensor([0.0, 0.05, 0.3 + 0.1, 0.0], dtype=D))
    vals = [
        R.joint_limits(torch.tensor([[x, 1.0]], dtype=D), lower, upper) for x in (0.9, 1.0, 1.3)
    ]
    assert vals[0] == 0 and vals[0] < vals[1] < vals[2]
    assert torch.all(R.RewardWeights().joint_limits * p <= 0)


def test_alive():
    term = torch.tensor([False, True, False])
    torch.testing.assert_close(R.alive(term), torch.tensor([1.0, 0.0, 1.0]))


# ---------------------------------------------------------------------------------------
# Gradients


def test_finite_gradients_at_perfect_tracking_and_random():
    for exact in (True, False):
        q = _rand_quat(N).requires_grad_()
        q_ref = (q.detach() if exact else _rand_quat(N, seed=5)).clone().requires_grad_()
        v = _rand(N, 3).requires_grad_()
        cmd = _rand(N, 2, seed=2).requires_grad_()
        pos = _rand(N, 3, seed=3).requires_grad_()
        obj = _rand(N, 3, seed=4).requires_grad_()
        hands = _rand(N, 2, 3, seed=6).requires_grad_()
        ref_c = (hands.detach() if exact else _rand(N, 2, 3, seed=7)).clone().requires_grad_()
        jp = _rand(N, 29, seed=8).requires_grad_()
        total = (
            R.track_lin_vel_xy(v, q, cmd)
            + R.track_yaw_rate(v, cmd[:, 0])
            + R.object_pos_tracking(pos, q, obj, obj.detach())
            + R.object_ori_tracking(q, q_ref)
            + R.contact_proximity(hands, ref_c, torch.ones(N, dtype=D))
            + R.joint_pos_prior(jp, jp.detach())
            + R.root_height_prior(pos, pos[:, 2].detach())
            + R.root_roll_pitch_prior(q, q_ref)
            + R.foot_orientation(q[:, None])
            + R.joint_limits(jp, -torch.ones(29, dtype=D), torch.ones(29, dtype=D))
        ).sum()
        grads = torch.autograd.grad(total, [q, q_ref, v, cmd, pos, obj, hands, ref_c, jp])
        for g in grads:
            assert torch.all(torch.isfinite(g))


# ---------------------------------------------------------------------------------------
# Weights and the sum


def test_weights_cover_every_term_and_have_docs():
    names = [f.name for f in dataclasses.fields(R.RewardWeights)]
    assert names == list(R.TERMS)
    src = open(R.__file__).read()
    for name in names:
        assert '"""' in src.split(f"    {name}: float = ", 1)[1].splitlines()[1]


def test_penalty_weights_are_negative():
    w = R.RewardWeights()
    for name in (
        "contact_outside_phase",
        "foot_slip",
        "foot_orientation",
        "action_rate",
        "joint_torques",
        "joint_acc",
        "joint_limits",
    ):
        assert getattr(w, name) < 0


@settings(max_examples=20, deadline=None)
@given(
    ws=st.lists(st.floats(-10, 10, allow_nan=False), min_size=3, max_size=3),
    seed=st.integers(0, 1000),
)
def test_compute_rewards_sums_weighted_terms_exactly(ws, seed):
    weights = R.RewardWeights(track_lin_vel_xy=ws[0], foot_slip=ws[1], alive=ws[2])
    terms = {
        "track_lin_vel_xy": _rand(N, seed=seed),
        "foot_slip": _rand(N, seed=seed + 1).abs(),
        "alive": torch.ones(N, dtype=D),
    }
    total, per = R.compute_rewards(terms, weights)
    assert total.shape == (N,)
    assert set(per) == set(terms)
    for name, value in terms.items():
        assert torch.equal(per[name], getattr(weights, name) * value)
    expected = per["track_lin_vel_xy"] + per["foot_slip"] + per["alive"]
    assert torch.equal(total, expected)


def test_compute_rewards_errors():
    with pytest.raises(ConfigError, match="valid terms"):
        R.compute_rewards({"nope": torch.ones(N)})
    with pytest.raises(ConfigError, match="shape"):
        R.compute_rewards({"alive": torch.ones(N), "foot_slip": torch.ones(N + 1)})
    with pytest.raises(ConfigError, match="shape"):
        R.compute_rewards({"alive": torch.ones(N, 2)})
    with pytest.raises(ConfigError):
        R.compute_rewards({})
