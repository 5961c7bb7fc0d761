"""The paper's metrics (eval.metrics), success (eval.success) and aggregation against
hand-computed cases and invariances."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from eval.aggregate import aggregate, aggregate_by_category, format_pm, format_sr, mean_std
from eval.metrics import (
    METRIC_KEYS,
    acceleration_error,
    episode_metrics,
    finite_difference,
    orientation_error,
    position_error,
)
from eval.success import SuccessConfig, judge, velocity_command_errors

DT = 1.0 / 50.0


def _random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def _quat_mul(a, b):
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        -1,
    )


def _trajectory(rng, t=40):
    p = np.cumsum(rng.normal(scale=0.01, size=(t, 3)), 0)
    q = _random_quats(rng, t)
    v = rng.normal(size=(t, 3))
    w = rng.normal(size=(t, 3))
    d = {"root_pos_w": p, "root_quat_w": q, "root_lin_vel_w": v, "root_ang_vel_w": w}
    d.update({k.replace("root", "object"): x + 1.0 for k, x in d.items()})
    return d


def test_constant_offset_gives_its_length():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(30, 3))
    offset = np.array([0.3, -0.4, 0.0])  # |offset| = 0.5
    np.testing.assert_allclose(position_error(p + offset, p), 0.5, atol=1e-12)


def test_constant_rotation_gives_its_angle_for_any_reference():
    rng = np.random.default_rng(1)
    q_ref = _random_quats(rng, 50)
    for angle in (1e-6, 0.1, 1.0, 3.0):
        r = _axis_angle([1.0, 2.0, -0.5], angle)
        q = _quat_mul(q_ref, np.broadcast_to(r, q_ref.shape))
        np.testing.assert_allclose(orientation_error(q, q_ref), angle, atol=1e-9, rtol=1e-9)


def test_orientation_error_is_the_papers_arccos_formula():
    rng = np.random.default_rng(2)
    q, q_ref = _random_quats(rng, 200), _random_quats(rng, 200)
    paper = 2 * np.arccos(np.clip(np.abs((q * q_ref).sum(-1)), 0, 1))
    np.testing.assert_allclose(orientation_error(q, q_ref), paper, atol=1e-7)


def test_known_acceleration_is_recovered_exactly():
    # v(t) = v0 + a t: every finite difference gives a; a reference at rest gives |a|
    t = np.arange(25)[:, None] * DT
    a = np.array([1.0, -2.0, 2.0])  # |a| = 3
    v = np.array([0.5, 0.0, 0.1]) + a * t
    np.testing.assert_allclose(finite_difference(v, DT), np.broadcast_to(a, v.shape), atol=1e-9)
    np.testing.assert_allclose(acceleration_error(v, np.zeros_like(v), DT), 3.0, atol=1e-9)
    # the same operator on both: the same velocity plus a constant has zero error
    np.testing.assert_allclose(acceleration_error(v + 7.0, v, DT), 0.0, atol=1e-9)


def test_finite_difference_matches_numpy_gradient_and_a_quadratic():
    rng = np.random.default_rng(3)
    v = rng.normal(size=(17, 3))
    np.testing.assert_allclose(finite_difference(v, DT), np.gradient(v, DT, axis=0), atol=1e-9)
    # v = t^2: central differences are exact inside (2 t), one-sided at the ends
    t = np.arange(10) * DT
    v2 = np.stack([t**2] * 3, -1)
    fd = finite_difference(v2, DT)
    np.testing.assert_allclose(fd[1:-1, 0], 2 * t[1:-1], atol=1e-9)
    with pytest.raises(ValueError):
        finite_difference(v[:1], DT)


def test_same_trajectory_gives_zero_and_sign_flip_changes_nothing():
    rng = np.random.default_rng(4)
    d = _trajectory(rng)
    m = episode_metrics(d, d)
    assert set(m) == set(METRIC_KEYS)
    for k in METRIC_KEYS:
        assert m[k] == pytest.approx(0.0, abs=1e-6), k
    other = _trajectory(np.random.default_rng(5))
    flipped = dict(other, root_quat_w=-other["root_quat_w"], object_quat_w=-other["object_quat_w"])
    a, b = episode_metrics(other, d), episode_metrics(flipped, d)
    for k in METRIC_KEYS:
        assert a[k] == pytest.approx(b[k], abs=1e-12), k
    # the flipped sign alone: still zero orientation error
    self_flip = episode_metrics(dict(d, root_quat_w=-d["root_quat_w"]), d)
    assert self_flip["E_roe"] == pytest.approx(0.0, abs=1e-6)


def test_episode_metrics_hand_computed_means():
    t = 20
    zeros = np.zeros((t, 3))
    ident = np.tile([1.0, 0, 0, 0], (t, 1))
    ref = {
        "root_pos_w": zeros,
        "root_quat_w": ident,
        "root_lin_vel_w": zeros,
        "root_ang_vel_w": zeros,
    }
    steps = np.arange(t)[:, None] * DT
    sim = {
        "root_pos_w": zeros + [0.0, 0.0, 0.2],  # 0.2 m
        "root_quat_w": np.tile(_axis_angle([0, 0, 1], 0.4), (t, 1)),  # 0.4 rad
        "root_lin_vel_w": zeros + [0.6, 0.8, 0.0] + np.array([0.0, 0.0, 5.0]) * steps,
        "root_ang_vel_w": zeros + [0.0, 0.0, 1.5],
    }
    m = episode_metrics(sim, ref, DT)
    assert m["E_rpe"] == pytest.approx(0.2)
    assert m["E_roe"] == pytest.approx(0.4)
    assert m["E_rave"] == pytest.approx(1.5)
    assert m["E_rae"] == pytest.approx(5.0)  # a known constant acceleration
    expected_rve = np.linalg.norm(np.array([0.6, 0.8, 0.0]) + [0, 0, 5.0] * steps, axis=-1).mean()
    assert m["E_rve"] == pytest.approx(expected_rve)
    # no object: object metrics are None; one step: no acceleration
    assert all(m[k] is None for k in METRIC_KEYS[5:])
    one = episode_metrics({k: v[:1] for k, v in sim.items()}, {k: v[:1] for k, v in ref.items()})
    assert one["E_rae"] is None and one["E_rpe"] == pytest.approx(0.2)


def test_numpy_and_torch_agree():
    rng = np.random.default_rng(6)
    a, b = rng.normal(size=(2, 12, 3)), rng.normal(size=(2, 12, 3))
    qa, qb = _random_quats(rng, 24).reshape(2, 12, 4), _random_quats(rng, 24).reshape(2, 12, 4)
    for f, x, y in (
        (position_error, a, b),
        (orientation_error, qa, qb),
        (acceleration_error, a, b),
    ):
        out_np = f(x, y)
        out_t = f(torch.from_numpy(x), torch.from_numpy(y))
        assert isinstance(out_np, np.ndarray) and isinstance(out_t, torch.Tensor)
        np.testing.assert_allclose(out_t.numpy(), out_np, atol=1e-12)
        assert out_np.shape == (2, 12)


def test_velocity_command_errors_in_the_heading_frame():
    t = 10
    yaw = 0.7
    q = np.tile(_axis_angle([0, 0, 1], yaw), (t, 1))
    # moving 0.5 m/s forward in the heading frame and turning at 0.2 rad/s, as commanded
    v_w = np.tile([0.5 * math.cos(yaw), 0.5 * math.sin(yaw), 0.0], (t, 1))
    w_w = np.tile([0.0, 0.0, 0.2], (t, 1))
    cmd = np.tile([0.5, 0.0, 0.2], (t, 1))
    lin, yaw_err = velocity_command_errors(q, v_w, w_w, cmd)
    assert lin == pytest.approx(0.0, abs=1e-12) and yaw_err == pytest.approx(0.0, abs=1e-12)
    lin, _ = velocity_command_errors(q, v_w, w_w, np.tile([0.0, 0.0, 0.2], (t, 1)))
    assert lin == pytest.approx(0.5)


def _judge_case(obj_offset=0.0, cmd=(0.0, 0.0, 0.0), ended="clip end", contact=1.0):
    t = 10
    ident = np.tile([1.0, 0, 0, 0], (t, 1))
    z = np.zeros((t, 3))
    hands = np.tile([[0.3, 0.2, 1.0], [0.3, -0.2, 1.0]], (t, 1, 1))
    obj = np.tile([0.4, 0.0, 1.0], (t, 1))
    base = {"root_pos_w": z, "root_quat_w": ident, "root_lin_vel_w": z, "root_ang_vel_w": z,
            "hands_pos_w": hands, "object_pos_w": obj}  # fmt: skip
    sim = dict(base, object_pos_w=obj + [obj_offset, 0, 0])
    ref = dict(base, command_v=np.tile(cmd, (t, 1)), contact_phase=np.full(t, contact))
    return judge(ended, sim, ref, SuccessConfig())


def test_success_and_each_failure():
    ok, failures, measured = _judge_case()
    assert ok and failures == [] and measured["max_effector_object_error_m"] == pytest.approx(0)
    assert _judge_case(ended="fell")[1] == ["fell"]
    assert _judge_case(ended="object lost")[1] == ["object lost"]
    assert _judge_case(ended="terminated")[1] == ["terminated"]
    assert _judge_case(ended="step limit")[0]
    assert _judge_case(cmd=(1.0, 0.0, 0.0))[1] == ["velocity command"]  # stood still
    assert _judge_case(cmd=(0.0, 0.0, 1.0))[1] == ["velocity command"]
    assert _judge_case(obj_offset=0.25)[1] == ["interaction"]  # > 0.2 m from the hands
    assert _judge_case(obj_offset=0.15)[0]
    # outside the contact phase the object may be anywhere
    assert _judge_case(obj_offset=1.0, contact=0.0)[0]


def test_aggregate_mean_std_and_the_papers_format():
    rows = [
        {"category": "box", "success": True, **dict.fromkeys(METRIC_KEYS, 0.5)},
        {"category": "box", "success": False, **dict.fromkeys(METRIC_KEYS, 0.9)},
        {"category": "box", "success": True, **dict.fromkeys(METRIC_KEYS, 0.4), "E_ope": None},
    ]
    agg = aggregate(rows)
    assert agg["episodes"] == 3 and agg["successes"] == 2 and agg["SR"] == pytest.approx(2 / 3)
    m = agg["metrics"]["E_rpe"]
    assert m["mean"] == pytest.approx(0.6) and m["n"] == 3
    assert m["std"] == pytest.approx(np.std([0.5, 0.9, 0.4]))
    assert agg["metrics"]["E_ope"]["n"] == 2  # None is left out, not counted as zero
    assert format_pm(0.5912, 0.2249) == "0.59^{±0.22}"
    assert format_pm(None, None) == "-"
    assert format_sr(2 / 3) == "66.7%"
    assert mean_std([]) == {"mean": None, "std": None, "n": 0}
    by = aggregate_by_category(rows + [{**rows[0], "category": "cart"}])
    assert set(by) == {"box", "cart", "all"} and by["all"]["episodes"] == 4
