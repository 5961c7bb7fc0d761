"""Contact labels of a robot motion with its object, and the (n + 1)-body state.

`label_contacts` replays the motion kinematically in MuJoCo, frame by frame in one
`MjData` (qpos and the object's mocap pose, then `mj_kinematics`), and measures with
`mj_geomDistance` the distance of every robot collision geom to the object's geom (its
convex hull) and to the floor plane. Per robot body the distance is the minimum over its
collision geoms; a body touches the object when that distance is at most
`body_object_threshold_m` (default 2 cm), a foot (the ankle-roll link) touches the floor
when its distance is at most `foot_floor_threshold_m` (default 1 cm). Negative distances
are penetration and count as contact. Bodies without collision geoms never touch.

A hand is the set of bodies whose names start with the side (`left_` / `right_`) and
contain `wrist` (on the G1: the wrist roll, pitch and yaw links); it touches the object
when any of its bodies does.

The state keeps every robot body and the object (last): positions, orientations (wxyz)
and world-frame linear and angular velocities by finite differences
(`hoidata.resample.linear_velocity` / `angular_velocity_w`: central inside,
one-sided at the ends).

The labels are written beside the commands as `<clip>.contacts.npz` (atomically), see
docs/commands.md for the keys.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import mujoco
import numpy as np

from hoidata.atomic import atomic_path
from hoidata.errors import ConfigError, MotionError, RobotError
from hoidata.motion import RobotMotion, read_npz
from hoidata.resample import angular_velocity_w, linear_velocity
from hoidata.robot import RobotSource
from hoidata.scene import Scene, build_scene

CONTACTS_FORMAT = "vaic.contacts"
CONTACTS_FORMAT_VERSION = 1
CONTACTS_SUFFIX = ".contacts.npz"

#: Default distance (metres) at or below which a robot body touches the object.
BODY_OBJECT_THRESHOLD_M = 0.02
#: Default distance (metres) at or below which a foot touches the floor.
FOOT_FLOOR_THRESHOLD_M = 0.01
#: The robot bodies whose collision geoms are the feet (left, right).
FOOT_BODIES: tuple[str, str] = ("left_ankle_roll_link", "right_ankle_roll_link")
SIDES: tuple[str, str] = ("left", "right")
#: The effectors of an interaction, in the order of `ContactLabels.effector_object_contact`.
EFFECTORS: tuple[str, str, str, str] = ("left_hand", "right_hand", "left_foot", "right_foot")
#: Distances are measured exactly up to max(this, 2 x the threshold) and saturate there.
MIN_DISTMAX_M = 0.05


@dataclasses.dataclass(frozen=True)
class ContactLabels:
    """Per-frame contact labels of a motion and the state of its n robot bodies + object."""

    fps: float
    """Frame rate of the labels (that of the motion they were computed on)."""
    body_names: tuple[str, ...]
    """The n robot bodies in MuJoCo order, then the object's name (n + 1 names)."""
    body_object_contact: np.ndarray
    """(T, n) bool: robot body b is within the body-object threshold of the object."""
    foot_floor_contact: np.ndarray
    """(T, 2) bool: left and right ankle-roll links within the foot-floor threshold."""
    hand_object_contact: np.ndarray
    """(T, 2) bool: any left / right `*wrist*` body touches the object."""
    state_pos_w: np.ndarray
    """(T, n + 1, 3) body frame origins in the world, metres (the object last)."""
    state_quat_w: np.ndarray
    """(T, n + 1, 4) body orientations in the world, wxyz (the object last)."""
    state_lin_vel_w: np.ndarray
    """(T, n + 1, 3) linear velocities of the body origins, world frame, m/s."""
    state_ang_vel_w: np.ndarray
    """(T, n + 1, 3) angular velocities, world frame, rad/s."""
    thresholds: dict[str, float]
    """body_object_m, foot_floor_m and distmax_m (distances saturate at distmax_m)."""
    body_object_distance_m: np.ndarray
    """(T, n) distance of each robot body's collision geoms to the object (inf: no geoms)."""
    foot_floor_distance_m: np.ndarray
    """(T, 2) distance of each foot's collision geoms to the floor."""
    hand_bodies: tuple[tuple[str, ...], tuple[str, ...]] = ((), ())
    """The bodies that make the left and the right hand."""
    foot_bodies: tuple[str, str] = FOOT_BODIES
    """The bodies that make the left and the right foot."""

    @property
    def num_frames(self) -> int:
        return int(self.body_object_contact.shape[0])

    @property
    def effector_object_contact(self) -> np.ndarray:
        """(T, 4) bool: left hand, right hand, left foot, right foot (`EFFECTORS`) touch the
        object (a hand: any of its bodies; a foot: its ankle-roll link)."""
        index = {n: k for k, n in enumerate(self.robot_body_names)}
        none = np.zeros(self.num_frames, dtype=bool)
        feet = [
            self.body_object_contact[:, index[n]] if n in index else none for n in self.foot_bodies
        ]
        return np.stack([*self.hand_object_contact.T, *feet], axis=1).astype(bool)

    @property
    def robot_body_names(self) -> tuple[str, ...]:
        return self.body_names[:-1]

    @property
    def object_name(self) -> str:
        return self.body_names[-1]


def _check_threshold(value: float, name: str) -> float:
    value = float(value)
    if not np.isfinite(value) or value < 0:
        raise ConfigError(f"{name}: expected a non-negative distance in metres, got {value}")
    return value


def _body_geoms(scene: Scene) -> list[np.ndarray]:
    """Per robot body (in RobotInfo order), its collision geom ids."""
    model = scene.model
    out = []
    for name in scene.robot.body_names:
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        out.append(scene.robot_geom_ids[model.geom_bodyid[scene.robot_geom_ids] == body])
    return out


def label_contacts(
    motion: RobotMotion,
    *,
    robot: RobotSource = RobotSource(),
    body_object_threshold_m: float = BODY_OBJECT_THRESHOLD_M,
    foot_floor_threshold_m: float = FOOT_FLOOR_THRESHOLD_M,
    path: str | Path | None = None,
) -> ContactLabels:
    """Label, per frame of `motion`, the robot bodies touching the object and the feet
    touching the floor (see the module doc). `path` names the motion file in errors."""
    where = path if path is not None else (motion.source or None)
    if not motion.has_object:
        raise MotionError(
            "the motion has no object; contact labels and the contact phase c_t need one",
            path=where,
            field="object_name",
        )
    if motion.object_mesh_vertices is None or motion.object_mesh_faces is None:
        raise MotionError(
            "the motion has no object mesh; contact labels need the object's geometry",
            path=where,
            field="object_mesh_vertices",
        )
    body_thr = _check_threshold(body_object_threshold_m, "body_object_threshold_m")
    foot_thr = _check_threshold(foot_floor_threshold_m, "foot_floor_threshold_m")
    distmax = max(MIN_DISTMAX_M, 2.0 * body_thr, 2.0 * foot_thr)

    scene = build_scene(robot, motion.object_mesh_vertices, motion.object_mesh_faces, visual=False)
    model = scene.model
    robot_bodies = scene.robot.body_names
    if tuple(motion.body_names) != tuple(robot_bodies) or motion.qpos.shape[1] != model.nq:
        raise MotionError(
            f"the motion's bodies / qpos do not match the robot model {scene.robot.identifier} "
            f"({len(motion.body_names)} bodies and {motion.qpos.shape[1]} qpos vs "
            f"{len(robot_bodies)} and {model.nq}); pass the robot it was retargeted to",
            path=where,
            field="body_names",
        )
    geoms_of = _body_geoms(scene)
    index = {name: k for k, name in enumerate(robot_bodies)}
    for name in FOOT_BODIES:
        if name not in index or len(geoms_of[index[name]]) == 0:
            raise RobotError(f"the robot has no collision geoms on '{name}' (a foot)")
    hand_bodies = tuple(
        tuple(n for n in robot_bodies if n.startswith(f"{side}_") and "wrist" in n)
        for side in SIDES
    )
    for side, names in zip(SIDES, hand_bodies, strict=True):
        if not any(len(geoms_of[index[n]]) for n in names):
            raise RobotError(f"the robot has no collision geoms on '{side}_*wrist*' bodies")

    # Flat list of (body index, geom id) for the distance loop.
    geom_body = np.concatenate([np.full(len(g), k, dtype=np.int64) for k, g in enumerate(geoms_of)])
    geom_ids = [int(g) for g in np.concatenate(geoms_of)]
    foot_geom_cols = [np.flatnonzero(geom_body == index[n]) for n in FOOT_BODIES]
    foot_geoms = [[geom_ids[c] for c in cols] for cols in foot_geom_cols]

    t_count, n = motion.num_frames, len(robot_bodies)
    geom_obj = np.empty((t_count, len(geom_ids)))
    foot_floor = np.empty((t_count, 2))
    obj_geom, floor = int(scene.object_geom_id), int(scene.floor_geom_id)
    data = scene.new_data()
    distance = mujoco.mj_geomDistance
    for t in range(t_count):
        data.qpos[:] = motion.qpos[t]
        scene.set_object_pose(data, motion.object_pos_w[t], motion.object_quat_w[t])
        mujoco.mj_kinematics(model, data)
        for k, g in enumerate(geom_ids):
            geom_obj[t, k] = distance(model, data, g, obj_geom, distmax, None)
        for f, gs in enumerate(foot_geoms):
            foot_floor[t, f] = min(distance(model, data, g, floor, distmax, None) for g in gs)

    body_obj = np.full((t_count, n), np.inf)
    for k in range(n):
        cols = np.flatnonzero(geom_body == k)
        if len(cols):
            body_obj[:, k] = geom_obj[:, cols].min(axis=1)
    body_contact = body_obj <= body_thr
    hand_contact = np.stack(
        [body_contact[:, [index[b] for b in names]].any(axis=1) for names in hand_bodies], axis=1
    )

    pos = np.concatenate([motion.body_pos_w, motion.object_pos_w[:, None, :]], axis=1)
    quat = np.concatenate([motion.body_quat_w, motion.object_quat_w[:, None, :]], axis=1)
    return ContactLabels(
        fps=float(motion.fps),
        body_names=(*robot_bodies, str(motion.object_name)),
        body_object_contact=body_contact,
        foot_floor_contact=foot_floor <= foot_thr,
        hand_object_contact=hand_contact,
        state_pos_w=pos,
        state_quat_w=quat,
        state_lin_vel_w=linear_velocity(pos, motion.fps),
        state_ang_vel_w=angular_velocity_w(quat, motion.fps),
        thresholds={"body_object_m": body_thr, "foot_floor_m": foot_thr, "distmax_m": distmax},
        body_object_distance_m=body_obj,
        foot_floor_distance_m=foot_floor,
        hand_bodies=hand_bodies,
        foot_bodies=FOOT_BODIES,
    )


def foot_floor_contact(
    motion: RobotMotion,
    *,
    robot: RobotSource = RobotSource(),
    foot_floor_threshold_m: float = FOOT_FLOOR_THRESHOLD_M,
) -> np.ndarray:
    """(T, 2) bool: the feet within `foot_floor_threshold_m` of the floor, for a motion with
    or without an object (the foot-floor half of `label_contacts`)."""
    thr = _check_threshold(foot_floor_threshold_m, "foot_floor_threshold_m")
    distmax = max(MIN_DISTMAX_M, 2.0 * thr)
    scene = build_scene(robot, visual=False)
    model, data = scene.model, scene.new_data()
    geoms = _body_geoms(scene)
    index = {n: k for k, n in enumerate(scene.robot.body_names)}
    feet = [[int(g) for g in geoms[index[n]]] for n in FOOT_BODIES]
    floor = int(scene.floor_geom_id)
    out = np.empty((motion.num_frames, 2), dtype=bool)
    for t in range(motion.num_frames):
        data.qpos[: model.nq] = motion.qpos[t][: model.nq]
        mujoco.mj_kinematics(model, data)
        for f, gs in enumerate(feet):
            d = min(mujoco.mj_geomDistance(model, data, g, floor, distmax, None) for g in gs)
            out[t, f] = d <= thr
    return out


# -- I/O -------------------------------------------------------------------------------
def contacts_path(out_dir: str | Path, clip: str) -> Path:
    """Where the labels of `clip` go: OUT/<clip>.contacts.npz."""
    return Path(out_dir) / f"{clip}{CONTACTS_SUFFIX}"


def save_contacts(labels: ContactLabels, path: str | Path, *, source: str = "") -> Path:
    """Write the labels as a compressed `.npz` (keys in docs/commands.md), atomically."""
    path = Path(path)
    arrays = {
        "format": np.array(CONTACTS_FORMAT),
        "format_version": np.array(CONTACTS_FORMAT_VERSION),
        "fps": np.array(float(labels.fps)),
        "body_names": np.array(labels.body_names, dtype=np.str_),
        "object_name": np.array(labels.object_name),
        "body_object_contact": labels.body_object_contact.astype(bool),
        "body_object_distance_m": labels.body_object_distance_m.astype(np.float32),
        "foot_floor_contact": labels.foot_floor_contact.astype(bool),
        "foot_floor_distance_m": labels.foot_floor_distance_m.astype(np.float32),
        "hand_object_contact": labels.hand_object_contact.astype(bool),
        "state_pos_w": labels.state_pos_w.astype(np.float64),
        "state_quat_w": labels.state_quat_w.astype(np.float64),
        "state_lin_vel_w": labels.state_lin_vel_w.astype(np.float64),
        "state_ang_vel_w": labels.state_ang_vel_w.astype(np.float64),
        "thresholds_json": np.array(json.dumps(labels.thresholds, sort_keys=True)),
        "hand_bodies_json": np.array(json.dumps([list(h) for h in labels.hand_bodies])),
        "foot_bodies": np.array(labels.foot_bodies, dtype=np.str_),
        "source": np.array(str(source)),
    }
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays)
    return path


def load_contacts(path: str | Path) -> ContactLabels:
    """Read labels written by `save_contacts`; a MotionError names the file on bad input."""
    path = Path(path)
    data = read_npz(path)
    if str(data.get("format", "")) != CONTACTS_FORMAT:
        raise MotionError(
            f"not vaic contact labels (expected format '{CONTACTS_FORMAT}')",
            path=path,
            field="format",
        )
    try:
        hands = json.loads(str(data["hand_bodies_json"]))
        return ContactLabels(
            fps=float(data["fps"]),
            body_names=tuple(str(x) for x in data["body_names"]),
            body_object_contact=data["body_object_contact"].astype(bool),
            foot_floor_contact=data["foot_floor_contact"].astype(bool),
            hand_object_contact=data["hand_object_contact"].astype(bool),
            state_pos_w=data["state_pos_w"].astype(np.float64),
            state_quat_w=data["state_quat_w"].astype(np.float64),
            state_lin_vel_w=data["state_lin_vel_w"].astype(np.float64),
            state_ang_vel_w=data["state_ang_vel_w"].astype(np.float64),
            thresholds={k: float(v) for k, v in json.loads(str(data["thresholds_json"])).items()},
            body_object_distance_m=data["body_object_distance_m"].astype(np.float64),
            foot_floor_distance_m=data["foot_floor_distance_m"].astype(np.float64),
            hand_bodies=(tuple(hands[0]), tuple(hands[1])),
            foot_bodies=tuple(str(x) for x in data["foot_bodies"]),
        )
    except KeyError as exc:
        raise MotionError("missing", path=path, field=str(exc.args[0])) from None
