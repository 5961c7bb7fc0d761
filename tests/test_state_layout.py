"""The packed state (`sim.state.StateLayout`, `Backend.packed_state`) and the small matmul
the compiled task uses (`hoidata.rotations_torch.small_matmul`)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hoidata.rotations_torch import small_matmul
from sim.cpu_backend import CpuBackend
from sim.state import StateLayout


@pytest.fixture(scope="module")
def stepped():
    b = CpuBackend(3, seed=0)
    rng = np.random.default_rng(3)
    for _ in range(6):  # falling and moving: nonzero velocities and contacts
        b.step(rng.normal(0.0, 0.3, (3, b.num_actions)))
    yield b
    b.close()


def test_cpu_packed_state_unpacks_to_the_backend_fields(stepped):
    b = stepped
    data, layout = b.packed_state()
    assert data.shape == (3, layout.width) and data.dtype == torch.float32
    s = layout.unpack(data)
    tol = {"rtol": 1e-5, "atol": 1e-5}
    np.testing.assert_allclose(s.qpos.numpy(), b.qpos, **tol)
    np.testing.assert_allclose(s.joint_pos.numpy(), b.joint_pos, **tol)
    np.testing.assert_allclose(s.joint_vel.numpy(), b.joint_vel, **tol)
    np.testing.assert_allclose(s.joint_targets.numpy(), b.joint_targets, **tol)
    np.testing.assert_allclose(s.body_pos_w.numpy(), b.body_pos_w, **tol)
    np.testing.assert_allclose(s.body_quat_w.numpy(), b.body_quat_w, **tol)
    np.testing.assert_allclose(s.body_ang_vel_w.numpy(), b.body_ang_vel_w, **tol)
    # computed in unpack from cvel and the subtree centres of mass (float32)
    np.testing.assert_allclose(s.body_lin_vel_w.numpy(), b.body_lin_vel_w, rtol=1e-4, atol=1e-4)
    assert np.abs(b.body_lin_vel_w).max() > 0.1  # (moving: the check is not of zeros)
    np.testing.assert_allclose(s.contact_force_w.numpy(), b.contact_force_w, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(s.time_s.numpy(), b.time_s, **tol)
    assert s.time_s.shape == (3,)
    # a fresh copy: a later step does not change it
    before = data.clone()
    b.step(np.zeros((3, b.num_actions)))
    assert torch.equal(data, before)


def test_generic_layout_packs_and_unpacks_any_state(stepped):
    s = stepped.state()
    layout = StateLayout.of(s)
    data = layout.pack(s)
    assert data.shape == (3, layout.width)
    back = layout.unpack(data)
    for name, *_ in layout.slots:
        assert torch.equal(getattr(back, name), getattr(s, name)), name


SHAPES = [
    ((5, 7, 3), (5, 3, 3)),  # points in frames
    ((5, 3, 3), (5, 3, 3)),  # relative rotations
    ((5, 1, 3, 3), (5, 4, 3, 3)),  # broadcast batch dims
    ((6, 16), (16, 9)),  # the quaternion -> matrix coefficients
]


@pytest.mark.parametrize(("sa", "sb"), SHAPES)
def test_small_matmul_is_matmul_eager_and_compiled(sa, sb):
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(sa, generator=g), torch.randn(sb, generator=g)
    want = a @ b
    torch.testing.assert_close(small_matmul(a, b), want)
    got = torch.compile(small_matmul, fullgraph=True, dynamic=False)(a, b)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
