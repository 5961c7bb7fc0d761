"""Domain randomization: robot and object dynamics per env, action delay, pushes.

Three pieces (docs/randomization.md has the table of every randomized row):

- `RandomizationConfig`: a frozen dataclass with one field per randomized quantity, each a
  `(low, high)` range (uniform) or `None` (disabled: the nominal value is used).
- `sample_params(cfg, info, rng, num_envs) -> DynamicsParams`: per-env numpy arrays, and
  `apply_params(model, params, env_index)`, which writes env `env_index`'s values into a
  per-env `MjModel` copy (`CpuBackend.set_dynamics` does this for every env). Values are
  written from the nominal values stored in `ModelInfo`, so applying twice never compounds.
  `privileged_vector(params)` flattens the parameters for the teacher's observation.
- Pure torch helpers for a task: `ActionDelay` (a per-env delay of 2..6 policy steps, i.e.
  40-120 ms at 50 Hz) and `PushSchedule` (pushes of 0.2-0.5 body weight, at least 2 s apart,
  as a root velocity change; `CpuBackend.apply_push` applies it).

Joint (encoder) offsets are not written into the model: `DynamicsParams.joint_offset_rad`
is for the task to add to the *observed* joint positions (the policy sees q + offset while
the PD law acts on the true q), as BeyondMimic's "default joint position" randomization does.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import torch

from hoidata.errors import ConfigError

GRAVITY_M_S2 = 9.81
Range = tuple[float, float] | None

# Geom types whose size scales linearly with the object.
_PRIMITIVES = {
    int(mujoco.mjtGeom.mjGEOM_SPHERE),
    int(mujoco.mjtGeom.mjGEOM_CAPSULE),
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID),
    int(mujoco.mjtGeom.mjGEOM_CYLINDER),
    int(mujoco.mjtGeom.mjGEOM_BOX),
}
_MESH = int(mujoco.mjtGeom.mjGEOM_MESH)


@dataclasses.dataclass(frozen=True)
class RandomizationConfig:
    """Ranges of the domain randomization; every field is `(low, high)` (uniform) or None
    (disabled: the nominal value). Sources: "BeyondMimic" is the range of BeyondMimic's
    (mjlab's) G1 tracking task, "issue" the range the issue (#6) names; "our choice" means
    no published value was available to us (the paper's table was not)."""

    # -- robot ------------------------------------------------------------------------
    robot_friction: Range = (0.3, 1.6)
    """Sliding friction coefficient (unitless) of every robot collision geom, one value
    per env; robot geoms get priority 1 over the floor / terrain (priority 0) so this is the
    foot-ground friction. Source: BeyondMimic (static friction 0.3-1.6)."""
    robot_mass_scale: Range = (0.9, 1.1)
    """Factor (unitless) on each robot body's mass, drawn per body; its inertia is scaled
    by the same factor (uniform density change). Source: our choice (common 0.9-1.1)."""
    torso_com_offset_m: Range = (-0.025, 0.025)
    """Offset (m) added to each axis of the torso_link's centre of mass (`body_ipos`).
    Source: BeyondMimic (x +-0.025 m; we use the same on y and z)."""
    joint_offset_rad: Range = (-0.01, 0.01)
    """Encoder offset (rad) per joint, not applied to the model: the task adds it to the
    observed joint positions. Source: BeyondMimic (default joint position +-0.01 rad)."""
    kp_scale: Range = (0.9, 1.1)
    """Factor (unitless) on each joint's k_p (actuator gainprm[0], biasprm[1]), per joint.
    Source: our choice."""
    kd_scale: Range = (0.9, 1.1)
    """Factor (unitless) on each joint's k_d (actuator biasprm[2]), per joint.
    Source: our choice."""
    action_delay_ms: Range = (40.0, 120.0)
    """Action delay (ms), drawn per env as a whole number of policy steps in
    [ceil(low / dt), floor(high / dt)] (2..6 at 50 Hz); applied by `ActionDelay`.
    Source: issue."""

    # -- object -----------------------------------------------------------------------
    object_friction: Range = (0.3, 1.2)
    """Sliding friction coefficient (unitless) of every object collision geom, one value
    per env; object geoms get priority 2, so this is the friction of every object contact
    (object-floor and object-robot). Source: our choice."""
    object_restitution: Range = (0.0, 0.3)
    """Coefficient of restitution (unitless) of object contacts, written as the damping
    ratio of the object geoms' solref: zeta = -ln(e) / sqrt(pi^2 + ln(e)^2) (a damped
    oscillator that keeps a fraction e of the normal velocity; e = 0 -> zeta = 1, MuJoCo's
    default). MuJoCo has no restitution parameter; the bounce this gives is approximate.
    Source: our choice."""
    object_mass_scale: Range = (0.8, 1.2)
    """Factor (unitless) on the mass and inertia of every object body, one value per env.
    Source: our choice."""
    object_scale: Range = (0.8, 1.2)
    """Geometric scale (unitless) of the object about its root frame, one value per env:
    primitive geom sizes and positions, child body and joint positions, centres of mass;
    mass x s^3 and inertia x s^5 (constant density); mesh objects also their mesh data
    (vertices, bounding volumes) in each env's model copy. The GPU backend cannot scale a
    mesh object (use None there). Source: our choice."""
    wheel_frictionloss_scale: Range = (0.5, 2.0)
    """Factor (unitless) on the dry friction (`dof_frictionloss`) of the object's hinge
    joints (cart wheels, skateboard trucks and wheels); a zero nominal stays zero.
    Source: our choice."""
    wheel_damping_scale: Range = (0.5, 2.0)
    """Factor (unitless) on the viscous damping (`dof_damping`) of the object's hinge
    joints. Source: our choice."""
    wheel_armature_kg_m2: Range = (0.0, 1e-4)
    """Armature (kg m^2) added to the object's hinge joints (`dof_armature`).
    Source: our choice."""

    # -- pushes -----------------------------------------------------------------------
    push_interval_s: Range = (2.0, 4.0)
    """Time (s) between two pushes of an env, drawn after each push (and at reset).
    Source: issue (at least 2 s apart)."""
    push_body_weight: Range = (0.2, 0.5)
    """Push force as a fraction (unitless) of the robot's weight m g, horizontal, uniform
    direction. Source: issue."""
    push_duration_s: float = 0.1
    """Duration (s) of the push force; it is applied at once as the velocity change it
    would cause, dv = fraction * g * duration (0.2-0.5 body weight over 0.1 s: 0.20-0.49
    m/s, close to BeyondMimic's +-0.5 m/s velocity pushes). Source: our choice."""

    def __post_init__(self) -> None:
        bounds = {
            "robot_friction": (1e-6, math.inf),
            "robot_mass_scale": (1e-6, math.inf),
            "torso_com_offset_m": (-0.2, 0.2),
            "joint_offset_rad": (-0.5, 0.5),
            "kp_scale": (0.0, math.inf),
            "kd_scale": (0.0, math.inf),
            "action_delay_ms": (0.0, 1000.0),
            "object_friction": (1e-6, math.inf),
            "object_restitution": (0.0, 0.99),
            "object_mass_scale": (1e-6, math.inf),
            "object_scale": (1e-3, math.inf),
            "wheel_frictionloss_scale": (0.0, math.inf),
            "wheel_damping_scale": (0.0, math.inf),
            "wheel_armature_kg_m2": (0.0, math.inf),
            "push_interval_s": (1e-3, math.inf),
            "push_body_weight": (0.0, math.inf),
        }
        for name, (lo_ok, hi_ok) in bounds.items():
            value = getattr(self, name)
            if value is None:
                continue
            try:
                lo, hi = (float(v) for v in value)
            except (TypeError, ValueError):
                raise ConfigError(
                    f"{name} must be None or a (low, high) pair, got {value!r}"
                ) from None
            if not (math.isfinite(lo) and math.isfinite(hi) and lo_ok <= lo <= hi <= hi_ok):
                raise ConfigError(
                    f"{name} must be a (low, high) range with {lo_ok:g} <= low <= high "
                    f"<= {hi_ok:g}, got {value!r}"
                )
        if not (math.isfinite(self.push_duration_s) and self.push_duration_s > 0):
            raise ConfigError(f"push_duration_s must be > 0 s, got {self.push_duration_s!r}")

    @classmethod
    def disabled(cls) -> RandomizationConfig:
        """Every range off (nominal dynamics, no delay, no pushes)."""
        return cls(**{f.name: None for f in dataclasses.fields(cls) if f.name != "push_duration_s"})


# -- model info and parameters --------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ModelInfo:
    """Indices and nominal values of what the randomization touches (`model_info`)."""

    robot_body_ids: np.ndarray
    """(Br,) robot body ids."""
    robot_body_names: tuple[str, ...]
    """(Br,) their names."""
    joint_names: tuple[str, ...]
    """(J,) the actuated joints, model order."""
    robot_geom_ids: np.ndarray
    """(Gr,) robot collision geoms."""
    torso_body_id: int
    actuator_ids: np.ndarray
    """(J,) the joints' actuators (model order)."""
    object_body_ids: np.ndarray
    """(Bo,) object bodies (root first); empty without an object."""
    object_geom_ids: np.ndarray
    """(Go,) every object geom (collision and visual)."""
    object_collision_geom_ids: np.ndarray
    object_hinge_dof_ids: np.ndarray
    """(Do,) dofs of the object's hinge joints (wheels, trucks)."""
    object_hinge_jnt_ids: np.ndarray
    object_qpos_adr: int | None
    object_scalable: bool
    """False when the object has a geom that is neither a primitive nor a mesh used by the
    object alone (or a mesh with an SDF octree): `object_scale` is then 1."""
    object_mesh_ids: np.ndarray
    """(Mo,) the meshes of the object's mesh geoms (empty for primitive objects)."""
    object_mesh_vert_rows: np.ndarray
    """Rows of `mesh_vert` of those meshes."""
    object_bvh_rows: np.ndarray
    """Rows of `bvh_aabb` of those meshes and of the object's bodies."""
    object_rest_drop_m: float
    """Height (m) of the object's root frame above its lowest collision point at qpos0."""
    policy_dt_s: float
    nominal: dict[str, np.ndarray]
    """Copies of the model arrays before randomization."""

    @property
    def num_joints(self) -> int:
        return len(self.actuator_ids)

    @property
    def has_object(self) -> bool:
        return len(self.object_body_ids) > 0


#: The MjModel fields `apply_params` writes (from their nominal values, kept in `ModelInfo`).
RANDOMIZED_FIELDS = (
    "geom_friction",
    "geom_priority",
    "geom_solref",
    "geom_size",
    "geom_pos",
    "geom_rbound",
    "geom_aabb",
    "body_mass",
    "body_inertia",
    "body_ipos",
    "body_pos",
    "jnt_pos",
    "actuator_gainprm",
    "actuator_biasprm",
    "dof_frictionloss",
    "dof_damping",
    "dof_armature",
    "qpos0",
    # mesh objects (only the object's rows are written and restored, see `ModelInfo`)
    "mesh_vert",
    "mesh_pos",
    "mesh_scale",
    "bvh_aabb",
)
MESH_FIELDS = ("mesh_vert", "mesh_pos", "mesh_scale", "bvh_aabb")
"""The fields of `RANDOMIZED_FIELDS` that `object_scale` writes for a mesh object: per
mesh / vertex / BVH node, shared by all worlds in MuJoCo Warp 4.0.0."""


def _is_collision(m: mujoco.MjModel, g: int) -> bool:
    return bool(m.geom_contype[g] or m.geom_conaffinity[g])


def model_info(scene) -> ModelInfo:
    """The `ModelInfo` of a `sim.scene.SimScene` (from its nominal model)."""
    m = scene.model
    robot_bodies = np.asarray(scene.robot_body_ids, dtype=np.int64)
    rb = set(robot_bodies.tolist())
    robot_geoms = np.array(
        [g for g in range(m.ngeom) if m.geom_bodyid[g] in rb and _is_collision(m, g)], np.int64
    )
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso_link")
    if torso < 0:
        raise ConfigError("the robot has no body 'torso_link' (needed for torso_com_offset_m)")
    act = np.array([m.actuator(n).id for n in scene.joint_names], np.int64)
    obj_bodies = np.zeros(0, np.int64)
    if scene.object_body_id is not None:
        root = scene.object_body_id
        obj_bodies = np.array(
            [root] + [b for b in range(m.nbody) if m.body_rootid[b] == root and b != root],
            np.int64,
        )
    ob = set(obj_bodies.tolist())
    obj_geoms = np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] in ob], np.int64)
    obj_col = np.array([g for g in obj_geoms if _is_collision(m, g)], np.int64)
    hinge_j = np.array(
        [
            j
            for j in range(m.njnt)
            if m.jnt_bodyid[j] in ob and m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
        ],
        np.int64,
    )
    mesh_geoms = [g for g in obj_geoms if int(m.geom_type[g]) == _MESH]
    meshes = np.unique(np.array([m.geom_dataid[g] for g in mesh_geoms], np.int64))
    # A mesh is scaled in place: it must belong to the object alone (and have no SDF octree).
    shared = any(
        m.geom_type[g] == _MESH and m.geom_dataid[g] in set(meshes.tolist())
        for g in range(m.ngeom)
        if m.geom_bodyid[g] not in ob
    )
    scalable = (
        bool(len(obj_geoms))
        and all(int(m.geom_type[g]) in _PRIMITIVES or g in mesh_geoms for g in obj_geoms)
        and not shared
        and not any(m.mesh_octnum[k] for k in meshes)
    )

    def rows(adr: np.ndarray, num: np.ndarray) -> np.ndarray:
        spans = [np.arange(a, a + k) for a, k in zip(adr, num, strict=True) if a >= 0]
        return np.concatenate(spans).astype(np.int64) if spans else np.zeros(0, np.int64)

    vert_rows = rows(m.mesh_vertadr[meshes], m.mesh_vertnum[meshes])
    bvh_rows = np.concatenate(
        [
            rows(m.mesh_bvhadr[meshes], m.mesh_bvhnum[meshes]),
            rows(m.body_bvhadr[obj_bodies], m.body_bvhnum[obj_bodies]),
        ]
    )
    drop = 0.0
    if len(obj_col):
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        low = math.inf
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
        for g in obj_col:
            if int(m.geom_type[g]) == _MESH:
                # The lowest vertex (a rotated bounding box would reach below it).
                k = m.geom_dataid[g]
                a, n = m.mesh_vertadr[k], m.mesh_vertnum[k]
                points = m.mesh_vert[a : a + n].astype(np.float64)
            else:
                c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
                points = c + signs * h
            corners = d.geom_xpos[g] + points @ d.geom_xmat[g].reshape(3, 3).T
            low = min(low, float(corners[:, 2].min()))
        drop = float(d.xpos[obj_bodies[0], 2] - low)
    nominal = {k: getattr(m, k).copy() for k in RANDOMIZED_FIELDS}
    return ModelInfo(
        robot_body_ids=robot_bodies,
        robot_body_names=tuple(m.body(int(b)).name for b in robot_bodies),
        joint_names=tuple(scene.joint_names),
        robot_geom_ids=robot_geoms,
        torso_body_id=int(torso),
        actuator_ids=act,
        object_body_ids=obj_bodies,
        object_geom_ids=obj_geoms,
        object_collision_geom_ids=obj_col,
        object_hinge_dof_ids=m.jnt_dofadr[hinge_j].astype(np.int64),
        object_hinge_jnt_ids=hinge_j,
        object_qpos_adr=scene.object_qpos_adr,
        object_scalable=scalable,
        object_mesh_ids=meshes,
        object_mesh_vert_rows=vert_rows,
        object_bvh_rows=bvh_rows,
        object_rest_drop_m=drop,
        policy_dt_s=float(scene.policy_dt_s),
        nominal=nominal,
    )


@dataclasses.dataclass(frozen=True)
class DynamicsParams:
    """Per-env randomized dynamics; N envs, Br robot bodies, J = 29 joints. A disabled
    range gives its nominal value (1 for scales, 0 for offsets, the model's friction)."""

    info: ModelInfo
    randomize_friction: bool
    """Whether any friction range is on (then geom priorities robot 1, object 2 are set)."""
    robot_friction: np.ndarray
    """(N,) sliding friction of the robot's collision geoms; NaN: the model's own."""
    robot_mass_scale: np.ndarray
    """(N, Br) factor on each robot body's mass and inertia."""
    torso_com_offset_m: np.ndarray
    """(N, 3) torso CoM offset, body frame, m."""
    joint_offset_rad: np.ndarray
    """(N, J) encoder offsets, rad: the task adds them to observed joint positions."""
    kp_scale: np.ndarray
    """(N, J)."""
    kd_scale: np.ndarray
    """(N, J)."""
    action_delay_steps: np.ndarray
    """(N,) int64 action delay in policy steps (`ActionDelay`)."""
    object_friction: np.ndarray
    """(N,) sliding friction of the object's collision geoms; NaN: the model's own."""
    object_restitution: np.ndarray
    """(N,) coefficient of restitution of object contacts (0: MuJoCo's default solref)."""
    object_mass_scale: np.ndarray
    """(N,)."""
    object_scale: np.ndarray
    """(N,) geometric scale (1 for an object that cannot be scaled, `object_scalable`)."""
    wheel_frictionloss_scale: np.ndarray
    """(N,)."""
    wheel_damping_scale: np.ndarray
    """(N,)."""
    wheel_armature_kg_m2: np.ndarray
    """(N,) armature added to the object's hinge joints."""

    @property
    def num_envs(self) -> int:
        return len(self.robot_friction)


def _uniform(rng: np.random.Generator, rng_range: Range, shape, nominal: float) -> np.ndarray:
    if rng_range is None:
        return np.full(shape, nominal, dtype=np.float64)
    return rng.uniform(rng_range[0], rng_range[1], size=shape)


def delay_step_range(delay_ms: Range, policy_dt_s: float) -> tuple[int, int]:
    """The whole policy steps [lo, hi] within `delay_ms` (40-120 ms at 0.02 s: (2, 6))."""
    if delay_ms is None:
        return 0, 0
    dt_ms = policy_dt_s * 1000.0
    lo = math.ceil(delay_ms[0] / dt_ms - 1e-9)
    hi = math.floor(delay_ms[1] / dt_ms + 1e-9)
    if hi < lo:
        raise ConfigError(
            f"action_delay_ms {delay_ms} contains no whole policy step of {dt_ms:g} ms"
        )
    return lo, hi


def sample_params(
    cfg: RandomizationConfig, info: ModelInfo, rng: np.random.Generator, num_envs: int
) -> DynamicsParams:
    """Draw `num_envs` envs' parameters (deterministic for a seeded `rng`)."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ConfigError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    n, nb, nj = num_envs, len(info.robot_body_ids), info.num_joints
    lo, hi = delay_step_range(cfg.action_delay_ms, info.policy_dt_s)
    scale = _uniform(rng, cfg.object_scale, n, 1.0)
    if not info.object_scalable:
        scale[:] = 1.0
    return DynamicsParams(
        info=info,
        randomize_friction=cfg.robot_friction is not None or cfg.object_friction is not None,
        robot_friction=_uniform(rng, cfg.robot_friction, n, math.nan),
        robot_mass_scale=_uniform(rng, cfg.robot_mass_scale, (n, nb), 1.0),
        torso_com_offset_m=_uniform(rng, cfg.torso_com_offset_m, (n, 3), 0.0),
        joint_offset_rad=_uniform(rng, cfg.joint_offset_rad, (n, nj), 0.0),
        kp_scale=_uniform(rng, cfg.kp_scale, (n, nj), 1.0),
        kd_scale=_uniform(rng, cfg.kd_scale, (n, nj), 1.0),
        action_delay_steps=rng.integers(lo, hi + 1, size=n).astype(np.int64),
        object_friction=_uniform(rng, cfg.object_friction, n, math.nan),
        object_restitution=_uniform(rng, cfg.object_restitution, n, 0.0),
        object_mass_scale=_uniform(rng, cfg.object_mass_scale, n, 1.0),
        object_scale=scale,
        wheel_frictionloss_scale=_uniform(rng, cfg.wheel_frictionloss_scale, n, 1.0),
        wheel_damping_scale=_uniform(rng, cfg.wheel_damping_scale, n, 1.0),
        wheel_armature_kg_m2=_uniform(rng, cfg.wheel_armature_kg_m2, n, 0.0),
    )


def restitution_to_dampratio(e: np.ndarray | float) -> np.ndarray:
    """Damping ratio of a linear oscillator that keeps a fraction `e` of its velocity after
    one half period: zeta = -ln(e) / sqrt(pi^2 + ln(e)^2); e = 0 -> 1 (critical)."""
    e = np.asarray(e, dtype=np.float64)
    log_e = np.log(np.clip(e, 1e-12, 1.0))
    return np.where(e <= 0, 1.0, -log_e / np.sqrt(math.pi**2 + log_e**2))


def apply_params(model: mujoco.MjModel, params: DynamicsParams, env_index: int) -> None:
    """Write env `env_index`'s parameters into `model` (a per-env copy of the scene's
    model; every value is set from the nominal ones, so this can be called repeatedly),
    then recompute MuJoCo's derived constants (`mj_setConst`)."""
    info, i = params.info, int(env_index)
    if not 0 <= i < params.num_envs:
        raise ConfigError(f"env_index must be in [0, {params.num_envs}), got {env_index}")
    nom = info.nominal
    for key in RANDOMIZED_FIELDS:
        if key not in MESH_FIELDS:
            getattr(model, key)[:] = nom[key]
    # Mesh data is large (every robot mesh): restore only the object's rows.
    vr, br, me = info.object_mesh_vert_rows, info.object_bvh_rows, info.object_mesh_ids
    model.mesh_vert[vr] = nom["mesh_vert"][vr]
    model.bvh_aabb[br] = nom["bvh_aabb"][br]
    model.mesh_pos[me] = nom["mesh_pos"][me]
    model.mesh_scale[me] = nom["mesh_scale"][me]
    # Robot.
    rg, og = info.robot_geom_ids, info.object_collision_geom_ids
    if params.randomize_friction:
        model.geom_priority[rg] = 1
        model.geom_priority[og] = 2
    if not math.isnan(params.robot_friction[i]):
        model.geom_friction[rg, 0] = params.robot_friction[i]
    rb = info.robot_body_ids
    model.body_mass[rb] = nom["body_mass"][rb] * params.robot_mass_scale[i]
    model.body_inertia[rb] = nom["body_inertia"][rb] * params.robot_mass_scale[i][:, None]
    model.body_ipos[info.torso_body_id] += params.torso_com_offset_m[i]
    a = info.actuator_ids
    kp = nom["actuator_gainprm"][a, 0] * params.kp_scale[i]
    model.actuator_gainprm[a, 0] = kp
    model.actuator_biasprm[a, 1] = -kp
    model.actuator_biasprm[a, 2] = nom["actuator_biasprm"][a, 2] * params.kd_scale[i]
    # Object.
    if info.has_object:
        ob, s = info.object_body_ids, float(params.object_scale[i])
        if not math.isnan(params.object_friction[i]):
            model.geom_friction[og, 0] = params.object_friction[i]
        model.geom_solref[og, 1] = restitution_to_dampratio(params.object_restitution[i])
        ms = float(params.object_mass_scale[i])
        model.body_mass[ob] = nom["body_mass"][ob] * ms * s**3
        model.body_inertia[ob] = nom["body_inertia"][ob] * ms * s**5
        if s != 1.0:
            g = info.object_geom_ids
            model.geom_size[g] *= s
            model.geom_pos[g] *= s
            model.geom_rbound[g] *= s
            model.geom_aabb[g] *= s
            model.body_ipos[ob] *= s
            model.body_pos[ob[1:]] *= s
            model.jnt_pos[info.object_hinge_jnt_ids] *= s
            # Mesh geoms: MuJoCo stores each mesh's vertices recentred in the mesh (= geom)
            # frame, so scaling the vertices, the mesh offset and the geom_pos above about
            # the body frame equals compiling the mesh with scale s. Bounding volumes (mesh
            # and body BVHs, centres and half sizes) scale too; normals do not change.
            model.mesh_vert[vr] *= s
            model.mesh_pos[me] *= s
            model.mesh_scale[me] *= s
            model.bvh_aabb[br] *= s
            if info.object_qpos_adr is not None:
                # Keep the object's lowest point where it was (it rests on the floor).
                model.qpos0[info.object_qpos_adr + 2] += (s - 1.0) * info.object_rest_drop_m
        d = info.object_hinge_dof_ids
        model.dof_frictionloss[d] = nom["dof_frictionloss"][d] * params.wheel_frictionloss_scale[i]
        model.dof_damping[d] = nom["dof_damping"][d] * params.wheel_damping_scale[i]
        model.dof_armature[d] = nom["dof_armature"][d] + params.wheel_armature_kg_m2[i]
    mujoco.mj_setConst(model, mujoco.MjData(model))


def privileged_vector(params: DynamicsParams) -> tuple[np.ndarray, tuple[str, ...]]:
    """(N, K) float32 flattening of the randomized dynamics for the teacher's observation,
    and the K names. Frictions that were not randomized are the model's values (NaN is
    replaced by the nominal friction of the first robot / object geom, 0 without one)."""
    info, n = params.info, params.num_envs
    nj, nb = info.num_joints, len(info.robot_body_ids)
    nom_f = info.nominal["geom_friction"]

    def fill(x: np.ndarray, geoms: np.ndarray) -> np.ndarray:
        default = float(nom_f[geoms[0], 0]) if len(geoms) else 0.0
        return np.where(np.isnan(x), default, x)

    cols: list[tuple[str, np.ndarray]] = [
        ("robot_friction", fill(params.robot_friction, info.robot_geom_ids)[:, None]),
        *(
            (f"robot_mass_scale/{b}", params.robot_mass_scale[:, k : k + 1])
            for k, b in enumerate(info.robot_body_names)
        ),
        *(
            (f"torso_com_offset_m/{ax}", params.torso_com_offset_m[:, k : k + 1])
            for k, ax in enumerate("xyz")
        ),
        *(
            (f"{field}/{name}", getattr(params, field)[:, j : j + 1])
            for field in ("joint_offset_rad", "kp_scale", "kd_scale")
            for j, name in enumerate(info.joint_names)
        ),
        ("action_delay_steps", params.action_delay_steps[:, None].astype(np.float64)),
        ("object_friction", fill(params.object_friction, info.object_collision_geom_ids)[:, None]),
        ("object_restitution", params.object_restitution[:, None]),
        ("object_mass_scale", params.object_mass_scale[:, None]),
        ("object_scale", params.object_scale[:, None]),
        ("wheel_frictionloss_scale", params.wheel_frictionloss_scale[:, None]),
        ("wheel_damping_scale", params.wheel_damping_scale[:, None]),
        ("wheel_armature_kg_m2", params.wheel_armature_kg_m2[:, None]),
    ]
    names = tuple(c[0] for c in cols)
    vec = np.concatenate([c[1] for c in cols], axis=1).astype(np.float32)
    assert vec.shape == (n, len(names)) and len(names) == 1 + nb + 3 + 3 * nj + 8
    return vec, names


# -- torch helpers for a task ---------------------------------------------------------


class ActionDelay:
    """Per-env action delay of k policy steps (a ring buffer of actions, torch).

    `delay(action)` stores this step's (N, A) actions and returns, per env, the one from
    k steps ago (k = 0: no delay). Right after `reset`, the history of the reset envs is
    `fill` (default 0: for residual actions, hold the current pose).
    """

    def __init__(
        self,
        num_envs: int,
        action_dim: int,
        min_steps: int = 2,
        max_steps: int = 6,
        *,
        device: torch.device | str = "cpu",
        generator: torch.Generator | None = None,
        fill: float = 0.0,
    ) -> None:
        if not (0 <= min_steps <= max_steps):
            raise ConfigError(
                f"delay steps must satisfy 0 <= min_steps <= max_steps, got {min_steps}, "
                f"{max_steps}"
            )
        self.num_envs, self.action_dim = num_envs, action_dim
        self.min_steps, self.max_steps = int(min_steps), int(max_steps)
        self.device = torch.device(device)
        self.generator = generator
        self.fill = float(fill)
        self._len = self.max_steps + 1
        self._buf = torch.full((self._len, num_envs, action_dim), self.fill, device=self.device)
        self._t = 0
        self.delays = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.reset()

    @classmethod
    def from_config(
        cls, cfg: RandomizationConfig, num_envs: int, action_dim: int, policy_dt_s: float, **kw
    ) -> ActionDelay:
        """Delays drawn from `cfg.action_delay_ms` at `policy_dt_s` (None: no delay)."""
        lo, hi = delay_step_range(cfg.action_delay_ms, policy_dt_s)
        return cls(num_envs, action_dim, lo, hi, **kw)

    def reset(self, env_ids: torch.Tensor | None = None, delays: torch.Tensor | None = None):
        """Clear the history of `env_ids` (default all) and draw their delays (or set
        `delays`, (K,) steps within [min_steps, max_steps])."""
        ids = (
            torch.arange(self.num_envs, device=self.device)
            if env_ids is None
            else torch.as_tensor(env_ids, device=self.device, dtype=torch.long).reshape(-1)
        )
        if delays is None:
            delays = torch.randint(
                self.min_steps,
                self.max_steps + 1,
                (len(ids),),
                generator=self.generator,
                device="cpu",
            ).to(self.device)
        else:
            delays = torch.as_tensor(delays, dtype=torch.long, device=self.device).reshape(-1)
            delays = delays.expand(len(ids)) if delays.numel() == 1 else delays
            if delays.numel() and (delays.min() < 0 or delays.max() > self.max_steps):
                raise ConfigError(f"delays must be in [0, {self.max_steps}] steps")
        self.delays[ids] = delays
        self._buf[:, ids] = self.fill

    def delay(self, action: torch.Tensor) -> torch.Tensor:
        """Push (N, A) `action`; return (N, A) the actions delayed by each env's k."""
        if action.shape != (self.num_envs, self.action_dim):
            raise ConfigError(
                f"action must have shape ({self.num_envs}, {self.action_dim}), got "
                f"{tuple(action.shape)}"
            )
        self._buf[self._t % self._len] = action.to(self._buf)
        slot = (self._t - self.delays) % self._len
        out = self._buf[slot, torch.arange(self.num_envs, device=self.device)]
        self._t += 1
        return out


class PushSchedule:
    """Random pushes: per env, a push every `push_interval_s` (drawn anew after each push),
    as a horizontal root velocity change dv = f g T in a uniform direction, f drawn from
    `push_body_weight`, T = `push_duration_s` (the velocity a force of f m g would give the
    whole robot of mass m in T; the mass cancels). `CpuBackend.apply_push` applies it."""

    def __init__(
        self,
        num_envs: int,
        cfg: RandomizationConfig,
        step_dt_s: float,
        *,
        device: torch.device | str = "cpu",
        generator: torch.Generator | None = None,
    ) -> None:
        self.num_envs, self.cfg, self.step_dt_s = num_envs, cfg, float(step_dt_s)
        self.device = torch.device(device)
        self.generator = generator
        self.enabled = cfg.push_interval_s is not None and cfg.push_body_weight is not None
        self.time_to_push_s = torch.full(
            (num_envs,), math.inf, dtype=torch.float64, device=self.device
        )
        self.reset()

    def _rand(self, n: int, lo_hi: tuple[float, float]) -> torch.Tensor:
        u = torch.rand(n, generator=self.generator, dtype=torch.float64).to(self.device)
        return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * u

    def reset(self, env_ids: torch.Tensor | None = None) -> None:
        """Draw the time to the first push of `env_ids` (default all)."""
        ids = (
            torch.arange(self.num_envs, device=self.device)
            if env_ids is None
            else torch.as_tensor(env_ids, device=self.device, dtype=torch.long).reshape(-1)
        )
        if self.enabled:
            self.time_to_push_s[ids] = self._rand(len(ids), self.cfg.push_interval_s)

    def step(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Advance one policy step: (N,) bool the envs pushed now, (N, 3) their world
        velocity change, m/s (zero for the others)."""
        dv = torch.zeros(self.num_envs, 3, device=self.device)
        if not self.enabled:
            return torch.zeros(self.num_envs, dtype=torch.bool, device=self.device), dv
        self.time_to_push_s -= self.step_dt_s
        pushed = self.time_to_push_s <= 1e-9
        k = int(pushed.sum())
        if k:
            frac = self._rand(k, self.cfg.push_body_weight)
            angle = self._rand(k, (0.0, 2 * math.pi))
            speed = frac * GRAVITY_M_S2 * self.cfg.push_duration_s
            dv[pushed, 0] = (speed * torch.cos(angle)).float().to(self.device)
            dv[pushed, 1] = (speed * torch.sin(angle)).float().to(self.device)
            # Restart the countdown from the push: pushes are >= the interval apart.
            self.time_to_push_s[pushed] = self._rand(k, self.cfg.push_interval_s)
        return pushed, dv
