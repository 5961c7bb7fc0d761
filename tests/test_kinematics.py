"""Batched kinematics against MuJoCo, and its Jacobians against finite differences."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hoidata.kinematics import KinematicTree, mat_log, rotvec_to_mat
from hoidata.robot import load_robot
from hoidata.segments import closest_points_segments


@pytest.fixture(scope="module")
def g1():
    model, info = load_robot()
    return model, info, KinematicTree.from_model(model, info.body_names)


def _random_qpos(model, info, t: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = np.tile(model.qpos0, (t, 1))
    q[:, 0:3] = rng.normal(size=(t, 3))
    quat = rng.normal(size=(t, 4))
    q[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    q[:, 7:] = rng.uniform(info.joint_range[:, 0], info.joint_range[:, 1], size=(t, 29))
    return q


def test_forward_matches_mujoco(g1):
    model, info, tree = g1
    q = _random_qpos(model, info, 12, 0)
    kin = tree.forward(q)
    data = mujoco.MjData(model)
    for t in range(len(q)):
        data.qpos[:] = q[t]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(kin.xpos[t], data.xpos[1:], atol=1e-12)
        np.testing.assert_allclose(kin.xmat[t], data.xmat[1:].reshape(-1, 3, 3), atol=1e-12)
        for j in range(tree.num_joints):
            np.testing.assert_allclose(kin.joint_anchor_w[t, j], data.xanchor[j + 1], atol=1e-12)
            np.testing.assert_allclose(kin.joint_axis_w[t, j], data.xaxis[j + 1], atol=1e-12)


def test_point_and_angular_jacobians_by_finite_differences(g1):
    model, info, tree = g1
    q = _random_qpos(model, info, 5, 1)
    kin = tree.forward(q)
    bodies = np.array([3, 12, 20, 29])
    local = np.array([[0.1, 0.0, 0.0], [0.0, 0.05, -0.02], [0.02, 0.01, 0.03], [0.0, 0.0, 0.0]])
    pw = kin.points_w(bodies, local)
    jac = tree.point_jacobian(kin, pw, bodies)
    ang = tree.angular_jacobian(kin, 20)
    eps = 1e-6
    for a in range(tree.nv):
        dq = np.zeros((len(q), tree.nv))
        dq[:, a] = eps
        kin2 = tree.forward(tree.integrate(q, dq))
        fd = (kin2.points_w(bodies, local) - pw) / eps
        np.testing.assert_allclose(jac[..., a], fd, atol=2e-5)
        fd_ang = mat_log(kin2.xmat[:, 20] @ np.swapaxes(kin.xmat[:, 20], -1, -2)) / eps
        np.testing.assert_allclose(ang[..., a], fd_ang, atol=2e-5)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_rotvec_exp_log_round_trip(v):
    v = np.array(v)
    if np.linalg.norm(v) > np.pi - 1e-3:
        v = v / np.linalg.norm(v) * (np.pi - 1e-3)
    np.testing.assert_allclose(mat_log(rotvec_to_mat(v)), v, atol=1e-8)


def test_segments_closest_points_against_sampling():
    rng = np.random.default_rng(3)
    p1, q1, p2, q2 = rng.normal(size=(4, 300, 3))
    q2[:20] = p2[:20]  # some segments are points (spheres)
    q1[10:30] = p1[10:30]
    c1, c2 = closest_points_segments(p1, q1, p2, q2)
    d = np.linalg.norm(c1 - c2, axis=-1)
    s = np.linspace(0.0, 1.0, 101)
    a = p1[:, None] + (q1 - p1)[:, None] * s[None, :, None]
    b = p2[:, None] + (q2 - p2)[:, None] * s[None, :, None]
    sampled = np.linalg.norm(a[:, :, None] - b[:, None], axis=-1).min(axis=(1, 2))
    assert (d <= sampled + 1e-12).all()
    assert (sampled - d).max() < 0.02  # the sampling grid's resolution


def test_compiled_forward_and_integrate_match_numpy(g1):
    model, info, tree = g1
    q = _random_qpos(model, info, 9, 3)
    kin, ref = tree.forward(q), tree.forward_numpy(q)
    for name in ("xpos", "xmat", "joint_anchor_w", "joint_axis_w"):
        np.testing.assert_allclose(getattr(kin, name), getattr(ref, name), atol=1e-12)
    dq = np.random.default_rng(4).normal(scale=0.3, size=(len(q), tree.nv))
    dq[0] = 0.0  # a zero step keeps the pose
    np.testing.assert_allclose(tree.integrate(q, dq), tree.integrate_numpy(q, dq), atol=1e-12)
