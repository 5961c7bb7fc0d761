"""Frame-by-frame inverse kinematics with mink, warm-started from the previous frame,
inside the joint limits."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from hoidata.robot import RobotSource, geom_lowest_z
from hoidata.rotations import quat_from_yaw, yaw_of_quat
from hoidata.scene import Scene, build_scene
from retarget.config import RetargetConfig
from retarget.robot_map import SIDES, RobotFrameMap
from retarget.targets import Targets

#: IK point sites added to the robot: the two ends of each hand capsule's axis.
HAND_SITE = "ik_{side}_hand_{end}"


@dataclasses.dataclass(frozen=True)
class _TaskSpec:
    target: str
    frame: str
    frame_type: str
    position_cost: float
    orientation_cost: float


def hand_capsule_ends(model: mujoco.MjModel, geom_name: str) -> tuple[str, np.ndarray, np.ndarray]:
    """(body name, end a, end b) of a capsule geom, in its body's frame (a nearer the body)."""
    g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, geom_name)
    body = model.body(model.geom_bodyid[g]).name
    pos = model.geom_pos[g]
    axis = np.zeros(3)
    mujoco.mju_rotVecQuat(axis, np.array([0.0, 0.0, 1.0]), model.geom_quat[g])
    half = model.geom_size[g][1]
    a, b = pos - axis * half, pos + axis * half
    if np.linalg.norm(a) > np.linalg.norm(b):
        a, b = b, a
    return body, a, b


def build_ik_scene(
    source: RobotSource,
    frame_map: RobotFrameMap,
    object_vertices: np.ndarray | None,
    object_faces: np.ndarray | None,
    terrain=None,
) -> tuple[Scene, float]:
    """The scene with IK sites at the hand capsule ends, and the hand capsule radius;
    with `terrain` (`hoidata.terrain.Terrain`) its pieces as static geoms. The robot comes
    without its visual-only geoms: the scene is solved and measured, never drawn."""
    from hoidata.robot import load_robot

    robot_model, _ = load_robot(source, visual=False)
    frame_map.check(robot_model)
    sites = []
    radius = 0.0
    for side in SIDES:
        geom = frame_map.name("hand_geom", side)
        body, a, b = hand_capsule_ends(robot_model, geom)
        radius = float(
            robot_model.geom_size[mujoco.mj_name2id(robot_model, mujoco.mjtObj.mjOBJ_GEOM, geom)][0]
        )
        sites.append((HAND_SITE.format(side=side, end="a"), body, a))
        sites.append((HAND_SITE.format(side=side, end="b"), body, b))
    scene = build_scene(
        source, object_vertices, object_faces, sites=sites, terrain=terrain, visual=False
    )
    return scene, radius


def sole_offset(scene: Scene, frame_map: RobotFrameMap) -> float:
    """Height of the foot site above the foot's lowest collision point at qpos0."""
    model = scene.model
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, frame_map.name("foot_site", "left"))
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, frame_map.name("foot_body", "left"))
    geoms = np.array([g for g in scene.robot_geom_ids if model.geom_bodyid[g] == body])
    return float(data.site_xpos[site][2] - geom_lowest_z(model, data, geoms).min())


def collision_limits(scene: Scene, frame_map: RobotFrameMap, cfg: RetargetConfig) -> list:
    """Non-penetration as QP constraints: robot vs floor, robot vs object, arms vs body."""
    import mink  # only the mink method needs it (imported on use: `vaic retarget` starts faster)

    model = scene.model
    names = [model.geom(int(g)).name for g in scene.robot_geom_ids]
    if any(not n for n in names):
        return []  # mink addresses geoms by name; unnamed collision geoms cannot be listed.
    floor = model.geom(scene.floor_geom_id).name
    limits = [
        mink.CollisionAvoidanceLimit(
            model,
            [(names, [floor])],
            minimum_distance_from_collisions=cfg.floor_clearance_m,
            collision_detection_distance=0.03,
        )
    ]
    if scene.object_geom_id is not None:
        limits.append(
            mink.CollisionAvoidanceLimit(
                model,
                [(names, [model.geom(scene.object_geom_id).name])],
                minimum_distance_from_collisions=0.001,
                collision_detection_distance=0.05,
            )
        )
    arm_bodies = ("shoulder", "elbow", "wrist")
    arm = [
        n
        for n, g in zip(names, scene.robot_geom_ids, strict=True)
        if any(k in model.body(model.geom_bodyid[g]).name for k in arm_bodies)
    ]
    body = [n for n in names if n not in arm]
    if arm and body:
        limits.append(
            mink.CollisionAvoidanceLimit(
                model,
                [(arm, body)],
                minimum_distance_from_collisions=0.0,
                collision_detection_distance=0.03,
            )
        )
    return limits


def task_specs(targets: Targets, frame_map: RobotFrameMap, cfg: RetargetConfig) -> list[_TaskSpec]:
    """The IK tasks: which robot frame tracks which target, with its base costs."""
    w = cfg.weights
    specs = [
        _TaskSpec("pelvis", frame_map.pelvis_body, "body", 0.0, w.pelvis_orientation),
        _TaskSpec("torso", frame_map.torso_body, "body", 0.0, w.torso_orientation),
    ]
    for side in SIDES:
        specs += [
            _TaskSpec(f"{side}_hip", frame_map.name("hip_body", side), "body", w.hips, 0.0),
            _TaskSpec(f"{side}_knee", frame_map.name("knee_body", side), "body", w.knees, 0.0),
            _TaskSpec(
                f"{side}_foot",
                frame_map.name("foot_site", side),
                "site",
                w.feet_position,
                w.feet_orientation,
            ),
            _TaskSpec(
                f"{side}_shoulder",
                frame_map.name("shoulder_body", side),
                "body",
                w.shoulders,
                0.0,
            ),
            _TaskSpec(f"{side}_elbow", frame_map.name("elbow_body", side), "body", w.elbows, 0.0),
            _TaskSpec(
                f"{side}_wrist", frame_map.name("wrist_body", side), "body", w.hands_free, 0.0
            ),
            _TaskSpec(
                f"{side}_hand_b",
                HAND_SITE.format(side=side, end="b"),
                "site",
                w.hands_free,
                0.0,
            ),
        ]
        if targets.object_pos_w is not None:
            specs.append(
                _TaskSpec(
                    f"{side}_hand_a",
                    HAND_SITE.format(side=side, end="a"),
                    "site",
                    w.hands_contact,
                    0.0,
                )
            )
    return [s for s in specs if s.target in targets.positions or s.target in targets.orientations]


class FrameIK:
    """Solves the IK of one frame after another; call `solve(t)` in order."""

    def __init__(
        self, scene: Scene, targets: Targets, frame_map: RobotFrameMap, cfg: RetargetConfig
    ):
        import mink

        self.scene = scene
        self.targets = targets
        self.cfg = cfg
        model = scene.model
        self.configuration = mink.Configuration(model)
        w = cfg.weights
        self.specs = task_specs(targets, frame_map, cfg)
        self.tasks = [
            mink.FrameTask(
                s.frame,
                s.frame_type,
                position_cost=s.position_cost,
                orientation_cost=s.orientation_cost,
                lm_damping=1.0,
            )
            for s in self.specs
        ]
        self.posture = mink.PostureTask(model, cost=w.posture)
        self.limits = [mink.ConfigurationLimit(model), *collision_limits(scene, frame_map, cfg)]
        self._joint_limit_only = self.limits[:1]
        self._contact_w = w.hands_contact
        self._free_w = w.hands_free

    def initial_qpos(self) -> np.ndarray:
        """qpos0 placed at the first frame's pelvis heading and hip midpoint."""
        q = self.scene.model.qpos0.copy()
        t = self.targets
        hips = 0.5 * (t.positions["left_hip"][0] + t.positions["right_hip"][0])
        q[0:2] = hips[:2]
        yaw = yaw_of_quat(t.orientations["pelvis"][0])
        q[3:7] = quat_from_yaw(np.array(yaw))
        return q

    def _set_targets(self, t: int) -> None:
        import mink

        tg = self.targets
        for spec, task in zip(self.specs, self.tasks, strict=True):
            pos = tg.positions.get(spec.target, None)
            quat = tg.orientations.get(spec.target, None)
            target = mink.SE3.from_rotation_and_translation(
                mink.SO3(np.asarray(quat[t] if quat is not None else [1.0, 0, 0, 0])),
                np.asarray(pos[t] if pos is not None else np.zeros(3)),
            )
            task.set_target(target)
            if pos is not None:
                base = spec.position_cost
                if spec.target.endswith("_hand_b") and tg.object_pos_w is not None:
                    k = 0 if spec.target.startswith("left") else 1
                    beta = tg.hand_contact_weight[t, k]
                    base = beta * self._contact_w + (1 - beta) * self._free_w
                task.set_position_cost(base * float(tg.position_weights[spec.target][t]))

    def _step(self, tasks, limits) -> np.ndarray:
        import mink

        cfg = self.cfg
        return mink.solve_ik(
            self.configuration, tasks, 1.0, cfg.ik_solver, damping=cfg.ik_damping, limits=limits
        )

    def solve(self, t: int, q_prev: np.ndarray, iterations: int | None = None) -> np.ndarray:
        import mink

        cfg = self.cfg
        if self.targets.object_pos_w is not None:
            self.scene.set_object_pose(
                self.configuration.data, self.targets.object_pos_w[t], self.targets.object_quat_w[t]
            )
        self.configuration.update(q_prev)
        self.posture.set_target(q_prev)
        self._set_targets(t)
        tasks = [*self.tasks, self.posture]
        for _ in range(iterations or cfg.ik_iterations):
            try:
                vel = self._step(tasks, self.limits)
            except mink.NoSolutionFound:
                # Already in collision (e.g. at the first frame): step without the
                # collision limits; the floor pass and later frames recover.
                vel = self._step(tasks, self._joint_limit_only)
            self.configuration.integrate_inplace(vel, 1.0)
            if np.linalg.norm(vel) < cfg.ik_tolerance:
                break
        return self.configuration.q.copy()
