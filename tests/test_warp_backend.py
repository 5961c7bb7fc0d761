"""The MuJoCo Warp backend against the CPU backend, on Warp's CPU device (or a GPU).

Skipped without the `gpu` extra (`pip install -e '.[gpu]'`); the rest of the suite never
needs it. The first run compiles MuJoCo Warp's kernels (about a minute on two CPU cores;
Warp caches them under ~/.cache/warp), later runs take about 20 s.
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


def test_reset_where_zeroes_the_reset_envs_forces_through_a_push(backends, scene):
    # as on the CPU: the masked envs restart with zero torques and contact forces (no
    # substep has run), the others keep their last substep's, and a push before the next
    # step changes the body states but none of those forces
    g, c = backends
    g.reset()
    c.reset()
    for a in _actions(4, seed=3):
        g.step(a)
        c.step(a)
    torque, force, ncon = g.joint_torque, g.contact_force_w, g.num_contacts
    qpos, qvel = _reset_qpos(scene), np.zeros((N, scene.model.nv))
    mask = np.array([True, False, True])
    g.reset_where(torch.as_tensor(mask), torch.as_tensor(qpos), torch.as_tensor(qvel))
    c.reset_where(mask, qpos, qvel)
    dv = np.array([[0.2, 0.0, 0.0]] * N)
    g.apply_push(None, dv)
    c.apply_push(None, dv)
    for name in ("joint_torque", "contact_force_w", "num_contacts"):
        assert (getattr(g, name).cpu()[torch.as_tensor(mask)] == 0).all(), name
    assert torch.equal(g.joint_torque[1], torque[1])
    assert torch.equal(g.contact_force_w[1], force[1])
    assert torch.equal(g.num_contacts[1], ncon[1])
    _compare(g, c, "after reset_where and a push")
    for a in _actions(4, seed=4):
        g.step(a)
        c.step(a)
    _compare(g, c, "after reset_where, a push and 4 steps")
    with pytest.raises(ConfigError, match="reset_where takes"):
        g.reset_where(torch.as_tensor(mask[:2]), torch.as_tensor(qpos), torch.as_tensor(qvel))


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


# -- domain randomization ---------------------------------------------------------------


@pytest.fixture(scope="module")
def cart_scene(tmp_path_factory):
    """The G1 next to a cart (primitive geoms, hinge wheels): every randomized row applies."""
    from hoidata.objects.library import build_object
    from sim.scene import SceneConfig

    folder = tmp_path_factory.mktemp("objects")
    asset = build_object("cart", folder, seed=1, template_points=16)
    return build_scene(SceneConfig(object_folder=asset.folder))


@pytest.fixture(scope="module")
def randomized(cart_scene):
    from sim.randomization import RandomizationConfig

    wp.config.quiet = True
    cfg = RandomizationConfig.paper("cart")
    g = WarpBackend(N, scene=cart_scene, seed=7, device=_device(), randomization=cfg)
    c = CpuBackend(N, scene=cart_scene, seed=7, randomization=cfg)
    return g, c


def _model_arrays(m) -> dict[str, np.ndarray]:
    out = {}
    for name in dir(m):
        if name.startswith("_"):
            continue
        try:
            value = getattr(m, name)
        except Exception:  # noqa: BLE001 - some MjModel attributes are not readable
            continue
        if isinstance(value, np.ndarray):
            out[name] = value
    return out


def test_no_randomization_keeps_shared_fields(backends):
    from sim.warp_backend import BATCHED_FIELDS

    g, _ = backends
    assert g.params is None
    for f in BATCHED_FIELDS:
        assert getattr(g.wp_model, f).shape[0] == 1, f


def test_randomized_fields_match_cpu(randomized):
    """The same seed draws the same params, and every model value the CPU path changes
    (apply_params and mj_setConst) is in a batched device field with the same values;
    geom_priority, not batchable, is shared and equal."""
    import dataclasses

    import mujoco

    from sim.warp_backend import BATCHED_FIELDS

    g, c = randomized
    for f in dataclasses.fields(g.params):
        ours, ref = getattr(g.params, f.name), getattr(c.params, f.name)
        if isinstance(ref, np.ndarray):
            np.testing.assert_array_equal(ours, ref, err_msg=f.name)
    assert g.params.info.object_scalable and g.params.object_scale.std() > 0
    nominal = _model_arrays(c.model)
    warp_fields = {f.name for f in dataclasses.fields(type(g.wp_model))}
    batched = set()
    for i in range(N):
        for name, value in _model_arrays(c.models[i]).items():
            if np.array_equal(value, nominal[name]):
                continue
            if name not in warp_fields:
                continue  # not in MuJoCo Warp's Model (bvh_aabb, dof_M0)
            if name == "geom_priority":
                np.testing.assert_array_equal(g.wp_model.geom_priority.numpy(), value)
                continue
            if name == "dof_length":
                # not batchable in mujoco_warp 4.0.0; read only when sleeping is enabled
                assert not c.model.opt.enableflags & mujoco.mjtEnableBit.mjENBL_SLEEP
                continue
            assert name in BATCHED_FIELDS, f"{name} changes on the CPU but is not batched"
            dev = getattr(g.wp_model, name).numpy()
            assert dev.shape[0] == N, name
            np.testing.assert_allclose(
                dev[i].reshape(-1), value.reshape(-1), rtol=2e-6, atol=1e-6, err_msg=name
            )
            batched.add(name)
    assert {"geom_friction", "geom_size", "body_mass", "body_ipos", "actuator_gainprm"} <= batched
    assert {"dof_frictionloss", "dof_damping", "dof_armature", "qpos0"} <= batched
    assert {"body_subtreemass", "dof_invweight0", "geom_solref"} <= batched


def test_randomized_rollout_and_push_match_cpu(randomized):
    g, c = randomized
    g.reset()
    c.reset()
    # each env starts from its own model's qpos0 (a scaled object rests on the floor)
    np.testing.assert_allclose(g.qpos.cpu().numpy(), c.qpos, atol=1e-6)
    for a in _actions(5, seed=4):
        g.step(a)
        c.step(a)
    _compare(g, c, "randomized, 5 steps")
    before_g, before_c = g.qvel, c.qvel
    dv = np.array([[0.3, -0.2, 0.0], [0.0, 0.45, 0.1]])
    g.apply_push([0, 2], torch.as_tensor(dv))
    c.apply_push([0, 2], dv)
    for backend, before in ((g, before_g.cpu().double().numpy()), (c, before_c)):
        after = backend.qvel.cpu().double().numpy() if backend is g else backend.qvel
        np.testing.assert_allclose(after[[0, 2], 0:3] - before[[0, 2], 0:3], dv, atol=1e-6)
        np.testing.assert_array_equal(after[1], before[1])
        np.testing.assert_array_equal(after[:, 3:], before[:, 3:])
    for a in _actions(5, seed=5):
        g.step(a)
        c.step(a)
    _compare(g, c, "randomized, pushed, 10 steps")
    with pytest.raises(ConfigError, match="finite"):
        g.apply_push(None, np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ConfigError, match="shape"):
        g.apply_push([0, 1], np.zeros((3, 3)))
    with pytest.raises(ConfigError, match="env_ids"):
        g.apply_push([N], np.zeros(3))


def test_set_dynamics_subset(randomized, cart_scene):
    from sim.randomization import RandomizationConfig, sample_params

    g, c = randomized
    other = sample_params(RandomizationConfig(), g.model_info, np.random.default_rng(11), N)
    mass = g.wp_model.body_mass.numpy()
    g.set_dynamics(other, [1])
    c.set_dynamics(other, [1])
    new = g.wp_model.body_mass.numpy()
    np.testing.assert_array_equal(new[[0, 2]], mass[[0, 2]])
    np.testing.assert_allclose(new[1], c.models[1].body_mass, rtol=2e-6)
    assert g.params is other
    # priorities are one array for all worlds: friction randomized in one env only fails
    off = sample_params(RandomizationConfig.disabled(), g.model_info, np.random.default_rng(0), N)
    with pytest.raises(ConfigError, match="geom_priority"):
        g.set_dynamics(off, [0])
    with pytest.raises(ConfigError, match="params hold"):
        g.set_dynamics(sample_params(RandomizationConfig(), g.model_info, g.rng, 2))


def test_mesh_object_scale_is_refused(tmp_path):
    """MuJoCo Warp 4.0.0 holds one copy of the mesh data for all worlds: a mesh object's
    object_scale raises (naming the fix) instead of diverging from the CPU backend."""
    import dataclasses

    trimesh = pytest.importorskip("trimesh")
    from hoidata.objects.library import build_object
    from sim.randomization import MESH_FIELDS, RandomizationConfig, sample_params
    from sim.scene import SceneConfig
    from sim.warp_backend import BATCHED_FIELDS

    assert not set(MESH_FIELDS) & set(BATCHED_FIELDS)
    warp_model = {f.name: f.type for f in dataclasses.fields(mjw.Model)}
    # (nmeshvert,) vec3: no world axis, unlike the batchable (*, ngeom) geom_rbound
    assert warp_model["mesh_vert"].ndim == 1 and warp_model["geom_rbound"].ndim == 2
    trimesh.creation.box(extents=(0.4, 0.3, 0.2)).export(tmp_path / "crate.stl")
    asset = build_object(tmp_path / "crate.stl", tmp_path / "lib", template_points=16)
    mesh_scene = build_scene(SceneConfig(object_folder=asset.folder))
    wp.config.quiet = True
    with pytest.raises(
        ConfigError, match=r"object_scale.*RandomizationConfig\(object_scale=None\)"
    ):
        WarpBackend(N, scene=mesh_scene, device=_device(), randomization=RandomizationConfig())
    cfg = RandomizationConfig(object_scale=None)
    g = WarpBackend(N, scene=mesh_scene, seed=3, device=_device(), randomization=cfg)
    assert (g.params.object_scale == 1).all() and g.params.object_mass_kg.std() > 0
    c = CpuBackend(N, scene=mesh_scene, seed=3, randomization=cfg)
    np.testing.assert_array_equal(c.models[1].mesh_vert, mesh_scene.model.mesh_vert)
    with pytest.raises(ConfigError, match="object_scale"):
        g.set_dynamics(sample_params(RandomizationConfig(), g.model_info, g.rng, N), [1])
