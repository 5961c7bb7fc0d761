"""Static terrain for retargeting: convex pieces (boxes, convex meshes) standing on the
floor plane z = 0.

A terrain comes from a file (`load_terrain`: an MJCF of static box or mesh geoms, or a
mesh .obj/.stl/.ply whose connected components are convex) or is generated
(`generated_terrain`: the simulator's slope and stairs, box for box as
`sim.terrain.add_terrain` builds them). Each piece is a `ConvexShape` in the world frame:
MuJoCo collides a mesh by its convex hull, so a convex piece is exactly what the
simulator and the quality report collide with, and the retargeter's penalties use the
same shapes. `surface_at` gives the support height and normal under points (the floor
where no piece is). `to_mjcf` writes the terrain as an MJCF that `load_terrain` reads
back and that carries the simulator's `TerrainConfig` fields for generated terrain.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from hoidata.errors import MeshError, TerrainError
from hoidata.geometry import ConvexShape
from hoidata.rotations import quat_to_mat

TERRAIN_SUFFIXES = (".xml", ".obj", ".stl", ".ply")
SIM_TERRAIN_TEXT = "vaic_sim_terrain"
"""Name of the MJCF <custom><text> element that holds the simulator's TerrainConfig."""
MAX_PIECES = 512
CONVEX_TOLERANCE_M = 1e-3
"""A mesh component is convex when none of its vertices lies deeper than this inside its
convex hull."""
_FLAT_NZ = 1e-6


@dataclasses.dataclass(frozen=True)
class TerrainPiece:
    """One convex piece of terrain, world frame."""

    name: str
    vertices_w: np.ndarray
    """(V, 3) corner points, metres."""
    shape: ConvexShape
    """The convex hull of `vertices_w` (world frame)."""
    box_half_m: np.ndarray | None = None
    """(3,) half sizes when the piece is a box (written as a box geom), else None."""
    box_pos_w: np.ndarray | None = None
    box_quat_wxyz: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class Terrain:
    """Convex pieces on the floor plane z = 0."""

    pieces: tuple[TerrainPiece, ...]
    source: str
    """The file it was read from, or 'generated:<kind>'."""
    sim_config: dict | None = None
    """For generated terrain: the fields of `sim.terrain.TerrainConfig` that build the
    same geometry in the simulator."""

    def digest(self) -> str:
        """sha256 of the geometry (a cache key)."""
        h = hashlib.sha256()
        for p in self.pieces:
            h.update(np.ascontiguousarray(p.vertices_w, dtype=np.float64).tobytes())
        return h.hexdigest()

    def surface_at(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(heights (...,), normals (..., 3)): the highest support surface (top of a piece,
        else the floor z = 0) on the vertical line through each point xy (..., 2)."""
        xy = np.asarray(xy, dtype=np.float64)
        batch = xy.shape[:-1]
        q = xy.reshape(-1, 2)
        best = np.zeros(len(q))
        normal = np.tile(np.array([0.0, 0.0, 1.0]), (len(q), 1))
        for piece in self.pieces:
            top, n_top = _column_top(piece.shape, q)
            better = top > best
            best = np.where(better, top, best)
            normal[better] = n_top[better]
        return best.reshape(batch), normal.reshape(*batch, 3)

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        return self.surface_at(xy)[0]

    def scaled(self, factor: float, origin_xy) -> Terrain:
        """The terrain scaled uniformly by `factor` about the floor point `origin_xy` (2,)
        (heights about z = 0): a clip's terrain in the world of its scaled human."""
        o = np.array([*np.asarray(origin_xy, dtype=np.float64)[:2], 0.0])
        pieces = []
        for p in self.pieces:
            if p.box_half_m is not None:
                pos = o + factor * (p.box_pos_w - o)
                pieces.append(box_piece(p.name, pos, factor * p.box_half_m, p.box_quat_wxyz))
            else:
                v = o + factor * (p.vertices_w - o)
                pieces.append(TerrainPiece(p.name, v, ConvexShape.from_vertices(v)))
        return Terrain(
            tuple(pieces),
            f"{self.source} (scaled by {factor:.6g} about {o[:2].tolist()})",
            None,
        )

    def closest(self, points_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(signed distance (N,), outward normal (N, 3)) of points (N, 3) to the nearest
        piece (inf and up where there is none)."""
        p = np.asarray(points_w, dtype=np.float64).reshape(-1, 3)
        dist = np.full(len(p), np.inf)
        normal = np.tile(np.array([0.0, 0.0, 1.0]), (len(p), 1))
        for piece in self.pieces:
            _, d, n = piece.shape.closest_points(p)
            better = d < dist
            dist = np.where(better, d, dist)
            normal[better] = n[better]
        return dist, normal

    def add_to_spec(self, spec, prefix: str = "terrain") -> list[str]:
        """Add the pieces as static collision geoms (contype = conaffinity = 1) to the world
        body of a `mujoco.MjSpec`; returns the geom names."""
        import mujoco

        names = []
        for k, piece in enumerate(self.pieces):
            name = f"{prefix}_{k}"
            common = dict(name=name, rgba=[0.55, 0.5, 0.45, 1.0], contype=1, conaffinity=1)
            if piece.box_half_m is not None:
                spec.worldbody.add_geom(
                    type=mujoco.mjtGeom.mjGEOM_BOX,
                    pos=[float(v) for v in piece.box_pos_w],
                    quat=[float(v) for v in piece.box_quat_wxyz],
                    size=[float(v) for v in piece.box_half_m],
                    **common,
                )
            else:
                spec.add_mesh(name=f"{name}_mesh", uservert=piece.vertices_w.ravel().tolist())
                spec.worldbody.add_geom(
                    type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"{name}_mesh", **common
                )
            names.append(name)
        return names

    def to_mjcf(self) -> str:
        """The terrain as an MJCF document (box geoms and inline convex meshes)."""
        lines = ['<mujoco model="terrain">']
        if self.sim_config is not None:
            data = quoteattr(json.dumps(self.sim_config, sort_keys=True))
            lines += [
                "  <custom>",
                f'    <text name="{SIM_TERRAIN_TEXT}" data={data}/>',
                "  </custom>",
            ]
        meshes = [(k, p) for k, p in enumerate(self.pieces) if p.box_half_m is None]
        if meshes:
            lines.append("  <asset>")
            for k, p in meshes:
                verts = " ".join(f"{v:.9g}" for v in p.vertices_w.ravel())
                lines.append(f'    <mesh name="terrain_{k}_mesh" vertex="{verts}"/>')
            lines.append("  </asset>")
        lines.append("  <worldbody>")
        for k, p in enumerate(self.pieces):
            if p.box_half_m is not None:
                pos = " ".join(f"{v:.9g}" for v in p.box_pos_w)
                quat = " ".join(f"{v:.9g}" for v in p.box_quat_wxyz)
                size = " ".join(f"{v:.9g}" for v in p.box_half_m)
                lines.append(
                    f'    <geom name="terrain_{k}" type="box" pos="{pos}" quat="{quat}" size="{size}"/>'
                )
            else:
                lines.append(f'    <geom name="terrain_{k}" type="mesh" mesh="terrain_{k}_mesh"/>')
        lines += ["  </worldbody>", "</mujoco>", ""]
        return "\n".join(lines)


def _column_top(shape: ConvexShape, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Top height (N,) of a convex piece over each point (N, 2) (-inf where the vertical
    line misses it) and the normal of the face it lies on."""
    n, b = shape.plane_normals, shape.plane_offsets  # n . p + b <= 0 inside
    nz = n[:, 2]
    lin = xy @ n[:, :2].T + b  # (N, F)
    up, down, side = nz > _FLAT_NZ, nz < -_FLAT_NZ, np.abs(nz) <= _FLAT_NZ
    top = np.full(len(xy), np.inf)
    arg = np.zeros(len(xy), dtype=int)
    if up.any():
        z_up = -lin[:, up] / nz[up]
        arg = np.flatnonzero(up)[np.argmin(z_up, axis=1)]
        top = z_up.min(axis=1)
    bottom = (-lin[:, down] / nz[down]).max(axis=1) if down.any() else np.full(len(xy), -np.inf)
    inside_sides = (lin[:, side] <= 1e-9).all(axis=1) if side.any() else np.ones(len(xy), bool)
    hit = inside_sides & (top >= bottom - 1e-9) & np.isfinite(top)
    return np.where(hit, top, -np.inf), n[arg]


def box_piece(name: str, pos_w, half_m, quat_wxyz=(1.0, 0.0, 0.0, 0.0)) -> TerrainPiece:
    pos_w, half_m = np.asarray(pos_w, float), np.asarray(half_m, float)
    quat = np.asarray(quat_wxyz, float)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    verts = pos_w + (corners * half_m) @ quat_to_mat(quat).T
    return TerrainPiece(name, verts, ConvexShape.from_vertices(verts), half_m, pos_w, quat)


def generated_terrain(
    kind: str,
    *,
    slope_deg: float = 10.0,
    slope_length_m: float = 3.0,
    step_height_m: float = 0.1,
    step_width_m: float = 0.3,
    num_steps: int = 6,
    start_x_m: float = 1.0,
    width_m: float = 4.0,
    platform_length_m: float = 2.0,
) -> Terrain:
    """The simulator's slope or stairs (`sim.terrain.add_terrain` with method 'boxes' and
    scale 1: the same boxes), rising along +x from `start_x_m`, `width_m` across y."""
    half_w = width_m / 2
    pieces = []
    if kind == "slope":
        theta = math.radians(slope_deg)
        length = slope_length_m / math.cos(theta)
        thick = 0.05
        rise = slope_length_m * math.tan(theta)
        mid = np.array([start_x_m + slope_length_m / 2, 0.0, rise / 2])
        normal = np.array([-math.sin(theta), 0.0, math.cos(theta)])
        quat = (math.cos(-theta / 2), 0.0, math.sin(-theta / 2), 0.0)
        pieces.append(
            box_piece("terrain_slope_0", mid - normal * thick, (length / 2, half_w, thick), quat)
        )
        if rise > 0:
            top_x = start_x_m + slope_length_m
            pieces.append(
                box_piece(
                    "terrain_slope_platform",
                    (top_x + platform_length_m / 2, 0.0, rise / 2),
                    (platform_length_m / 2, half_w, rise / 2),
                )
            )
    elif kind == "stairs":
        for k in range(num_steps):
            top = (k + 1) * step_height_m
            depth = step_width_m if k < num_steps - 1 else platform_length_m
            if top <= 0:
                continue
            x0 = start_x_m + k * step_width_m
            pieces.append(
                box_piece(
                    f"terrain_stairs_{k}",
                    (x0 + depth / 2, 0.0, top / 2),
                    (depth / 2, half_w, top / 2),
                )
            )
    else:
        raise TerrainError(f"unknown terrain kind '{kind}'; kinds: slope, stairs", field="kind")
    sim = dict(
        kind=kind,
        slope_deg=slope_deg,
        slope_length_m=slope_length_m,
        step_height_m=step_height_m,
        step_width_m=step_width_m,
        num_steps=num_steps,
        start_x_m=start_x_m,
        width_m=width_m,
        platform_length_m=platform_length_m,
        scale=1.0,
        method="boxes",
    )
    return Terrain(tuple(pieces), f"generated:{kind}", sim)


def load_terrain(path: str | Path) -> Terrain:
    """A terrain file: an MJCF (.xml) of static box or mesh geoms, or a mesh (.obj, .stl,
    .ply) whose connected components are each convex. TerrainError names the file and
    the field at the first problem."""
    path = Path(path)
    if not path.is_file():
        raise TerrainError("terrain file not found", path=path)
    suffix = path.suffix.lower()
    if suffix not in TERRAIN_SUFFIXES:
        raise TerrainError(
            f"unsupported terrain format '{path.suffix}'; expected one of {', '.join(TERRAIN_SUFFIXES)}",
            path=path,
        )
    pieces = _mjcf_pieces(path) if suffix == ".xml" else _mesh_pieces(path)
    if not pieces:
        raise TerrainError("no terrain geometry (no collision box or mesh geoms)", path=path)
    if len(pieces) > MAX_PIECES:
        raise TerrainError(f"{len(pieces)} pieces; at most {MAX_PIECES}", path=path)
    for p in pieces:
        if not np.isfinite(p.vertices_w).all() or np.abs(p.vertices_w).max() > 1000.0:
            raise TerrainError(
                f"piece '{p.name}' has non-finite or far-away (> 1 km) vertices", path=path
            )
    sim = None
    if suffix == ".xml":
        sim = read_sim_terrain_settings(path)
    return Terrain(tuple(pieces), str(path), sim)


def read_sim_terrain_settings(path: str | Path) -> dict | None:
    """The simulator's TerrainConfig fields that a terrain MJCF written by `to_mjcf`
    carries (<custom><text name="vaic_sim_terrain">), or None."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(path).getroot()
    except ET.ParseError:
        return None
    for text in root.iter("text"):
        if text.get("name") == SIM_TERRAIN_TEXT:
            try:
                return json.loads(text.get("data", ""))
            except ValueError:
                raise TerrainError(
                    "is not JSON (the simulator's terrain settings)",
                    path=path,
                    field=f"custom/text[{SIM_TERRAIN_TEXT}]",
                ) from None
    return None


def _mjcf_pieces(path: Path) -> list[TerrainPiece]:
    import mujoco

    try:
        spec = mujoco.MjSpec.from_file(str(path))
        model = spec.compile()
    except Exception as exc:  # MuJoCo's parser and compiler errors
        raise TerrainError(f"not a valid MJCF: {exc}", path=path) from None
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    pieces = []
    for g in range(model.ngeom):
        if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
            continue  # visual only
        name = model.geom(g).name or f"geom{g}"
        field = f"geom[{name}]"
        if model.body_weldid[model.geom_bodyid[g]] != 0:
            raise TerrainError(
                "is not static (its body can move); terrain is fixed", path=path, field=field
            )
        gtype = int(model.geom_type[g])
        pos, mat = data.geom_xpos[g].copy(), data.geom_xmat[g].reshape(3, 3).copy()
        if gtype == int(mujoco.mjtGeom.mjGEOM_PLANE):
            if abs(pos[2]) > 1e-6 or mat[2, 2] < 1 - 1e-9:
                raise TerrainError(
                    "a plane other than the floor z = 0; use boxes for raised ground",
                    path=path,
                    field=field,
                )
            continue  # the floor every scene has
        if gtype == int(mujoco.mjtGeom.mjGEOM_BOX):
            half = model.geom_size[g].copy()
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, mat.ravel())
            pieces.append(box_piece(name, pos, half, quat))
        elif gtype == int(mujoco.mjtGeom.mjGEOM_MESH):
            m = int(model.geom_dataid[g])
            adr, num = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
            verts = pos + model.mesh_vert[adr : adr + num].astype(np.float64) @ mat.T
            pieces.append(_convex_piece(name, verts, path, field))  # MuJoCo: its hull
        else:
            raise TerrainError(
                f"unsupported geom type '{mujoco.mjtGeom(gtype).name[7:].lower()}'; terrain "
                "geoms are boxes or meshes",
                path=path,
                field=field,
            )
    return pieces


def _convex_piece(
    name: str, verts: np.ndarray, path: Path, field: str, tris: np.ndarray | None = None
) -> TerrainPiece:
    """A piece from its vertices; with its triangles (N, 3, 3), each must lie on a face
    of the hull (else the component is not convex and MuJoCo, which collides a mesh by
    its hull, would fill it in)."""
    try:
        shape = ConvexShape.from_vertices(verts)
    except MeshError as exc:
        raise TerrainError(exc.detail, path=path, field=field) from None
    if tris is not None and len(tris):
        off = np.abs(tris @ shape.plane_normals.T + shape.plane_offsets)  # (N, 3, P)
        gap = off.max(axis=1).min(axis=1)  # per triangle: its best hull plane
        if float(gap.max()) > CONVEX_TOLERANCE_M:
            raise TerrainError(
                f"is not convex (a face lies {float(gap.max()) * 100:.1f} cm off its convex "
                "hull, and MuJoCo collides a mesh by its hull); split it into convex parts "
                "(separate geoms, or mesh components that share no vertex, e.g. one box per step)",
                path=path,
                field=field,
            )
    return TerrainPiece(name, verts, shape)


def _mesh_pieces(path: Path) -> list[TerrainPiece]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from hoidata.mesh import load_mesh

    try:
        vertices, faces = load_mesh(path)
    except MeshError as exc:
        raise TerrainError(exc.detail, path=path, field=exc.field) from None
    if len(faces) == 0:
        raise TerrainError("the mesh has no faces", path=path, field="faces")
    # STL stores each triangle's corners apart: weld them. Other formats keep their
    # indices, so that pieces touching each other (steps) stay apart.
    if path.suffix.lower() == ".stl":
        _, weld = np.unique(np.round(vertices, 7), axis=0, return_inverse=True)
    else:
        weld = np.arange(len(vertices))
    f = weld.reshape(-1)[faces]
    n = int(weld.max()) + 1
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    count, label = connected_components(
        coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)), directed=False
    )
    if count > MAX_PIECES:
        raise TerrainError(f"{count} connected components; at most {MAX_PIECES}", path=path)
    welded = np.zeros((n, 3))
    welded[weld.reshape(-1)] = vertices
    used = np.zeros(n, dtype=bool)
    used[f.ravel()] = True
    pieces = []
    for k in range(count):
        sel = (label == k) & used
        if not sel.any():
            continue
        tris = welded[f[label[f[:, 0]] == k]]
        pieces.append(_convex_piece(f"component{k}", welded[sel], path, f"component {k}", tris))
    return pieces
