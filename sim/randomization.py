"""Domain randomization (the paper's `tab:domain_rand`): robot and object dynamics per env,
action delay, pushes.

- `RandomizationConfig`: one field per row of the table, named as `vaic sim config` prints
  it, each a `(low, high)` range (uniform) or None (off: the nominal value). Object rows
  are absolute and per object kind: `RandomizationConfig.paper(kind)` gives the table's
  ranges for a box, a cart or a skateboard (a mesh object takes the box's rows).
- `sample_params(cfg, info, rng, num_envs) -> DynamicsParams` (per-env numpy arrays) and
  `resample_envs(params, cfg, rng, env_ids)` (new draws for some envs: per episode);
  `apply_params(model, params, env_index)` writes one env's values into a per-env `MjModel`
  copy, always from the nominal values in `ModelInfo` (applying twice never compounds).
  `privileged_vector(params)` flattens them for the teacher's observation.
- Torch helpers for the task: `ActionDelay` (a per-env delay of 2..6 policy steps, 40-120
  ms at 50 Hz) and `PushSchedule` (pushes of 0.2-0.5 body weight, at least 2 s apart).

Friction: MuJoCo has one friction coefficient per contact, the bound of the friction cone
in both sticking and sliding; it has no separate static and dynamic coefficients. The
table's static friction is the one MuJoCo uses (`geom_friction[:, 0]`: the breakaway limit
that holds a planted foot or a carried box, as mjlab's BeyondMimic maps its static friction
range); the drawn dynamic friction has no MuJoCo counterpart and is kept in the teacher's
privileged vector only. For objects, static = ratio x dynamic (the table's dynamic friction
and static-to-dynamic ratio) is the coefficient written.

Joint (encoder) offsets are not written into the model: `DynamicsParams.joint_offset_rad`
is for the task to add to the *observed* joint positions (BeyondMimic's default joint
position randomization).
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

#: The table's object rows per kind (mass of the body without its wheels, kg; scale; the
#: wheel rows). A mesh object (OMOMO's boxes) takes the box's rows.
PAPER_OBJECT_ROWS: dict[str, dict[str, Range]] = {
    "box": {"object_mass_kg": (1.0, 2.0), "object_scale": (0.5, 1.2)},
    "cart": {
        "object_mass_kg": (11.0, 13.0),
        "wheel_mass_kg": (0.2, 0.4),
        "wheel_joint_friction_nm": (0.01, 0.1),
        "wheel_joint_damping": (0.01, 0.1),
        "object_scale": (0.9, 1.1),
    },
    "skateboard": {
        "object_mass_kg": (2.0, 5.0),
        "wheel_mass_kg": (0.1, 0.2),
        "wheel_armature_kg_m2": (0.0, 1e-4),
        "wheel_joint_damping": (0.0, 1e-3),
        "object_scale": (0.8, 1.1),
    },
}
PAPER_OBJECT_ROWS["mesh"] = PAPER_OBJECT_ROWS["box"]
OBJECT_KINDS = ("box", "cart", "skateboard", "mesh")
_OBJECT_ROW_FIELDS = (
    "object_mass_kg",
    "object_scale",
    "wheel_mass_kg",
    "wheel_joint_friction_nm",
    "wheel_joint_damping",
    "wheel_armature_kg_m2",
)


@dataclasses.dataclass(frozen=True)
class RandomizationConfig:
    """The ranges of `tab:domain_rand` (docs/randomization.md); every range is `(low, high)`
    (uniform) or None (off: the nominal value). Defaults are the table's robot rows and its
    box rows; `paper(kind)` sets the object rows of a kind. Rows marked "ours" are not in
    the table."""

    # -- robot dynamics -----------------------------------------------------------------
    link_mass_scale: Range = (0.9, 1.1)
    """Factor on each robot body's mass (and inertia), drawn per body. Table: U(0.9, 1.1)."""
    com_offset_m: Range = (-0.02, 0.02)
    """Offset (m) of the torso_link's centre of mass, per axis. Table: U(-0.02, 0.02) m (the
    table does not name the link; the torso carries the most mass above the hips, as in
    BeyondMimic)."""
    static_friction: Range = (0.3, 1.6)
    """Robot geoms' friction coefficient (MuJoCo's one coefficient, see the module doc),
    per env. Table: U(0.3, 1.6)."""
    dynamic_friction: Range = (0.3, 1.2)
    """Robot dynamic friction, per env: drawn and observed by the teacher, not simulated
    (MuJoCo has none). Table: U(0.3, 1.2)."""
    joint_armature_scale: Range = (0.9, 1.1)
    """Factor on each robot joint's armature (reflected rotor inertia), per joint. Ours
    (the teacher observes joint armature per `tab:obs_space`; no range in the table)."""
    # -- actuation ---------------------------------------------------------------------
    joint_pos_offset_rad: Range = (-0.01, 0.01)
    """Encoder offset (rad) per joint, added to the observed joint positions. Table."""
    kp_scale: Range = (0.9, 1.1)
    """Factor on each joint's k_p, per joint. Table (motor stiffness scale)."""
    kd_scale: Range = (0.9, 1.1)
    """Factor on each joint's k_d, per joint. Table (motor damping scale)."""
    action_delay_ms: Range = (40.0, 120.0)
    """Action delay (ms), per episode, as whole policy steps in [ceil(lo/dt), floor(hi/dt)]
    (2..6 at 50 Hz). Table: U[40, 120] ms."""
    # -- object surface ----------------------------------------------------------------
    object_dynamic_friction: Range = (0.3, 0.8)
    """Object dynamic friction, per env. Table: U(0.3, 0.8)."""
    object_static_to_dynamic_ratio: Range = (1.0, 2.0)
    """Object static / dynamic friction; static = ratio x dynamic is MuJoCo's coefficient of
    every object contact (object geoms get priority 2). Table: U(1.0, 2.0)."""
    object_restitution: Range = (0.0, 0.2)
    """Restitution of object contacts, as the damping ratio of their solref:
    zeta = -ln(e) / sqrt(pi^2 + ln(e)^2) (MuJoCo has no restitution; approximate).
    Table: U(0.0, 0.2)."""
    # -- object kind rows (absolute) -----------------------------------------------------
    object_mass_kg: Range = (1.0, 2.0)
    """Mass (kg) of the object's root body (box; cart body; skateboard deck), its inertia
    scaled with it. Table: box U(1, 2), cart U(11, 13), skateboard U(2, 5)."""
    object_scale: Range = (0.5, 1.2)
    """Geometric scale about the object's frame (sizes, positions, meshes; inertia x s^2 at
    the drawn mass; other bodies' masses x s^3). The GPU backend cannot scale a mesh
    object. Table: box U(0.5, 1.2), cart U(0.9, 1.1), skateboard U(0.8, 1.1)."""
    wheel_mass_kg: Range = None
    """Mass (kg) of each wheel body (`*_wheel_*`). Table: cart U(0.2, 0.4), skateboard
    U(0.1, 0.2)."""
    wheel_joint_friction_nm: Range = None
    """Dry friction (N m, `dof_frictionloss`) of each wheel's hinge. Table: cart U(0.01, 0.1)."""
    wheel_joint_damping: Range = None
    """Viscous damping (N m s/rad) of each wheel's hinge. Table: cart U(0.01, 0.1),
    skateboard U(0, 1e-3)."""
    wheel_armature_kg_m2: Range = None
    """Armature (kg m^2) of each wheel's hinge. Table: skateboard U(0, 1e-4)."""
    # -- terrain and pushes ---------------------------------------------------------------
    terrain_scale: Range = (0.8, 1.2)
    """Slope / stair scale (slope angle, step height), per task (one scene per task).
    Table: U(0.8, 1.2)."""
    push_force_weight_frac: Range = (0.2, 0.5)
    """Push force as a fraction of the robot's weight m g, horizontal, uniform direction.
    Table: U(0.2, 0.5) x weight."""
    push_min_interval_s: float | None = 2.0
    """Shortest time (s) between two pushes of an env. Table: 2 s. None: no pushes."""
    push_extra_interval_s: Range = (0.0, 2.0)
    """Time (s) drawn on top of the minimum after each push (and at reset). Ours."""
    push_duration_s: float = 0.1
    """The push force acts for this long (s); applied at once as the velocity change it
    gives, dv = fraction g duration (0.20-0.49 m/s). Ours."""
    redraw_per_episode: bool = True
    """Draw new dynamics for an env at each of its resets (False: once, at start-up)."""

    def __post_init__(self) -> None:
        bounds = {
            "link_mass_scale": (1e-6, math.inf),
            "com_offset_m": (-0.2, 0.2),
            "static_friction": (1e-6, math.inf),
            "dynamic_friction": (1e-6, math.inf),
            "joint_armature_scale": (0.0, math.inf),
            "joint_pos_offset_rad": (-0.5, 0.5),
            "kp_scale": (0.0, math.inf),
            "kd_scale": (0.0, math.inf),
            "action_delay_ms": (0.0, 1000.0),
            "object_dynamic_friction": (1e-6, math.inf),
            "object_static_to_dynamic_ratio": (1.0, math.inf),
            "object_restitution": (0.0, 0.99),
            "object_mass_kg": (1e-6, math.inf),
            "object_scale": (1e-3, math.inf),
            "wheel_mass_kg": (1e-6, math.inf),
            "wheel_joint_friction_nm": (0.0, math.inf),
            "wheel_joint_damping": (0.0, math.inf),
            "wheel_armature_kg_m2": (0.0, math.inf),
            "terrain_scale": (1e-3, math.inf),
            "push_force_weight_frac": (0.0, math.inf),
            "push_extra_interval_s": (0.0, math.inf),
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
        p = self.push_min_interval_s
        if p is not None and not (math.isfinite(p) and p > 0):
            raise ConfigError(f"push_min_interval_s must be > 0 s or None, got {p!r}")
        if not (math.isfinite(self.push_duration_s) and self.push_duration_s > 0):
            raise ConfigError(f"push_duration_s must be > 0 s, got {self.push_duration_s!r}")

    @classmethod
    def paper(cls, kind: str = "box", **overrides) -> RandomizationConfig:
        """The table's ranges for an object of `kind` ('box', 'cart', 'skateboard', 'mesh')."""
        if kind not in PAPER_OBJECT_ROWS:
            raise ConfigError(
                f"unknown object kind '{kind}'; kinds: {', '.join(PAPER_OBJECT_ROWS)}"
            )
        rows = {f: None for f in _OBJECT_ROW_FIELDS} | PAPER_OBJECT_ROWS[kind]
        return cls(**(rows | overrides))

    @classmethod
    def disabled(cls) -> RandomizationConfig:
        """Every range off (nominal dynamics, no delay, no pushes, no redraws)."""
        keep = {"push_duration_s", "redraw_per_episode"}
        off = {f.name: None for f in dataclasses.fields(cls) if f.name not in keep}
        return cls(**off, redraw_per_episode=False)

    @property
    def pushes(self) -> bool:
        return self.push_min_interval_s is not None and self.push_force_weight_frac is not None

    def table(self) -> dict:
        """{row: [low, high] | number | None} in the table's units (`vaic sim config`)."""
        out: dict = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = [float(v[0]), float(v[1])] if isinstance(v, tuple) else v
        return out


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
    wheel_body_ids: np.ndarray
    """(Bw,) the object's wheel bodies (names containing '_wheel_')."""
    wheel_dof_ids: np.ndarray
    """(Dw,) the dofs of the wheels' hinge joints."""
    robot_dof_ids: np.ndarray
    """(J,) the robot joints' dofs (model order)."""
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
    wheels = np.array([b for b in obj_bodies if "_wheel_" in m.body(int(b)).name], np.int64)
    wheel_dofs = np.array(
        [
            int(m.jnt_dofadr[j])
            for j in range(m.njnt)
            if m.jnt_bodyid[j] in set(wheels.tolist())
            and m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
        ],
        np.int64,
    )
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
        wheel_body_ids=wheels,
        wheel_dof_ids=wheel_dofs,
        robot_dof_ids=np.asarray(scene.joint_dof_adr, np.int64),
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
    """Per-env randomized dynamics; N envs, Br robot bodies, J = 29 joints. An off range
    gives the nominal value (1 for scales, 0 for offsets, NaN for "the model's own")."""

    info: ModelInfo
    randomize_friction: bool
    """Whether any friction range is on (then geom priorities robot 1, object 2 are set)."""
    static_friction: np.ndarray
    """(N,) the robot geoms' friction coefficient; NaN: the model's own."""
    dynamic_friction: np.ndarray
    """(N,) the robot's dynamic friction (observed only); NaN: not drawn."""
    link_mass_scale: np.ndarray
    """(N, Br) factor on each robot body's mass and inertia."""
    com_offset_m: np.ndarray
    """(N, 3) torso CoM offset, body frame, m."""
    joint_armature_scale: np.ndarray
    """(N, J)."""
    joint_offset_rad: np.ndarray
    """(N, J) encoder offsets, rad: the task adds them to observed joint positions."""
    kp_scale: np.ndarray
    """(N, J)."""
    kd_scale: np.ndarray
    """(N, J)."""
    action_delay_steps: np.ndarray
    """(N,) int64 action delay in policy steps (`ActionDelay`)."""
    object_dynamic_friction: np.ndarray
    """(N,) NaN: the model's own friction."""
    object_static_to_dynamic_ratio: np.ndarray
    """(N,)."""
    object_restitution: np.ndarray
    """(N,) coefficient of restitution of object contacts (0: MuJoCo's default solref)."""
    object_mass_kg: np.ndarray
    """(N,) mass of the object's root body; NaN: the model's own."""
    object_scale: np.ndarray
    """(N,) geometric scale (1 for an object that cannot be scaled, `object_scalable`)."""
    wheel_mass_kg: np.ndarray
    """(N,) NaN: the model's own."""
    wheel_joint_friction_nm: np.ndarray
    """(N,) NaN: the model's own."""
    wheel_joint_damping: np.ndarray
    """(N,) NaN: the model's own."""
    wheel_armature_kg_m2: np.ndarray
    """(N,) NaN: the model's own."""

    @property
    def num_envs(self) -> int:
        return len(self.static_friction)

    @property
    def object_static_friction(self) -> np.ndarray:
        """(N,) ratio x dynamic friction: the object's MuJoCo friction (NaN: the model's)."""
        return self.object_dynamic_friction * self.object_static_to_dynamic_ratio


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
    nan = math.nan
    return DynamicsParams(
        info=info,
        randomize_friction=cfg.static_friction is not None
        or cfg.object_dynamic_friction is not None,
        static_friction=_uniform(rng, cfg.static_friction, n, nan),
        dynamic_friction=_uniform(rng, cfg.dynamic_friction, n, nan),
        link_mass_scale=_uniform(rng, cfg.link_mass_scale, (n, nb), 1.0),
        com_offset_m=_uniform(rng, cfg.com_offset_m, (n, 3), 0.0),
        joint_armature_scale=_uniform(rng, cfg.joint_armature_scale, (n, nj), 1.0),
        joint_offset_rad=_uniform(rng, cfg.joint_pos_offset_rad, (n, nj), 0.0),
        kp_scale=_uniform(rng, cfg.kp_scale, (n, nj), 1.0),
        kd_scale=_uniform(rng, cfg.kd_scale, (n, nj), 1.0),
        action_delay_steps=rng.integers(lo, hi + 1, size=n).astype(np.int64),
        object_dynamic_friction=_uniform(rng, cfg.object_dynamic_friction, n, nan),
        object_static_to_dynamic_ratio=_uniform(rng, cfg.object_static_to_dynamic_ratio, n, 1.0),
        object_restitution=_uniform(rng, cfg.object_restitution, n, 0.0),
        object_mass_kg=_uniform(rng, cfg.object_mass_kg, n, nan),
        object_scale=scale,
        wheel_mass_kg=_uniform(rng, cfg.wheel_mass_kg, n, nan),
        wheel_joint_friction_nm=_uniform(rng, cfg.wheel_joint_friction_nm, n, nan),
        wheel_joint_damping=_uniform(rng, cfg.wheel_joint_damping, n, nan),
        wheel_armature_kg_m2=_uniform(rng, cfg.wheel_armature_kg_m2, n, nan),
    )


def resample_envs(
    params: DynamicsParams,
    cfg: RandomizationConfig,
    rng: np.random.Generator,
    env_ids: np.ndarray,
) -> DynamicsParams:
    """`params` with new draws for envs `env_ids` (the others unchanged): a per-episode
    redraw. The returned object is new; `params` is not modified."""
    ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
    fresh = sample_params(cfg, params.info, rng, max(len(ids), 1))
    changes = {}
    for f in dataclasses.fields(DynamicsParams):
        old = getattr(params, f.name)
        if isinstance(old, np.ndarray):
            new = old.copy()
            new[ids] = getattr(fresh, f.name)[: len(ids)]
            changes[f.name] = new
    return dataclasses.replace(params, **changes)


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
    if not math.isnan(params.static_friction[i]):
        model.geom_friction[rg, 0] = params.static_friction[i]
    rb = info.robot_body_ids
    model.body_mass[rb] = nom["body_mass"][rb] * params.link_mass_scale[i]
    model.body_inertia[rb] = nom["body_inertia"][rb] * params.link_mass_scale[i][:, None]
    model.body_ipos[info.torso_body_id] += params.com_offset_m[i]
    rd = info.robot_dof_ids
    model.dof_armature[rd] = nom["dof_armature"][rd] * params.joint_armature_scale[i]
    a = info.actuator_ids
    kp = nom["actuator_gainprm"][a, 0] * params.kp_scale[i]
    model.actuator_gainprm[a, 0] = kp
    model.actuator_biasprm[a, 1] = -kp
    model.actuator_biasprm[a, 2] = nom["actuator_biasprm"][a, 2] * params.kd_scale[i]
    # Object.
    if info.has_object:
        ob, s = info.object_body_ids, float(params.object_scale[i])
        mu = params.object_static_friction[i]
        if not math.isnan(mu):
            model.geom_friction[og, 0] = mu
        model.geom_solref[og, 1] = restitution_to_dampratio(params.object_restitution[i])
        # constant density under scale: mass x s^3, inertia x s^5 ...
        model.body_mass[ob] = nom["body_mass"][ob] * s**3
        model.body_inertia[ob] = nom["body_inertia"][ob] * s**5
        # ... then the absolute masses drawn (root body, wheels), inertia with the mass
        root = ob[:1]
        for bodies, value in (
            (root, params.object_mass_kg[i]),
            (info.wheel_body_ids, params.wheel_mass_kg[i]),
        ):
            if len(bodies) and not math.isnan(value):
                ratio = value / np.maximum(model.body_mass[bodies], 1e-12)
                model.body_mass[bodies] = value
                model.body_inertia[bodies] *= ratio[:, None]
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
        wd = info.wheel_dof_ids
        for field, value in (
            ("dof_frictionloss", params.wheel_joint_friction_nm[i]),
            ("dof_damping", params.wheel_joint_damping[i]),
            ("dof_armature", params.wheel_armature_kg_m2[i]),
        ):
            if len(wd) and not math.isnan(value):
                getattr(model, field)[wd] = value
    mujoco.mj_setConst(model, mujoco.MjData(model))


def privileged_vector(params: DynamicsParams) -> tuple[np.ndarray, tuple[str, ...]]:
    """(N, K) float32 flattening of the dynamics for the teacher's observation (mass,
    friction, restitution, scale, joint armature, damping: `tab:obs_space`), and the K
    names. Values not drawn (NaN) are the model's nominal ones."""
    info, n = params.info, params.num_envs
    nom = info.nominal
    nom_f = nom["geom_friction"]

    def fill(x: np.ndarray, default: float) -> np.ndarray:
        return np.where(np.isnan(x), default, x)[:, None]

    def first(arr: np.ndarray, ids: np.ndarray) -> float:
        return float(arr[ids[0]]) if len(ids) else 0.0

    rg, og = info.robot_geom_ids, info.object_collision_geom_ids
    f_robot = first(nom_f[:, 0], rg)
    f_obj = first(nom_f[:, 0], og)
    wd, wb = info.wheel_dof_ids, info.wheel_body_ids
    cols: list[tuple[str, np.ndarray]] = [
        ("static_friction", fill(params.static_friction, f_robot)),
        ("dynamic_friction", fill(params.dynamic_friction, f_robot)),
        *(
            (f"link_mass_scale/{b}", params.link_mass_scale[:, k : k + 1])
            for k, b in enumerate(info.robot_body_names)
        ),
        *((f"com_offset_m/{ax}", params.com_offset_m[:, k : k + 1]) for k, ax in enumerate("xyz")),
        *(
            (f"{field}/{name}", getattr(params, field)[:, j : j + 1])
            for field in ("joint_armature_scale", "joint_offset_rad", "kp_scale", "kd_scale")
            for j, name in enumerate(info.joint_names)
        ),
        ("action_delay_steps", params.action_delay_steps[:, None].astype(np.float64)),
        ("object_static_friction", fill(params.object_static_friction, f_obj)),
        ("object_dynamic_friction", fill(params.object_dynamic_friction, f_obj)),
        ("object_restitution", params.object_restitution[:, None]),
        (
            "object_mass_kg",
            fill(params.object_mass_kg, first(nom["body_mass"], info.object_body_ids)),
        ),
        ("object_scale", params.object_scale[:, None]),
        ("wheel_mass_kg", fill(params.wheel_mass_kg, first(nom["body_mass"], wb))),
        (
            "wheel_joint_friction_nm",
            fill(params.wheel_joint_friction_nm, first(nom["dof_frictionloss"], wd)),
        ),
        ("wheel_joint_damping", fill(params.wheel_joint_damping, first(nom["dof_damping"], wd))),
        ("wheel_armature_kg_m2", fill(params.wheel_armature_kg_m2, first(nom["dof_armature"], wd))),
    ]
    names = tuple(c[0] for c in cols)
    vec = np.concatenate([c[1] for c in cols], axis=1).astype(np.float32)
    assert vec.shape == (n, len(names))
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
    """Random pushes: per env, a push every `push_min_interval_s` + U(`push_extra_interval_s`)
    (drawn anew after each push), as a horizontal root velocity change dv = f g T in a
    uniform direction, f drawn from `push_force_weight_frac`, T = `push_duration_s` (the velocity a force of f m g would give the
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
        self.enabled = cfg.pushes
        self.time_to_push_s = torch.full(
            (num_envs,), math.inf, dtype=torch.float64, device=self.device
        )
        self.reset()

    def _rand(self, n: int, lo_hi: tuple[float, float]) -> torch.Tensor:
        u = torch.rand(n, generator=self.generator, dtype=torch.float64).to(self.device)
        return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * u

    def _interval(self, n: int) -> torch.Tensor:
        extra = self.cfg.push_extra_interval_s or (0.0, 0.0)
        return self.cfg.push_min_interval_s + self._rand(n, extra)

    def reset(self, env_ids: torch.Tensor | None = None) -> None:
        """Draw the time to the first push of `env_ids` (default all)."""
        ids = (
            torch.arange(self.num_envs, device=self.device)
            if env_ids is None
            else torch.as_tensor(env_ids, device=self.device, dtype=torch.long).reshape(-1)
        )
        if self.enabled:
            self.time_to_push_s[ids] = self._interval(len(ids))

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
            frac = self._rand(k, self.cfg.push_force_weight_frac)
            angle = self._rand(k, (0.0, 2 * math.pi))
            speed = frac * GRAVITY_M_S2 * self.cfg.push_duration_s
            dv[pushed, 0] = (speed * torch.cos(angle)).float().to(self.device)
            dv[pushed, 1] = (speed * torch.sin(angle)).float().to(self.device)
            # Restart the countdown from the push: pushes are >= the interval apart.
            self.time_to_push_s[pushed] = self._interval(k)
        return pushed, dv
