"""The simulation piece: actuation table, scene, terrain and the CPU backend."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from hoidata.errors import ConfigError
from sim.actuation import joint_actuation
from sim.cpu_backend import CpuBackend
from sim.scene import SceneConfig, build_scene
from sim.terrain import SCALE_RANGE, TerrainConfig, heightfield_grid, terrain_height

W = 2 * math.pi * 10.0


@pytest.fixture(scope="module")
def scene():
    return build_scene()


@pytest.fixture(scope="module")
def box_asset(tmp_path_factory):
    from hoidata.objects.library import build_object

    return build_object("box", tmp_path_factory.mktemp("objects"), seed=1, template_points=16)


def test_actuation_table_covers_29_joints(scene):
    table = scene.actuation
    assert len(table) == 29 == scene.model.nu
    assert table.names == tuple(scene.model.joint(j).name for j in range(1, 30))
    assert np.all(table.stiffness > 0) and np.all(table.damping > 0)
    np.testing.assert_allclose(table.stiffness, table.armature * W**2)
    np.testing.assert_allclose(table.damping, 2 * 2.0 * table.armature * W)
    knee = table["left_knee_joint"]
    assert (knee.motor, knee.armature, knee.effort_limit) == ("7520_22", 0.025101925, 139.0)
    ankle = table["right_ankle_roll_joint"]
    assert ankle.motor == "5020x2" and ankle.effort_limit == 50.0
    assert ankle.armature == pytest.approx(2 * 0.003609725)
    assert table["left_wrist_pitch_joint"].effort_limit == 5.0
    assert table["waist_yaw_joint"].motor == "7520_14"
    assert table["waist_pitch_joint"].motor == "5020x2"
    assert table["left_hip_roll_joint"].velocity_limit == 20.0
    with pytest.raises(ConfigError, match="left_knee_joint"):
        table["left_toe_joint"]
    with pytest.raises(ConfigError, match="no G1 motor"):
        joint_actuation("tail_joint")
    assert "| left_knee_joint | 7520_22 |" in table.markdown()


def test_scene_compiles_with_gains_and_armature(scene):
    m = scene.model
    assert m.opt.timestep == 0.005 and scene.decimation == 4
    assert scene.policy_dt_s == pytest.approx(0.02)
    t = scene.actuation
    np.testing.assert_allclose(m.dof_armature[scene.joint_dof_adr], t.armature)
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], t.stiffness)
    np.testing.assert_allclose(m.actuator_biasprm[:, 1], -t.stiffness)
    np.testing.assert_allclose(m.actuator_biasprm[:, 2], -t.damping)
    np.testing.assert_allclose(m.actuator_forcerange[:, 1], t.effort_limit)
    assert scene.num_actions == 23
    assert not any("wrist" in n for n in scene.action_joint_names)
    assert list(scene.action_joint_names) == [n for n in scene.joint_names if "wrist" not in n]
    assert scene.object_body_id is None and scene.terrain_geoms == ()


def test_scene_with_terrain_and_object(box_asset):
    pos = (0.5, 0.8, box_asset.rest_height_m + 0.002)
    cfg = SceneConfig(
        terrain=TerrainConfig("stairs"), object_folder=box_asset.folder, object_pos=pos
    )
    s = build_scene(cfg)
    assert len(s.terrain_geoms) == 6
    assert s.object_body_id is not None and s.model.nq == 36 + 7
    assert s.model.body(s.object_body_id).name == box_asset.name
    assert s.model.body_rootid[s.object_body_id] != s.robot_body_ids[0]
    backend = CpuBackend(2, scene=s)
    backend.step(np.zeros((2, 23)))
    assert np.isfinite(backend.qpos).all()
    # The box rests on the floor beside the robot, where it was put.
    k = backend.body_index(box_asset.name)
    assert abs(backend.body_pos_w[0, k, 2] - box_asset.rest_height_m) < 0.01
    slope = build_scene(SceneConfig(terrain=TerrainConfig("slope", slope_deg=15)))
    assert slope.terrain_geoms == ("terrain_slope_0", "terrain_slope_platform")


def test_mujoco_pd_matches_the_law(scene):
    m = scene.model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    d.qpos[:] = m.qpos0
    d.qpos[scene.joint_qpos_adr] += rng.normal(0, 0.1, 29)
    d.qvel[scene.joint_dof_adr] = rng.normal(0, 2.0, 29)
    target = d.qpos[scene.joint_qpos_adr] + rng.normal(0, 1.0, 29)  # some saturate
    d.ctrl[:] = target
    mujoco.mj_forward(m, d)
    expected = scene.actuation.torque(
        target, d.qpos[scene.joint_qpos_adr], d.qvel[scene.joint_dof_adr]
    )
    assert np.any(np.abs(expected) == scene.actuation.effort_limit)
    np.testing.assert_allclose(d.actuator_force, expected, rtol=1e-9, atol=1e-9)


def test_pd_holds_the_hanging_robot():
    """Fixed base, q_target = q0 for 2 s: the joints come to rest where the PD torque
    (plus a joint-limit force) balances gravity. With mjlab's gains the torso sags the
    waist pitch onto its 0.52 rad limit (15 N m needed, k_p = 28.5 N m/rad); every other
    joint stays within 0.11 rad of its target."""
    backend = CpuBackend(1, SceneConfig(fixed_base=True))
    q0 = backend.joint_pos
    for _ in range(100):
        backend.step_targets(q0)
    err = np.abs(backend.joint_pos - q0)[0]
    names = backend.joint_names
    waist = names.index("waist_pitch_joint")
    assert err[waist] == pytest.approx(0.52, abs=0.01)
    assert np.delete(err, waist).max() < 0.11
    assert np.abs(backend.joint_vel).max() < 0.05
    d, dofs = backend.datas[0], backend.scene.joint_dof_adr
    np.testing.assert_allclose(
        d.actuator_force + d.qfrc_constraint[dofs] + d.qfrc_passive[dofs],
        d.qfrc_bias[dofs],
        atol=0.05,
    )


def test_standing_start_is_at_rest(scene):
    """qpos0 puts the feet on the floor: PD-holding q0, the robot carries its weight on
    its feet and the pelvis moves < 1 cm in the first 0.2 s. (With these gains a passive
    PD hold cannot balance the G1 for long: see docs/sim.md.)"""
    backend = CpuBackend(1, scene=scene)
    p0 = backend.body_pos_w[0, 0]
    q0 = backend.joint_pos
    for _ in range(5):
        backend.step_targets(q0)
    weight = scene.model.body_subtreemass[scene.robot_body_ids[0]] * 9.81
    assert backend.contact_force_w[0, :, 2].sum() == pytest.approx(weight, rel=0.15)
    feet = [backend.body_index(n) for n in ("left_ankle_roll_link", "right_ankle_roll_link")]
    assert backend.contact_force_w[0, feet, 2].sum() == pytest.approx(weight, rel=0.15)
    for _ in range(5):
        backend.step_targets(q0)
    p = backend.body_pos_w[0, 0]
    assert p[2] > 0.75 and np.linalg.norm(p - p0) < 0.01


def test_residual_actions_and_reset(scene):
    backend = CpuBackend(3, scene=scene)
    wrist = [i for i, n in enumerate(scene.joint_names) if "wrist" in n]
    q_before = backend.joint_pos
    a = np.full((3, 23), 0.05)
    backend.step(a)
    np.testing.assert_allclose(
        backend.joint_targets[:, scene.action_joint_ids], q_before[:, scene.action_joint_ids] + 0.05
    )
    np.testing.assert_allclose(backend.joint_targets[:, wrist], q_before[:, wrist])
    assert backend.time_s == pytest.approx([0.02] * 3)
    qpos = scene.model.qpos0.copy()
    qpos[0] = 0.5
    backend.reset([1], qpos=qpos)
    assert backend.qpos[1, 0] == 0.5 and backend.qpos[0, 0] != 0.5
    assert backend.time_s[1] == 0.0
    with pytest.raises(ConfigError, match="shape"):
        backend.step(np.zeros((3, 29)))
    with pytest.raises(ConfigError, match="env_ids"):
        backend.reset([3])
    assert backend.qpos.shape == (3, scene.model.nq) and backend.qvel.shape == (3, scene.model.nv)
    nb = scene.model.nbody - 1
    assert backend.body_pos_w.shape == (3, nb, 3) and backend.body_quat_w.shape == (3, nb, 4)
    assert backend.body_lin_vel_w.shape == (3, nb, 3) == backend.body_ang_vel_w.shape
    assert backend.contact_force_w.shape == (3, nb, 3) and backend.num_contacts.shape == (3,)


def test_body_velocities_match_mujoco(scene):
    backend = CpuBackend(1, scene=scene)
    rng = np.random.default_rng(3)
    for _ in range(5):
        backend.step(rng.normal(0, 0.2, (1, 23)))
    lin, ang = backend.body_lin_vel_w[0], backend.body_ang_vel_w[0]
    d = backend.datas[0]
    v = np.zeros(6)
    for b in range(1, scene.model.nbody):
        mujoco.mj_objectVelocity(scene.model, d, mujoco.mjtObj.mjOBJ_XBODY, b, v, 0)
        np.testing.assert_allclose(ang[b - 1], v[:3], atol=1e-10)
        np.testing.assert_allclose(lin[b - 1], v[3:], atol=1e-10)
    np.testing.assert_allclose(backend.body_pos_w[0, 0], backend.qpos[0, :3])


def test_deterministic(scene):
    rng = np.random.default_rng(7)
    actions = rng.normal(0, 0.1, (15, 4, 23))
    actions[:, 3] = actions[:, 0]
    runs = []
    for _ in range(2):
        backend = CpuBackend(4, scene=scene, seed=5)
        for a in actions:
            backend.step(a)
        runs.append((backend.qpos, backend.qvel, backend.body_quat_w, backend.contact_force_w))
    for x, y in zip(*runs, strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(runs[0][0][0], runs[0][0][3])  # same actions, same env state
    assert not np.array_equal(runs[0][0][0], runs[0][0][1])
    threaded = CpuBackend(4, scene=scene, seed=5, num_threads=2)
    for a in actions:
        threaded.step(a)
    np.testing.assert_array_equal(threaded.qpos, runs[0][0])
    threaded.close()
    a, b = CpuBackend(1, scene=scene, seed=5), CpuBackend(1, scene=scene, seed=5)
    assert a.rng.random() == b.rng.random()


def test_a_second_reset_is_mj_reset_data_bit_for_bit(box_asset):
    """`CpuBackend.reset` after the first sets the fresh state back instead of clearing
    the whole MjData: a pushed, stepped env (contacts, warm start, applied forces) reset
    a second time steps exactly like a fresh MjData after `mj_resetData`."""
    pos = (0.45, 0.2, box_asset.rest_height_m + 0.002)
    scene = build_scene(SceneConfig(object_folder=box_asset.folder, object_pos=pos))
    m = scene.model
    backend = CpuBackend(2, scene=scene, seed=3)
    rng = np.random.default_rng(4)
    qpos = m.qpos0.copy()
    qpos[2] += 0.02
    targets = np.tile(qpos[scene.joint_qpos_adr], (2, 1))
    for _ in range(2):  # the first reset takes the state, the second sets it back
        for _ in range(8):
            backend.apply_push(None, rng.normal(0, 0.3, (2, 3)))
            backend.step(rng.normal(0, 0.2, (2, 23)))
        backend.reset([0], qpos=qpos)
    for _ in range(6):
        backend.step_targets(targets)
    d = mujoco.MjData(m)
    mujoco.mj_resetData(m, d)
    d.qpos[:] = qpos
    d.ctrl[:] = qpos[scene.joint_qpos_adr]
    mujoco.mj_forward(m, d)
    for _ in range(6 * backend.decimation):
        d.ctrl[:] = targets[0]
        mujoco.mj_step(m, d)
    np.testing.assert_array_equal(backend.qpos[0], d.qpos)
    np.testing.assert_array_equal(backend.qvel[0], d.qvel)
    assert backend.time_s[0] == d.time


def _geom(model, name):
    g = model.geom(name)
    return model.geom_pos[g.id], model.geom_size[g.id], model.geom_quat[g.id]


def test_stairs_heights():
    cfg = TerrainConfig("stairs", step_height_m=0.12, step_width_m=0.25, num_steps=4, scale=1.1)
    s = build_scene(SceneConfig(terrain=cfg))
    for k in range(4):
        pos, size, _ = _geom(s.model, f"terrain_stairs_{k}")
        assert pos[2] + size[2] == pytest.approx((k + 1) * 0.12 * 1.1)
        assert pos[0] - size[0] == pytest.approx(1.0 + k * 0.25)
    x = 1.0 + 0.25 * np.arange(4) + 0.1
    np.testing.assert_allclose(terrain_height(cfg, x), 0.132 * np.arange(1, 5))
    assert terrain_height(cfg, np.array([0.5]))[0] == 0.0


def test_slope_angle():
    cfg = TerrainConfig("slope", slope_deg=12.0, slope_length_m=2.0, scale=0.9)
    s = build_scene(SceneConfig(terrain=cfg))
    m = s.model
    g = m.geom("terrain_slope_0").id
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, m.geom_quat[g])
    normal = mat.reshape(3, 3)[:, 2]  # the box's top face normal, world
    assert math.degrees(math.acos(normal[2])) == pytest.approx(12.0 * 0.9)
    assert normal[0] < 0  # rising along +x
    # The top face passes through the ramp's foot and its top edge.
    top_center = m.geom_pos[g] + normal * m.geom_size[g, 2]
    rise = 2.0 * math.tan(math.radians(10.8))
    assert top_center[2] == pytest.approx(rise / 2) and top_center[0] == pytest.approx(2.0)
    platform = m.geom("terrain_slope_platform").id
    assert m.geom_pos[platform, 2] + m.geom_size[platform, 2] == pytest.approx(rise)
    np.testing.assert_allclose(terrain_height(cfg, np.array([2.0, 5.0])), [rise / 2, rise])


@pytest.mark.parametrize("kind", ["stairs", "slope"])
def test_heightfield_terrain(kind):
    cfg = TerrainConfig(kind, method="heightfield", scale=1.2, step_height_m=0.1, slope_deg=10)
    s = build_scene(SceneConfig(terrain=cfg))
    m = s.model
    assert s.terrain_geoms == (f"terrain_{kind}_hfield",)
    x, y, heights = heightfield_grid(cfg)
    nrow, ncol = int(m.hfield_nrow[0]), int(m.hfield_ncol[0])
    assert (nrow, ncol) == heights.shape == (len(y), len(x))
    values = m.hfield_data[: nrow * ncol].reshape(nrow, ncol) * m.hfield_size[0, 2]
    np.testing.assert_allclose(values, heights, atol=1e-6)
    if kind == "stairs":
        # 6 steps of 0.12 m: the distinct heights of the grid are the step tops.
        np.testing.assert_allclose(np.unique(values.round(6)), 0.12 * np.arange(7), atol=1e-6)
    else:
        slope = np.diff(values[0]) / np.diff(x)
        ramp = slope[(x[1:] > 1.05) & (x[1:] < 3.95)]
        np.testing.assert_allclose(np.degrees(np.arctan(ramp)), 12.0, atol=1e-3)
    # The heightfield spans x from 0.2 m before the terrain's start, centred on its geom.
    g = m.geom(s.terrain_geoms[0]).id
    assert m.geom_pos[g, 0] - m.hfield_size[0, 0] == pytest.approx(0.8)
    backend = CpuBackend(1, scene=s)
    backend.step(np.zeros((1, 23)))
    assert np.isfinite(backend.qpos).all()


def test_terrain_scale_randomization():
    rng = np.random.default_rng(0)
    scales = [TerrainConfig("stairs").randomize_scale(rng).scale for _ in range(50)]
    assert min(scales) >= SCALE_RANGE[0] and max(scales) <= SCALE_RANGE[1]
    again = [TerrainConfig("stairs").randomize_scale(np.random.default_rng(0)).scale]
    assert again[0] == scales[0]
    with pytest.raises(ConfigError, match="unknown terrain"):
        TerrainConfig("lava")
    with pytest.raises(ConfigError, match="method"):
        TerrainConfig("stairs", method="voxels")


def test_reset_where_is_reset_of_the_masked_rows(box_asset):
    """`reset_where(mask, qpos, qvel)` (the task's restart: a mask and every env's row) puts
    the masked envs where `reset(ids, qpos[ids], qvel[ids])` does, bit for bit, and leaves
    the others; no substep has run in a reset env, so its torques and contact forces read
    zero until its next step, and a push before that step does not change them."""
    pos = (0.45, 0.2, box_asset.rest_height_m + 0.002)
    scene = build_scene(SceneConfig(object_folder=box_asset.folder, object_pos=pos))
    m = scene.model
    rng = np.random.default_rng(5)
    qpos = np.tile(m.qpos0, (3, 1))
    qpos[:, 2] += rng.uniform(0.0, 0.03, 3)
    qvel = rng.normal(0.0, 0.1, (3, m.nv))
    mask = np.array([True, False, True])
    a, b = CpuBackend(3, scene=scene, seed=1), CpuBackend(3, scene=scene, seed=1)
    acts = rng.normal(0, 0.2, (6, 3, 23))
    for x in acts[:3]:
        a.step(x)
        b.step(x)
    torque, force = a.joint_torque, a.contact_force_w
    assert (torque[1] != 0).any() and (force[1] != 0).any()
    a.reset_where(mask, qpos, qvel)
    b.reset([0, 2], qpos=qpos[mask], qvel=qvel[mask])
    for x, y in ((a.qpos, b.qpos), (a.qvel, b.qvel), (a.body_pos_w, b.body_pos_w)):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.qpos[mask], qpos[mask])
    np.testing.assert_array_equal(a.body_lin_vel_w, b.body_lin_vel_w)
    for name in ("joint_torque", "contact_force_w", "num_contacts"):
        new = getattr(a, name)
        assert (new[mask] == 0).all(), name
    np.testing.assert_array_equal(a.joint_torque[1], torque[1])  # env 1 goes on
    np.testing.assert_array_equal(a.contact_force_w[1], force[1])
    a.apply_push([0], np.array([0.3, 0.0, 0.0]))
    b.apply_push([0], np.array([0.3, 0.0, 0.0]))
    assert (a.contact_force_w[0] == 0).all() and a.body_lin_vel_w[0, 0, 0] > qvel[0, 0] + 0.29
    # env 0 from here on is a bare loop restarted with mj_setState: mj_resetData's state,
    # the reset qpos / qvel (and the push), the ctrl, whole mj_step calls
    d = mujoco.MjData(m)
    mujoco.mj_resetData(m, d)
    d.qpos[:], d.qvel[:] = qpos[0], qvel[0]
    d.qvel[scene.model.jnt_dofadr[0]] += 0.3
    for x in acts[3:]:
        a.step(x)
        b.step(x)
        d.ctrl[:] = a.joint_targets[0]
        for _ in range(a.decimation):
            mujoco.mj_step(m, d)
    np.testing.assert_array_equal(a.qpos, b.qpos)
    np.testing.assert_array_equal(a.qpos[0], d.qpos)
    np.testing.assert_array_equal(a.qvel[0], d.qvel)
    assert (a.joint_torque[mask] != 0).any() and (a.contact_force_w[mask] != 0).any()
    bad = qpos.copy()
    bad[2, 9] = np.nan
    with pytest.raises(ConfigError, match="must be finite"):
        a.reset_where(mask, bad, qvel)
    bad[2, 9] = 0.0
    bad[1, 9] = np.nan  # (a row not reset is not read)
    a.reset_where(mask, bad, qvel)
    with pytest.raises(ConfigError, match="bool"):
        a.reset_where(np.array([0, 2]), qpos, qvel)
    with pytest.raises(ConfigError, match=r"reset_where takes mask \(3,\)"):
        a.reset_where(mask[:2], qpos, qvel)
    with pytest.raises(ConfigError, match="reset_where takes"):
        a.reset_where(mask, qpos[:, :5], qvel)
