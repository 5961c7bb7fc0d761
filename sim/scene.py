"""The simulation scene: the G1 with PD position actuators, a floor, terrain, an object.

- Robot: `hoidata.robot.robot_spec(RobotSource())` (menagerie `unitree_g1/g1_mjlab`), the
  armature of each joint set from `sim.actuation`.
- Actuators: one MuJoCo `<position>` actuator per joint (29), named as the joint, with
  `kp = k_p`, `kv = k_d` and `forcerange = +-effort limit`. MuJoCo then applies, at
  every physics step, exactly the PD law tau = clip(k_p (q_target - q) - k_d qdot,
  +-effort) with `ctrl = q_target`: the law runs in C at 200 Hz, so no Python runs per
  substep (`ActuationTable.torque` is the same law in numpy; the tests compare them).
- Timing: physics timestep 0.005 s (200 Hz PD), policy at 50 Hz (decimation 4).
- A floor plane at z = 0, optional terrain (`sim.terrain`), optional object from the
  object library as a free body (`hoidata.objects.library.attach_to_scene`).

Action: 23 joint-target residuals dq for the joints in model order without the 6 wrist
joints (`SimScene.action_joint_names`): q_target = q + dq, q the joint positions at the
policy step; the wrist joints keep their current targets.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np

from commands.stream import POLICY_FPS  # the one 50 Hz policy rate
from hoidata.errors import ConfigError
from hoidata.robot import RobotSource, robot_spec
from hoidata.scene import FLOOR_GEOM, add_floor
from sim.actuation import ActuationTable
from sim.terrain import TerrainConfig, add_terrain

TIMESTEP_S = 0.005
#: Physics substeps per policy step: 200 Hz PD under the 50 Hz policy.
DECIMATION = int(round(1.0 / (POLICY_FPS * TIMESTEP_S)))
POLICY_DT_S = 1.0 / POLICY_FPS
WRIST_TOKEN = "_wrist_"
#: The G1's hand bodies (the wrist-yaw links) and feet (the ankle-roll links, sole below).
HAND_BODIES = ("left_wrist_yaw_link", "right_wrist_yaw_link")
FOOT_BODIES = ("left_ankle_roll_link", "right_ankle_roll_link")


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """What goes into the scene."""

    robot: RobotSource = RobotSource()
    terrain: TerrainConfig | None = None
    """None: the floor only."""
    object_folder: Path | str | None = None
    """An object asset folder (`vaic objects build`), added as a free body."""
    object_pos: tuple[float, float, float] | None = None
    """World position of the object's frame; None: 1 m in front, resting on the floor."""
    object_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    timestep_s: float = TIMESTEP_S
    decimation: int = DECIMATION
    fixed_base: bool = False
    """Drop the robot's free joint: the pelvis hangs fixed at qpos0 (tests, debugging)."""

    def __post_init__(self) -> None:
        if not (self.timestep_s > 0):
            raise ConfigError(f"timestep_s must be positive, got {self.timestep_s}")
        if self.decimation < 1:
            raise ConfigError(f"decimation must be >= 1, got {self.decimation}")


@dataclasses.dataclass
class SimScene:
    """A compiled scene and the indices the backend needs."""

    model: mujoco.MjModel
    config: SceneConfig
    actuation: ActuationTable
    joint_names: tuple[str, ...]
    """The robot's 29 hinge joints, model order (= actuator order)."""
    joint_qpos_adr: np.ndarray
    """(29,) qpos index of each joint."""
    joint_dof_adr: np.ndarray
    """(29,) qvel index of each joint."""
    action_joint_ids: np.ndarray
    """(23,) indices into `joint_names` of the action's joints (wrists excluded)."""
    robot_body_ids: np.ndarray
    """Body ids of the robot (pelvis first), MuJoCo order."""
    object_body_id: int | None
    object_qpos_adr: int | None
    terrain_geoms: tuple[str, ...]
    floor_geom_id: int

    @property
    def action_joint_names(self) -> tuple[str, ...]:
        return tuple(self.joint_names[i] for i in self.action_joint_ids)

    @property
    def num_actions(self) -> int:
        return len(self.action_joint_ids)

    @property
    def decimation(self) -> int:
        return self.config.decimation

    @property
    def policy_dt_s(self) -> float:
        return self.config.timestep_s * self.config.decimation

    def default_qpos(self) -> np.ndarray:
        """(nq,) qpos0: the pelvis at its default height (feet on the floor), joints at 0,
        the object where the scene put it."""
        return self.model.qpos0.copy()


def build_spec(cfg: SceneConfig) -> tuple[mujoco.MjSpec, ActuationTable, list[str]]:
    """The editable scene spec, its actuation table and the terrain geom names."""
    spec = robot_spec(cfg.robot)
    spec.option.timestep = cfg.timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    if cfg.fixed_base:
        for joint in list(spec.joints):
            if joint.type == mujoco.mjtJoint.mjJNT_FREE:
                spec.delete(joint)
    joints = [j for j in spec.joints if j.type != mujoco.mjtJoint.mjJNT_FREE]
    table = ActuationTable.for_joints([j.name for j in joints])
    for joint, act in zip(joints, table.joints, strict=True):
        joint.armature = act.armature
        a = spec.add_actuator(name=joint.name, target=joint.name)
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        a.set_to_position(kp=act.stiffness, kv=act.damping)
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-act.effort_limit, act.effort_limit]
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    add_floor(spec)
    terrain = add_terrain(spec, cfg.terrain) if cfg.terrain is not None else []
    if cfg.object_folder is not None:
        from hoidata.objects.library import attach_to_scene, load_object

        asset = load_object(cfg.object_folder)
        pos = cfg.object_pos
        if pos is None:
            pos = (1.0, 0.0, asset.rest_height_m + 0.002)
        attach_to_scene(spec, asset, pos, cfg.object_quat)
    return spec, table, terrain


def build_scene(cfg: SceneConfig = SceneConfig()) -> SimScene:
    """Compile the scene."""
    spec, table, terrain = build_spec(cfg)
    try:
        model = spec.compile()
    except ValueError as exc:
        raise ConfigError(f"MuJoCo could not compile the simulation scene: {exc}") from None
    names = table.names
    jids = np.array([model.joint(n).id for n in names])
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    robot_root = int(model.jnt_bodyid[jids[0]])
    while model.body_parentid[robot_root] != 0:
        robot_root = int(model.body_parentid[robot_root])
    robot_bodies = np.array(
        [b for b in range(1, model.nbody) if model.body_rootid[b] == robot_root], dtype=np.int64
    )
    object_body = object_adr = None
    if cfg.object_folder is not None:
        obj_free = [j for j in free if model.body_rootid[model.jnt_bodyid[j]] != robot_root]
        if obj_free:
            object_body = int(model.jnt_bodyid[obj_free[0]])
            object_adr = int(model.jnt_qposadr[obj_free[0]])
    return SimScene(
        model=model,
        config=cfg,
        actuation=table,
        joint_names=names,
        joint_qpos_adr=model.jnt_qposadr[jids].astype(np.int64),
        joint_dof_adr=model.jnt_dofadr[jids].astype(np.int64),
        action_joint_ids=np.array(
            [i for i, n in enumerate(names) if WRIST_TOKEN not in n], dtype=np.int64
        ),
        robot_body_ids=robot_bodies,
        object_body_id=object_body,
        object_qpos_adr=object_adr,
        terrain_geoms=tuple(terrain),
        floor_geom_id=int(model.geom(FLOOR_GEOM).id),
    )
