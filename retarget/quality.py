"""The quality report of a retargeted motion, measured on the robot model's collision
geometry with MuJoCo (definitions in docs/quality.md).

`compute_quality(scene, motion)` replays the motion frame by frame in one `MjData`
(qpos + the object's mocap pose, `mj_kinematics` + `mj_collision`) and measures ground,
object and self penetration with `mj_geomDistance` and MuJoCo's contacts, foot drag and
slip from the foot sites, joint jerk and joint-limit violations from `qpos`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np
from rich.table import Table
from rich.text import Text

from hoidata.clip import HOIClip
from hoidata.errors import ClipError, MotionError, RobotError
from hoidata.motion import RobotMotion
from hoidata.rotations import quat_apply, quat_conj
from hoidata.scene import Scene
from retarget.cache import convex_shape
from retarget.config import DEFAULT_OBJECT_MASS_KG
from retarget.hands import (  # noqa: F401
    HUMAN_HAND_CONTACT_M,
    hand_joint_indices,
    human_hand_object_distance,
)

#: A frame "penetrates" when it is deeper than this (ground and object), metres.
PENETRATION_FRAME_M = 0.01
#: A foot is near the floor when its collision geoms are within this of it, metres.
FOOT_NEAR_FLOOR_M = 0.01
#: A near-floor foot drags when its site moves faster than this horizontally, m/s.
FOOT_DRAG_SPEED_MPS = 0.3
#: A human hand is on the object when its wrist joint is within this of the object's
#: surface (the input `human_wrist_dist_m`; the wrist joint sits inside the hand).
HUMAN_CONTACT_M = 0.10
#: A robot hand keeps the contact when one of its collision geoms is within this of the
#: object's collision shape (penetration included).
ROBOT_CONTACT_M = 0.01
#: Joint angles are resampled to this rate before the jerk is taken, frames per second.
JERK_FPS = 30.0
#: A joint-limit violation counts for the frame count above this, radians.
LIMIT_TOLERANCE_RAD = 1e-6
#: Mass of the object the hands carry for the torque metrics, kg: the centre of the
#: VAIC paper's box-mass randomization range (1-2 kg, tab:domain_rand); OMOMO records
#: no masses.
OBJECT_MASS_KG = DEFAULT_OBJECT_MASS_KG
#: The hands carry the object's weight when its collision shape is this far above the
#: floor (the retargeter's `object_lifted_m`), metres.
OBJECT_LIFTED_M = 0.01

#: Robot bodies whose collision geoms make the feet, and the foot sites, per side.
FOOT_BODIES: tuple[str, str] = ("left_ankle_roll_link", "right_ankle_roll_link")
FOOT_SITES: tuple[str, str] = ("left_foot", "right_foot")
SIDES: tuple[str, str] = ("left", "right")

# mj_geomDistance computes distances up to distmax and returns distmax beyond it; these
# cover every threshold above with room to spare.
_FLOOR_DISTMAX_M = 0.05
_OBJECT_DISTMAX_M = 0.05
# Where the object's mocap body is parked when the motion has none.
_FAR_AWAY_M = np.array([1.0e3, 1.0e3, -1.0e3])


@dataclasses.dataclass(frozen=True)
class QualityReport:
    """Quality metrics of one retargeted motion. NaN: undefined (no frames to average
    over); None: not applicable (no object, no input given)."""

    num_frames: int
    """Number of frames of the motion."""
    fps: float
    """Frame rate of the motion, frames per second."""
    ground_penetration_max_m: float
    """Deepest point of any robot collision geom under the floor, over all frames
    (metres, >= 0)."""
    ground_penetration_frames_over_1cm: float
    """Share of frames (0..1) whose ground penetration is deeper than 1 cm."""
    foot_drag_share: float
    """Share (0..1) of near-floor frames in which the foot site moves faster than
    0.3 m/s horizontally, averaged over both feet (NaN if no foot is ever near)."""
    stance_slip_mps: float
    """Mean horizontal speed of the foot site over its near-floor frames (m/s), averaged
    over both feet (NaN if no foot is ever near the floor)."""
    both_feet_airborne_share: float
    """Share of frames (0..1) in which neither foot is near the floor (float)."""
    hand_object_penetration_max_m: float | None
    """Deepest robot collision geom inside the object's collision shape, over all frames
    (metres, >= 0); None without an object."""
    hand_object_penetration_frames_over_1cm: float | None
    """Share of frames (0..1) whose object penetration is deeper than 1 cm; None without
    an object."""
    self_penetration_max_m: float
    """Deepest contact MuJoCo reports between two robot geoms, over all frames (metres,
    >= 0)."""
    contact_kept: float | None
    """Per hand and frame: among the (hand, frame) pairs in which the human's hand is on
    the object, the share (0..1) in which the robot's hand (the collision geoms of its
    wrist bodies) is within 1 cm of the object's collision shape (penetration
    included). One-handed holds count. NaN without contact, None without an object or
    without the human's hand distances."""
    contact_frames: int | None
    """Frames in which at least one human hand is on the object; None without an object
    or without the human's hand distances."""
    joint_jerk_mean_radps3: float
    """Mean absolute third finite difference of the joint angles after resampling to
    30 fps (rad/s^3); NaN for motions shorter than 4 resampled frames."""
    joint_limit_violation_max_rad: float
    """Largest excess of a joint angle over its limit, over frames and joints (rad,
    >= 0)."""
    joint_limit_violation_frames: int
    """Frames in which some joint is past its limit by more than 1e-6 rad."""
    keypoint_error_mean_m: float | None
    """Mean of the retargeter's per-keypoint tracking distances (metres); None if not
    given."""
    keypoint_error_max_m: float | None
    """Max of the retargeter's per-keypoint tracking distances (metres); None if not
    given."""
    contact_kept_left: float | None = None
    """`contact_kept` of the left hand alone (NaN: the human's left hand never touches)."""
    contact_kept_right: float | None = None
    """`contact_kept` of the right hand alone."""
    torque_limit_ratio_max: float | None = None
    """Largest |joint torque| / motor limit over joints and frames, by inverse dynamics
    with pinocchio (`retarget.physics`; > 1: a motor would saturate). None: not computed."""
    torque_over_limit_share: float | None = None
    """Share of frames (0..1) in which some joint's |torque| exceeds its motor limit."""
    torque_limit_ratio_per_joint: dict[str, float] | None = None
    """Joint name -> peak |torque| / motor limit over the frames."""
    torque_over_limit_share_per_joint: dict[str, float] | None = None
    """Joint name -> share of frames (0..1) in which its |torque| exceeds its limit."""
    zmp_outside_support_share: float | None = None
    """Among the frames with a foot on the floor, the share (0..1) whose zero-moment point
    (from the whole-body dynamics) lies more than 1 cm outside the support polygon of the
    soles on the floor, or that would need the floor to pull (NaN: no such frames)."""
    zmp_outside_support_max_m: float | None = None
    """Largest distance of the ZMP outside the support polygon (metres, >= 0; NaN: none),
    over the single-plane frames."""
    support_multiplane_share: float | None = None
    """Among the frames with a foot on the support surface, the share (0..1) whose support
    points stand on terrain surfaces of different heights (stairs, slopes): there
    `zmp_outside_support_share` counts the frames in which no contact forces within
    friction pyramids (mu = 1) at those points supply the motion's wrench
    (`retarget.physics.wrench_supported`), not a single-plane ZMP. 0 on flat ground."""
    object_load_kg: float | None = None
    """Object mass assumed at the robot's hands while they hold it off the floor (kg);
    None without an object."""
    terrain_penetration_max_m: float | None = None
    """Deepest robot collision geom inside a terrain piece, over all frames (metres, >= 0;
    hands included); None without terrain. The ground metrics above then measure against
    the support surface: the floor and the terrain."""
    foot_edge_share: float | None = None
    """Share (0..1) of near-surface foot frames in which the terrain under the sole is not
    one plane (an edge under it: more than 1 cm off the plane at its centre), averaged over
    the feet; None without terrain."""
    terrain_contact_kept: float | None = None
    """With a terrain in the clip's own world (`--config.terrain-frame human`): among the
    frames in which a human hand touches the terrain (its nearest hand joint within
    HUMAN_HAND_CONTACT_M of a piece, as recorded), the share (0..1, both hands pooled) in
    which that robot hand's collision geoms are within 1 cm of the scaled terrain. NaN: no
    hand touches it; None: not measured (no terrain, or one in the robot's world)."""
    terrain_contact_frames: int | None = None
    """Frames in which a human hand touches the terrain (None: not measured)."""

    def to_dict(self) -> dict[str, Any]:
        """The report as JSON-safe Python values (NaN and inf become None)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float | np.floating):
                value = float(value)
                out[f.name] = value if math.isfinite(value) else None
            elif isinstance(value, int | np.integer) and not isinstance(value, bool):
                out[f.name] = int(value)
            elif isinstance(value, dict):
                out[f.name] = {
                    k: (float(x) if math.isfinite(float(x)) else None) for k, x in value.items()
                }
            else:
                out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> QualityReport:
        """Inverse of `to_dict`: None reads back as NaN for the metrics that are always
        computed (and for contact_kept when contact_frames is 0), as None elsewhere."""
        names = {f.name for f in dataclasses.fields(cls)}
        required = {f.name for f in dataclasses.fields(cls) if f.default is dataclasses.MISSING}
        missing = sorted(required - set(data))
        if missing:
            raise ValueError(f"quality report misses fields: {', '.join(missing)}")
        kwargs: dict[str, Any] = {}
        for name in names:
            if name not in data:
                continue
            value = data[name]
            if name in _INT_FIELDS:
                kwargs[name] = None if value is None else int(value)
            elif name in _DICT_FIELDS:
                if value is not None and not isinstance(value, dict):
                    raise ValueError(f"{name}: expected an object (joint name -> number)")
                kwargs[name] = (
                    None
                    if value is None
                    else {k: (math.nan if x is None else float(x)) for k, x in value.items()}
                )
            elif value is None:
                kwargs[name] = math.nan if name in _ALWAYS_COMPUTED else None
            else:
                kwargs[name] = float(value)
        if kwargs["contact_kept"] is None and kwargs["contact_frames"] == 0:
            kwargs["contact_kept"] = math.nan
        for side in ("contact_kept_left", "contact_kept_right"):
            if kwargs.get(side) is None and kwargs["contact_frames"] is not None:
                kwargs[side] = math.nan
        return cls(**kwargs)


_INT_FIELDS = frozenset({"num_frames", "contact_frames", "joint_limit_violation_frames"})
_DICT_FIELDS = frozenset({"torque_limit_ratio_per_joint", "torque_over_limit_share_per_joint"})
_ALWAYS_COMPUTED = frozenset(
    {
        "fps",
        "ground_penetration_max_m",
        "ground_penetration_frames_over_1cm",
        "foot_drag_share",
        "stance_slip_mps",
        "both_feet_airborne_share",
        "self_penetration_max_m",
        "joint_jerk_mean_radps3",
        "joint_limit_violation_max_rad",
    }
)


# -- inputs from the source clip ----------------------------------------------------------
def human_wrist_object_distance(clip: HOIClip) -> np.ndarray:
    """(T, 2) signed distance (metres, < 0 inside) of the human's left and right wrist
    joints to the surface of the object's convex hull, in the source clip."""
    obj = clip.object
    if obj is None or not obj.has_mesh:
        raise ClipError(
            "expected a clip with an object and its mesh to measure the wrists' distance to it",
            path=clip.source or None,
            field="objects",
        )
    shape = convex_shape(obj.mesh_vertices)
    wrists_w = np.stack([clip.role_pos_w(f"{side}_wrist") for side in SIDES], axis=1)  # (T,2,3)
    wrists_o = quat_apply(quat_conj(obj.quat_wxyz)[:, None, :], wrists_w - obj.pos_w[:, None, :])
    return shape.signed_distance(wrists_o)


# -- the report ---------------------------------------------------------------------------
def _body_geoms(scene: Scene, body_name: str) -> np.ndarray:
    model = scene.model
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_name)
    if body < 0:
        raise RobotError(
            f"the robot has no body '{body_name}' (needed for the foot metrics)", field="robot"
        )
    geoms = scene.robot_geom_ids[model.geom_bodyid[scene.robot_geom_ids] == body]
    if len(geoms) == 0:
        raise RobotError(f"the robot's body '{body_name}' has no collision geoms", field="robot")
    return geoms


def _site_id(scene: Scene, name: str) -> int:
    site = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_SITE, name)
    if site < 0:
        raise RobotError(
            f"the robot has no site '{name}' (needed for the foot metrics)", field="robot"
        )
    return int(site)


def hand_collision_geoms(scene: Scene, side: str) -> np.ndarray:
    """Collision geoms of the bodies `<side>_...wrist...` (e.g. left_wrist_yaw_link)."""
    model = scene.model
    bodies = [
        b
        for b in range(model.nbody)
        if model.body(b).name.startswith(f"{side}_") and "wrist" in model.body(b).name
    ]
    geoms = scene.robot_geom_ids[np.isin(model.geom_bodyid[scene.robot_geom_ids], bodies)]
    if len(geoms) == 0:
        raise RobotError(
            f"the robot has no collision geoms on '{side}_*wrist*' bodies (needed for contact kept)",
            field="robot",
        )
    return geoms


def _sole_points(
    model: mujoco.MjModel, geoms: np.ndarray, xpos: np.ndarray, xmat: np.ndarray
) -> np.ndarray:
    """(T, G, 2, 3) the lowest points under the two ends of each capsule's axis (a sphere:
    its centre twice), world frame, from the geoms' (T, G, 3) positions and (T, G, 9)
    orientations: the end points moved down by the radius."""
    capsule = model.geom_type[geoms] == int(mujoco.mjtGeom.mjGEOM_CAPSULE)
    half = np.where(capsule, model.geom_size[geoms, 1], 0.0)
    axis = xmat.reshape(*xmat.shape[:2], 3, 3)[..., :, 2] * half[:, None]
    out = np.stack([xpos - axis, xpos + axis], axis=2)
    out[..., 2] -= model.geom_size[geoms, 0][:, None]
    return out


def _horizontal_speed(pos_w: np.ndarray, fps: float) -> np.ndarray:
    """(T, ...) horizontal speed of (T, ..., 3) positions by finite differences (central
    inside, one-sided at the ends)."""
    if pos_w.shape[0] < 2:
        return np.zeros(pos_w.shape[:-1])
    vel = np.gradient(pos_w[..., :2], 1.0 / fps, axis=0)
    return np.linalg.norm(vel, axis=-1)


def joint_jerk(joint_pos: np.ndarray, fps: float, resample_fps: float = JERK_FPS) -> float:
    """Mean absolute third finite difference (rad/s^3) of (T, n) joint angles after
    linear resampling in time to `resample_fps`; NaN with fewer than 4 samples."""
    q = np.asarray(joint_pos, dtype=np.float64)
    duration = (q.shape[0] - 1) / fps
    n = int(math.floor(duration * resample_fps + 1e-9)) + 1
    if n < 4 or q.shape[1] == 0:
        return math.nan
    t_src = np.arange(q.shape[0]) / fps
    t_new = np.arange(n) / resample_fps
    resampled = np.stack([np.interp(t_new, t_src, q[:, j]) for j in range(q.shape[1])], axis=1)
    jerk = np.diff(resampled, n=3, axis=0) * resample_fps**3
    return float(np.mean(np.abs(jerk)))


def joint_limit_violation(joint_pos: np.ndarray, joint_range: np.ndarray) -> np.ndarray:
    """(T, n) excess of each joint angle over its [lo, hi] limits (>= 0)."""
    lo, hi = joint_range[:, 0], joint_range[:, 1]
    return np.maximum(np.maximum(lo - joint_pos, joint_pos - hi), 0.0)


def hand_columns(scene: Scene, side: str) -> np.ndarray:
    """Indices among `scene.robot_geom_ids` of a hand's collision geoms
    (`hand_collision_geoms`)."""
    return np.flatnonzero(np.isin(scene.robot_geom_ids, hand_collision_geoms(scene, side)))


def _near_frames(model, other_xpos, other_xmat, xpos, rbound, other: int, reach: float):
    """(T, G) which of the geoms (centres xpos (T, G, 3), bounding radii rbound (G,)) come
    within `reach` of geom `other` (its pose in each frame: other_xpos (T, 3), other_xmat
    (T, 9)), by their bounding spheres: against its plane for a plane, its bounding
    sphere otherwise (all of them when it has none)."""
    if int(model.geom_type[other]) == int(mujoco.mjtGeom.mjGEOM_PLANE):
        normal = other_xmat.reshape(-1, 3, 3)[:, :, 2]  # (T, 3)
        height = np.einsum("tgi,ti->tg", xpos - other_xpos[:, None], normal)
        return height - rbound < reach
    if model.geom_rbound[other] <= 0:
        return np.ones(xpos.shape[:2], dtype=bool)
    gap = np.linalg.norm(xpos - other_xpos[:, None], axis=-1) - rbound - model.geom_rbound[other]
    return gap < reach


def _plane_distances(model, xpos, xmat, geom_ids, plane: int, plane_xpos, plane_xmat,
                     distmax: float):  # fmt: skip
    """Where geom `plane` is a plane: (columns, (T, C) distances) of the spheres and
    capsules among geom_ids (G,) (poses xpos (T, G, 3), xmat (T, G, 9)) to it (its pose
    plane_xpos (T, 3), plane_xmat (T, 9)), as mj_geomDistance gives them: the lowest
    point of the sphere, or of the sphere about either end of the capsule's segment,
    above the plane; distmax where farther. Exactly MuJoCo's value on the z = 0 floor,
    within a unit in the last place on other planes. None for any other geom."""
    if int(model.geom_type[plane]) != int(mujoco.mjtGeom.mjGEOM_PLANE):
        return None
    types = model.geom_type[geom_ids]
    sphere = types == int(mujoco.mjtGeom.mjGEOM_SPHERE)
    capsule = types == int(mujoco.mjtGeom.mjGEOM_CAPSULE)
    cols = np.flatnonzero(sphere | capsule)
    ids = geom_ids[cols]
    normal = plane_xmat.reshape(-1, 3, 3)[:, :, 2]  # (T, 3)
    centre = np.einsum("tgi,ti->tg", xpos[:, cols] - plane_xpos[:, None], normal)
    axis = np.einsum("tgi,ti->tg", xmat[:, cols].reshape(*centre.shape, 3, 3)[..., 2], normal)
    half = np.where(capsule[cols], model.geom_size[ids, 1], 0.0)
    dist = centre - np.abs(axis) * half - model.geom_size[ids, 0]
    return cols, np.minimum(dist, distmax)


def _share(mask: np.ndarray) -> float:
    return float(np.mean(mask)) if mask.size else math.nan


def _rows(ids: np.ndarray) -> slice | np.ndarray:
    """ids (increasing) as a slice where they are consecutive, else themselves."""
    if len(ids) and ids[-1] - ids[0] == len(ids) - 1:
        return slice(int(ids[0]), int(ids[-1]) + 1)
    return ids


def compute_quality(
    scene: Scene,
    motion: RobotMotion,
    *,
    human_hand_dist_m: np.ndarray | None = None,
    human_hand_terrain_dist_m: np.ndarray | None = None,
    human_wrist_dist_m: np.ndarray | None = None,
    keypoint_error_m: np.ndarray | None = None,
    physics: bool = True,
    object_mass_kg: float = OBJECT_MASS_KG,
    terrain=None,
) -> QualityReport:
    """Measure a motion in `scene` (the robot it was made for, with its object's mesh).

    human_hand_dist_m: (T, 2) distances of the human's hands to the object's surface
    (`human_hand_object_distance`), for contact kept: a hand is on the object within
    HUMAN_HAND_CONTACT_M. human_wrist_dist_m: the same from the wrist joints alone
    (`human_wrist_object_distance`, HUMAN_CONTACT_M), where the clip has no hand joints;
    give one of the two. keypoint_error_m: (T, K) tracking distances from the retargeter.
    physics: also the torque and ZMP metrics (`retarget.physics`, pinocchio), with
    `object_mass_kg` at the hands while they hold the object off the floor.
    A scene with terrain geoms (`Scene.terrain_geom_ids`) is measured against the floor
    and the terrain; `terrain` (the `hoidata.terrain.Terrain` of those geoms) adds
    foot_edge_share. human_hand_terrain_dist_m: (T, 2) distances of the human's hands to
    the terrain in the clip's own world (`retarget.terrain_human.human_hand_terrain_distance`),
    for terrain_contact_kept."""
    model = scene.model
    t_frames = motion.num_frames
    if motion.qpos.shape[1] != model.nq:
        raise MotionError(
            f"qpos has {motion.qpos.shape[1]} columns but the scene's robot has nq = {model.nq}",
            field="qpos",
        )
    if tuple(motion.joint_names) != tuple(scene.robot.joint_names):
        raise MotionError(
            "the motion's joint names differ from the scene robot's; was it made for another robot?",
            field="joint_names",
        )
    with_object = motion.has_object
    if with_object and scene.object_geom_id is None:
        raise MotionError(
            "the motion has an object but the scene has none; build the scene with the "
            "object's mesh",
            field="object_name",
        )
    human_on = None
    for label, dist, limit in (
        ("human_hand_dist_m", human_hand_dist_m, HUMAN_HAND_CONTACT_M),
        ("human_wrist_dist_m", human_wrist_dist_m, HUMAN_CONTACT_M),
    ):
        if dist is None:
            continue
        dist = np.asarray(dist, dtype=np.float64)
        if dist.shape != (t_frames, 2):
            raise ValueError(f"{label}: expected shape ({t_frames}, 2), got {dist.shape}")
        if human_on is not None:
            raise ValueError("give human_hand_dist_m or human_wrist_dist_m, not both")
        human_on = dist <= limit  # (T, 2) per hand
    if keypoint_error_m is not None:
        keypoint_error_m = np.asarray(keypoint_error_m, dtype=np.float64)
        if keypoint_error_m.ndim != 2 or keypoint_error_m.shape[0] != t_frames:
            raise ValueError(
                f"keypoint_error_m: expected shape ({t_frames}, K), got {keypoint_error_m.shape}"
            )

    robot_geoms = [int(g) for g in scene.robot_geom_ids]
    is_robot_geom = np.zeros(model.ngeom, dtype=bool)
    is_robot_geom[scene.robot_geom_ids] = True
    foot_cols = [
        np.flatnonzero(np.isin(scene.robot_geom_ids, _body_geoms(scene, b))) for b in FOOT_BODIES
    ]
    foot_sites = [_site_id(scene, s) for s in FOOT_SITES]
    # each hand's columns among the robot geoms (contact kept on the object and the terrain)
    hand_cols = [hand_columns(scene, s) for s in SIDES]

    floor = int(scene.floor_geom_id)
    obj_geom = int(scene.object_geom_id) if with_object else -1
    floor_dist = np.empty((t_frames, len(robot_geoms)))
    obj_dist = np.empty((t_frames, len(robot_geoms))) if with_object else None
    self_depth = np.zeros(t_frames)
    site_pos = np.empty((t_frames, len(foot_sites), 3))
    site_mat = np.empty((t_frames, len(foot_sites), 3, 3))
    has_terrain = len(scene.terrain_geom_ids) > 0
    terrain_dist = np.empty((t_frames, len(robot_geoms))) if has_terrain else None

    sole_geoms = np.concatenate([scene.robot_geom_ids[cols] for cols in foot_cols])
    sole_xpos = np.empty((t_frames, len(sole_geoms), 3))
    sole_xmat = np.empty((t_frames, len(sole_geoms), 9))
    hand_geoms = [scene.robot_geom_ids[c] for c in hand_cols] if physics and with_object else []
    hand_pts = np.zeros((t_frames, 2, 3))
    obj_floor = np.zeros(t_frames)

    data = scene.new_data()
    if scene.object_mocap_id is not None and not with_object:
        scene.set_object_pose(data, _FAR_AWAY_M, np.array([1.0, 0.0, 0.0, 0.0]))
    robot_ids = np.asarray(robot_geoms, dtype=int)
    # Pass 1, per frame: the kinematics and the self contacts. The poses of the geoms that
    # move (the robot's, the object's) are kept; the others (floor, terrain) stand still.
    moving = np.unique(np.r_[robot_ids, [obj_geom] if with_object else []]).astype(int)
    column = {int(g): k for k, g in enumerate(moving)}
    # their rows of MuJoCo's pose arrays: a slice where they are consecutive (the usual
    # scene: robot, then object), which copies faster than an index array
    rows = _rows(moving)
    moving_xpos = np.empty((t_frames, len(moving), 3))
    moving_xmat = np.empty((t_frames, len(moving), 9))
    # MuJoCo's contacts serve the self pairs alone (pass 2 measures the rest): the other
    # geoms (floor, object, terrain) leave the collision for pass 1, which then skips the
    # object's hull against the arms (about half of its time), and are restored after.
    others = np.flatnonzero(~is_robot_geom)
    saved = model.geom_contype[others].copy(), model.geom_conaffinity[others].copy()
    model.geom_contype[others] = 0
    model.geom_conaffinity[others] = 0
    try:
        for t in range(t_frames):
            data.qpos[:] = motion.qpos[t]
            if with_object:
                scene.set_object_pose(data, motion.object_pos_w[t], motion.object_quat_w[t])
            mujoco.mj_kinematics(model, data)
            mujoco.mj_collision(model, data)
            moving_xpos[t] = data.geom_xpos[rows]
            moving_xmat[t] = data.geom_xmat[rows]
            ncon = data.ncon
            if ncon:
                con = data.contact[:ncon]
                robot_pair = is_robot_geom[con.geom1] & is_robot_geom[con.geom2]
                if robot_pair.any():
                    self_depth[t] = max(0.0, -float(np.min(con.dist[robot_pair])))
            site_pos[t] = data.site_xpos[foot_sites]
            site_mat[t] = data.site_xmat[foot_sites].reshape(-1, 3, 3)
    finally:
        model.geom_contype[others], model.geom_conaffinity[others] = saved

    def pose(geom: int) -> tuple[np.ndarray, np.ndarray]:
        """(T, 3), (T, 9): a geom's pose in every frame (one pose for a still geom)."""
        if geom in column:
            return moving_xpos[:, column[geom]], moving_xmat[:, column[geom]]
        shape = (t_frames, 3), (t_frames, 9)
        return (np.broadcast_to(data.geom_xpos[geom], shape[0]),
                np.broadcast_to(data.geom_xmat[geom], shape[1]))  # fmt: skip

    # Pass 2: the distances, by mj_geomDistance with the moving geoms' poses of pass 1
    # written back. mj_geomDistance returns distmax for geoms farther apart than distmax:
    # pairs whose bounding spheres (or a sphere and the floor plane) are that far apart
    # get it without the call (`_near_frames`, all frames at once).
    robot_cols = [column[g] for g in robot_geoms]
    robot_xpos, robot_xmat = moving_xpos[:, robot_cols], moving_xmat[:, robot_cols]
    robot_rbound = model.geom_rbound[robot_ids]
    # (distance array, other geom, distmax); the terrain pieces' distances go into
    # terrain_dist as their minimum
    pairs = [(floor_dist, floor, _FLOOR_DISTMAX_M)]
    pairs += [(terrain_dist, int(h), _FLOOR_DISTMAX_M) for h in scene.terrain_geom_ids]
    if obj_dist is not None:
        pairs.append((obj_dist, obj_geom, _OBJECT_DISTMAX_M))
    for dist, _, distmax in pairs:
        dist[:] = distmax
    call_t, call_k, call_pair = [], [], []  # each call's frame, robot column and pair
    for p, (dist, other, distmax) in enumerate(pairs):
        other_xpos, other_xmat = pose(other)
        near = _near_frames(model, other_xpos, other_xmat, robot_xpos, robot_rbound, other,
                            distmax)  # fmt: skip
        closed = _plane_distances(model, robot_xpos, robot_xmat, robot_ids, other,
                                  other_xpos, other_xmat, distmax)  # fmt: skip
        if closed is not None:  # spheres and capsules against a plane: in closed form
            dist[:, closed[0]] = np.minimum(dist[:, closed[0]], closed[1])
            near[:, closed[0]] = False
        near_t, near_k = np.nonzero(near)
        call_t.append(near_t)
        call_k.append(near_k)
        call_pair.append(np.full(len(near_t), p))
    call_t, call_k, call_pair = (np.concatenate(c).astype(int) for c in (call_t, call_k, call_pair))
    by_frame = np.argsort(call_t, kind="stable")  # per frame, the order of `pairs`
    call_t, call_k, call_pair = call_t[by_frame], call_k[by_frame], call_pair[by_frame]
    geom1 = robot_ids[call_k].tolist()
    geom2 = [pairs[p][1] for p in call_pair.tolist()]
    distmaxes = [pairs[p][2] for p in call_pair.tolist()]
    object_floor_needed = physics and with_object
    frames = range(t_frames) if object_floor_needed else np.unique(call_t).tolist()
    ends = np.searchsorted(call_t, np.asarray(frames, dtype=int), side="right").tolist()
    geom_distance = mujoco.mj_geomDistance
    found: list[float] = []
    for t, end in zip(frames, ends, strict=True):
        data.geom_xpos[rows] = moving_xpos[t]
        data.geom_xmat[rows] = moving_xmat[t]
        for i in range(len(found), end):
            found.append(geom_distance(model, data, geom1[i], geom2[i], distmaxes[i], None))
        if object_floor_needed:
            obj_floor[t] = geom_distance(model, data, obj_geom, floor, _FLOOR_DISTMAX_M, None)
    found = np.asarray(found, dtype=np.float64)
    for p, (dist, _, _) in enumerate(pairs):  # (the terrain: the nearest of its pieces)
        mine = call_pair == p
        np.minimum.at(dist, (call_t[mine], call_k[mine]), found[mine])
    if physics:
        sole_cols = [column[int(g)] for g in sole_geoms]
        sole_xpos[:] = moving_xpos[:, sole_cols]
        sole_xmat[:] = moving_xmat[:, sole_cols]
        for k, geoms in enumerate(hand_geoms):
            hand_pts[:, k] = moving_xpos[:, [column[int(g)] for g in geoms]].mean(axis=1)

    terrain_max = edge_share = None
    if terrain_dist is not None:
        terrain_max = float(np.maximum(0.0, -terrain_dist.min(axis=1)).max())
        floor_dist = np.minimum(floor_dist, terrain_dist)  # the support surface
    # Ground.
    ground_depth = np.maximum(0.0, -floor_dist.min(axis=1))
    # Feet.
    near = np.stack(
        [floor_dist[:, cols].min(axis=1) <= FOOT_NEAR_FLOOR_M for cols in foot_cols], axis=1
    )
    speed = _horizontal_speed(site_pos, motion.fps)  # (T, 2)
    drag, slip = [], []
    for f in range(len(foot_sites)):
        if near[:, f].any():
            drag.append(float(np.mean(speed[near[:, f], f] > FOOT_DRAG_SPEED_MPS)))
            slip.append(float(np.mean(speed[near[:, f], f])))
    foot_drag = float(np.mean(drag)) if drag else math.nan
    stance_slip = float(np.mean(slip)) if slip else math.nan
    airborne = _share(~near.any(axis=1))
    if terrain is not None and has_terrain:
        edge_share = _foot_edge_share(scene, terrain, site_pos, site_mat, near)
    terrain_kept = terrain_frames = None
    if human_hand_terrain_dist_m is not None and terrain_dist is not None:
        on_h = np.asarray(human_hand_terrain_dist_m) <= HUMAN_HAND_CONTACT_M  # (T, 2)
        on_r = np.stack([terrain_dist[:, c].min(axis=1) for c in hand_cols], axis=1)
        on_r = on_r <= ROBOT_CONTACT_M
        terrain_frames = int(on_h.any(axis=1).sum())
        terrain_kept = float(np.mean(on_r[on_h])) if on_h.any() else math.nan
    # Object.
    obj_max = obj_share = None
    contact_kept: float | None = None
    contact_frames: int | None = None
    kept_side: list[float | None] = [None, None]
    if obj_dist is not None:
        obj_depth = np.maximum(0.0, -obj_dist.min(axis=1))
        obj_max = float(obj_depth.max())
        obj_share = _share(obj_depth > PENETRATION_FRAME_M)
        if human_on is not None:
            robot_hand = np.stack([obj_dist[:, cols].min(axis=1) for cols in hand_cols], axis=1)
            robot_on = robot_hand <= ROBOT_CONTACT_M  # (T, 2)
            contact_frames = int(human_on.any(axis=1).sum())
            contact_kept = float(np.mean(robot_on[human_on])) if human_on.any() else math.nan
            kept_side = [
                float(np.mean(robot_on[human_on[:, k], k])) if human_on[:, k].any() else math.nan
                for k in range(2)
            ]
    phys: dict[str, Any] = {}
    if physics:
        from retarget.physics import plausibility

        holding = np.zeros((t_frames, 2), dtype=bool)
        if obj_dist is not None:
            hand_obj = np.stack(
                [obj_dist[:, cols].min(axis=1) for cols in hand_cols],
                axis=1,
            )
            lifted = obj_floor > OBJECT_LIFTED_M
            holding = (hand_obj <= ROBOT_CONTACT_M) & lifted[:, None]
        geom_near = [floor_dist[:, cols] <= FOOT_NEAR_FLOOR_M for cols in foot_cols]
        sole_pts = _sole_points(model, sole_geoms, sole_xpos, sole_xmat)
        split = np.cumsum([len(cols) for cols in foot_cols])[:-1]
        phys = plausibility(
            scene,
            motion,
            sole_points_w=np.split(sole_pts, split, axis=1),
            sole_near=geom_near,
            hand_points_w=hand_pts,
            holding=holding,
            object_mass_kg=object_mass_kg if with_object else None,
            terrain=terrain if len(scene.terrain_geom_ids) else None,
        )
    # Joints.
    violation = joint_limit_violation(motion.joint_pos, scene.robot.joint_range)
    kp_mean = kp_max = None
    if keypoint_error_m is not None and np.isfinite(keypoint_error_m).any():
        # NaN marks keypoints not tracked in a frame (e.g. a free wrist while in contact).
        kp_mean = float(np.nanmean(keypoint_error_m))
        kp_max = float(np.nanmax(keypoint_error_m))

    return QualityReport(
        num_frames=t_frames,
        fps=float(motion.fps),
        ground_penetration_max_m=float(ground_depth.max()),
        ground_penetration_frames_over_1cm=_share(ground_depth > PENETRATION_FRAME_M),
        foot_drag_share=foot_drag,
        stance_slip_mps=stance_slip,
        both_feet_airborne_share=airborne,
        hand_object_penetration_max_m=obj_max,
        hand_object_penetration_frames_over_1cm=obj_share,
        self_penetration_max_m=float(self_depth.max()),
        contact_kept=contact_kept,
        contact_frames=contact_frames,
        joint_jerk_mean_radps3=joint_jerk(motion.joint_pos, motion.fps),
        joint_limit_violation_max_rad=float(violation.max()) if violation.size else 0.0,
        joint_limit_violation_frames=int(np.sum(np.any(violation > LIMIT_TOLERANCE_RAD, axis=1))),
        keypoint_error_mean_m=kp_mean,
        keypoint_error_max_m=kp_max,
        contact_kept_left=kept_side[0],
        contact_kept_right=kept_side[1],
        **phys,
        terrain_penetration_max_m=terrain_max,
        foot_edge_share=edge_share,
        terrain_contact_kept=terrain_kept,
        terrain_contact_frames=terrain_frames,
    )


#: Terrain further than this off the plane under a sole's centre is an edge under it.
FOOT_EDGE_M = 0.01


def _foot_edge_share(scene, terrain, site_pos, site_mat, near) -> float:
    """`foot_edge_share`: per foot, the share of its near-surface frames in which some
    point of its sole's footprint (`retarget.terrain.foot_footprint`) has terrain more than
    FOOT_EDGE_M off the plane through the terrain under the sole's centre; mean over the
    feet that are near the surface at least once (NaN if none is)."""
    from retarget.terrain import foot_footprint

    shares = []
    for f, (body, site) in enumerate(zip(FOOT_BODIES, FOOT_SITES, strict=True)):
        if not near[:, f].any():
            continue
        fp = foot_footprint(scene.model, scene.robot_geom_ids, body, site)
        xy = site_pos[near[:, f], f, :2]
        x_axis = site_mat[near[:, f], f, :, 0]
        yaw = np.arctan2(x_axis[:, 1], x_axis[:, 0])
        h_c, n_c = terrain.surface_at(xy)
        pts = fp.samples(xy, yaw)
        d = pts - xy[:, None, :]
        plane = (
            h_c[:, None]
            - (n_c[:, None, 0] * d[..., 0] + n_c[:, None, 1] * d[..., 1]) / n_c[:, None, 2]
        )
        off = np.abs(terrain.height_at(pts) - plane).max(axis=1)
        shares.append(float(np.mean(off > FOOT_EDGE_M)))
    return float(np.mean(shares)) if shares else math.nan


# -- targets and the table ----------------------------------------------------------------
#: Targets a good motion meets: metric -> (comparison, threshold).
QUALITY_TARGETS: dict[str, tuple[str, float]] = {
    "ground_penetration_max_m": ("<=", 0.005),
    "foot_drag_share": ("<=", 0.02),
    "stance_slip_mps": ("<=", 0.03),
    "hand_object_penetration_max_m": ("<=", 0.005),
    "self_penetration_max_m": ("<=", 0.005),
    "contact_kept": (">=", 0.98),
}
#: Targets of a motion on terrain (None on flat ground, so left out there).
TERRAIN_TARGETS: dict[str, tuple[str, float]] = {
    "terrain_penetration_max_m": ("<=", 0.005),
    "foot_edge_share": ("<=", 0.02),
}


def _meets(value: float, comparison: str, threshold: float) -> bool:
    if comparison == "<=":
        return value <= threshold
    if comparison == ">=":
        return value >= threshold
    raise ValueError(f"unknown comparison '{comparison}'")


def check_targets(report: QualityReport) -> dict[str, bool]:
    """Metric -> whether it meets its QUALITY_TARGETS entry. Metrics that do not apply to
    the motion (None or NaN: no object, no contact frames, feet never near the floor)
    are left out."""
    out: dict[str, bool] = {}
    for name, (comparison, threshold) in {**QUALITY_TARGETS, **TERRAIN_TARGETS}.items():
        value = getattr(report, name)
        if value is None or not math.isfinite(value):
            continue
        out[name] = _meets(float(value), comparison, threshold)
    return out


_SHORT_NAMES: dict[str, str] = {
    "ground_penetration_max_m": "ground",
    "foot_drag_share": "drag",
    "stance_slip_mps": "slip",
    "hand_object_penetration_max_m": "object",
    "self_penetration_max_m": "self",
    "contact_kept": "contact",
    "terrain_penetration_max_m": "terrain",
    "foot_edge_share": "edge",
}

# (title, field, scale, format) of the table's columns.
_COLUMNS: tuple[tuple[str, str, float, str], ...] = (
    ("frames", "num_frames", 1.0, "{:.0f}"),
    ("floor\npen cm", "ground_penetration_max_m", 100.0, "{:.2f}"),
    ("foot\ndrag %", "foot_drag_share", 100.0, "{:.1f}"),
    ("slip\ncm/s", "stance_slip_mps", 100.0, "{:.1f}"),
    ("air\n%", "both_feet_airborne_share", 100.0, "{:.1f}"),
    ("obj\npen cm", "hand_object_penetration_max_m", 100.0, "{:.2f}"),
    ("self\npen cm", "self_penetration_max_m", 100.0, "{:.2f}"),
    ("contact\nkept %", "contact_kept", 100.0, "{:.1f}"),
    ("jerk\nrad/s³", "joint_jerk_mean_radps3", 1.0, "{:.0f}"),
    ("limits\nrad", "joint_limit_violation_max_rad", 1.0, "{:.3f}"),
    ("keypt\nerr cm", "keypoint_error_mean_m", 100.0, "{:.1f}"),
    ("torque\nratio", "torque_limit_ratio_max", 1.0, "{:.2f}"),
    ("ZMP out\n%", "zmp_outside_support_share", 100.0, "{:.0f}"),
)

#: Physical limits the table marks (yellow) without counting them as missed targets: the
#: retargeter is kinematic and does not yet hold them (docs/quality.md, "Physical
#: plausibility"). A torque over its motor's limit cannot be produced at all.
PHYSICS_LIMITS: dict[str, tuple[str, float]] = {
    "torque_limit_ratio_max": ("<=", 1.0),
    "zmp_outside_support_share": ("<=", 0.0),
}


def quality_table(
    rows: Sequence[tuple[str, QualityReport | str]], title: str = "Retarget quality"
) -> Table:
    """A rich table, one row per clip: (clip name, its report or the error message of a
    clip that failed). Metrics that miss their target are yellow and named in the last
    column ('targets'); a failed clip shows its error there, in red. Metrics that do not
    apply show '-'."""
    table = Table(title=title)
    table.add_column("clip", no_wrap=True)
    for heading, *_ in _COLUMNS:
        table.add_column(heading, justify="right")
    table.add_column("targets")
    for name, item in rows:
        if isinstance(item, str):
            blanks = [Text("-", style="dim")] * len(_COLUMNS)
            table.add_row(Text(name, style="red"), *blanks, Text(item, style="red"))
            continue
        passed = check_targets(item)
        cells = []
        for _, field, scale, fmt in _COLUMNS:
            value = getattr(item, field)
            if value is None or (isinstance(value, float) and not math.isfinite(value)):
                cells.append(Text("-", style="dim"))
                continue
            over = field in PHYSICS_LIMITS and not _meets(float(value), *PHYSICS_LIMITS[field])
            style = "yellow" if passed.get(field) is False or over else ""
            cells.append(Text(fmt.format(value * scale), style=style))
        missed = [_SHORT_NAMES.get(f, f) for f, ok in passed.items() if not ok]
        verdict = (
            Text("missed: " + ", ".join(missed), style="yellow")
            if missed
            else Text("ok", style="green")
        )
        table.add_row(name, *cells, verdict)
    return table
