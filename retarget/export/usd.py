"""A USD stage of the motion: the robot's bodies with their visual meshes and the object,
animated per frame, for usdview, Omniverse or Blender.

Layout (z up, metres, time code = frame index, timeCodesPerSecond = the motion's fps):

    /World                    Xform (the default prim)
    /World/Robot              Xform, identity
    /World/Robot/<body>       Xform per robot body, world transform per frame
    /World/Robot/<body>/<geom> Mesh, the body's visual geoms, static in the body frame
    /World/Object             Xform, the object's world transform per frame
    /World/Object/mesh        Mesh, the object's mesh in its frame

Bodies are siblings (not nested), so each body's transform is its world transform. No
physics schema is applied anywhere. `pxr` (usd-core) is imported only inside functions.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np

from hoidata.atomic import atomic_path
from hoidata.errors import ConfigError, RobotError
from hoidata.motion import RobotMotion
from hoidata.robot import RobotSource, load_robot
from hoidata.rotations import quat_normalize

USD_SUFFIXES = (".usd", ".usda", ".usdc")


@dataclasses.dataclass(frozen=True)
class VisualMesh:
    """One visual mesh geom of a robot body, in the body frame."""

    name: str
    geom_id: int
    """The geom's id in the compiled model."""
    pos: np.ndarray
    """(3,) geom position in the body frame."""
    quat_wxyz: np.ndarray
    """(4,) geom orientation in the body frame."""
    vertices: np.ndarray
    """(V, 3) in the geom frame."""
    faces: np.ndarray
    """(F, 3) triangles."""
    rgba: np.ndarray
    """(4,) colour."""


def visual_meshes(model: mujoco.MjModel, body_name: str) -> list[VisualMesh]:
    """The visual mesh geoms of a body: mesh geoms that collide with nothing
    (contype == conaffinity == 0; group 2 in the G1)."""
    body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_name)
    if body_id < 0:
        raise RobotError(f"the robot model has no body '{body_name}'", field="body_names")
    out = []
    for g in range(model.ngeom):
        if (
            int(model.geom_bodyid[g]) != body_id
            or int(model.geom_type[g]) != int(mujoco.mjtGeom.mjGEOM_MESH)
            or model.geom_contype[g]
            or model.geom_conaffinity[g]
        ):
            continue
        mesh = int(model.geom_dataid[g])
        va, vn = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
        fa, fn = int(model.mesh_faceadr[mesh]), int(model.mesh_facenum[mesh])
        rgba = np.array(model.geom_rgba[g], dtype=np.float64)
        if int(model.geom_matid[g]) >= 0:
            rgba = np.array(model.mat_rgba[int(model.geom_matid[g])], dtype=np.float64)
        out.append(
            VisualMesh(
                name=model.geom(g).name or model.mesh(mesh).name or f"geom_{g}",
                geom_id=g,
                pos=np.array(model.geom_pos[g], dtype=np.float64),
                quat_wxyz=np.array(model.geom_quat[g], dtype=np.float64),
                vertices=np.array(model.mesh_vert[va : va + vn], dtype=np.float32),
                faces=np.array(model.mesh_face[fa : fa + fn], dtype=np.int32),
                rgba=rgba,
            )
        )
    return out


def _unique_identifier(name: str, taken: set[str]) -> str:
    from pxr import Tf

    base = Tf.MakeValidIdentifier(name) if name else "prim"
    ident, k = base, 1
    while ident in taken:
        ident, k = f"{base}_{k}", k + 1
    taken.add(ident)
    return ident


def _add_mesh(stage, path: str, vertices: np.ndarray, faces: np.ndarray, rgba=None):
    from pxr import Gf, UsdGeom, Vt

    mesh = UsdGeom.Mesh.Define(stage, path)
    verts = np.ascontiguousarray(vertices, dtype=np.float32)
    tris = np.ascontiguousarray(faces, dtype=np.int32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(verts))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(tris), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(tris.reshape(-1)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    if len(verts):
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    if rgba is not None:
        mesh.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, rgba[:3]))]))
        if rgba[3] < 1.0:
            mesh.CreateDisplayOpacityAttr(Vt.FloatArray([float(rgba[3])]))
    return mesh


def _pose_ops(xformable):
    from pxr import UsdGeom

    translate = xformable.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
    orient = xformable.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)
    return translate, orient


def _set_static_pose(xformable, pos: np.ndarray, quat_wxyz: np.ndarray) -> None:
    from pxr import Gf

    translate, orient = _pose_ops(xformable)
    q = quat_normalize(quat_wxyz)
    translate.Set(Gf.Vec3d(*map(float, pos)))
    orient.Set(Gf.Quatd(float(q[0]), Gf.Vec3d(*map(float, q[1:]))))


def _set_animated_pose(xformable, pos_w: np.ndarray, quat_w: np.ndarray) -> None:
    from pxr import Gf, Usd

    translate, orient = _pose_ops(xformable)
    q = quat_normalize(quat_w)
    for t in range(len(pos_w)):
        time = Usd.TimeCode(float(t))
        translate.Set(Gf.Vec3d(*map(float, pos_w[t])), time)
        orient.Set(Gf.Quatd(float(q[t, 0]), Gf.Vec3d(*map(float, q[t, 1:]))), time)


def build_stage(motion: RobotMotion, robot: RobotSource = RobotSource()):
    """An in-memory `pxr.Usd.Stage` of the motion (see the module doc for its layout)."""
    from pxr import Usd, UsdGeom

    model, _ = load_robot(robot)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetStartTimeCode(0.0)
    stage.SetEndTimeCode(float(motion.num_frames - 1))
    stage.SetTimeCodesPerSecond(float(motion.fps))
    stage.SetFramesPerSecond(float(motion.fps))

    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    root = UsdGeom.Xform.Define(stage, "/World/Robot")
    root.GetPrim().SetCustomDataByKey("vaic:robot", motion.robot or robot.identifier)

    taken: set[str] = set()
    for b, name in enumerate(motion.body_names):
        path = f"/World/Robot/{_unique_identifier(name, taken)}"
        body = UsdGeom.Xform.Define(stage, path)
        body.GetPrim().SetCustomDataByKey("vaic:body_name", name)
        _set_animated_pose(body, motion.body_pos_w[:, b], motion.body_quat_w[:, b])
        mesh_names: set[str] = set()
        for vis in visual_meshes(model, name):
            mesh = _add_mesh(
                stage,
                f"{path}/{_unique_identifier(vis.name, mesh_names)}",
                vis.vertices,
                vis.faces,
                vis.rgba,
            )
            _set_static_pose(mesh, vis.pos, vis.quat_wxyz)

    if motion.has_object:
        obj = UsdGeom.Xform.Define(stage, "/World/Object")
        obj.GetPrim().SetCustomDataByKey("vaic:object_name", motion.object_name)
        _set_animated_pose(obj, motion.object_pos_w, motion.object_quat_w)
        if motion.object_mesh_vertices is not None and motion.object_mesh_faces is not None:
            _add_mesh(
                stage,
                "/World/Object/mesh",
                motion.object_mesh_vertices,
                motion.object_mesh_faces,
                np.array([0.8, 0.55, 0.3, 1.0]),
            )
    return stage


def write_usd(motion: RobotMotion, path: str | Path, robot: RobotSource = RobotSource()) -> Path:
    """Write the motion as a USD stage (.usd / .usdc binary, .usda text), atomically."""
    path = Path(path)
    if path.suffix.lower() not in USD_SUFFIXES:
        raise ConfigError(
            f"{path}: expected a USD file name ending in {', '.join(USD_SUFFIXES)}, "
            f"got '{path.suffix}'"
        )
    stage = build_stage(motion, robot)
    with atomic_path(path, suffix=path.suffix.lower()) as tmp:
        if not stage.GetRootLayer().Export(str(tmp)):
            raise OSError(f"USD could not write {tmp}")
    return path
