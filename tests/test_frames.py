"""The task's fused per-step paths (sim.frames, rewards.compute_rewards_stacked and the
env's shared frames) against the straightforward per-term functions they replace."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hoidata.rotations_torch import (
    projected_gravity,
    quat_apply,
    quat_apply_inverse,
    quat_normalize,
    quat_to_matrix,
    quat_to_rot6d,
    tilt_angle,
)
from sim import frames as fr
from sim import observations as ob
from sim import rewards as rw
from sim.randomization import RandomizationConfig
from sim.reference import load_reference
from sim.task import TaskConfig, TrackingEnv
from sim.terrain import terrain_height_torch

TOL = {"atol": 2e-5, "rtol": 1e-5}


def _quats(*shape: int, seed: int = 0, dtype=torch.float32) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return quat_normalize(torch.randn(*shape, 4, generator=g, dtype=dtype))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_rotation_matrices_and_frame_changes_match_the_quaternion_functions(dtype):
    q = _quats(7, 5, seed=1, dtype=dtype)
    r = fr.rotation_matrices(q)
    torch.testing.assert_close(r, quat_to_matrix(q))
    torch.testing.assert_close(fr.rot6d_of(r), quat_to_rot6d(q))
    v = torch.randn(7, 5, 3, generator=torch.Generator().manual_seed(2), dtype=dtype)
    root = fr.RootFrame.of(v[:, 0], q[:, 0])
    torch.testing.assert_close(root.axes(v), quat_apply_inverse(q[:, :1], v))
    torch.testing.assert_close(root.points(v), quat_apply_inverse(q[:, :1], v - v[:, :1]))
    torch.testing.assert_close(root.gravity, projected_gravity(q[:, 0]))
    ex = torch.zeros(7, 3, dtype=dtype)
    ex[:, 0] = 1.0
    torch.testing.assert_close(root.heading_xy, quat_apply(q[:, 0], ex)[:, :2])
    b = fr.RootFrame.of(v[:, 1], q[:, 1])
    torch.testing.assert_close(
        fr.tilt_from_gravity(root.gravity, b.gravity), tilt_angle(q[:, 0], q[:, 1])
    )


def test_stacked_rewards_equal_the_term_by_term_sum():
    g = torch.Generator().manual_seed(0)
    names = list(rw.REWARD_TERMS)
    terms = {k: torch.randn(6, generator=g) for k in names}
    weights = rw.stage_weights(1)
    total, weighted = rw.compute_rewards(terms, weights)
    total_s, weighted_s = rw.compute_rewards_stacked(terms, weights)
    torch.testing.assert_close(total_s, total)
    assert list(weighted_s) == list(weighted)
    for k in names:
        torch.testing.assert_close(weighted_s[k], weighted[k], rtol=0, atol=0)


@pytest.mark.slow
def test_the_envs_fused_terms_equal_the_per_term_functions(omomo_retarget, tmp_path):
    """A randomized env without noise, 12 steps of random actions: every clean teacher term
    and the state-only reward terms against the functions of sim.observations / rewards."""
    path = tmp_path / "clip.npz"
    omomo_retarget.motion.save(path)
    ref = load_reference(path)
    cfg = TaskConfig(
        motions=(path,),
        cache_dir=tmp_path,
        randomization=RandomizationConfig.paper("box"),
        student_proprio_noise=0.0,
        student_ang_vel_noise=0.0,
        teacher_object_noise=0.0,
        teacher_contact_noise=0.0,
    )
    env = TrackingEnv(cfg, 6, seed=4, references=[ref])
    try:
        rng = np.random.default_rng(0)
        lay, p, w = env.observation_layout, cfg.reward_params, cfg.rewards
        checked = 0
        for _ in range(12):
            a = torch.as_tensor(rng.normal(0, 0.1, (6, 23)), dtype=torch.float32)
            obs, _, done, extras = env.step(a)
            s = env.state  # after resets: what the observations are of
            rp, rq = s.body_pos_w[:, 0], s.body_quat_w[:, 0]
            lin, ang = s.body_lin_vel_w, s.body_ang_vel_w
            o = env.object_body_index
            t = obs["teacher"]

            def term(name, group="teacher", obs=obs):
                return obs[group][:, lay[group][name]]

            torch.testing.assert_close(
                term("root_velocity"), ob.root_velocity_b(rq, lin[:, 0], ang[:, 0]), **TOL
            )
            bodies = env._robot_bodies
            torch.testing.assert_close(
                term("body_velocity"),
                ob.body_velocities_b(rq, lin[:, bodies], ang[:, bodies]),
                **TOL,
            )
            fut = env.reference(env.frame[:, None] + torch.tensor(cfg.future_steps))
            torch.testing.assert_close(
                term("reference"),
                ob.future_reference(
                    rp,
                    rq,
                    fut["root_pos_w"],
                    fut["root_quat_w"],
                    fut["root_lin_vel_w"],
                    fut["joint_pos"],
                ),
                **TOL,
            )
            op, oq = s.body_pos_w[:, o], s.body_quat_w[:, o]
            obj = ob.object_state_b(rp, rq, op, oq, lin[:, o], ang[:, o])
            torch.testing.assert_close(obs["object_state"], obj, **TOL)
            torch.testing.assert_close(term("object_state"), obj, **TOL)
            scale = torch.as_tensor(env.params.object_scale, dtype=torch.float32)
            tpl = env._template_o[None] * scale[:, None, None]
            pts_w = quat_apply(oq[:, None].expand(-1, tpl.shape[1], -1), tpl) + op[:, None]
            torch.testing.assert_close(term("object_points"), ob.points_b(rp, rq, pts_w), **TOL)
            k, e = len(cfg.future_steps), 4
            targets = ob.object_fixed_points_w(
                op[:, None].expand(-1, k, -1).reshape(-1, 3),
                oq[:, None].expand(-1, k, -1).reshape(-1, 4),
                fut["object_pos_w"].reshape(-1, 3),
                fut["object_quat_w"].reshape(-1, 4),
                fut["effector_pos_w"].reshape(-1, e, 3),
            ).reshape(6, k * e, 3)
            torch.testing.assert_close(
                term("contact_positions"), ob.points_b(rp, rq, targets), **TOL
            )
            fx = s.contact_force_w[:, env._effectors]
            torch.testing.assert_close(term("effector_forces"), ob.forces_b(rq, fx), **TOL)
            proprio = ob.proprioception(
                s.joint_pos + env._joint_offset, s.joint_vel, rq, env._default_joint_pos
            )
            torch.testing.assert_close(
                t[:, lay["teacher"]["proprio_history"]][:, : proprio.shape[1]], proprio, **TOL
            )
            xy = ob.heading_points_w(rp, rq, env._scan_b)
            scan = rp[:, 2:3] - terrain_height_torch(env.terrain, xy)
            torch.testing.assert_close(term("height_scan"), scan, **TOL)
            # the rewards of the envs that were not reset, on the step's state and frames
            keep = ~done
            if not keep.any():
                continue
            checked += int(keep.sum())
            ss = env.step_state
            r = env.reference(env.frame)
            srp, srq = ss.body_pos_w[:, 0], ss.body_quat_w[:, 0]
            sop, soq = ss.body_pos_w[:, o], ss.body_quat_w[:, o]
            expected = {
                "lin_vel": rw.lin_vel(
                    ss.body_lin_vel_w[:, 0], srq, r["command_v"][:, :2], p.sigma_lin_vel
                ),
                "object_pos": rw.object_pos(sop, r["object_pos_w"], p.sigma_pos),
                "object_ori": rw.object_ori(soq, r["object_quat_w"], p.sigma_ori),
                "phase_contact": rw.phase_contact(
                    r["contact_phase"],
                    r["effector_contact"],
                    ss.body_pos_w[:, env._effectors],
                    ob.object_fixed_points_w(
                        sop, soq, r["object_pos_w"], r["object_quat_w"], r["effector_pos_w"]
                    ),
                    ss.contact_force_w[:, env._effectors],
                    p.sigma_contact_pos,
                    p.contact_force_n,
                ),
                "upper_body_pos": rw.upper_body_pos(
                    ob.points_b(srp, srq, ss.body_pos_w[:, env._upper_sim]).reshape(6, -1, 3),
                    ob.points_b(
                        r["root_pos_w"], r["root_quat_w"], r["body_pos_w"][:, env._upper_ref]
                    ).reshape(6, -1, 3),
                    p.sigma_pos,
                ),
                "root_ori": rw.root_ori(srq, r["root_quat_w"], p.sigma_ori),
            }
            for name, value in expected.items():
                torch.testing.assert_close(
                    extras["reward_terms"][name][keep],
                    getattr(w, name) * value[keep],
                    **TOL,
                    msg=name,
                )
        assert checked > 0
    finally:
        env.close()
