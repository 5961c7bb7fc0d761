"""Retarget one clip: targets, IK over all frames, the floor pass, and the motion."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import mujoco
import numpy as np

from hoidata.clip import HOIClip
from hoidata.errors import ConfigError, RobotError
from hoidata.kinematics import KinematicTree
from hoidata.motion import RobotMotion
from hoidata.robot import RobotSource
from hoidata.rotations import mat_to_quat, quat_to_mat
from hoidata.scene import Scene
from retarget.cache import convex_shape
from retarget.config import RetargetConfig
from retarget.ik import FrameIK, build_ik_scene, sole_offset, task_specs
from retarget.robot_map import SIDES, RobotFrameMap
from retarget.solver import BatchSolver, CollisionGeometry, OrientationTask, PointTask
from retarget.targets import Targets, build_targets, scale_object


@dataclasses.dataclass
class RetargetResult:
    motion: RobotMotion
    scene: Scene
    targets: Targets
    keypoint_error_m: np.ndarray
    """(T, K) distance of each robot point to its target after the floor pass; NaN in the
    frames where that target is (mostly) switched off, like a free wrist in contact."""
    keypoint_names: tuple[str, ...]
    timings: dict[str, float] = dataclasses.field(default_factory=dict)
    """Seconds spent in each step: scene_s (model compile), targets_s, solve_s, post_s
    (floor pass, body poses, keypoint errors)."""
    solver: dict = dataclasses.field(default_factory=dict)
    """What the batched solver did (empty for the other methods): coarse_iterations (the
    coarse pass's, 0: none), iterations (on every frame, in the last pass), fell_back
    (to every frame from the start), unsettled (what its last settle check found: {}
    settled, None not checked; `BatchSolver._unsettled`). `vaic retarget` writes it into
    the clip's manifest."""


def floor_pass(
    tree: KinematicTree, geometry: CollisionGeometry, qpos: np.ndarray, clearance_m: float
) -> np.ndarray:
    """Raise the root wherever a robot collision geom dips below `clearance_m`."""
    kin = tree.forward(qpos)
    a_w = kin.points_w(geometry.body, geometry.a_local)
    b_w = kin.points_w(geometry.body, geometry.b_local)
    low = (np.minimum(a_w[..., 2], b_w[..., 2]) - geometry.radius).min(axis=1)
    out = qpos.copy()
    out[:, 2] += np.maximum(0.0, clearance_m - low)
    return out


def frame_points(model, tree: KinematicTree, specs) -> dict[str, tuple[int, np.ndarray]]:
    """Task name -> (tree body index, point in the body frame) of its robot frame."""
    body_index = {int(b): k for k, b in enumerate(tree.body_ids)}
    out = {}
    for spec in specs:
        if spec.frame_type == "site":
            sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, spec.frame)
            out[spec.target] = (body_index[int(model.site_bodyid[sid])], model.site_pos[sid].copy())
        else:
            bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, spec.frame)
            out[spec.target] = (body_index[bid], np.zeros(3))
    return out


def solve_batch(
    scene, tree, geometry, targets, specs, frame_map, cfg, fps, obj, progress=None
) -> tuple[np.ndarray, dict]:
    """All frames at once with the batched solver, from the same targets as the mink method;
    returns qpos (T, nq) and what the solver did (`RetargetResult.solver`)."""
    model = scene.model
    w = cfg.weights
    points = frame_points(model, tree, specs)
    point_tasks, orientation_tasks = [], []
    for spec in specs:
        body, local = points[spec.target]
        if spec.target in targets.positions and spec.position_cost > 0:
            weight = spec.position_cost * targets.position_weights[spec.target]
            on_terrain = targets.hand_terrain_weight
            if spec.target.endswith("_hand_b") and (
                targets.object_pos_w is not None or on_terrain is not None
            ):
                # in contact (the object's or the terrain's surface target) the hand's end
                # weighs hands_contact, free hands_free
                k = 0 if spec.target.startswith("left") else 1
                beta = np.zeros(len(weight))
                if targets.object_pos_w is not None:
                    beta = targets.hand_contact_weight[:, k]
                if on_terrain is not None:
                    beta = beta + on_terrain[:, k]  # (zero where the object's is one)
                weight = (
                    beta * w.hands_contact + (1 - beta) * w.hands_free
                ) * targets.position_weights[spec.target]
            point_tasks.append(
                PointTask(spec.target, body, local, targets.positions[spec.target], weight)
            )
        if spec.target in targets.orientations and spec.orientation_cost > 0:
            orientation_tasks.append(
                OrientationTask(
                    spec.target,
                    body,
                    quat_to_mat(targets.orientations[spec.target]),
                    np.full(len(targets.orientations[spec.target]), spec.orientation_cost),
                )
            )
    solver = BatchSolver(
        tree,
        geometry,
        scene.robot.joint_range,
        model.qpos0.copy(),
        cfg.batch,
    )
    q_init = _initial_batch_qpos(model, tree, targets, frame_map)
    shape = convex_shape(obj.mesh_vertices) if targets.object_pos_w is not None else None
    qpos = solver.solve(
        q_init,
        point_tasks,
        orientation_tasks,
        fps,
        object_shape=shape,
        object_pos_w=targets.object_pos_w,
        object_quat_w=targets.object_quat_w,
        progress=progress,
        terrain=targets.terrain,
        hand_contact=_hand_contact(scene, targets),
        support_geoms=_leg_geoms(scene, frame_map),
    )
    record = {
        "coarse_iterations": int(solver.coarse_iterations_run),
        "iterations": int(solver.iterations_run),
        "fell_back": bool(solver.fell_back),
        "unsettled": solver.settle_failures,
    }
    return qpos, record


def _hand_contact(scene, targets) -> tuple:
    """Per hand: its collision geoms as the report takes them (`retarget.quality`: those of
    the side's wrist bodies; indices in the solver's `CollisionGeometry`, which lists
    `scene.robot_geom_ids` in order) and the frames in which the human's hand is on the
    object (`retarget.hands.HUMAN_HAND_CONTACT_M`), for the solver's settle check; empty
    without an object."""
    from retarget.hands import HUMAN_HAND_CONTACT_M
    from retarget.quality import hand_columns

    if targets.object_pos_w is None or targets.human_wrist_dist_m is None:
        return ()
    out = []
    for k, side in enumerate(SIDES):
        try:
            geoms = hand_columns(scene, side)
        except RobotError:  # a robot without wrist collision geoms: no contact to check
            continue
        out.append((geoms, targets.human_wrist_dist_m[:, k] <= HUMAN_HAND_CONTACT_M))
    return tuple(out)


def _leg_geoms(scene, frame_map: RobotFrameMap) -> np.ndarray:
    """Indices in the solver's `CollisionGeometry` (which lists `scene.robot_geom_ids` in
    order) of the legs' collision geoms: those of the feet (`RobotFrameMap.foot_body`) and
    of the bodies between them and the root (ankles, knees, hips), which the terrain pass
    lifts out of the terrain as the floor pass does out of the floor."""
    model = scene.model
    legs = set()
    for side in SIDES:
        body = mujoco.mj_name2id(
            model, mujoco.mjtObj.mjOBJ_BODY, frame_map.foot_body.format(side=side)
        )
        while body > 0 and model.body_parentid[body] > 0:  # up to the root (its parent: the world)
            legs.add(int(body))
            body = int(model.body_parentid[body])
    return np.flatnonzero(np.isin(model.geom_bodyid[scene.robot_geom_ids], sorted(legs)))


def _initial_batch_qpos(
    model, tree: KinematicTree, targets: Targets, frame_map: RobotFrameMap
) -> np.ndarray:
    """Per frame: the neutral pose with the pelvis at the hips' midpoint and heading."""
    t_count = len(targets.orientations["pelvis"])
    q = np.tile(model.qpos0, (t_count, 1))
    kin0 = tree.forward(model.qpos0[None])
    names = [model.body(int(b)).name for b in tree.body_ids]
    hips0 = 0.5 * sum(
        kin0.xpos[0, names.index(frame_map.name("hip_body", s))] for s in ("left", "right")
    )
    offset = kin0.xmat[0, 0].T @ (
        kin0.xpos[0, 0] - hips0
    )  # pelvis origin from the hips, pelvis frame
    rot = quat_to_mat(targets.orientations["pelvis"])
    hips = 0.5 * (targets.positions["left_hip"] + targets.positions["right_hip"])
    q[:, 0:3] = hips + rot @ offset
    q[:, 3:7] = targets.orientations["pelvis"]
    return q


def build_motion(
    clip: HOIClip,
    scene: Scene,
    targets: Targets,
    qpos: np.ndarray,
    body_pos_w: np.ndarray,
    body_quat_w: np.ndarray,
    *,
    settings: dict,
    extras: dict | None = None,
) -> RobotMotion:
    """The motion file's content: the robot's trajectory with the clip's object (mapped
    into the robot's world by the targets) and source skeleton."""
    obj = clip.object
    with_object = obj is not None and obj.has_mesh
    return RobotMotion(
        fps=clip.fps,
        qpos=qpos,
        joint_names=scene.robot.joint_names,
        body_names=scene.robot.body_names,
        body_pos_w=body_pos_w,
        body_quat_w=body_quat_w,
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
        extras=extras or {},
    )


def prepare(
    clip: HOIClip,
    cfg: RetargetConfig,
    *,
    robot: RobotSource = RobotSource(),
    frame_map: RobotFrameMap = RobotFrameMap(),
) -> tuple[Scene, Targets, dict[str, float]]:
    """The IK scene (robot, floor, object, IK sites) and the targets of a clip, with the
    seconds each took (scene_s, targets_s). With `cfg.object_scale`, the scene holds the
    scaled object."""
    obj = scale_object(clip, cfg.object_scale).object
    with_object = obj is not None and obj.has_mesh
    tick = time.perf_counter()
    scene, hand_radius = ik_scene(robot, frame_map, obj.mesh_vertices if with_object else None)
    timings = {"scene_s": time.perf_counter() - tick}
    tick = time.perf_counter()
    if cfg.terrain is None and cfg.terrain_frame == "human":
        raise ConfigError("terrain_frame 'human' needs a terrain file (RetargetConfig.terrain)")
    hand_terrain = None
    if cfg.terrain is not None and cfg.terrain_frame == "human":
        # recorded on the terrain: brought to flat ground first, in the human's world (the
        # hands' distances to the terrain measured before, for their terrain targets)
        from retarget.terrain_human import flatten_clip, human_hand_terrain_distance
        from retarget.terrain_setup import read_terrain

        recorded_terrain = read_terrain(cfg.terrain)
        hand_terrain = human_hand_terrain_distance(clip, recorded_terrain)
        clip = flatten_clip(clip, recorded_terrain, cfg)
    targets = build_targets(
        clip,
        cfg,
        robot_height_m=scene.robot.standing_height_m,
        sole_offset_m=sole_offset(scene, frame_map),
        hand_radius_m=hand_radius,
    )
    if cfg.terrain is not None or cfg.onto.kind is not None:
        from retarget.terrain_setup import terrain_targets

        scene, targets = terrain_targets(
            scene, targets, cfg, clip, obj, robot, frame_map, hand_terrain_dist_m=hand_terrain
        )
    timings["targets_s"] = time.perf_counter() - tick
    return scene, targets, timings


def ik_scene(
    robot: RobotSource,
    frame_map: RobotFrameMap,
    object_vertices: np.ndarray | None,
    terrain=None,
) -> tuple[Scene, float]:
    """`build_ik_scene` once per robot and object in a process (a batch compiles each
    object's scene once). MuJoCo collides a mesh by its convex hull, so the scene gets the
    hull's triangles (a few hundred) instead of the full mesh (27k faces for OMOMO's
    large box): the same collision shape, compiled in a fraction of the time."""
    from retarget.cache import array_key, cached

    def build() -> tuple[Scene, float]:
        if object_vertices is None:
            return build_ik_scene(robot, frame_map, None, None, terrain=terrain)
        tris = convex_shape(object_vertices).triangles.reshape(-1, 3)
        verts, faces = np.unique(tris, axis=0, return_inverse=True)
        return build_ik_scene(
            robot, frame_map, verts, faces.reshape(-1, 3).astype(np.int32), terrain=terrain
        )

    key = (repr(robot), repr(frame_map), array_key(object_vertices))
    if terrain is not None:
        key = (*key, terrain.digest())
    return cached("ik_scene", key, build)


def retarget_clip(
    clip: HOIClip,
    cfg: RetargetConfig = RetargetConfig(),
    *,
    robot: RobotSource = RobotSource(),
    frame_map: RobotFrameMap = RobotFrameMap(),
    progress: Callable[[int, int], None] | None = None,
) -> RetargetResult:
    travel = None
    if cfg.onto.kind is not None:  # the simulator's terrain rises along +x from the origin
        from retarget.terrain import travel_frame_clip

        clip, yaw, origin = travel_frame_clip(clip)
        travel = {"yaw_rad": yaw, "origin_xy": origin.tolist()}
    scene, targets, timings = prepare(clip, cfg, robot=robot, frame_map=frame_map)
    clip = scale_object(clip, cfg.object_scale)  # the object the robot holds
    obj = clip.object
    t_count = clip.num_frames
    tick = time.perf_counter()
    specs = task_specs(targets, frame_map, cfg)
    tree = KinematicTree.from_model(scene.model, scene.robot.body_names)
    geometry = CollisionGeometry.from_scene(scene, tree)
    solver_record: dict = {}
    if cfg.method == "mink":
        ik = FrameIK(scene, targets, frame_map, cfg)
        qpos = np.empty((t_count, scene.model.nq))
        q = ik.initial_qpos()
        for t in range(t_count):
            q = ik.solve(t, q, iterations=cfg.ik_iterations * 8 if t == 0 else None)
            qpos[t] = q
            if progress is not None:
                progress(t + 1, t_count)
    elif cfg.method == "placo":
        from retarget.placo_solver import build_problem, check_placo_frames, solve_placo

        check_placo_frames(scene, specs)
        q_init = FrameIK(scene, targets, frame_map, cfg).initial_qpos()
        qpos, timings["placo_solve_s"] = solve_placo(
            build_problem(scene, targets, specs, cfg, q_init, robot), cfg
        )
        if progress is not None:
            progress(t_count, t_count)
    else:
        qpos, solver_record = solve_batch(
            scene, tree, geometry, targets, specs, frame_map, cfg, clip.fps, obj, progress
        )
    timings["solve_s"] = time.perf_counter() - tick
    tick = time.perf_counter()
    qpos = floor_pass(tree, geometry, qpos, cfg.floor_clearance_m)
    if targets.terrain is not None:
        from retarget.terrain_penalty import terrain_pass

        qpos = terrain_pass(tree, geometry, qpos, targets.terrain)
    kin = tree.forward(qpos)
    body_pos = kin.xpos
    body_quat = mat_to_quat(kin.xmat)
    points = frame_points(scene.model, tree, specs)
    names = tuple(s.target for s in specs if s.target in targets.positions)
    errors = np.empty((t_count, len(names)))
    for k, name in enumerate(names):
        body, local = points[name]
        p = kin.points_w(np.array([body]), local[None])[:, 0]
        dist = np.linalg.norm(p - targets.positions[name], axis=-1)
        errors[:, k] = np.where(targets.position_weights[name] >= 0.5, dist, np.nan)
    settings = {
        "retarget": dataclasses.asdict(cfg),
        "scale": targets.scale,
        "origin_xy": targets.origin_xy.tolist(),
        "robot_height_m": scene.robot.standing_height_m,
        "human_height_m": clip.subject_height_m,
        "fps": clip.fps,
        "source_format": clip.source_format,
    }
    if targets.terrain is not None:
        settings["terrain"] = {
            "source": targets.terrain.source,
            "sim": targets.terrain.sim_config,
            # --onto: the clip was turned by -yaw about origin_xy (its first pelvis).
            "travel_frame": travel,
        }
    extras = {
        "human_stance": targets.stance,
        "object_handled": targets.handled,
        "hand_contact_weight": targets.hand_contact_weight,
    }
    if targets.hand_terrain_weight is not None:
        extras["hand_terrain_weight"] = targets.hand_terrain_weight
    motion = build_motion(
        clip, scene, targets, qpos, body_pos, body_quat, settings=settings, extras=extras
    )
    timings["post_s"] = time.perf_counter() - tick
    return RetargetResult(motion, scene, targets, errors, names, timings, solver_record)
