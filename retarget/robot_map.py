"""Which robot frames track which human roles. Defaults are the G1's; every name is
checked against the compiled model, with the valid names listed on a mismatch."""

from __future__ import annotations

import dataclasses

import mujoco

from hoidata.errors import RobotError

SIDES = ("left", "right")


@dataclasses.dataclass(frozen=True)
class RobotFrameMap:
    """Robot body/site/geom names, `{side}` standing for 'left' or 'right'."""

    pelvis_body: str = "pelvis"
    """Body tracking the human pelvis frame."""
    torso_body: str = "torso_link"
    """Body tracking the human torso (shoulders) frame."""
    hip_body: str = "{side}_hip_pitch_link"
    """Body whose origin is the hip joint."""
    knee_body: str = "{side}_knee_link"
    """Body whose origin is the knee joint."""
    foot_site: str = "{side}_foot"
    """Site on the sole of each foot."""
    foot_body: str = "{side}_ankle_roll_link"
    """Body of the foot (its collision geoms touch the floor)."""
    shoulder_body: str = "{side}_shoulder_roll_link"
    """Body whose origin is the shoulder joint."""
    elbow_body: str = "{side}_elbow_link"
    """Body whose origin is the elbow joint."""
    wrist_body: str = "{side}_wrist_yaw_link"
    """Body whose origin is the wrist; it carries the hand."""
    hand_geom: str = "{side}_hand_collision"
    """Capsule of the hand, whose axis is laid along the object's surface in contact."""

    def name(self, field: str, side: str | None = None) -> str:
        value = getattr(self, field)
        return value.format(side=side) if side is not None else value

    def check(self, model: mujoco.MjModel) -> None:
        """Raise RobotError if a named frame is missing from the model."""
        kinds = {
            "pelvis_body": mujoco.mjtObj.mjOBJ_BODY,
            "torso_body": mujoco.mjtObj.mjOBJ_BODY,
            "hip_body": mujoco.mjtObj.mjOBJ_BODY,
            "knee_body": mujoco.mjtObj.mjOBJ_BODY,
            "foot_site": mujoco.mjtObj.mjOBJ_SITE,
            "foot_body": mujoco.mjtObj.mjOBJ_BODY,
            "shoulder_body": mujoco.mjtObj.mjOBJ_BODY,
            "elbow_body": mujoco.mjtObj.mjOBJ_BODY,
            "wrist_body": mujoco.mjtObj.mjOBJ_BODY,
            "hand_geom": mujoco.mjtObj.mjOBJ_GEOM,
        }
        for field, kind in kinds.items():
            for side in SIDES if "{side}" in getattr(self, field) else (None,):
                name = self.name(field, side)
                if mujoco.mj_name2id(model, kind, name) < 0:
                    valid = _names(model, kind)
                    raise RobotError(
                        f"the robot has no {kind.name.removeprefix('mjOBJ_').lower()} '{name}'; "
                        f"valid names: {', '.join(valid)}",
                        field=f"robot_map.{field}",
                    )


def _names(model: mujoco.MjModel, kind: mujoco.mjtObj) -> list[str]:
    count = {
        mujoco.mjtObj.mjOBJ_BODY: model.nbody,
        mujoco.mjtObj.mjOBJ_SITE: model.nsite,
        mujoco.mjtObj.mjOBJ_GEOM: model.ngeom,
    }[kind]
    return [n for i in range(count) if (n := mujoco.mj_id2name(model, kind, i))]
