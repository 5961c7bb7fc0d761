"""The tracking task on the real retargeted OMOMO clip: references, resets, observations,
rewards, terminations, randomization and the standing controller."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from hoidata.errors import ConfigError, MotionError
from hoidata.rotations_torch import (
    quat_apply,
    quat_conj,
    quat_mul,
    quat_to_rot6d,
    tilt_angle,
    yaw_quat,
)
from sim import observations as ob
from sim import rewards as rw
from sim import terminations as term
from sim.randomization import RandomizationConfig
from sim.reference import load_reference
from sim.task import TaskConfig, TrackingEnv

pytestmark = pytest.mark.slow


def _random_quat(n: int, seed: int = 0) -> torch.Tensor:
    q = torch.randn(n, 4, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return q / q.norm(dim=-1, keepdim=True)


# -- rotation helpers --------------------------------------------------------------------


def test_quat_helpers_against_rotation_matrices():
    from scipy.spatial.transform import Rotation

    q = _random_quat(64)
    r = Rotation.from_quat(q[:, [1, 2, 3, 0]].numpy())  # scipy is xyzw
    v = torch.randn(64, 3, dtype=torch.float64)
    np.testing.assert_allclose(quat_apply(q, v).numpy(), r.apply(v.numpy()), atol=1e-12)
    mat = r.as_matrix()
    np.testing.assert_allclose(
        quat_to_rot6d(q).numpy(), np.concatenate([mat[:, :, 0], mat[:, :, 1]], 1), atol=1e-12
    )
    p = _random_quat(64, seed=1)
    both = Rotation.from_quat(p[:, [1, 2, 3, 0]].numpy()) * r
    np.testing.assert_allclose(
        quat_apply(quat_mul(p, q), v).numpy(), both.apply(v.numpy()), atol=1e-12
    )
    np.testing.assert_allclose(quat_apply(quat_conj(q), quat_apply(q, v)).numpy(), v, atol=1e-12)
    # yaw_quat keeps the heading of the x axis and drops the tilt
    x = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64).expand(64, 3)
    hx = quat_apply(q, x)[:, :2]
    yx = quat_apply(yaw_quat(q), x)
    np.testing.assert_allclose(yx[:, 2].numpy(), 0.0, atol=1e-12)
    np.testing.assert_allclose(
        torch.atan2(yx[:, 1], yx[:, 0]).numpy(), torch.atan2(hx[:, 1], hx[:, 0]).numpy(), atol=1e-9
    )
    assert torch.allclose(
        tilt_angle(q, quat_mul(yaw_quat(p), q)), torch.zeros(64, dtype=q.dtype), atol=1e-6
    )


def test_relative_pose_round_trip_and_fixed_points():
    root_p, root_q = torch.randn(8, 3, dtype=torch.float64), _random_quat(8)
    pos, quat = torch.randn(8, 5, 3, dtype=torch.float64), _random_quat(40, 2).reshape(8, 5, 4)
    pos_b, quat_b = ob.relative_pose(root_p, root_q, pos, quat)
    rq = root_q[:, None].expand(-1, 5, -1)
    torch.testing.assert_close(quat_apply(rq, pos_b) + root_p[:, None], pos)
    torch.testing.assert_close(
        quat_apply(quat_mul(rq, quat_b), torch.ones(8, 5, 3).double()),
        quat_apply(quat, torch.ones(8, 5, 3).double()),
    )
    # points carried from the reference object onto itself stay put; onto a moved object
    # they move rigidly with it
    obj_p, obj_q = torch.randn(8, 3, dtype=torch.float64), _random_quat(8, 3)
    pts = torch.randn(8, 2, 3, dtype=torch.float64)
    torch.testing.assert_close(ob.object_fixed_points_w(obj_p, obj_q, obj_p, obj_q, pts), pts)
    shift = torch.tensor([0.3, -0.2, 0.1], dtype=torch.float64)
    moved = ob.object_fixed_points_w(obj_p + shift, obj_q, obj_p, obj_q, pts)
    torch.testing.assert_close(moved, pts + shift)


def test_future_reference_of_the_current_pose():
    n, j = 4, 29
    root_p, root_q = torch.randn(n, 3), _random_quat(n).float()
    vel = torch.randn(n, 3)
    jp = torch.randn(n, 2, j)
    out = ob.future_reference(
        root_p,
        root_q,
        root_p[:, None].expand(-1, 2, -1),
        root_q[:, None].expand(-1, 2, -1),
        vel[:, None].expand(-1, 2, -1),
        jp,
    ).reshape(n, 2, 12 + j)
    torch.testing.assert_close(out[..., :3], torch.zeros(n, 2, 3), atol=1e-6, rtol=0)
    eye6 = torch.tensor([1.0, 0, 0, 0, 1, 0]).expand(n, 2, 6)
    torch.testing.assert_close(out[..., 3:9], eye6, atol=1e-6, rtol=0)
    torch.testing.assert_close(out[..., 12:], jp)


def test_termination_terms():
    q = torch.tensor([[1.0, 0, 0, 0]] * 3)
    ref_p = torch.tensor([[0.0, 0, 0.78]] * 3)
    p = torch.tensor([[0.0, 0, 0.78], [0.0, 0, 0.4], [5.0, 0, 0.7]])
    assert term.fell(p, q, ref_p, q).tolist() == [False, True, False]
    tilted = torch.tensor([[np.cos(0.6), np.sin(0.6), 0, 0]] * 3, dtype=torch.float32)
    assert term.fell(ref_p, tilted, ref_p, q).all()  # 1.2 rad of roll
    assert not term.fell(ref_p, quat_mul(torch.tensor([[0.0, 0, 0, 1]] * 3), q), ref_p, q).any()
    obj = torch.tensor([[0.5, 0, 0.0], [0.5, 0, 0.0], [1.0, 0, 0.0]])
    ref_obj = torch.tensor([[0.5, 0, 0.0]] * 3)
    c = torch.tensor([1.0, 0.0, 1.0])
    assert term.object_lost(obj, ref_obj, c).tolist() == [False, False, True]
    assert term.clip_end(torch.tensor([3, 4]), torch.tensor([5, 5])).tolist() == [False, True]


# -- the task on the real clip -------------------------------------------------------------


@pytest.fixture(scope="module")
def motion_path(omomo_retarget, tmp_path_factory):
    path = tmp_path_factory.mktemp("task") / "sub3_largebox_003.npz"
    omomo_retarget.motion.save(path)
    return path


@pytest.fixture(scope="module")
def reference(motion_path):
    return load_reference(motion_path)


@pytest.fixture(scope="module")
def task_cfg(motion_path, tmp_path_factory):
    return TaskConfig(motions=(motion_path,), cache_dir=tmp_path_factory.mktemp("cache"))


def test_reference_at_the_policy_rate(reference, omomo_retarget):
    src = omomo_retarget.motion
    assert reference.fps == 50.0
    assert reference.num_frames == int(np.floor((src.num_frames - 1) / src.fps * 50 + 1e-9)) + 1
    assert reference.command_v.shape == (reference.num_frames, 3)
    assert set(torch.unique(reference.contact_phase).tolist()) == {0.0, 1.0}
    # velocities integrate back to positions
    dp = (reference.body_pos_w[2:, 0] - reference.body_pos_w[:-2, 0]) * 25.0
    torch.testing.assert_close(reference.body_lin_vel_w[1:-1, 0], dp, atol=1e-4, rtol=0)
    assert reference.has_object and reference.object_pos_w.shape == (reference.num_frames, 3)


def test_reference_rejects_commands_of_another_clip(motion_path, tmp_path):
    bad = tmp_path / "x.commands.npz"
    np.savez(bad, fps=np.array(50.0), v=np.zeros((7, 3)), c=np.zeros(7), t_s=np.arange(7) / 50)
    with pytest.raises(MotionError, match="rerun `vaic commands`"):
        load_reference(motion_path, commands_path=bad)
    with pytest.raises(MotionError, match="joint_names"):
        load_reference(motion_path, joint_names=("a_joint",))


@pytest.fixture(scope="module")
def env(task_cfg, reference):
    e = TrackingEnv(task_cfg, 4, seed=3, references=[reference])
    yield e
    e.close()


def test_reset_puts_robot_and_object_in_the_reference_state(env, reference):
    env.reset()
    s = env.state
    g = env.lib.index(env.motion, env.frame)
    torch.testing.assert_close(
        s.body_pos_w[:, : len(reference.body_names)], reference.body_pos_w[g], atol=2e-3, rtol=0
    )
    torch.testing.assert_close(s.joint_pos, reference.joint_pos[g], atol=1e-5, rtol=0)
    o = env._object_body
    torch.testing.assert_close(s.body_pos_w[:, o], reference.object_pos_w[g], atol=1e-5, rtol=0)
    torch.testing.assert_close(
        s.body_lin_vel_w[:, 0], reference.body_lin_vel_w[g, 0], atol=1e-4, rtol=0
    )
    assert (env.frame < reference.num_frames - 1).all()


def test_observation_groups(env, task_cfg):
    from tensordict import TensorDict

    obs = env.reset()
    assert isinstance(obs, TensorDict) and obs.batch_size == torch.Size([4])
    n, j, b, e = 4, 29, 30, 4
    k = len(task_cfg.future_steps)
    p = task_cfg.template_points
    hist = task_cfg.history_steps * (2 * j + 3)
    scan = 11 * 7
    teacher = (
        hist
        + 6
        + 6 * b
        + k * (12 + j)
        + 1
        + 15
        + 3 * p
        + k * e * 3
        + k * e
        + 1
        + 23
        + j
        + 3 * e
        + 3
        + scan
        + len(env.dynamics_names)
    )
    student = hist + 3 + 23 * task_cfg.action_history + 3 + 1 + 3 * p
    assert env.obs_shapes == {
        "teacher": (n, teacher),
        "critic": (n, teacher),
        "student": (n, student),
        "object_state": (n, 15),
        "depth": (n, 1, 36, 64),
    }
    for v in obs.values():
        assert torch.isfinite(v).all()
    assert (obs["depth"] == 0).all()  # zero_fill by default
    # the layout slices cover each group exactly once, in order
    for group, terms in env.observation_layout.items():
        width = obs[group][0].numel()
        covered = torch.zeros(width, dtype=torch.long)
        for sl in terms.values():
            covered[sl] += 1
        assert (covered == 1).all(), group
    lay = env.observation_layout
    # the student's template is the object's canonical template, the same in every env
    tpl = obs["student"][:, lay["student"]["object_template"]]
    torch.testing.assert_close(tpl, tpl[:1].expand_as(tpl))
    torch.testing.assert_close(
        tpl[0].reshape(p, 3), torch.as_tensor(env.object_asset.template()[:p], dtype=torch.float32)
    )
    # the clean object state is the teacher's up to its noise (sigma 0.01)
    clean = obs["object_state"]
    noisy = obs["teacher"][:, lay["teacher"]["object_state"]]
    assert 0 < (noisy - clean).abs().max() < 0.1
    # the flat-floor height scan is the pelvis height everywhere
    scan_obs = obs["teacher"][:, lay["teacher"]["height_scan"]]
    torch.testing.assert_close(scan_obs, env.state.body_pos_w[:, :1, 2].expand_as(scan_obs))
    torch.testing.assert_close(
        obs["teacher"][:, lay["teacher"]["dynamics"]], env._dynamics, rtol=0, atol=0
    )


def _track_reference(env) -> torch.Tensor:
    ref = env._ref(env.frame + 1)
    return (ref["joint_pos"] - env.state.joint_pos)[:, env.backend.scene.action_joint_ids]


def test_rewards_high_near_the_reference_and_episode_bookkeeping(env):
    env.reset()
    obs, reward, done, extras = env.step(_track_reference(env))
    terms = extras["reward_terms"]
    w = env.cfg.rewards
    assert set(terms) == set(rw.REWARD_TERMS)
    assert terms["joint_pos"].min() > 0.8 * w.joint_pos
    assert terms["root_pos"].min() > 0.9 * w.root_pos
    assert terms["object_pos"].min() > 0.8 * w.object_pos
    assert (terms["survival"] == w.survival).all()
    assert torch.allclose(reward, sum(terms.values()))
    assert not done.any()
    assert set(extras["log"]) >= {f"/reward/{k}" for k in rw.REWARD_TERMS}
    # far from the reference joints, the prior drops
    env.reset()
    _, _, _, extras = env.step(torch.full((4, 23), 0.5))
    assert (extras["reward_terms"]["joint_pos"] < terms["joint_pos"]).all()


def test_fall_terminates_and_clip_end_times_out(task_cfg, reference):
    e = TrackingEnv(
        dataclasses.replace(task_cfg, random_start=False), 2, seed=0, references=[reference]
    )
    try:
        # env 1 is put at the clip's second-to-last frame: one step reaches the end
        e.frame[1] = reference.num_frames - 2
        qpos = e.backend.qpos
        qpos[0, 2] -= 0.4  # env 0: pelvis 40 cm below the reference
        e.backend.reset([0], qpos=qpos[:1])
        _, _, done, extras = e.step(torch.zeros(2, 23))
        assert extras["terminated"].tolist() == [True, False]
        assert extras["time_outs"].tolist() == [False, True]
        assert done.all() and "episode" in extras
        assert e.frame[0] == 0 and e.episode_length.tolist() == [0, 0]  # both were reset
    finally:
        e.close()


def test_a_reset_in_the_step_leaves_the_callers_actions_alone(task_cfg, reference):
    # rsl_rl stores the actions it passed to step() after the step: a reset env's row must
    # keep what the policy chose, while its first observation shows no applied action
    e = TrackingEnv(task_cfg, 2, seed=0, references=[reference])
    try:
        qpos = e.backend.qpos
        qpos[0, 2] -= 0.4  # env 0 falls in the next step
        e.backend.reset([0], qpos=qpos[:1])
        actions = torch.full((2, 23), 0.25)
        obs, _, done, _ = e.step(actions)
        assert done.tolist() == [True, False]
        assert (actions == 0.25).all()
        applied = obs["teacher"][:, e.observation_layout["teacher"]["applied_actions"]]
        assert (applied[0] == 0).all() and torch.allclose(applied[1], actions[1])
        # an explicit reset of the other env before the next step: env 0 still starts over
        obs = e.reset([1])
        applied = obs["teacher"][:, e.observation_layout["teacher"]["applied_actions"]]
        assert (applied == 0).all()
    finally:
        e.close()


def test_same_seed_same_rollout(task_cfg, reference):
    cfg = dataclasses.replace(task_cfg, randomization=RandomizationConfig())
    outs = []
    for _ in range(2):
        e = TrackingEnv(cfg, 3, seed=11, references=[reference])
        acts = torch.randn(20, 3, 23, generator=torch.Generator().manual_seed(5)) * 0.05
        seq = []
        for a in acts:
            obs, r, d, _ = e.step(a)
            seq.append((obs["teacher"].clone(), obs["student"].clone(), r.clone(), d.clone()))
        e.close()
        outs.append(seq)
    for a, b in zip(*outs, strict=True):
        for x, y in zip(a, b, strict=True):
            assert torch.equal(x, y)
    e = TrackingEnv(dataclasses.replace(cfg), 3, seed=12, references=[reference])
    obs, *_ = e.step(torch.zeros(3, 23))
    e.close()
    assert not torch.equal(obs["teacher"], outs[0][0][0])


def test_randomized_task_observes_its_dynamics(task_cfg, reference):
    e = TrackingEnv(
        dataclasses.replace(task_cfg, randomization=RandomizationConfig()),
        3,
        seed=1,
        references=[reference],
    )
    try:
        dyn = e.obs["teacher"][:, e.observation_layout["teacher"]["dynamics"]]
        assert not torch.equal(dyn[0], dyn[1])  # per-env draws
        kp = [i for i, n in enumerate(e.dynamics_names) if n.startswith("kp_scale/")]
        assert ((dyn[:, kp] >= 0.9 - 1e-6) & (dyn[:, kp] <= 1.1 + 1e-6)).all()
        assert e._delay is not None and e._delay.delays.min() >= 2 and e._delay.delays.max() <= 6
        # a non-finite action is refused before the delay buffers it (or a push goes first)
        qpos = e.backend.qpos
        a = torch.zeros(3, 23)
        a[2, 0] = math.nan
        with pytest.raises(ConfigError, match="actions must be finite"):
            e.step(a)
        assert np.array_equal(e.backend.qpos, qpos)
        e.step(torch.zeros(3, 23))
    finally:
        e.close()


def test_depth_in_the_student_observation(task_cfg, reference):
    from sim.depth import DepthCameraConfig

    cfg = dataclasses.replace(task_cfg, depth=DepthCameraConfig())
    e = TrackingEnv(cfg, 2, seed=0, references=[reference])
    try:
        obs, *_ = e.step(torch.zeros(2, 23))
        d = obs["depth"]
        assert d.shape == (2, 1, 36, 64)
        valid = d[d > 0]
        # the floor ahead of the torso camera: normalized to [0, 1] after clamping to
        # [0.1, 3.0] m, in 100 levels, not all equal
        assert valid.numel() > 0.5 * d.numel()
        assert valid.min() >= 0.0 and valid.max() <= 1.0 + 1e-6 and valid.std() > 0.02
        levels = d * 99
        torch.testing.assert_close(levels, levels.round(), atol=1e-4, rtol=0)
        # the delay is the episode's: frames only move forward in time
        delays = [s.noise.delay for s in e._depth_cam.sensors]
        for _ in range(5):
            e.step(torch.zeros(2, 23))
            assert [s.noise.last_delay for s in e._depth_cam.sensors] == delays
    finally:
        e.close()


def test_task_config_errors(task_cfg, reference):
    with pytest.raises(ConfigError, match="future_steps"):
        TaskConfig(future_steps=(0,))
    with pytest.raises(ConfigError, match="motions is empty"):
        TrackingEnv(TaskConfig(), 1)
    with pytest.raises(ConfigError, match="valid backends: cpu, warp"):
        TrackingEnv(task_cfg, 1, references=[reference], backend="gpu")
    with pytest.raises(ConfigError, match="fps"):  # one policy rate
        TrackingEnv(task_cfg, 1, references=[dataclasses.replace(reference, fps=30.0)])
    e = TrackingEnv(task_cfg, 2, references=[reference])
    try:
        with pytest.raises(ConfigError, match=r"shape \(2, 23\)"):
            e.step(torch.zeros(2, 29))
        applied, qpos = e._applied, e.backend.qpos
        for bad in (math.nan, math.inf, -math.inf):
            a = torch.zeros(2, 23)
            a[1, 5] = bad
            with pytest.raises(ConfigError, match="actions must be finite"):
                e.step(a)
        # refused before anything changed: no applied action kept, no physics stepped
        assert e._applied is applied and np.array_equal(e.backend.qpos, qpos)
        obs = e.reset(torch.tensor([0]))
        assert torch.isfinite(obs["teacher"]).all()
        a = torch.zeros(2, 23)
        a[0, 0], a[1, 1] = math.inf, -math.inf  # (their sum is nan, not 0)
        with pytest.raises(ConfigError, match="actions must be finite"):
            e.step(a)
    finally:
        e.close()


def test_a_new_episode_observes_no_torque_or_contact_force_yet(task_cfg, reference):
    # no substep has run since the reset: the teacher's effector forces and joint torques
    # read zero in the first observation, the last substep's after the next step
    e = TrackingEnv(task_cfg, 2, seed=0, references=[reference])
    try:
        lay = e.observation_layout["teacher"]
        obs = e.reset()
        for name in ("effector_forces", "joint_torques"):
            assert (obs["teacher"][:, lay[name]] == 0).all(), name
        obs, _, done, _ = e.step(torch.zeros(2, 23))
        assert not done.any()
        assert (obs["teacher"][:, lay["joint_torques"]] != 0).any()
        assert torch.equal(obs["teacher"][:, lay["joint_torques"]], e.state.joint_torque)
        # a step that finishes env 0: its new episode starts at zero, env 1 goes on
        qpos = e.backend.qpos
        qpos[0, 2] -= 0.4
        e.backend.reset([0], qpos=qpos[:1])
        obs, _, done, _ = e.step(torch.zeros(2, 23))
        assert done.tolist() == [True, False]
        torques = obs["teacher"][:, lay["joint_torques"]]
        assert (torques[0] == 0).all() and (torques[1] != 0).any()
    finally:
        e.close()


# -- regressions -------------------------------------------------------------------------


def test_reset_velocities_follow_mujoco_free_joint_conventions(env, reference):
    """qvel[0:3] is the world linear velocity, qvel[3:6] the body-frame angular velocity: the
    pelvis and object velocities after a reset are the reference's world velocities."""
    env.reset()
    s, g, o = env.state, env.lib.index(env.motion, env.frame), env._object_body
    atol = dict(atol=1e-4, rtol=0)
    torch.testing.assert_close(s.body_ang_vel_w[:, 0], reference.body_ang_vel_w[g, 0], **atol)
    torch.testing.assert_close(s.body_lin_vel_w[:, o], reference.object_lin_vel_w[g], **atol)
    torch.testing.assert_close(s.body_ang_vel_w[:, o], reference.object_ang_vel_w[g], **atol)
    assert reference.body_ang_vel_w[g, 0].abs().max() > 0.05  # not trivially zero


def test_partial_reset_leaves_the_other_envs_histories(env):
    env.reset()
    for _ in range(2):
        env.step(torch.zeros(4, 23))
    hist, student = env._hist.clone(), env._student_hist.clone()
    env.reset([0])
    assert torch.equal(env._hist[1:], hist[1:]) and torch.equal(env._student_hist[1:], student[1:])
    assert torch.equal(env._hist[0], env._hist[0, :1].expand_as(env._hist[0]))
    with pytest.raises(ConfigError, match=r"env_ids must be in \[0, 4\)"):
        env.reset([4])


def test_fall_on_the_last_frame_and_episode_sums_after_reset(task_cfg, reference):
    e = TrackingEnv(
        dataclasses.replace(task_cfg, random_start=False), 2, seed=0, references=[reference]
    )
    try:
        for _ in range(3):
            e.step(torch.zeros(2, 23))
        e.reset()  # a reset ends the episodes: their reward sums restart
        assert e.episode_sums and all((v == 0).all() for v in e.episode_sums.values())
        e.frame[:] = reference.num_frames - 2  # one step reaches the clip's end
        qpos = e.backend.qpos
        qpos[0, 2] -= 0.4  # env 0 falls on the last frame
        e.backend.reset([0], qpos=qpos[:1])
        e.state = e.backend.state()
        _, _, done, extras = e.step(torch.zeros(2, 23))
        assert done.all()
        assert extras["terminated"].tolist() == [True, False]
        assert extras["time_outs"].tolist() == [False, True]  # a failure is no truncation
        for k, v in extras["reward_terms"].items():
            assert extras["episode"][f"/episode_reward/{k}"] == pytest.approx(
                float(v.mean()), abs=1e-6
            )
    finally:
        e.close()


def test_push_of_the_previous_episode_is_not_observed_after_a_reset(env):
    env.reset()
    env._push_dv = torch.ones(4, 3)
    env.reset([0])
    push = env.obs["teacher"][:, env.observation_layout["teacher"]["push_velocity"]]
    assert (push[0] == 0).all() and (push[1:] != 0).any()
    env._push_dv = torch.zeros(4, 3)


def test_noise_from_a_cpu_generator_on_any_device():
    x = torch.zeros(5, 3)
    gn = ob.gaussian_noise(x, 0.05, torch.Generator().manual_seed(0))
    torch.testing.assert_close(
        gn, torch.randn(5, 3, generator=torch.Generator().manual_seed(0)) * 0.05
    )
    a = ob.uniform_noise(x, 0.1, torch.Generator().manual_seed(0))
    b = x + (2 * torch.rand(5, 3, generator=torch.Generator().manual_seed(0)) - 1) * 0.1
    assert torch.equal(a, b) and a.abs().max() <= 0.1
    if torch.cuda.is_available():  # the task's generator is a CPU one, its device may be cuda
        c = ob.uniform_noise(x.cuda(), 0.1, torch.Generator().manual_seed(0))
        assert c.device.type == "cuda" and torch.equal(c.cpu(), a)


def test_rsl_rl_style_accessors(env, reference):
    obs = env.reset()
    assert env.get_observations() is obs
    assert env.max_episode_length == reference.num_frames - 1
    assert env.num_envs == 4 and env.num_actions == 23


def test_the_task_on_the_warp_backend_matches_the_cpu_backend(task_cfg, reference):
    pytest.importorskip("mujoco_warp")
    # The OMOMO box is a mesh: MuJoCo Warp 4.0.0 cannot scale its mesh per world.
    rand = RandomizationConfig(object_scale=None)
    cfg = dataclasses.replace(task_cfg, random_start=False, randomization=rand)
    envs = [TrackingEnv(cfg, 2, seed=4, references=[reference], backend=b) for b in ("cpu", "warp")]
    try:
        cpu, gpu = envs
        dyn = cpu.observation_layout["teacher"]["dynamics"]
        assert gpu.dynamics_names == cpu.dynamics_names
        torch.testing.assert_close(gpu.obs["teacher"][:, dyn], cpu.obs["teacher"][:, dyn])
        # the contact forces right after a reset are the last solve's on each backend (the
        # CPU backend runs mj_forward at reset): compare everything else
        keep = torch.ones(cpu.obs["teacher"].shape[1], dtype=torch.bool)
        keep[cpu.observation_layout["teacher"]["effector_forces"]] = False
        torch.testing.assert_close(
            gpu.obs["teacher"][:, keep], cpu.obs["teacher"][:, keep], atol=0.05, rtol=0
        )
        acts = torch.randn(5, 2, 23, generator=torch.Generator().manual_seed(0)) * 0.02
        for a in acts:
            _, r_cpu, d_cpu, _ = cpu.step(a)
            _, r_gpu, d_gpu, _ = gpu.step(a)
            assert torch.equal(d_cpu, d_gpu)
            torch.testing.assert_close(r_gpu, r_cpu, atol=0.05, rtol=0.02)
    finally:
        for e in envs:
            e.close()


def test_terrain_scale_is_drawn_from_the_seed(task_cfg, reference):
    from sim.terrain import TerrainConfig

    cfg = dataclasses.replace(
        task_cfg, terrain=TerrainConfig("stairs"), randomize_terrain_scale=True
    )
    scales = []
    for seed in (0, 1):
        e = TrackingEnv(cfg, 1, seed=seed, references=[reference])
        scales.append(e.terrain.scale)
        assert e.backend.scene.terrain_geoms  # the stairs are in the scene
        e.close()
    assert all(0.8 <= s <= 1.2 for s in scales) and scales[0] != scales[1]
    e = TrackingEnv(
        dataclasses.replace(cfg, randomize_terrain_scale=False), 1, references=[reference]
    )
    assert e.terrain.scale == 1.0
    e.close()


def test_termination_reasons_are_reported(task_cfg, reference):
    e = TrackingEnv(
        dataclasses.replace(task_cfg, random_start=False), 1, seed=0, references=[reference]
    )
    try:
        qpos = e.backend.qpos
        qpos[0, 2] -= 0.4
        e.backend.reset([0], qpos=qpos)
        _, _, done, extras = e.step(torch.zeros(1, 23))
        assert done.tolist() == [True]
        assert extras["terminations"]["fell"].tolist() == [True]
        assert extras["terminations"]["object_lost"].tolist() == [False]
        assert isinstance(extras["episode_length"], torch.Tensor)
    finally:
        e.close()


def test_depth_on_the_warp_backend_matches_the_cpu_camera(task_cfg, reference):
    pytest.importorskip("mujoco_warp")
    from sim.depth import DepthCameraConfig, DepthNoiseConfig

    clean = DepthCameraConfig(noise=DepthNoiseConfig.off())
    cfg = dataclasses.replace(task_cfg, random_start=False, depth=clean)
    envs = [TrackingEnv(cfg, 2, seed=0, references=[reference], backend=b) for b in ("cpu", "warp")]
    try:
        cpu, gpu = envs
        for e in envs:
            e.frame[1] = 150  # env 1 mid-carry: the box right in front of the camera
        for e in envs:
            e.backend.reset([1], qpos=_qpos_at(e, 150))
        obs_cpu, *_ = cpu.step(torch.zeros(2, 23))
        obs_gpu, *_ = gpu.step(torch.zeros(2, 23))
        d_cpu, d_gpu = obs_cpu["depth"], obs_gpu["depth"].cpu()
        assert d_gpu.shape == d_cpu.shape == (2, 1, 36, 64)
        # one step of float32 vs float64 physics apart: the same picture to a few mm
        assert (d_gpu - d_cpu).abs().median() < 2e-3
        assert ((d_gpu - d_cpu).abs() < 0.02).float().mean() > 0.98
    finally:
        for e in envs:
            e.close()


def _qpos_at(env, frame: int) -> np.ndarray:
    """(1, nq) qpos of the first reference at `frame` (robot and object)."""
    qpos, _ = env.reference_state(env._ref(torch.tensor([frame]), torch.tensor([0])))
    return qpos.numpy()


def test_the_teachers_template_is_the_scaled_object(task_cfg, reference):
    cfg = dataclasses.replace(
        task_cfg, randomization=RandomizationConfig.disabled(), random_start=False
    )
    cfg = dataclasses.replace(
        cfg, randomization=dataclasses.replace(cfg.randomization, object_scale=(0.8, 1.2))
    )
    e = TrackingEnv(cfg, 2, seed=5, references=[reference])
    try:
        s = e.params.object_scale
        assert s[0] != s[1] and ((0.8 <= s) & (s <= 1.2)).all()
        p = cfg.template_points
        pts = e.obs["teacher"][:, e.observation_layout["teacher"]["object_points"]]
        pts = pts.reshape(2, p, 3)
        nominal = torch.as_tensor(e.object_asset.template()[:p], dtype=torch.float32)
        d_nom = torch.cdist(nominal, nominal)
        for i in range(2):
            # rigid motion + uniform scale: pairwise distances scale by s (object noise aside)
            torch.testing.assert_close(
                torch.cdist(pts[i], pts[i]), d_nom * float(s[i]), atol=1e-3, rtol=1e-4
            )
        # the student keeps the canonical template
        tpl = e.obs["student"][0, e.observation_layout["student"]["object_template"]]
        torch.testing.assert_close(tpl.reshape(p, 3), nominal)
    finally:
        e.close()


def test_dynamics_are_redrawn_at_each_reset(task_cfg, reference):
    from sim.task import training_config

    cfg = training_config(1, task_cfg.motions, object_kind="mesh", cache_dir=task_cfg.cache_dir)
    assert cfg.randomization is not None and cfg.randomization.redraw_per_episode
    assert cfg.rewards == rw.stage_weights(1) and cfg.depth.zero_fill
    e = TrackingEnv(cfg, 3, seed=2, references=[reference])
    try:
        lay = e.observation_layout["teacher"]["dynamics"]
        before = e.obs["teacher"][:, lay].clone()
        mass = [float(e.backend.models[i].body_mass[1]) for i in range(3)]
        e.reset([1])
        after = e.obs["teacher"][:, lay]
        assert torch.equal(after[[0, 2]], before[[0, 2]])
        assert not torch.equal(after[1], before[1])
        # the simulated model of env 1 changed with its observed dynamics
        assert float(e.backend.models[1].body_mass[1]) != mass[1]
        assert float(e.backend.models[0].body_mass[1]) == mass[0]
        ratio = e.params.link_mass_scale[1, 0]
        nominal = e.backend.model.body_mass[1]
        assert float(e.backend.models[1].body_mass[1]) == pytest.approx(nominal * ratio)
        # the delays follow the new draws
        assert int(e._delay.delays[1]) == int(e.params.action_delay_steps[1])
    finally:
        e.close()


def test_rsl_rl_on_policy_runner_drives_the_env(task_cfg, reference):
    """A few iterations of rsl-rl-lib 5.5.1's stock OnPolicyRunner with a tiny MLP (CPU)."""
    from rsl_rl.runners import OnPolicyRunner

    from sim.task import training_config

    cfg = training_config(1, task_cfg.motions, object_kind="mesh", cache_dir=task_cfg.cache_dir)
    e = TrackingEnv(cfg, 4, seed=0, references=[reference])
    train = {
        "num_steps_per_env": 8,
        "save_interval": 100,
        "obs_groups": {"actor": ["teacher"], "critic": ["critic"]},
        "algorithm": {"class_name": "PPO", "num_learning_epochs": 1, "num_mini_batches": 2},
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": [16],
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.5},
        },
        "critic": {"class_name": "MLPModel", "hidden_dims": [16]},
        "multi_gpu": None,
    }
    try:
        runner = OnPolicyRunner(e, train, log_dir=None, device="cpu")
        before = [p.detach().clone() for p in runner.alg.actor.parameters()]
        runner.learn(3)
        assert runner.current_learning_iteration == 2
        after = list(runner.alg.actor.parameters())
        assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))
    finally:
        e.close()


def test_teacher_object_points_are_the_student_template_transform(env):
    """The teacher's `object_points` is T(s_obj, P) of the clean `object_state` group,
    through the same function the student applies to its s_obj_hat (hoidata's template)."""
    from hoidata.objects.template import template_from_object_state_torch

    obs = env.get_observations()
    lay = env.observation_layout["teacher"]
    points = obs["teacher"][:, lay["object_points"]].reshape(env.num_envs, -1, 3)
    s_obj = obs["object_state"]
    assert env.cfg.randomization is None  # the nominal P is what each env simulates
    template = obs["student"][:, env.observation_layout["student"]["object_template"]]
    template = template.reshape(env.num_envs, -1, 3)
    want = template_from_object_state_torch(s_obj[:, :3], s_obj[:, 3:9], template)
    torch.testing.assert_close(points, want, atol=1e-5, rtol=1e-5)
