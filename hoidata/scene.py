"""Scenes for kinematic work: the robot, a floor plane at z = 0 and, optionally, the
object as a mocap body with its mesh. Used by the retargeter, the quality report and
contact labelling; geometry only, no actuators."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import mujoco
import numpy as np

from hoidata.errors import RobotError
from hoidata.robot import RobotInfo, RobotSource, collision_geom_ids, load_robot, robot_spec

FLOOR_GEOM = "floor"
OBJECT_BODY = "object"
OBJECT_GEOM = "object_geom"


@dataclasses.dataclass
class Scene:
    """A compiled scene and the ids the pipeline looks up in it."""

    model: mujoco.MjModel
    robot: RobotInfo
    floor_geom_id: int
    object_body_id: int | None
    object_geom_id: int | None
    object_mocap_id: int | None
    robot_geom_ids: np.ndarray
    """Collision geoms of the robot."""
    terrain_geom_ids: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=int))
    """Static terrain geoms (`hoidata.terrain`), standing on the floor; empty without."""

    def new_data(self) -> mujoco.MjData:
        return mujoco.MjData(self.model)

    def set_object_pose(
        self, data: mujoco.MjData, pos_w: np.ndarray, quat_wxyz: np.ndarray
    ) -> None:
        if self.object_mocap_id is not None:
            data.mocap_pos[self.object_mocap_id] = pos_w
            data.mocap_quat[self.object_mocap_id] = quat_wxyz


def add_floor(spec: mujoco.MjSpec, name: str = FLOOR_GEOM) -> None:
    """A floor plane at z = 0, unless `spec` already has a geom called `name`."""
    if spec.geom(name) is None:
        spec.worldbody.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[0.0, 0.0, 0.05],
            rgba=[0.8, 0.8, 0.8, 1.0],
        )


def build_scene(
    source: RobotSource = RobotSource(),
    object_vertices: np.ndarray | None = None,
    object_faces: np.ndarray | None = None,
    sites: Sequence[tuple[str, str, Sequence[float]]] = (),
    terrain=None,
    visual: bool = True,
) -> Scene:
    """Compile robot + floor (+ object mesh as a mocap body, collision by its convex hull).

    `sites` adds (name, body name, position in the body frame) markers, e.g. IK points;
    `terrain` (a `hoidata.terrain.Terrain`) adds its pieces as static geoms; `visual=False`
    leaves out the robot's visual-only geoms (`hoidata.robot.strip_visual_geoms`): for a
    scene that is solved and measured, never drawn.
    """
    _, info = load_robot(source, visual)
    spec = robot_spec(source, visual)
    for site_name, body_name, site_pos in sites:
        body = spec.body(body_name)
        if body is None:
            raise RobotError(
                f"no body '{body_name}' to attach site '{site_name}' to", field="sites"
            )
        body.add_site(name=site_name, pos=list(map(float, site_pos)), size=[0.005, 0.005, 0.005])
    add_floor(spec)
    terrain_names = terrain.add_to_spec(spec) if terrain is not None else []
    has_object = object_vertices is not None and object_faces is not None
    if has_object:
        spec.add_mesh(
            name="object_mesh",
            uservert=np.asarray(object_vertices, dtype=np.float32).ravel().tolist(),
            userface=np.asarray(object_faces, dtype=np.int32).ravel().tolist(),
        )
        body = spec.worldbody.add_body(name=OBJECT_BODY, mocap=True)
        body.add_geom(
            name=OBJECT_GEOM,
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname="object_mesh",
            rgba=[0.9, 0.6, 0.3, 1.0],
            contype=1,
            conaffinity=1,
        )
    model = spec.compile()
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_GEOM)
    robot_bodies = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in info.body_names}
    obj_body = obj_geom = obj_mocap = None
    if has_object:
        obj_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
        obj_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, OBJECT_GEOM)
        obj_mocap = int(model.body_mocapid[obj_body])
    return Scene(
        model=model,
        robot=info,
        floor_geom_id=floor,
        object_body_id=obj_body,
        object_geom_id=obj_geom,
        object_mocap_id=obj_mocap,
        robot_geom_ids=collision_geom_ids(model, robot_bodies),
        terrain_geom_ids=np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in terrain_names],
            dtype=int,
        ),
    )
