"""The robot's visual geoms as triangle meshes, from the MJCF the pipeline uses: visual
geoms are the geoms that collide with nothing (contype == conaffinity == 0; group 2 in the
G1); primitives become meshes; `simplify_mesh` thins them for software WebGL."""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import mujoco
import numpy as np

from hoidata.errors import RobotError, VaicError
from hoidata.motion import RobotMotion
from hoidata.robot import RobotSource, resolve_robot_xml


@dataclasses.dataclass(frozen=True)
class VisualGeom:
    """One visual geom of the robot, as a triangle mesh in its geom frame."""

    name: str
    body: str
    """Name of the body it is attached to."""
    pos: np.ndarray
    """(3,) geom position in the body frame."""
    quat: np.ndarray
    """(4,) geom orientation in the body frame, wxyz."""
    vertices: np.ndarray
    """(V, 3) float32, geom frame."""
    faces: np.ndarray
    """(F, 3) uint32."""
    rgb: tuple[int, int, int]


def robot_source_for(motion: RobotMotion) -> RobotSource:
    """The robot a motion was made for (its `robot` field), else the default G1."""
    ident = motion.robot or ""
    if ident.startswith("menagerie:") and "/" in ident:
        name, entry = ident[len("menagerie:") :].split("/", 1)
        return RobotSource(menagerie_name=name, menagerie_entry=entry)
    if ident and Path(ident).is_file():
        return RobotSource(xml=Path(ident))
    return RobotSource()


def _primitive_mesh(gtype: int, size: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    import trimesh

    g = mujoco.mjtGeom
    if gtype == int(g.mjGEOM_BOX):
        m = trimesh.creation.box(extents=2.0 * size[:3])
    elif gtype == int(g.mjGEOM_SPHERE):
        m = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif gtype == int(g.mjGEOM_CAPSULE):
        m = trimesh.creation.capsule(height=2.0 * size[1], radius=size[0], count=[12, 12])
    elif gtype == int(g.mjGEOM_CYLINDER):
        m = trimesh.creation.cylinder(radius=size[0], height=2.0 * size[1], sections=16)
    else:
        return None
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32)


@functools.lru_cache(maxsize=4)
def _visual_geoms_of(xml_path: str) -> tuple[VisualGeom, ...]:
    try:
        model = mujoco.MjModel.from_xml_path(xml_path)
    except Exception as exc:
        raise RobotError(f"MuJoCo could not compile the robot: {exc}", path=xml_path) from None
    out = []
    for g in range(model.ngeom):
        if model.geom_contype[g] or model.geom_conaffinity[g]:
            continue
        body = int(model.geom_bodyid[g])
        if body == 0:
            continue  # the world's own geoms (floors, markers)
        gtype = int(model.geom_type[g])
        if gtype == int(mujoco.mjtGeom.mjGEOM_MESH):
            mesh = int(model.geom_dataid[g])
            va, vn = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
            fa, fn = int(model.mesh_faceadr[mesh]), int(model.mesh_facenum[mesh])
            verts = np.array(model.mesh_vert[va : va + vn], dtype=np.float32)
            faces = np.array(model.mesh_face[fa : fa + fn], dtype=np.uint32)
            name = model.geom(g).name or model.mesh(mesh).name or f"geom_{g}"
        else:
            prim = _primitive_mesh(gtype, np.asarray(model.geom_size[g]))
            if prim is None:
                continue
            verts, faces = prim
            name = model.geom(g).name or f"geom_{g}"
        rgba = np.asarray(model.geom_rgba[g], dtype=np.float64)
        if int(model.geom_matid[g]) >= 0:
            rgba = np.asarray(model.mat_rgba[int(model.geom_matid[g])], dtype=np.float64)
        out.append(
            VisualGeom(
                name=name,
                body=model.body(body).name,
                pos=np.array(model.geom_pos[g], dtype=np.float64),
                quat=np.array(model.geom_quat[g], dtype=np.float64),
                vertices=verts,
                faces=faces,
                rgb=tuple(int(round(255 * c)) for c in rgba[:3]),
            )
        )
    if not out:
        raise RobotError("the robot model has no visual geoms to draw", path=xml_path)
    return tuple(out)


def simplify_mesh(
    vertices: np.ndarray, faces: np.ndarray, cell_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering: merge the vertices in each `cell_m` grid cell into their mean and
    drop the triangles that collapse. Fast (numpy), crude, keeps the silhouette; for
    software WebGL, where the full G1 meshes (about 390k triangles) take ~1 s a frame."""
    if cell_m <= 0:
        raise VaicError(f"the mesh simplification cell must be > 0 m, got {cell_m}")
    v = np.asarray(vertices, dtype=np.float64)
    key = np.floor(v / cell_m).astype(np.int64)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    merged = np.zeros((len(counts), 3))
    np.add.at(merged, inverse, v)
    merged /= counts[:, None]
    f = inverse[np.asarray(faces, dtype=np.int64)]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    return merged.astype(np.float32), f[keep].astype(np.uint32)


@functools.lru_cache(maxsize=8)
def _simplified(xml_path: str, cell_m: float) -> tuple[VisualGeom, ...]:
    out = []
    for g in _visual_geoms_of(xml_path):
        verts, faces = simplify_mesh(g.vertices, g.faces, cell_m)
        if len(faces) == 0:  # a part smaller than a cell: keep it whole
            verts, faces = g.vertices, g.faces
        out.append(dataclasses.replace(g, vertices=verts, faces=faces))
    return tuple(out)


def robot_visual_geoms(
    source: RobotSource = RobotSource(), simplify_m: float | None = None
) -> tuple[VisualGeom, ...]:
    """The visual geoms of the robot (cached per MJCF file); with `simplify_m`, their
    meshes simplified by vertex clustering on a grid of that cell size (metres)."""
    xml = str(resolve_robot_xml(source))
    if simplify_m:
        return _simplified(xml, float(simplify_m))
    return _visual_geoms_of(xml)
