"""The robot model: the Unitree G1 from mujoco-menagerie, or any MJCF file.

Joint and body names and their order always come from the compiled model, never from a
hard-coded list. With `MENAGERIE_ROOT` set, the menagerie package reads the model from
that folder; without it, it downloads the menagerie's model into its cache once.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import mujoco
import numpy as np

from hoidata.errors import RobotError
from hoidata.robot_defaults import DEFAULT_ENTRY, DEFAULT_ROBOT


@dataclasses.dataclass(frozen=True)
class RobotSource:
    """Where the robot model comes from: a menagerie robot and entry, or an MJCF file."""

    menagerie_name: str = DEFAULT_ROBOT
    """mujoco-menagerie robot name (ignored when `xml` is given)."""
    menagerie_entry: str = DEFAULT_ENTRY
    """Entry point of that robot, e.g. 'g1_mjlab'."""
    xml: Path | None = None
    """An MJCF file to use instead of the menagerie model."""

    @property
    def identifier(self) -> str:
        if self.xml is not None:
            return str(self.xml)
        return f"menagerie:{self.menagerie_name}/{self.menagerie_entry}"


def resolve_robot_xml(source: RobotSource) -> Path:
    """Path of the robot's MJCF file (downloading it through the menagerie if needed)."""
    if source.xml is not None:
        path = Path(source.xml)
        if not path.is_file():
            raise RobotError("robot MJCF file not found", path=path)
        return path
    import mujoco_menagerie

    try:
        robot = mujoco_menagerie.get(source.menagerie_name)
    except mujoco_menagerie.MenagerieError as exc:
        raise RobotError(f"unknown menagerie robot: {exc}", field="robot") from None
    try:
        return Path(robot.xml(source.menagerie_entry))
    except mujoco_menagerie.UnknownEntryPointError:
        raise RobotError(
            f"robot '{source.menagerie_name}' has no entry '{source.menagerie_entry}'; "
            f"entries: {', '.join(robot.entry_names)}",
            field="robot_entry",
        ) from None
    except mujoco_menagerie.MenagerieError as exc:
        raise RobotError(
            f"could not get the menagerie model ({exc}); set MENAGERIE_ROOT to a local copy "
            "(here: ../shared/menagerie) or pass --robot-xml FILE",
            field="robot",
        ) from None


def robot_spec(source: RobotSource, visual: bool = True) -> mujoco.MjSpec:
    """A fresh, editable MjSpec of the robot. `visual=False` leaves out its visual-only
    geoms and the meshes no other geom uses (`strip_visual_geoms`): the same kinematics,
    masses and collision geoms, compiled in milliseconds instead of the 0.1-1 s that
    reading and processing the G1's 19 MB of visual meshes takes. (The stripped spec is
    made once per source and process; each call gets a copy of it.)"""
    return _parse_spec(source) if visual else _stripped_spec(source).copy()


def _parse_spec(source: RobotSource) -> mujoco.MjSpec:
    path = resolve_robot_xml(source)
    try:
        return mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # mujoco raises ValueError with the parser's message
        raise RobotError(f"MuJoCo could not parse the robot: {exc}", path=path) from None


@functools.lru_cache(maxsize=8)
def _stripped_spec(source: RobotSource) -> mujoco.MjSpec:
    """The robot's spec without its visual-only geoms, kept to be copied (`robot_spec`)."""
    spec = _parse_spec(source)
    strip_visual_geoms(spec)
    return spec


def strip_visual_geoms(spec: mujoco.MjSpec) -> int:
    """Delete the geoms that only draw (contype and conaffinity 0) and cannot change the
    compiled model's physics: not named by a contact pair, a sensor or a tendon's wrap,
    and adding no mass (their body has an explicit inertial that the compiler keeps, or
    the geom has zero density and no mass); then the meshes no remaining geom uses.
    Returns how many geoms went. Bodies, joints, sites and collision geoms are untouched, so body, joint and site
    ids are unchanged (geom ids are not)."""
    named = {p.geomname1 for p in spec.pairs} | {p.geomname2 for p in spec.pairs}
    named |= {s.objname for s in spec.sensors} | {s.refname for s in spec.sensors}
    for tendon in spec.tendons:  # geoms a spatial tendon wraps around
        named |= {w.target.name for w in tendon.path if isinstance(w.target, mujoco.MjsGeom)}
    always_from_geoms = (
        spec.compiler.inertiafromgeom == mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_TRUE
    )
    removed = 0
    for geom in list(spec.geoms):
        if geom.contype != 0 or geom.conaffinity != 0 or (geom.name and geom.name in named):
            continue
        massless = geom.density == 0 and not (geom.mass > 0)  # mass is NaN when unset
        explicit = geom.parent.explicitinertial and not always_from_geoms
        if massless or explicit:
            spec.delete(geom)
            removed += 1
    used = {g.meshname for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH}
    for mesh in list(spec.meshes):
        if mesh.name not in used:
            spec.delete(mesh)
    return removed


@dataclasses.dataclass(frozen=True)
class RobotInfo:
    """What the pipeline needs to know of a compiled robot model."""

    identifier: str
    xml_path: Path
    joint_names: tuple[str, ...]
    """Hinge/slide joint names in model (qpos) order, the free joint excluded."""
    body_names: tuple[str, ...]
    """Body names in MuJoCo order, world excluded."""
    joint_range: np.ndarray
    """(n, 2) joint limits in radians (or metres); [-inf, inf] where unlimited."""
    standing_height_m: float
    """Height from the lowest collision point to the top of the highest collision geom in
    the model's default pose (qpos0), the robot's 'body height' for scaling."""


def _check_floating_base(model: mujoco.MjModel, path: Path) -> None:
    if model.njnt == 0 or int(model.jnt_type[0]) != int(mujoco.mjtJoint.mjJNT_FREE):
        raise RobotError(
            "expected a floating-base robot: the first joint must be a free joint", path=path
        )
    for j in range(1, model.njnt):
        if int(model.jnt_type[j]) not in (
            int(mujoco.mjtJoint.mjJNT_HINGE),
            int(mujoco.mjtJoint.mjJNT_SLIDE),
        ):
            raise RobotError(
                f"joint '{model.joint(j).name}' is not a hinge or slide joint; only one free "
                "joint (the root) and 1-DoF joints are supported",
                path=path,
            )


def collision_geom_ids(model: mujoco.MjModel, body_ids: set[int] | None = None) -> np.ndarray:
    """Ids of geoms that collide (contype or conaffinity set), optionally of some bodies."""
    ids = [
        g
        for g in range(model.ngeom)
        if (model.geom_contype[g] or model.geom_conaffinity[g])
        and (body_ids is None or model.geom_bodyid[g] in body_ids)
    ]
    return np.asarray(ids, dtype=np.int64)


def geom_lowest_z(model: mujoco.MjModel, data: mujoco.MjData, geom_ids: np.ndarray) -> np.ndarray:
    """World z of the lowest point of each geom (spheres, capsules, boxes, cylinders exact;
    meshes and ellipsoids by their bounding box)."""
    out = np.empty(len(geom_ids))
    for k, g in enumerate(geom_ids):
        out[k] = _lowest_z(model, data, int(g))
    return out


def _lowest_z(model: mujoco.MjModel, data: mujoco.MjData, g: int) -> float:
    gtype = int(model.geom_type[g])
    size = model.geom_size[g]
    pos = data.geom_xpos[g]
    mat = data.geom_xmat[g].reshape(3, 3)
    if gtype == int(mujoco.mjtGeom.mjGEOM_SPHERE):
        return float(pos[2] - size[0])
    if gtype == int(mujoco.mjtGeom.mjGEOM_CAPSULE):
        return float(pos[2] - abs(mat[2, 2]) * size[1] - size[0])
    if gtype == int(mujoco.mjtGeom.mjGEOM_CYLINDER):
        axis_z = abs(mat[2, 2])
        radial = np.sqrt(max(0.0, 1.0 - axis_z**2))
        return float(pos[2] - axis_z * size[1] - radial * size[0])
    if gtype == int(mujoco.mjtGeom.mjGEOM_BOX):
        return float(pos[2] - np.abs(mat[2, :]) @ size[:3])
    # Mesh, ellipsoid and others: the oriented bounding box from geom_aabb.
    half = model.geom_aabb[g, 3:6]
    center = pos + mat @ model.geom_aabb[g, 0:3]
    return float(center[2] - np.abs(mat[2, :]) @ half)


def _geom_top_z(model: mujoco.MjModel, data: mujoco.MjData, g: int) -> float:
    # The highest point is the lowest point of the geom mirrored through its centre.
    return float(2 * data.geom_xpos[g][2] - _lowest_z(model, data, g))


def describe_robot(model: mujoco.MjModel, source: RobotSource, xml_path: Path) -> RobotInfo:
    _check_floating_base(model, xml_path)
    joint_names = tuple(model.joint(j).name for j in range(1, model.njnt))
    body_names = tuple(model.body(b).name for b in range(1, model.nbody))
    rng = np.array(model.jnt_range[1:], dtype=np.float64)
    limited = np.asarray(model.jnt_limited[1:], dtype=bool)
    rng[~limited] = [-np.inf, np.inf]
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    geoms = collision_geom_ids(model)
    if len(geoms) == 0:
        raise RobotError("the robot has no collision geoms (contype/conaffinity)", path=xml_path)
    low = geom_lowest_z(model, data, geoms).min()
    high = max(_geom_top_z(model, data, int(g)) for g in geoms)
    return RobotInfo(
        identifier=source.identifier,
        xml_path=xml_path,
        joint_names=joint_names,
        body_names=body_names,
        joint_range=rng,
        standing_height_m=float(high - low),
    )


@functools.lru_cache(maxsize=8)
def load_robot(
    source: RobotSource = RobotSource(), visual: bool = True
) -> tuple[mujoco.MjModel, RobotInfo]:
    """Compile the robot alone and describe it (cached per source). `visual=False`
    compiles it without its visual-only geoms (`robot_spec`), for work that never draws
    it; the description is the same."""
    path = resolve_robot_xml(source)
    spec = None if visual else robot_spec(source, visual=False)  # (RobotError if unparsable)
    try:
        model = mujoco.MjModel.from_xml_path(str(path)) if spec is None else spec.compile()
    except Exception as exc:
        raise RobotError(f"MuJoCo could not compile the robot: {exc}", path=path) from None
    return model, describe_robot(model, source, path)
