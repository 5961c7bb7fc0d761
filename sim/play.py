"""`vaic sim play`: replay references kinematically in the task's simulation scene.

Each reference frame (50 fps) is put into the scene the task simulates (the G1 with its
PD actuators, the object asset, the terrain) with `mj_forward`; the robot's and object's
poses are recorded as MuJoCo computes them, with the deepest contact penetration per
frame (robot-floor and robot-object), which says whether the reference can be started from
in simulation. Written per clip into OUT: `<clip>.npz` (the replay, a motion file),
`<clip>.commands.npz`, and `<clip>.play.json` (the penetration summary).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import mujoco
import numpy as np
import torch

from hoidata.atomic import atomic_path
from hoidata.motion import RobotMotion
from sim.task import TaskConfig, TrackingEnv


def replay_reference(env: TrackingEnv, index: int) -> tuple[RobotMotion, dict]:
    """Reference `index` of `env` replayed in its scene: (motion, summary)."""
    ref = env.references[index]
    b = env.backend
    scene = b.scene
    m = scene.model
    d = mujoco.MjData(m)
    t = ref.num_frames
    nb = len(ref.body_names)
    robot_bodies = set(int(i) for i in scene.robot_body_ids)
    obj_body = scene.object_body_id
    pos = np.zeros((t, nb, 3))
    quat = np.zeros((t, nb, 4))
    obj_pos = np.zeros((t, 3))
    obj_quat = np.zeros((t, 4))
    floor_pen = np.zeros(t)
    obj_pen = np.zeros(t)
    frames = torch.arange(t, device=env.device)
    qpos_all, qvel_all = env.reference_state(env.reference(frames, torch.full_like(frames, index)))
    qpos_all, qvel_all = qpos_all.cpu().numpy(), qvel_all.cpu().numpy()
    for k in range(t):
        d.qpos[:] = qpos_all[k]
        d.qvel[:] = qvel_all[k]
        mujoco.mj_forward(m, d)
        pos[k] = d.xpos[1 : nb + 1]
        quat[k] = d.xquat[1 : nb + 1]
        if obj_body is not None:
            obj_pos[k] = d.xpos[obj_body]
            obj_quat[k] = d.xquat[obj_body]
        for c in d.contact[: d.ncon]:
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            depth = max(0.0, -float(c.dist))
            robot1, robot2 = b1 in robot_bodies, b2 in robot_bodies
            if robot1 == robot2:
                continue
            other = b2 if robot1 else b1
            if other == 0:
                floor_pen[k] = max(floor_pen[k], depth)
            elif obj_body is not None and m.body_rootid[other] == obj_body:
                obj_pen[k] = max(obj_pen[k], depth)
    src = ref.motion
    obj = {}
    if obj_body is not None and src is not None and src.has_object:
        obj = {
            "object_name": src.object_name,
            "object_pos_w": obj_pos,
            "object_quat_w": obj_quat,
            "object_mesh_vertices": src.object_mesh_vertices,
            "object_mesh_faces": src.object_mesh_faces,
        }
    qpos = np.concatenate(
        [ref.body_pos_w[:, 0].numpy(), ref.body_quat_w[:, 0].numpy(), ref.joint_pos.numpy()], 1
    )
    motion = RobotMotion(
        fps=ref.fps,
        qpos=qpos.astype(np.float64),
        joint_names=ref.joint_names,
        body_names=ref.body_names,
        body_pos_w=pos,
        body_quat_w=quat,
        robot=src.robot if src is not None else "",
        source=ref.source,
        settings={"replayed_in": "vaic sim play"},
        human_joint_names=src.human_joint_names if src is not None else (),
        human_joint_pos_w=src.human_joint_pos_w if src is not None else None,
        **obj,
    )
    summary = {
        "clip": ref.name,
        "frames": t,
        "fps": ref.fps,
        "max_floor_penetration_m": float(floor_pen.max()),
        "max_object_penetration_m": float(obj_pen.max()),
        "frames_floor_penetration_over_1cm": int((floor_pen > 0.01).sum()),
        "frames_object_penetration_over_1cm": int((obj_pen > 0.01).sum()),
        "contact_phase_s": float(ref.contact_phase.sum()) / ref.fps,
    }
    return motion, summary


def play_references(cfg: TaskConfig, out_dir: str | Path) -> list[Path]:
    """Replay every reference of `cfg` into `out_dir` (module doc); returns the files."""
    from sim.rollout import write_reference_files

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = TrackingEnv(dataclasses.replace(cfg, random_start=False), 1)
    written: list[Path] = []
    try:
        for i, ref in enumerate(env.references):
            motion, summary = replay_reference(env, i)
            written += write_reference_files(ref, out, motion=motion)
            path = out / f"{ref.name}.play.json"
            with atomic_path(path, suffix=".json") as tmp:
                Path(tmp).write_text(json.dumps(summary, indent=2))
            written.append(path)
    finally:
        env.close()
    return written
