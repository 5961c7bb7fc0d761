"""Retarget one clip: targets, IK over all frames, the floor pass, and the motion."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import mujoco
import numpy as np

from hoidata.clip import HOIClip
from hoidata.motion import RobotMotion
from hoidata.robot import RobotSource, geom_lowest_z
from hoidata.scene import Scene
from retarget.config import RetargetConfig
from retarget.ik import FrameIK, build_ik_scene, sole_offset
from retarget.robot_map import RobotFrameMap
from retarget.targets import Targets, build_targets


@dataclasses.dataclass
class RetargetResult:
    motion: RobotMotion
    scene: Scene
    targets: Targets
    keypoint_error_m: np.ndarray
    """(T, K) distance of each robot point to its target after the floor pass; NaN in the
    frames where that target is (mostly) switched off, like a free wrist in contact."""
    keypoint_names: tuple[str, ...]


def floor_pass(scene: Scene, qpos: np.ndarray, clearance_m: float) -> np.ndarray:
    """Raise the root wherever a robot collision geom dips below the floor."""
    model = scene.model
    data = mujoco.MjData(model)
    out = qpos.copy()
    for t in range(len(out)):
        data.qpos[:] = out[t]
        mujoco.mj_kinematics(model, data)
        low = geom_lowest_z(model, data, scene.robot_geom_ids).min()
        if low < clearance_m:
            out[t, 2] += clearance_m - low
    return out


def retarget_clip(
    clip: HOIClip,
    cfg: RetargetConfig = RetargetConfig(),
    *,
    robot: RobotSource = RobotSource(),
    frame_map: RobotFrameMap = RobotFrameMap(),
    progress: Callable[[int, int], None] | None = None,
) -> RetargetResult:
    obj = clip.object
    with_object = obj is not None and obj.has_mesh
    scene, hand_radius = build_ik_scene(
        robot,
        frame_map,
        obj.mesh_vertices if with_object else None,
        obj.mesh_faces if with_object else None,
    )
    targets = build_targets(
        clip,
        cfg,
        robot_height_m=scene.robot.standing_height_m,
        sole_offset_m=sole_offset(scene, frame_map),
        hand_radius_m=hand_radius,
    )
    ik = FrameIK(scene, targets, frame_map, cfg)
    t_count = clip.num_frames
    qpos = np.empty((t_count, scene.model.nq))
    q = ik.initial_qpos()
    for t in range(t_count):
        q = ik.solve(t, q, iterations=cfg.ik_iterations * 8 if t == 0 else None)
        qpos[t] = q
        if progress is not None:
            progress(t + 1, t_count)
    qpos = floor_pass(scene, qpos, cfg.floor_clearance_m)

    model = scene.model
    data = mujoco.MjData(model)
    body_ids = np.array(
        [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in scene.robot.body_names]
    )
    body_pos = np.empty((t_count, len(body_ids), 3))
    body_quat = np.empty((t_count, len(body_ids), 4))
    names = tuple(s.target for s in ik.specs if s.target in targets.positions)
    frame_of = {s.target: (s.frame, s.frame_type) for s in ik.specs}
    errors = np.zeros((t_count, len(names)))
    for t in range(t_count):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        body_pos[t] = data.xpos[body_ids]
        body_quat[t] = data.xquat[body_ids]
        for k, name in enumerate(names):
            frame, kind = frame_of[name]
            if kind == "site":
                p = data.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, frame)]
            else:
                p = data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, frame)]
            tracked = targets.position_weights[name][t] >= 0.5
            errors[t, k] = np.linalg.norm(p - targets.positions[name][t]) if tracked else np.nan
    settings = {
        "retarget": dataclasses.asdict(cfg),
        "scale": targets.scale,
        "origin_xy": targets.origin_xy.tolist(),
        "robot_height_m": scene.robot.standing_height_m,
        "human_height_m": clip.subject_height_m,
        "fps": clip.fps,
        "source_format": clip.source_format,
    }
    motion = RobotMotion(
        fps=clip.fps,
        qpos=qpos,
        joint_names=scene.robot.joint_names,
        body_names=scene.robot.body_names,
        body_pos_w=body_pos,
        body_quat_w=body_quat,
        object_name=obj.name if with_object else None,
        object_pos_w=targets.object_pos_w,
        object_quat_w=targets.object_quat_w,
        object_mesh_vertices=obj.mesh_vertices if with_object else None,
        object_mesh_faces=obj.mesh_faces if with_object else None,
        human_joint_names=clip.joint_names,
        human_joint_pos_w=clip.joint_pos_w,
        robot=scene.robot.identifier,
        source=clip.source,
        settings=settings,
        extras={
            "human_stance": targets.stance,
            "object_handled": targets.handled,
            "hand_contact_weight": targets.hand_contact_weight,
        },
    )
    return RetargetResult(motion, scene, targets, errors, names)
