"""Observation terms of the tracking task (`sim.observations`): each against a direct
computation with scipy rotations, and their invariances."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from hoidata.rotations_torch import quat_apply, quat_mul
from sim import observations as ob

N = 16


def _quat(n: int, seed: int) -> torch.Tensor:
    q = torch.randn(n, 4, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return q / q.norm(dim=-1, keepdim=True)


def _rot(q: torch.Tensor) -> Rotation:
    return Rotation.from_quat(q.reshape(-1, 4)[:, [1, 2, 3, 0]].numpy())


def _vec(*shape, seed: int = 0) -> torch.Tensor:
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def test_proprioception_layout_and_gravity():
    j = 29
    q, qd = _vec(N, j, seed=1), _vec(N, j, seed=2)
    default = _vec(j, seed=3)
    root = _quat(N, 4)
    out = ob.proprioception(q, qd, root, default)
    assert out.shape == (N, 2 * j + 3)
    torch.testing.assert_close(out[:, :j], q - default)
    torch.testing.assert_close(out[:, j : 2 * j], qd)
    expected = _rot(root).inv().apply([0.0, 0.0, -1.0])
    np.testing.assert_allclose(out[:, 2 * j :].numpy(), expected, atol=1e-12)


def test_velocities_in_the_root_frame():
    root = _quat(N, 5)
    lin, ang = _vec(N, 3, seed=6), _vec(N, 3, seed=7)
    out = ob.root_velocity_b(root, lin, ang)
    inv = _rot(root).inv()
    np.testing.assert_allclose(out[:, :3].numpy(), inv.apply(lin.numpy()), atol=1e-12)
    np.testing.assert_allclose(out[:, 3:].numpy(), inv.apply(ang.numpy()), atol=1e-12)
    b = 5
    blin, bang = _vec(N, b, 3, seed=8), _vec(N, b, 3, seed=9)
    body = ob.body_velocities_b(root, blin, bang).reshape(N, b, 6)
    for k in range(b):
        np.testing.assert_allclose(
            body[:, k, :3].numpy(), inv.apply(blin[:, k].numpy()), atol=1e-12
        )
        np.testing.assert_allclose(
            body[:, k, 3:].numpy(), inv.apply(bang[:, k].numpy()), atol=1e-12
        )


def test_object_state_is_invariant_to_moving_robot_and_object_together():
    root_p, root_q = _vec(N, 3, seed=10), _quat(N, 11)
    op, oq = _vec(N, 3, seed=12), _quat(N, 13)
    ov, ow = _vec(N, 3, seed=14), _vec(N, 3, seed=15)
    out = ob.object_state_b(root_p, root_q, op, oq, ov, ow)
    assert out.shape == (N, 15)
    # one rigid motion of the world (rotation g, translation t) applied to everything
    g, t = _quat(1, 16).expand(N, 4), _vec(1, 3, seed=17)
    moved = ob.object_state_b(
        quat_apply(g, root_p) + t,
        quat_mul(g, root_q),
        quat_apply(g, op) + t,
        quat_mul(g, oq),
        quat_apply(g, ov),
        quat_apply(g, ow),
    )
    torch.testing.assert_close(moved, out)
    # the position entry is the object's in the root frame
    expected = _rot(root_q).inv().apply((op - root_p).numpy())
    np.testing.assert_allclose(out[:, :3].numpy(), expected, atol=1e-12)
    # the 6D orientation is the first two columns of the relative rotation matrix
    rel = (_rot(root_q).inv() * _rot(oq)).as_matrix()
    np.testing.assert_allclose(
        out[:, 3:9].numpy(), np.concatenate([rel[:, :, 0], rel[:, :, 1]], 1), atol=1e-12
    )


def test_points_and_forces_in_the_root_frame():
    root_p, root_q = _vec(N, 3, seed=20), _quat(N, 21)
    pts = _vec(N, 7, 3, seed=22)
    out = ob.points_b(root_p, root_q, pts).reshape(N, 7, 3)
    inv = _rot(root_q).inv()
    for k in range(7):
        np.testing.assert_allclose(
            out[:, k].numpy(), inv.apply((pts[:, k] - root_p).numpy()), atol=1e-12
        )
    f = _vec(N, 2, 3, seed=23)
    fb = ob.forces_b(root_q, f).reshape(N, 2, 3)
    for k in range(2):  # axes only: no translation
        np.testing.assert_allclose(fb[:, k].numpy(), inv.apply(f[:, k].numpy()), atol=1e-12)


def test_uniform_noise_bounds_and_seed():
    x = torch.zeros(1000, 4)
    gen = torch.Generator().manual_seed(0)
    y = ob.uniform_noise(x, 0.015, gen)
    assert y.abs().max() <= 0.015 and y.abs().max() > 0.014
    assert abs(float(y.mean())) < 1e-3
    assert torch.equal(ob.uniform_noise(x, 0.015, torch.Generator().manual_seed(0)), y)
    assert ob.uniform_noise(x, 0.0, gen) is x
