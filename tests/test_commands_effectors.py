"""c_t for any effector: feet riding a skateboard give c = 1 (`vaic commands`), hands on a
box still do; the task's references carry the per-effector contacts."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from commands.contacts import EFFECTORS, label_contacts
from commands.phase import contact_phase, object_kind, resolve_effectors
from commands.stream import read_commands
from hoidata.errors import ConfigError
from hoidata.motion import RobotMotion
from hoidata.objects.procedural import make_skateboard
from hoidata.robot import RobotSource
from hoidata.scene import build_scene
from vaic.cli import main

FPS = 50.0


def _skate_motion(yaw_board: float = math.pi / 2, scale: float = 1.0) -> RobotMotion:
    """The G1 in its default pose: 1 s on the floor beside the board, then 1.5 s standing on
    the deck while robot and board glide forward at 1 m/s."""
    board = make_skateboard(name="skateboard")
    verts = board.vertices * scale
    deck_top = float(verts[:, 2].max())
    scene = build_scene(RobotSource())
    m, d = scene.model, scene.new_data()
    d.qpos[:] = m.qpos0
    mujoco.mj_kinematics(m, d)
    sole = min(
        float(d.geom_xpos[g, 2] - m.geom_rbound[g]) for g in scene.robot_geom_ids
    )  # a lower bound of the lowest point
    # the exact lowest point of the feet: distance of each foot geom to the floor
    floor = int(scene.floor_geom_id)
    gap = min(mujoco.mj_geomDistance(m, d, int(g), floor, 1.0, None) for g in scene.robot_geom_ids)
    assert sole <= gap + d.qpos[2]
    t_floor, t_ride = 50, 75
    n = t_floor + t_ride
    qpos = np.tile(m.qpos0, (n, 1))
    qpos[:, 2] -= gap  # feet on the floor
    board_pos = np.zeros((n, 3))
    board_pos[:t_floor] = [0.0, 1.0, 0.0]  # beside the robot
    ride = np.arange(t_ride) / FPS
    qpos[t_floor:, 0] = ride * 1.0
    qpos[t_floor:, 2] += deck_top + 0.003  # soles 3 mm above the deck
    board_pos[t_floor:, 0] = ride * 1.0
    quat = np.tile([math.cos(yaw_board / 2), 0.0, 0.0, math.sin(yaw_board / 2)], (n, 1))
    body_pos = np.empty((n, m.nbody - 1, 3))
    body_quat = np.empty((n, m.nbody - 1, 4))
    for k in range(n):
        d.qpos[:] = qpos[k]
        mujoco.mj_kinematics(m, d)
        body_pos[k], body_quat[k] = d.xpos[1:], d.xquat[1:]
    return RobotMotion(
        fps=FPS,
        qpos=qpos,
        joint_names=tuple(scene.robot.joint_names),
        body_names=tuple(scene.robot.body_names),
        body_pos_w=body_pos,
        body_quat_w=body_quat,
        object_name="skateboard",
        object_pos_w=board_pos,
        object_quat_w=quat,
        object_mesh_vertices=verts,
        object_mesh_faces=board.faces,
        robot=RobotSource().identifier,
    )


def test_object_kinds_pick_their_effectors():
    assert object_kind("skateboard") == "skateboard" and object_kind("cart_003") == "cart"
    assert object_kind("largebox") == "mesh" and object_kind(None) == "mesh"
    assert resolve_effectors("auto", "skateboard") == "feet"
    assert resolve_effectors("auto", "box_001") == "hands"
    assert resolve_effectors("any", "skateboard") == "any"
    with pytest.raises(ConfigError, match="effectors"):
        resolve_effectors("elbows", "box")


@pytest.mark.parametrize("yaw,scale", [(math.pi / 2, 1.0), (-math.pi / 2, 0.9), (0.3, 1.1)])
def test_feet_on_the_deck_are_the_skateboards_contact(yaw, scale):
    motion = _skate_motion(yaw, scale)
    labels = label_contacts(motion)
    e = labels.effector_object_contact
    assert e.shape == (motion.num_frames, 4) and EFFECTORS[2:] == ("left_foot", "right_foot")
    assert not e[:50].any()  # beside the board
    assert e[50:, 2:].all() and not e[50:, :2].any()  # both feet on the deck, no hands
    c = contact_phase(labels, FPS)
    assert (c[:50] == 0).all() and (c[50:] == 1).all()
    # the hands-only phase of a box would miss the ride entirely
    assert (contact_phase(labels, FPS, effectors="hands") == 0).all()


def test_vaic_commands_on_a_skateboard_ride(tmp_path):
    path = tmp_path / "skate_ride.npz"
    _skate_motion().save(path)
    out = tmp_path / "cmd"
    assert main(["commands", str(path), "--out", str(out), "--no-mcap", "--no-plot"]) == 0
    cmd = read_commands(out / "skate_ride.commands.npz")
    c = cmd["c"]
    assert (c[:50] == 0).all() and (c[50:] == 1).all()
    assert cmd["effector_object_contact"][50:, 2:].all()
    assert cmd["foot_floor_contact"][:50].all() and not cmd["foot_floor_contact"][55:].any()
    # v_x follows the glide (1 m/s, quantized at 0.2)
    assert np.allclose(cmd["v"][60:110, 0], 1.0)


def test_the_task_rewards_feet_on_the_skateboard(tmp_path):
    """In the task, the ride's c_t = 1 comes from the feet: the phase-contact reward is
    earned by the feet on the deck, and the object-lost termination watches the board."""
    import torch

    from hoidata.objects.library import build_object
    from sim.reference import load_reference
    from sim.task import TaskConfig, TrackingEnv

    path = tmp_path / "skate_ride.npz"
    _skate_motion().save(path)
    board = build_object("skateboard", tmp_path / "objects", randomize=False, template_points=32)
    ref = load_reference(path)
    assert (ref.contact_phase[50:] == 1).all() and (ref.effector_contact[50:, 2:] == 1).all()
    cfg = TaskConfig(motions=(path,), object_folder=board.folder, random_start=False)
    env = TrackingEnv(cfg, 2, seed=0, references=[ref])
    try:
        env.frame[:] = 60
        ids = torch.arange(2)
        qpos, qvel = env.reference_state(env._ref(env.frame))
        env.backend.reset(ids.numpy(), qpos=qpos.numpy(), qvel=qvel.numpy())
        # env 1: the board pulled 0.5 m away from under the feet
        qpos[1, env.backend.scene.object_qpos_adr + 1] += 0.5
        env.backend.reset([1], qpos=qpos[1:].numpy(), qvel=qvel[1:].numpy())
        env.state = env.backend.state()
        act = env.backend.scene.action_joint_ids
        lost, pcs = [], []
        for _ in range(5):
            target = env._ref(env.frame + 1)["joint_pos"][:, act]
            _, _, _, extras = env.step(target - env.state.joint_pos[:, act])
            pcs.append(float(extras["reward_terms"]["phase_contact"][0]))
            lost.append(extras["terminations"]["object_lost"].tolist())
        assert lost[0] == [False, True]  # env 1's board is gone from under its feet
        assert max(pcs) > 0.3, pcs  # env 0's feet on the deck, pressing on it
        lay = env.observation_layout["teacher"]
        ind = env.get_observations()["teacher"][:, lay["contact_indicators"]].reshape(2, -1, 4)
        assert (ind[0, :, 2:] == 1).all() and (ind[0, :, :2] == 0).all()
    finally:
        env.close()
