"""The MuJoCo Warp backend against the CPU backend, on Warp's CPU device (or a GPU).

Skipped without the `gpu` extra (`pip install -e '.[gpu]'`); the rest of the suite never
needs it. The first run compiles MuJoCo Warp's kernels (about a minute on two CPU cores;
Warp caches them under ~/.cache/warp), later runs take about 30 s.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

mjw = pytest.importorskip("mujoco_warp")
wp = pytest.importorskip("warp")

from hoidata.errors import ConfigError  # noqa: E402
from sim.cpu_backend import CpuBackend  # noqa: E402
from sim.scene import build_scene  # noqa: E402
from sim.state import SimState  # noqa: E402
from sim.warp_backend import WarpBackend  # noqa: E402

pytestmark = pytest.mark.slow

N = 3
STEPS = 20
# float32 (Warp) against float64 (MuJoCo C) over STEPS = 20 policy steps (0.4 s) of the
# standing robot with small residuals: measured maxima qpos 5e-6, body pos 9e-7, quat 2.4e-6,
# lin vel 7e-6 m/s, ang vel 8e-5 rad/s, contact force 0.07 N (of ~400 N), torque 2.4e-4 N m.
# The tolerances leave 10-20x; past ~0.5 s the two drift apart (2e-4 in qpos at 0.5 s).
TOL = {
    "qpos": 1e-4,
    "qvel": 5e-3,
    "joint_pos": 1e-4,
    "body_pos_w": 1e-4,
    "body_quat_w": 1e-4,
    "body_lin_vel_w": 1e-3,
    "body_ang_vel_w": 5e-3,
    "contact_force_w": 2.0,
    "joint_torque": 5e-2,
    "time_s": 1e-5,
}


def _device() -> str:
    wp.init()
    return "cuda" if wp.is_cuda_available() else "cpu"


@pytest.fixture(scope="module")
def scene():
    return build_scene()


@pytest.fixture(scope="module")
def backends(scene):
    wp.config.quiet = True
    return WarpBackend(N, scene=scene, device=_device()), CpuBackend(N, scene=scene)


def _actions(steps: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, 0.02, (steps, N, 23))


def _reset_qpos(scene) -> np.ndarray:
    """Three different standing starts: qpos0, bent knees, a small root yaw velocity."""
    qpos = np.tile(scene.default_qpos(), (N, 1))
    rng = np.random.default_rng(1)
    qpos[1, scene.joint_qpos_adr] += rng.normal(0.0, 0.03, 29)
    qpos[2, 2] += 0.01  # dropped from 1 cm
    return qpos


def _compare(g: WarpBackend, c: CpuBackend, where: str) -> None:
    for name, tol in TOL.items():
        ours = getattr(g, name).cpu().double().numpy()
        ref = getattr(c, name)
        err = np.abs(ours - ref).max()
        assert err <= tol, f"{where}: {name} differs by {err:.3g} > {tol}"
    assert np.abs(g.num_contacts.cpu().numpy() - c.num_contacts).max() <= 1, where
    assert not g.overflow.any(), where


def test_matches_cpu_backend(backends, scene):
    g, c = backends
    qpos = _reset_qpos(scene)
    qvel = np.zeros((N, scene.model.nv))
    qvel[0, 5] = 0.2
    g.reset(qpos=torch.as_tensor(qpos), qvel=qvel)
    c.reset(qpos=qpos, qvel=qvel)
    _compare(g, c, "after reset")
    for t, a in enumerate(_actions(STEPS)):
        g.step(torch.as_tensor(a, dtype=torch.float32, device=g.torch_device))
        c.step(a)
        np.testing.assert_allclose(g.joint_targets.cpu().numpy(), c.joint_targets, atol=2e-4)
        if t % 5 == 4:
            _compare(g, c, f"step {t + 1}")
    # absolute targets, wrists included
    q = c.joint_pos + 0.01
    g.step_targets(q)
    c.step_targets(q)
    _compare(g, c, "step_targets")


def test_partial_reset(backends, scene):
    g, c = backends
    g.reset()
    c.reset()
    acts = _actions(8, seed=2)
    for a in acts[:4]:
        g.step(a)
        c.step(a)
    torque, force = g.joint_torque, g.contact_force_w
    ncon, qpos_before = g.num_contacts, g.qpos
    q1 = _reset_qpos(scene)[1]
    g.reset([1], qpos=q1)
    c.reset([1], qpos=q1)
    keep = [0, 2]
    # the other envs are untouched, their last-substep outputs included
    assert torch.equal(g.qpos[keep], qpos_before[keep])
    assert torch.equal(g.joint_torque[keep], torque[keep])
    assert torch.equal(g.contact_force_w[keep], force[keep])
    assert torch.equal(g.num_contacts[keep], ncon[keep])
    assert float(g.time_s[1]) == 0.0 and float(g.time_s[0]) > 0.0
    np.testing.assert_allclose(g.joint_targets[1].cpu().numpy(), q1[scene.joint_qpos_adr], 1e-6)
    _compare(g, c, "after partial reset")
    for a in acts[4:]:
        g.step(a)
        c.step(a)
    _compare(g, c, "after partial reset and 4 steps")


def test_deterministic(backends, scene):
    g, _ = backends
    acts = _actions(6, seed=3)

    def run(backend: WarpBackend) -> SimState:
        backend.reset()
        for a in acts:
            backend.step(a)
        return backend.state()

    first = run(g)
    again = run(g)  # a full reset leaves nothing of the previous episode
    other = run(WarpBackend(N, scene=scene, device=_device(), deterministic=True))
    for name in ("qpos", "qvel", "body_pos_w", "contact_force_w", "joint_torque"):
        assert torch.equal(getattr(first, name), getattr(again, name)), name
        if g.device.is_cpu:
            assert torch.equal(getattr(first, name), getattr(other, name)), name


def test_state_shapes_and_views(backends, scene):
    g, _ = backends
    m = scene.model
    nb = m.nbody - 1
    s = g.state()
    shapes = {
        "qpos": (N, m.nq),
        "qvel": (N, m.nv),
        "joint_pos": (N, 29),
        "joint_vel": (N, 29),
        "joint_targets": (N, 29),
        "joint_torque": (N, 29),
        "body_pos_w": (N, nb, 3),
        "body_quat_w": (N, nb, 4),
        "body_lin_vel_w": (N, nb, 3),
        "body_ang_vel_w": (N, nb, 3),
        "contact_force_w": (N, nb, 3),
        "time_s": (N,),
    }
    for name, shape in shapes.items():
        x = getattr(s, name)
        assert isinstance(x, torch.Tensor) and tuple(x.shape) == shape, name
        assert x.dtype == torch.float32 and x.device == g.torch_device, name
    np.testing.assert_allclose(s.body_quat_w.norm(dim=-1).cpu().numpy(), 1.0, atol=1e-5)
    assert g.state(torch.float64).qpos.dtype == torch.float64
    # the default is a snapshot; copy=False gives live views
    live = g.state(copy=False)
    g.step(np.zeros((N, 23)))
    assert torch.equal(live.qpos, g.qpos) and not torch.equal(s.qpos, g.qpos)
    assert g.body_names[g.body_index("pelvis")] == "pelvis"
    assert (g.num_actions, g.decimation, g.step_dt_s) == (23, 4, 0.02)
    assert g.joint_names == scene.joint_names
    assert g.action_joint_names == scene.action_joint_names


def test_bad_inputs(backends):
    g, _ = backends
    with pytest.raises(ConfigError, match="actions must have shape"):
        g.step(np.zeros((N, 22)))
    with pytest.raises(ConfigError, match="finite"):
        g.step(np.full((N, 23), np.nan))
    with pytest.raises(ConfigError, match="env_ids"):
        g.reset([N])
    with pytest.raises(ConfigError, match="finite"):
        g.reset([0], qpos=np.full(g.model.nq, np.inf))
    with pytest.raises(ConfigError, match="num_envs"):
        WarpBackend(0, scene=g.scene, device=_device())
    with pytest.raises(ConfigError, match="body"):
        g.body_index("nope")
    g.reset()


def test_imports_lazily():
    """`sim` and `sim.warp_backend` import without Warp; a missing install is a ConfigError
    naming the extra."""
    code = (
        "import sys; sys.modules['mujoco_warp'] = None\n"
        "import sim, sim.cpu_backend, sim.warp_backend\n"
        "assert 'warp' not in sys.modules\n"
        "from hoidata.errors import ConfigError\n"
        "try:\n"
        "    sim.warp_backend.WarpBackend(1)\n"
        "except ConfigError as e:\n"
        "    assert \"pip install -e '.[gpu]'\" in str(e), e\n"
        "else:\n"
        "    raise SystemExit('no error')\n"
    )
    subprocess.run(
        [sys.executable, "-c", code], check=True, cwd=str(Path(__file__).resolve().parents[1])
    )
