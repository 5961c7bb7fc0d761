"""Domain randomization: sampling, per-env models, action delay, pushes."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest
import torch

from hoidata.errors import ConfigError
from sim.cpu_backend import CpuBackend
from sim.randomization import (
    ActionDelay,
    PushSchedule,
    RandomizationConfig,
    apply_params,
    delay_step_range,
    model_info,
    privileged_vector,
    resample_envs,
    restitution_to_dampratio,
    sample_params,
)
from sim.scene import SceneConfig, build_scene


@pytest.fixture(scope="module")
def objects(tmp_path_factory):
    from hoidata.objects.library import build_object

    folder = tmp_path_factory.mktemp("objects")
    return {k: build_object(k, folder, seed=1, template_points=16) for k in ("box", "cart")}


@pytest.fixture(scope="module")
def box_scene(objects):
    return build_scene(SceneConfig(object_folder=objects["box"].folder))


@pytest.fixture(scope="module")
def cart_scene(objects):
    return build_scene(SceneConfig(object_folder=objects["cart"].folder))


def _fresh(scene):
    import copy

    return copy.copy(scene.model)


#: tab:domain_rand, in the table's units.
PAPER_ROBOT = {
    "link_mass_scale": (0.9, 1.1),
    "com_offset_m": (-0.02, 0.02),
    "static_friction": (0.3, 1.6),
    "dynamic_friction": (0.3, 1.2),
    "joint_pos_offset_rad": (-0.01, 0.01),
    "kp_scale": (0.9, 1.1),
    "kd_scale": (0.9, 1.1),
    "action_delay_ms": (40.0, 120.0),
    "object_dynamic_friction": (0.3, 0.8),
    "object_static_to_dynamic_ratio": (1.0, 2.0),
    "object_restitution": (0.0, 0.2),
    "terrain_scale": (0.8, 1.2),
    "push_force_weight_frac": (0.2, 0.5),
}
PAPER_OBJECTS = {
    "box": {"object_mass_kg": (1.0, 2.0), "object_scale": (0.5, 1.2)},
    "cart": {
        "object_mass_kg": (11.0, 13.0),
        "wheel_mass_kg": (0.2, 0.4),
        "wheel_joint_friction_nm": (0.01, 0.1),
        "wheel_joint_damping": (0.01, 0.1),
        "object_scale": (0.9, 1.1),
    },
    "skateboard": {
        "object_mass_kg": (2.0, 5.0),
        "wheel_mass_kg": (0.1, 0.2),
        "wheel_armature_kg_m2": (0.0, 1e-4),
        "wheel_joint_damping": (0.0, 1e-3),
        "object_scale": (0.8, 1.1),
    },
}


def test_paper_ranges_per_object_kind():
    for kind, rows in PAPER_OBJECTS.items():
        cfg = RandomizationConfig.paper(kind)
        for name, rng in {**PAPER_ROBOT, **rows}.items():
            assert getattr(cfg, name) == rng, (kind, name)
        assert cfg.push_min_interval_s == 2.0 and cfg.redraw_per_episode
        wheel_rows = {"wheel_mass_kg", "wheel_joint_friction_nm", "wheel_joint_damping"}
        for name in wheel_rows | {"wheel_armature_kg_m2"}:
            if name not in rows:
                assert getattr(cfg, name) is None, (kind, name)
    assert RandomizationConfig.paper("mesh") == RandomizationConfig.paper("box")
    with pytest.raises(ConfigError, match="unknown object kind"):
        RandomizationConfig.paper("sofa")


def test_config_validation_names_field_and_range():
    with pytest.raises(ConfigError, match=r"static_friction.*low <= high"):
        RandomizationConfig(static_friction=(1.6, 0.3))
    with pytest.raises(ConfigError, match="object_restitution"):
        RandomizationConfig(object_restitution=(0.0, 1.5))
    with pytest.raises(ConfigError, match="object_static_to_dynamic_ratio"):
        RandomizationConfig(object_static_to_dynamic_ratio=(0.5, 2.0))
    with pytest.raises(ConfigError, match="push_duration_s"):
        RandomizationConfig(push_duration_s=0.0)
    with pytest.raises(ConfigError, match="kp_scale"):
        RandomizationConfig(kp_scale=3.0)
    with pytest.raises(ConfigError, match="whole policy step"):
        delay_step_range((41.0, 59.0), 0.02)
    assert delay_step_range((40.0, 120.0), 0.02) == (2, 6)
    d = RandomizationConfig.disabled()
    assert all(
        getattr(d, f.name) is None
        for f in dataclasses.fields(d)
        if f.name not in ("push_duration_s", "redraw_per_episode")
    )


@pytest.mark.parametrize("seed", range(5))
def test_draws_within_the_table_over_seeds(cart_scene, seed):
    info = model_info(cart_scene)
    cfg = RandomizationConfig.paper("cart")
    p = sample_params(cfg, info, np.random.default_rng(seed), 300)
    q = sample_params(cfg, info, np.random.default_rng(seed), 300)
    for f in dataclasses.fields(p):
        if f.name not in ("info", "randomize_friction"):
            np.testing.assert_array_equal(getattr(p, f.name), getattr(q, f.name))
    nb, nj = len(info.robot_body_ids), 29
    assert p.link_mass_scale.shape == (300, nb) and p.kp_scale.shape == (300, nj)
    assert p.com_offset_m.shape == (300, 3) and p.joint_offset_rad.shape == (300, nj)
    drawn = {
        "link_mass_scale": p.link_mass_scale,
        "com_offset_m": p.com_offset_m,
        "static_friction": p.static_friction,
        "dynamic_friction": p.dynamic_friction,
        "joint_pos_offset_rad": p.joint_offset_rad,
        "kp_scale": p.kp_scale,
        "kd_scale": p.kd_scale,
        "object_dynamic_friction": p.object_dynamic_friction,
        "object_static_to_dynamic_ratio": p.object_static_to_dynamic_ratio,
        "object_restitution": p.object_restitution,
        **{k: getattr(p, k) for k in PAPER_OBJECTS["cart"]},
    }
    for name, x in drawn.items():
        lo, hi = (PAPER_ROBOT | PAPER_OBJECTS["cart"])[name]
        assert x.min() >= lo and x.max() <= hi and x.std() > 0, name
    assert set(p.action_delay_steps.tolist()) == {2, 3, 4, 5, 6}  # 40-120 ms at 50 Hz
    mu = p.object_static_friction
    assert (mu >= 0.3).all() and (mu <= 1.6).all()
    vec, names = privileged_vector(p)
    assert vec.shape == (300, len(names)) and vec.dtype == np.float32
    assert np.isfinite(vec).all() and names[0] == "static_friction"
    assert "link_mass_scale/pelvis" in names and "kp_scale/left_knee_joint" in names
    assert "joint_armature_scale/left_knee_joint" in names and "object_mass_kg" in names
    k = names.index("kd_scale/waist_yaw_joint")
    np.testing.assert_array_equal(vec[:, k], p.kd_scale[:, 12].astype(np.float32))
    assert len(set(names)) == len(names)


def test_resample_envs_redraws_only_those(cart_scene):
    info = model_info(cart_scene)
    cfg = RandomizationConfig.paper("cart")
    rng = np.random.default_rng(0)
    p = sample_params(cfg, info, rng, 6)
    r = resample_envs(p, cfg, rng, np.array([1, 4]))
    for f in ("static_friction", "object_mass_kg", "object_scale", "wheel_mass_kg"):
        a, b = getattr(p, f), getattr(r, f)
        assert (a[[0, 2, 3, 5]] == b[[0, 2, 3, 5]]).all() and (a[[1, 4]] != b[[1, 4]]).all(), f
    assert (r.kp_scale[[0, 2, 3, 5]] == p.kp_scale[[0, 2, 3, 5]]).all()


def test_disabled_gives_nominal_model(box_scene):
    info = model_info(box_scene)
    p = sample_params(RandomizationConfig.disabled(), info, np.random.default_rng(0), 2)
    assert (p.action_delay_steps == 0).all() and (p.object_scale == 1).all()
    assert (p.joint_offset_rad == 0).all() and (p.kp_scale == 1).all()
    m0, m = box_scene.model, _fresh(box_scene)
    apply_params(m, p, 1)
    for key in (
        "geom_friction",
        "geom_priority",
        "geom_solref",
        "geom_size",
        "body_mass",
        "body_inertia",
        "body_ipos",
        "actuator_gainprm",
        "actuator_biasprm",
        "dof_damping",
        "dof_armature",
        "qpos0",
        "body_subtreemass",
    ):
        np.testing.assert_allclose(getattr(m, key), getattr(m0, key), err_msg=key)
    vec, names = privileged_vector(p)
    assert vec[0, names.index("static_friction")] == pytest.approx(1.0)


def test_applied_robot_values(box_scene):
    info = model_info(box_scene)
    p = sample_params(RandomizationConfig(), info, np.random.default_rng(1), 2)
    p.link_mass_scale[0] = 1.1
    p.link_mass_scale[1] = 0.9
    p.kp_scale[0] = 1.1
    p.kp_scale[1] = 1.0
    p.joint_armature_scale[0] = 1.05
    m0 = box_scene.model
    ma, mb = _fresh(box_scene), _fresh(box_scene)
    apply_params(ma, p, 0)
    apply_params(ma, p, 0)  # idempotent: set from the nominal values
    apply_params(mb, p, 1)
    root = info.robot_body_ids[0]
    total = m0.body_subtreemass[root]
    assert ma.body_subtreemass[root] == pytest.approx(1.1 * total)
    assert mb.body_subtreemass[root] == pytest.approx(0.9 * total)
    rd = info.robot_dof_ids
    np.testing.assert_allclose(ma.dof_armature[rd], 1.05 * m0.dof_armature[rd])
    rg = info.robot_geom_ids
    np.testing.assert_allclose(ma.geom_friction[rg, 0], p.static_friction[0])
    assert (ma.geom_priority[rg] == 1).all() and (ma.geom_priority[info.object_geom_ids[0]] == 2)
    torso = info.torso_body_id
    np.testing.assert_allclose(ma.body_ipos[torso], m0.body_ipos[torso] + p.com_offset_m[0])
    # kp: MuJoCo's actuator force for one position error scales with it.
    forces = []
    for m in (m0, ma):
        d = mujoco.MjData(m)
        d.ctrl[:] = m.qpos0[box_scene.joint_qpos_adr] + 0.01
        mujoco.mj_forward(m, d)
        forces.append(d.actuator_force.copy())
    np.testing.assert_allclose(forces[1], 1.1 * forces[0], rtol=1e-9)
    # The foot-floor contact uses the robot's (static) friction (priority over the floor).
    d = mujoco.MjData(ma)
    d.ctrl[:] = ma.qpos0[box_scene.joint_qpos_adr]
    mujoco.mj_step(ma, d, 10)
    feet = [c for c in d.contact[: d.ncon] if box_scene.floor_geom_id in (c.geom1, c.geom2)]
    robot_contacts = [c for c in feet if c.geom1 in rg or c.geom2 in rg]
    assert robot_contacts
    for c in robot_contacts:
        assert c.friction[0] == pytest.approx(p.static_friction[0])


def test_applied_object_values_box(box_scene):
    info = model_info(box_scene)
    assert info.object_scalable and info.object_rest_drop_m > 0.1
    p = sample_params(RandomizationConfig(), info, np.random.default_rng(2), 1)
    p.object_scale[0], p.object_restitution[0] = 1.2, 0.3
    p.object_mass_kg[0] = 1.7
    m0, m = box_scene.model, _fresh(box_scene)
    apply_params(m, p, 0)
    ob = info.object_body_ids[0]
    g = info.object_collision_geom_ids[0]
    np.testing.assert_allclose(m.geom_size[g], 1.2 * m0.geom_size[g])
    # the table's absolute mass; inertia x s^2 at that mass (the shape scaled by s)
    assert m.body_mass[ob] == pytest.approx(1.7)
    np.testing.assert_allclose(
        m.body_inertia[ob], 1.2**2 * m0.body_inertia[ob] * 1.7 / m0.body_mass[ob]
    )
    # static = ratio x dynamic is MuJoCo's one coefficient
    mu = p.object_dynamic_friction[0] * p.object_static_to_dynamic_ratio[0]
    assert m.geom_friction[g, 0] == pytest.approx(mu)
    assert m.geom_solref[g, 1] == pytest.approx(restitution_to_dampratio(0.3))
    assert 0.3 < restitution_to_dampratio(0.3) < 0.4 and restitution_to_dampratio(0.0) == 1
    # Still resting on the floor: the lowest point stays at the same height.
    z = box_scene.object_qpos_adr + 2
    assert m.qpos0[z] - m0.qpos0[z] == pytest.approx(0.2 * info.object_rest_drop_m)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    bottom = d.geom_xpos[g, 2] - m.geom_size[g, 2]
    assert bottom == pytest.approx(m0.qpos0[z] - m0.geom_size[g, 2], abs=1e-9)


def test_applied_object_values_cart_wheels(cart_scene):
    info = model_info(cart_scene)
    assert len(info.object_hinge_dof_ids) == 4 and len(info.wheel_body_ids) == 4
    p = sample_params(RandomizationConfig.paper("cart"), info, np.random.default_rng(5), 1)
    m0, m = cart_scene.model, _fresh(cart_scene)
    apply_params(m, p, 0)
    dof = info.wheel_dof_ids
    np.testing.assert_allclose(m.dof_frictionloss[dof], p.wheel_joint_friction_nm[0])
    np.testing.assert_allclose(m.dof_damping[dof], p.wheel_joint_damping[0])
    np.testing.assert_allclose(m.body_mass[info.wheel_body_ids], p.wheel_mass_kg[0])
    s = p.object_scale[0]
    wheel = info.object_body_ids[1]
    np.testing.assert_allclose(m.body_pos[wheel], s * m0.body_pos[wheel])
    root = info.object_body_ids[0]
    assert m.body_mass[root] == pytest.approx(p.object_mass_kg[0])
    assert m.body_subtreemass[root] == pytest.approx(p.object_mass_kg[0] + 4 * p.wheel_mass_kg[0])


def test_applied_object_values_skateboard(tmp_path):
    from hoidata.objects.library import build_object

    board = build_object("skateboard", tmp_path, seed=1, template_points=16)
    scene = build_scene(SceneConfig(object_folder=board.folder))
    info = model_info(scene)
    assert len(info.wheel_body_ids) == 4 and len(info.wheel_dof_ids) == 4
    # the trucks' pivots are hinges too, but not wheels: their joints keep their values
    trucks = sorted(set(info.object_hinge_dof_ids.tolist()) - set(info.wheel_dof_ids.tolist()))
    assert len(trucks) == 2
    p = sample_params(RandomizationConfig.paper("skateboard"), info, np.random.default_rng(0), 1)
    m0, m = scene.model, _fresh(scene)
    apply_params(m, p, 0)
    np.testing.assert_allclose(m.dof_armature[info.wheel_dof_ids], p.wheel_armature_kg_m2[0])
    np.testing.assert_allclose(m.dof_damping[info.wheel_dof_ids], p.wheel_joint_damping[0])
    np.testing.assert_allclose(m.dof_damping[trucks], m0.dof_damping[trucks])
    assert m.body_mass[info.object_body_ids[0]] == pytest.approx(p.object_mass_kg[0])
    assert 2.0 <= p.object_mass_kg[0] <= 5.0 and 0.8 <= p.object_scale[0] <= 1.1


def test_action_delay_exact_k_steps():
    n, a = 5, 3
    delay = ActionDelay(n, a, 0, 6, generator=torch.Generator().manual_seed(0))
    delay.reset(delays=torch.tensor([0, 1, 2, 4, 6]))
    outs = []
    for t in range(12):
        outs.append(delay.delay(torch.full((n, a), float(t + 1))))
    outs = torch.stack(outs)  # (T, N, A)
    for e, k in enumerate([0, 1, 2, 4, 6]):
        for t in range(12):
            expected = 0.0 if t < k else float(t + 1 - k)
            assert (outs[t, e] == expected).all(), (e, k, t)
    # Resetting one env clears only its history.
    delay.reset(torch.tensor([3]), delays=torch.tensor([2]))
    out = delay.delay(torch.full((n, a), 100.0))
    assert (out[3] == 0).all() and (out[1] == 12.0).all()
    d = ActionDelay.from_config(RandomizationConfig(), 64, a, 0.02)
    assert d.delays.min() >= 2 and d.delays.max() <= 6 and len(set(d.delays.tolist())) > 1
    none = ActionDelay.from_config(RandomizationConfig(action_delay_ms=None), 2, a, 0.02)
    x = torch.randn(2, a)
    assert torch.equal(none.delay(x), x)


def test_push_schedule_spacing_and_magnitude():
    cfg = RandomizationConfig()
    n, dt = 32, 0.02
    sched = PushSchedule(n, cfg, dt, generator=torch.Generator().manual_seed(0))
    last = torch.full((n,), -math.inf)
    gaps, speeds = [], []
    for step in range(1, 1001):  # 20 s
        pushed, dv = sched.step()
        t = step * dt
        assert (dv[~pushed] == 0).all() and (dv[:, 2] == 0).all()
        if pushed.any():
            gaps += (t - last[pushed])[torch.isfinite(last[pushed])].tolist()
            speeds += dv[pushed].norm(dim=1).tolist()
            last[pushed] = t
    assert min(gaps) >= cfg.push_min_interval_s - 1e-6 and max(gaps) <= 4.0 + dt + 1e-6
    g_t = 9.81 * cfg.push_duration_s
    assert min(speeds) >= 0.2 * g_t - 1e-6 and max(speeds) <= 0.5 * g_t + 1e-6
    assert len(speeds) > 3 * n
    off = PushSchedule(n, RandomizationConfig(push_force_weight_frac=None), dt)
    assert not off.step()[0].any()


def test_backend_per_env_models_and_push():
    cfg = dataclasses.replace(RandomizationConfig(), link_mass_scale=(1.05, 1.1))
    env = CpuBackend(2, randomization=cfg, seed=0)
    assert env.params is not None and env.models[0] is not env.models[1]
    assert env.models[0] is not env.model
    root = env.scene.robot_body_ids[0]
    assert env.models[0].body_subtreemass[root] > 1.04 * env.model.body_subtreemass[root]
    assert env.model.body_subtreemass[root] == pytest.approx(33.341142, abs=1e-3)
    # The two envs run different dynamics from the same state.
    env.step(np.zeros((2, env.num_actions)))
    assert not np.array_equal(env.qpos[0], env.qpos[1])
    # A push: the root linear velocity changes by dv (to within a step of gravity/contacts).
    env.reset()
    env.step(np.zeros((2, env.num_actions)))
    before = env.qvel[:, :3]
    dv = np.array([0.4, -0.2, 0.0])
    env.apply_push([1], dv)
    np.testing.assert_allclose(env.qvel[1, :3], before[1] + dv)
    np.testing.assert_allclose(env.qvel[0, :3], before[0])
    pelvis = env.body_index("pelvis")
    np.testing.assert_allclose(env.body_lin_vel_w[1, pelvis], before[1] + dv, atol=1e-9)
    env.step(np.zeros((2, env.num_actions)))
    assert np.linalg.norm(env.qvel[1, :2] - before[1, :2] - dv[:2]) < 0.1
    assert np.linalg.norm(env.qvel[0, :2] - before[0, :2]) < 0.05
    with pytest.raises(ConfigError, match="fixed_base"):
        CpuBackend(1, SceneConfig(fixed_base=True)).apply_push(None, dv)


def test_backend_without_randomization_shares_one_model():
    env = CpuBackend(3)
    assert env.params is None and all(m is env.model for m in env.models)


def test_restitution_makes_the_object_bounce_higher(objects):
    scene = build_scene(
        SceneConfig(object_folder=objects["box"].folder, object_pos=(1.5, 0, 0.5), fixed_base=True)
    )
    info = model_info(scene)
    og = set(info.object_collision_geom_ids.tolist())
    dof = scene.model.jnt_dofadr[scene.model.body_jntadr[scene.object_body_id]] + 2
    ratios = []
    for e in (0.0, 0.3):
        p = sample_params(RandomizationConfig(), info, np.random.default_rng(0), 1)
        p.object_restitution[0], p.object_scale[0] = e, 1.0
        m = _fresh(scene)
        apply_params(m, p, 0)
        d = mujoco.MjData(m)
        v_in, v_out, prev = None, 0.0, 0.0
        for _ in range(250):
            mujoco.mj_step(m, d)
            contacts = [c for c in d.contact[: d.ncon] if c.geom1 in og or c.geom2 in og]
            if contacts and v_in is None:
                v_in = prev
                c = contacts[0]
                # Object geoms have priority: the contact takes their solref and friction.
                assert c.solref[1] == pytest.approx(restitution_to_dampratio(e))
                assert c.friction[0] == pytest.approx(p.object_static_friction[0])
            if v_in is not None:
                v_out = max(v_out, d.qvel[dof])
            prev = d.qvel[dof]
        ratios.append(v_out / -v_in)
    assert ratios[0] < 0.2 and 0.3 < ratios[1] < 0.5


@pytest.fixture(scope="module")
def mesh_asset(tmp_path_factory):
    """A mesh crate, rotated and off its frame's origin (non-trivial mesh_pos / geom_pos)."""
    trimesh = pytest.importorskip("trimesh")
    from hoidata.objects.library import build_object

    tmp = tmp_path_factory.mktemp("mesh")
    crate = trimesh.creation.box(extents=(0.4, 0.3, 0.2))
    crate.apply_transform(trimesh.transformations.rotation_matrix(0.4, [1, 2, 3]))
    crate.apply_translation([0.05, -0.03, 0.1])
    crate.export(tmp / "crate.stl")
    return build_object(tmp / "crate.stl", tmp / "lib", density=500.0, template_points=16)


@pytest.fixture(scope="module")
def flat_mesh_asset(tmp_path_factory):
    """A mesh crate on a flat face (it rests without tipping), off its frame's origin."""
    trimesh = pytest.importorskip("trimesh")
    from hoidata.objects.library import build_object

    tmp = tmp_path_factory.mktemp("flat")
    crate = trimesh.creation.box(extents=(0.4, 0.3, 0.2))
    crate.apply_translation([0.05, -0.03, 0.05])  # bottom face at z = -0.05, top at 0.15
    crate.export(tmp / "flat.stl")
    return build_object(tmp / "flat.stl", tmp / "lib", density=500.0, template_points=16)


def _scaled_scene(asset, s, monkeypatch, **scene_kw):
    """Ground truth: the scene compiled with the object's meshes scaled by `s` in the MjSpec
    (its explicit inertial: mass x s^3, inertia x s^5, CoM x s), placed at the scaled rest
    height."""
    from hoidata.objects import library

    spec = library.ObjectAsset.spec

    def scaled_spec(self):
        sp = spec(self)
        for mesh in sp.meshes:
            mesh.scale = [s, s, s]
        body = sp.body(self.name)
        body.mass *= s**3
        body.fullinertia = np.asarray(body.fullinertia) * s**5
        body.ipos = np.asarray(body.ipos) * s
        for geom in body.geoms:
            geom.pos = np.asarray(geom.pos) * s
        return sp

    with monkeypatch.context() as mp:
        mp.setattr(library.ObjectAsset, "spec", scaled_spec)
        pos = (1.0, 0.0, s * asset.rest_height_m + 0.002)
        return build_scene(SceneConfig(object_folder=asset.folder, object_pos=pos, **scene_kw))


def _arrays(m) -> dict[str, np.ndarray]:
    out = {}
    for name in dir(m):
        value = getattr(m, name, None) if not name.startswith("_") else None
        if isinstance(value, np.ndarray):
            out[name] = value
    return out


@pytest.mark.parametrize("s", [0.8, 1.2])
def test_mesh_object_scale_matches_the_compiled_scaled_mesh(mesh_asset, s, monkeypatch):
    scene = build_scene(SceneConfig(object_folder=mesh_asset.folder))
    info = model_info(scene)
    assert info.object_scalable and len(info.object_mesh_ids) == 2  # visual + 1 collision
    assert info.object_rest_drop_m == pytest.approx(mesh_asset.rest_height_m, abs=1e-6)
    p = sample_params(RandomizationConfig(), info, np.random.default_rng(0), 8)
    assert p.object_scale.std() > 0  # mesh objects are scaled now
    p = sample_params(RandomizationConfig.disabled(), info, np.random.default_rng(0), 1)
    p.object_scale[0] = s
    m0, m = scene.model, _fresh(scene)
    apply_params(m, p, 0)
    truth = _scaled_scene(mesh_asset, s, monkeypatch).model
    ours, ref, nom = _arrays(m), _arrays(truth), _arrays(m0)
    assert ours.keys() == ref.keys()
    # Every model array equals the compiled one: mesh_vert, mesh_pos, mesh_scale, bvh_aabb
    # (mesh and body BVHs), geom_pos / size / aabb / rbound, body_mass / inertia / ipos,
    # qpos0, and what mj_setConst derives from them. Not compared: the root body's
    # body_pos and qpos_spring (where the truth was placed; apply_params moves qpos0),
    # and mesh_extrema (below).
    ob = info.object_body_ids[0]
    changed = set()
    for name, value in ref.items():
        a, b = ours[name], value
        if name in ("body_pos", "qpos_spring"):
            a, b = a.copy(), b.copy()
            a[ob if name == "body_pos" else slice(None)] = 0
            b[ob if name == "body_pos" else slice(None)] = 0
        if name == "mesh_extrema" or a.dtype.kind not in "fiub":
            continue
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=name)
        if not np.array_equal(ours[name], nom[name]):
            changed.add(name)
    must = {"mesh_vert", "mesh_pos", "mesh_scale", "bvh_aabb", "geom_pos", "geom_size"}
    must |= {"geom_aabb", "geom_rbound", "body_mass", "body_inertia", "body_ipos", "qpos0"}
    assert must <= changed, must - changed
    # mesh_extrema (vertex per 27 support directions) may break ties differently; ours
    # must still be a vertex of maximal support in every direction.
    dirs = np.array(np.meshgrid(*[[-1, 0, 1]] * 3, indexing="ij")).reshape(3, -1).T
    for k in info.object_mesh_ids:
        adr = m.mesh_graphadr[k]
        if adr < 0:
            continue
        nv = m.mesh_graph[adr]
        hull = m.mesh_vert[m.mesh_vertadr[k] + m.mesh_graph[adr + 2 + nv : adr + 2 + 2 * nv]]
        support = np.einsum("ij,ij->i", dirs, hull[m.mesh_extrema[k]])
        np.testing.assert_allclose(support, (dirs @ hull.T).max(axis=1), atol=1e-6)
    # Robot meshes untouched; applying s = 1 again restores the nominal model exactly.
    p.object_scale[0] = 1.0
    apply_params(m, p, 0)
    for name in ("mesh_vert", "mesh_pos", "mesh_scale", "bvh_aabb", "geom_aabb", "qpos0"):
        np.testing.assert_array_equal(getattr(m, name), getattr(m0, name), err_msg=name)


@pytest.mark.parametrize("s", [0.8, 1.2])
def test_scaled_mesh_object_rests_and_rays_hit_its_scaled_top(flat_mesh_asset, s, monkeypatch):
    mesh_asset = flat_mesh_asset
    scene = build_scene(SceneConfig(object_folder=mesh_asset.folder, fixed_base=True))
    info = model_info(scene)
    p = sample_params(RandomizationConfig.disabled(), info, np.random.default_rng(0), 1)
    p.object_scale[0] = s
    m0, m = scene.model, _fresh(scene)
    apply_params(m, p, 0)
    z = scene.object_qpos_adr + 2
    assert m.qpos0[z] == pytest.approx(s * mesh_asset.rest_height_m + 0.002, abs=1e-6)
    ob = info.object_body_ids[0]

    def lowest(model, data) -> float:
        low = np.inf
        for g in info.object_collision_geom_ids:
            k = model.geom_dataid[g]
            v = model.mesh_vert[
                model.mesh_vertadr[k] : model.mesh_vertadr[k] + model.mesh_vertnum[k]
            ]
            world = data.geom_xpos[g] + v @ data.geom_xmat[g].reshape(3, 3).T
            low = min(low, world[:, 2].min())
        return float(low)

    def ray_top(model, data) -> float:
        geomid = np.zeros(1, np.int32)
        x, y = data.xpos[ob, :2]
        dist = mujoco.mj_ray(model, data, [x, y, 3.0], [0, 0, -1], None, 1, -1, geomid)
        assert model.geom_bodyid[geomid[0]] == ob
        return 3.0 - dist

    datas = {}
    for name, model in (("nominal", m0), ("ours", m)):
        d = mujoco.MjData(model)
        mujoco.mj_forward(model, d)
        datas[name] = d
    d0, d = datas["nominal"], datas["ours"]
    # At qpos0 the lowest point is 2 mm above the floor, as without scaling.
    assert lowest(m, d) == pytest.approx(0.002, abs=1e-6)
    assert lowest(m0, d0) == pytest.approx(0.002, abs=1e-6)
    # A ray down the body's vertical hits the top scaled about the body frame.
    top0, top = ray_top(m0, d0), ray_top(m, d)
    assert top - d.xpos[ob, 2] == pytest.approx(s * (top0 - d0.xpos[ob, 2]), abs=1e-6)
    truth = _scaled_scene(mesh_asset, s, monkeypatch, fixed_base=True).model
    dt = mujoco.MjData(truth)
    mujoco.mj_forward(truth, dt)
    assert top == pytest.approx(ray_top(truth, dt), abs=1e-6)
    # Dropped 2 mm, it settles on the floor (no sinking, no floating), as the compiled one.
    for model, data in ((m, d), (truth, dt)):
        mujoco.mj_step(model, data, 500)
        dof = model.jnt_dofadr[model.body_jntadr[ob]]
        assert np.linalg.norm(data.qvel[dof : dof + 6]) < 1e-3
        assert -2e-3 < lowest(model, data) < 5e-4
    q = slice(scene.object_qpos_adr, scene.object_qpos_adr + 7)
    np.testing.assert_allclose(d.qpos[q], dt.qpos[q], atol=1e-6)
    assert d.xpos[ob, 2] == pytest.approx(s * mesh_asset.rest_height_m, abs=1e-3)
    assert mesh_asset.rest_height_m == pytest.approx(0.05, abs=1e-6)
    assert top == pytest.approx(0.002 + s * 0.2, abs=1e-6)  # the top face, at qpos0


def test_mesh_object_mass(mesh_asset):
    scene = build_scene(SceneConfig(object_folder=mesh_asset.folder))
    info = model_info(scene)
    p = sample_params(RandomizationConfig(object_scale=None), info, np.random.default_rng(0), 8)
    assert (p.object_scale == 1.0).all() and p.object_mass_kg.std() > 0
    m = _fresh(scene)
    apply_params(m, p, 3)
    ob = info.object_body_ids[0]
    assert m.body_mass[ob] == pytest.approx(p.object_mass_kg[3])
    np.testing.assert_array_equal(m.geom_size, scene.model.geom_size)
    np.testing.assert_array_equal(m.mesh_vert, scene.model.mesh_vert)


def test_backend_randomized_is_deterministic_threaded():
    cfg = RandomizationConfig()
    a = CpuBackend(4, randomization=cfg, seed=7)
    b = CpuBackend(4, randomization=cfg, seed=7, num_threads=2)
    np.testing.assert_array_equal(a.params.kp_scale, b.params.kp_scale)
    rng = np.random.default_rng(0)
    for _ in range(3):
        act = rng.normal(0, 0.05, (4, a.num_actions))
        a.step(act)
        b.step(act)
    np.testing.assert_array_equal(a.qpos, b.qpos)
    b.close()
    # Re-drawing a subset changes only those envs' models.
    before = [m.geom_friction.copy() for m in a.models]
    p = sample_params(cfg, a.model_info, np.random.default_rng(1), 4)
    a.set_dynamics(p, [2])
    assert not np.array_equal(a.models[2].geom_friction, before[2])
    np.testing.assert_array_equal(a.models[1].geom_friction, before[1])
    other = build_scene(SceneConfig(fixed_base=True))
    with pytest.raises(ConfigError, match="another scene"):
        a.set_dynamics(sample_params(cfg, model_info(other), np.random.default_rng(0), 4))
