"""Mesh objects: repair and check a mesh, decompose it for collision, compute its mass
properties and write its MJCF.

The pipeline for one mesh file (OBJ/STL/PLY):

1. `repair_mesh`: merge duplicate vertices, drop degenerate and duplicate faces and
   unreferenced vertices, make the winding consistent and the normals point outwards,
   fill holes where trimesh can. Every change is reported.
2. The repaired mesh must be a usable volume: closed (watertight) with a positive
   volume; or, when it stays open, a nearly closed surface (few boundary and
   non-manifold edges) whose convex hull is a proper volume. The latter is used with a
   warning, its mass properties taken from the convex hull (the OMOMO meshes are such
   surfaces). Anything else raises `MeshError` naming the file and the defect.
3. `convex_decomposition`: collision parts by CoACD (deterministic seed, capped number
   of parts), or the convex hull alone for a near-convex mesh.
4. `mass_properties`: mass, centre of mass and inertia from a given mass or a density.
5. `mesh_object_mjcf`: the MJCF text: a free body with an explicit inertial, a visual
   mesh geom (group 2, no contacts) and one collision geom per part (group 3).

All coordinates stay in the mesh file's frame (the object frame), in metres.
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from hoidata.errors import ConfigError, MeshError

#: Largest share of open (boundary) plus non-manifold edges an unclosed mesh may have and
#: still be used (by its convex hull's mass properties) with a warning.
MAX_OPEN_EDGE_FRACTION = 0.05
#: A mesh whose convex hull volume is within this factor of its own volume is treated
#: as convex: its collision is the hull alone, CoACD is not run.
NEAR_CONVEX_RATIO = 1.05
#: Default CoACD concavity threshold: 0.2 decomposes the OMOMO box in under a second
#: (0.1 takes 5-10 s and gives 2 parts instead of 1).
DEFAULT_COACD_THRESHOLD = 0.2
DEFAULT_MAX_PARTS = 16
#: Collision parts with a hull volume below this share of the whole hull are dropped.
_MIN_PART_VOLUME_FRACTION = 1e-4

VISUAL_GROUP = 2
COLLISION_GROUP = 3


@dataclasses.dataclass
class RepairedMesh:
    """A mesh after `repair_mesh`, with what was changed and what is still wrong."""

    vertices: np.ndarray
    """(V, 3) float64, object frame, metres."""
    faces: np.ndarray
    """(F, 3) int64."""
    watertight: bool
    """Closed and consistently wound with a positive volume (a proper volume)."""
    boundary_edges: int
    """Edges used by one face only (holes that could not be filled)."""
    nonmanifold_edges: int
    """Edges shared by three faces or more."""
    total_edges: int
    repairs: list[str]
    """What was repaired, one line each (empty when nothing was)."""
    warnings: list[str]
    """Problems that remain but do not prevent use."""

    def trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    @property
    def mass_source(self) -> str:
        """'mesh' when the mass properties come from the mesh, 'convex_hull' otherwise."""
        return "mesh" if self.watertight else "convex_hull"


@dataclasses.dataclass(frozen=True)
class MassProperties:
    """Mass, centre of mass and inertia of a rigid body, object frame."""

    mass_kg: float
    density_kg_m3: float
    """The density the mass corresponds to (given, or mass / volume)."""
    volume_m3: float
    com_m: np.ndarray
    """(3,) centre of mass."""
    inertia_kg_m2: np.ndarray
    """(3, 3) inertia tensor about the centre of mass, object-frame axes."""

    @property
    def fullinertia(self) -> list[float]:
        """MuJoCo's `fullinertia` order: ixx iyy izz ixy ixz iyz."""
        i = self.inertia_kg_m2
        return [i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]


def _edge_counts(faces: np.ndarray) -> tuple[int, int, int]:
    """(boundary edges, non-manifold edges, unique edges) of a triangle list."""
    if len(faces) == 0:
        return 0, 0, 0
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int((counts == 1).sum()), int((counts > 2).sum()), int(len(counts))


def orient_faces(faces: np.ndarray, vertices: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Consistent winding across manifold edges, and outward normals per connected part.

    Returns (faces, faces flipped for consistency, faces flipped to face outwards). Two
    faces sharing an edge (used by exactly these two) agree when they run along it in
    opposite directions; each part is walked breadth-first from its first face and then
    turned over as a whole if its signed volume is negative. Non-manifold edges do not
    link faces. Vectorized (trimesh's fix_winding takes seconds on a 30k-face scan)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    faces = np.asarray(faces, dtype=np.int64).copy()
    n_faces = len(faces)
    if n_faces == 0:
        return faces, 0, 0
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    owner = np.repeat(np.arange(n_faces), 3)
    key = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    manifold = counts[inverse] == 2
    order = np.argsort(inverse[manifold], kind="stable")
    idx = np.flatnonzero(manifold)[order].reshape(-1, 2)  # the two half-edges of each edge
    f1, f2 = owner[idx[:, 0]], owner[idx[:, 1]]
    # Same direction along the shared edge: the faces disagree (parity 1).
    parity = (directed[idx[:, 0], 0] == directed[idx[:, 1], 0]).astype(np.int8)
    keep = f1 != f2
    f1, f2, parity = f1[keep], f2[keep], parity[keep]
    graph = coo_matrix((np.ones(len(f1)), (f1, f2)), shape=(n_faces, n_faces)).tocsr()
    n_parts, labels = connected_components(graph, directed=False)
    lo, hi = np.minimum(f1, f2), np.maximum(f1, f2)
    pair_key = lo * n_faces + hi
    key_order = np.argsort(pair_key)
    pair_key, pair_parity = pair_key[key_order], parity[key_order]
    flip_list = [False] * n_faces
    sizes = np.bincount(labels, minlength=n_parts)
    for first in np.unique(labels, return_index=True)[1]:
        if sizes[labels[first]] < 2:
            continue
        nodes, preds = breadth_first_order(graph, first, directed=False, return_predecessors=True)
        nodes = nodes[1:]
        p = preds[nodes]
        edge_key = np.minimum(nodes, p) * n_faces + np.maximum(nodes, p)
        edge_parity = pair_parity[np.searchsorted(pair_key, edge_key)].tolist()
        for node, pred, par in zip(nodes.tolist(), p.tolist(), edge_parity, strict=True):
            flip_list[node] = flip_list[pred] ^ bool(par)
    flip = np.asarray(flip_list, dtype=bool)
    # Keep the majority's winding within each part (fewest faces changed).
    for part in np.flatnonzero(
        np.bincount(labels, weights=flip, minlength=n_parts) * 2
        > np.bincount(labels, minlength=n_parts)
    ):
        members = labels == part
        flip[members] = ~flip[members]
    flipped = int(flip.sum())
    faces[flip] = faces[flip][:, ::-1]
    v = np.asarray(vertices, dtype=np.float64)
    tris = v[faces] - v.mean(axis=0)  # about the centroid: meaningful for open patches too
    signed = np.einsum("ij,ij->i", tris[:, 0], np.cross(tris[:, 1], tris[:, 2]))
    part_volume = np.bincount(labels, weights=signed, minlength=n_parts)
    tiny = 1e-9 * float(np.ptp(v, axis=0).max()) ** 3  # flat patches: no inside to tell
    inward = part_volume[labels] < -tiny
    inverted = int(inward.sum())
    faces[inward] = faces[inward][:, ::-1]
    return faces, flipped, inverted


def _hull(mesh, path) -> object:
    """The convex hull of a mesh, or MeshError when it has no volume (flat or a line)."""
    extent = float(np.ptp(mesh.vertices, axis=0).max()) if len(mesh.vertices) else 0.0
    try:
        with np.errstate(divide="ignore", invalid="ignore"):
            hull = mesh.convex_hull
            volume = float(hull.volume)
    except Exception:  # qhull fails on flat or collinear input
        hull, volume = None, 0.0
    if hull is None or not np.isfinite(volume) or volume <= 1e-9 * max(extent, 1e-9) ** 3:
        raise MeshError(
            f"zero volume: the mesh is flat or degenerate (its convex hull encloses "
            f"{volume:.3g} m^3, extent {extent:.3g} m); expected a solid object",
            path=path,
        )
    return hull


def repair_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    path: str | Path | None = None,
    max_open_edge_fraction: float = MAX_OPEN_EDGE_FRACTION,
) -> RepairedMesh:
    """Repair a triangle mesh with trimesh and check that it is usable as a solid.

    Raises MeshError (naming `path`) when the repaired mesh encloses no volume (flat),
    or stays open with more than `max_open_edge_fraction` of its edges on a boundary or
    non-manifold (e.g. a loose sheet, a fin of triangles on one edge).
    """
    import trimesh

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(
            f"expected vertices (V, 3) and faces (F, 3), got {v.shape} and {f.shape}", path=path
        )
    if not np.isfinite(v).all():
        raise MeshError("mesh vertices hold NaN or inf", path=path)
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise MeshError("faces index vertices that do not exist", path=path)
    mesh = trimesh.Trimesh(v, f, process=False)
    repairs: list[str] = []

    n = len(mesh.vertices)
    mesh.merge_vertices()
    if len(mesh.vertices) < n:
        repairs.append(f"merged {n - len(mesh.vertices)} duplicate vertices")
    n = len(mesh.faces)
    mesh.update_faces(mesh.nondegenerate_faces())
    if len(mesh.faces) < n:
        repairs.append(f"removed {n - len(mesh.faces)} degenerate faces")
    n = len(mesh.faces)
    mesh.update_faces(mesh.unique_faces())
    if len(mesh.faces) < n:
        repairs.append(f"removed {n - len(mesh.faces)} duplicate faces")
    n = len(mesh.vertices)
    mesh.remove_unreferenced_vertices()
    if len(mesh.vertices) < n:
        repairs.append(f"removed {n - len(mesh.vertices)} unreferenced vertices")
    if len(mesh.faces) < 4:
        raise MeshError(
            f"zero volume: only {len(mesh.faces)} non-degenerate faces left after repair",
            path=path,
        )

    faces_fixed, flipped, inverted = orient_faces(np.asarray(mesh.faces), np.asarray(mesh.vertices))
    if flipped:
        repairs.append(f"fixed the winding of {flipped} faces")
    if inverted:
        repairs.append(f"turned {inverted} inward-facing faces outwards")
    if flipped or inverted:
        mesh = trimesh.Trimesh(mesh.vertices, faces_fixed, process=False)

    if not mesh.is_watertight:
        # Fill small holes; keep the result only if it adds no non-manifold edges (filling
        # the open triangles of a fin would).
        _, nonmanifold_before, _ = _edge_counts(np.asarray(mesh.faces))
        filled = mesh.copy()
        trimesh.repair.fill_holes(filled)
        added = len(filled.faces) - len(mesh.faces)
        if added > 0 and _edge_counts(np.asarray(filled.faces))[1] <= nonmanifold_before:
            repairs.append(f"filled holes with {added} faces")
            faces_fixed, _, _ = orient_faces(np.asarray(filled.faces), np.asarray(filled.vertices))
            mesh = trimesh.Trimesh(filled.vertices, faces_fixed, process=False)

    boundary, nonmanifold, total = _edge_counts(np.asarray(mesh.faces))
    volume = float(mesh.volume) if mesh.is_watertight else 0.0
    watertight = bool(
        mesh.is_watertight and mesh.is_winding_consistent and nonmanifold == 0 and volume > 0
    )
    warnings: list[str] = []
    hull = _hull(mesh, path)
    if watertight:
        extent = float(np.ptp(mesh.vertices, axis=0).max())
        if volume <= 1e-9 * extent**3:
            raise MeshError(f"zero volume: the closed mesh encloses {volume:.3g} m^3", path=path)
    else:
        fraction = (boundary + nonmanifold) / max(total, 1)
        if fraction > max_open_edge_fraction:
            raise MeshError(
                f"not watertight after repair: boundary edges: {boundary}, non-manifold "
                f"edges: {nonmanifold} of {total} edges ({fraction:.0%}, at most "
                f"{max_open_edge_fraction:.0%} allowed); the surface does not enclose a "
                "volume",
                path=path,
            )
        warnings.append(
            f"not watertight after repair (boundary edges: {boundary}, non-manifold edges: "
            f"{nonmanifold} of {total}); mass and inertia come from its convex hull "
            f"({float(hull.volume):.4g} m^3)"
        )
    return RepairedMesh(
        vertices=np.asarray(mesh.vertices, dtype=np.float64),
        faces=np.asarray(mesh.faces, dtype=np.int64),
        watertight=watertight,
        boundary_edges=boundary,
        nonmanifold_edges=nonmanifold,
        total_edges=total,
        repairs=repairs,
        warnings=warnings,
    )


def load_repaired_mesh(path: str | Path, **kwargs) -> RepairedMesh:
    """Read a mesh file (`hoidata.mesh.load_mesh`) and `repair_mesh` it."""
    from hoidata.mesh import load_mesh

    vertices, faces = load_mesh(path)
    return repair_mesh(vertices, faces, path=path, **kwargs)


def mass_properties(
    mesh: RepairedMesh,
    *,
    mass_kg: float | None = None,
    density: float | None = 1000.0,
    path: str | Path | None = None,
) -> MassProperties:
    """Mass properties of the repaired mesh (or of its convex hull when it is open).

    With `mass_kg` the density is mass / volume; otherwise `density` (kg/m^3) sets the
    mass. Inertia is about the centre of mass, in the object frame's axes.
    """
    solid = mesh.trimesh()
    if not mesh.watertight:
        solid = _hull(solid, path)
    volume = float(solid.volume)
    if mass_kg is not None:
        if not np.isfinite(mass_kg) or mass_kg <= 0:
            raise ConfigError(f"mass_kg must be a positive number, got {mass_kg}")
        density_used = float(mass_kg) / volume
    else:
        if density is None or not np.isfinite(density) or density <= 0:
            raise ConfigError(f"density must be a positive number (kg/m^3), got {density}")
        density_used = float(density)
    solid.density = density_used
    props = solid.mass_properties
    inertia = np.asarray(props.inertia, dtype=np.float64)
    inertia = 0.5 * (inertia + inertia.T)
    return MassProperties(
        mass_kg=float(props.mass),
        density_kg_m3=density_used,
        volume_m3=volume,
        com_m=np.asarray(props.center_mass, dtype=np.float64),
        inertia_kg_m2=inertia,
    )


@dataclasses.dataclass
class Decomposition:
    """Convex collision parts of a mesh."""

    parts: list[tuple[np.ndarray, np.ndarray]]
    """(vertices, faces) of each convex part, object frame."""
    method: str
    """'convex_hull' (near-convex mesh, or CoACD gave one part) or 'coacd'."""
    notes: list[str]


def convex_decomposition(
    mesh: RepairedMesh,
    *,
    threshold: float = DEFAULT_COACD_THRESHOLD,
    max_parts: int = DEFAULT_MAX_PARTS,
    seed: int = 0,
    near_convex_ratio: float = NEAR_CONVEX_RATIO,
    path: str | Path | None = None,
) -> Decomposition:
    """Convex parts for collision: the hull for a near-convex closed mesh (hull volume /
    mesh volume <= `near_convex_ratio`), else CoACD (`threshold` = concavity allowed,
    higher is coarser and faster; at most `max_parts` parts; seeded). Falls back to the
    convex hull, with a note, when CoACD fails."""
    if not 0.01 <= threshold <= 1.0:
        raise ConfigError(f"coacd_threshold must lie in [0.01, 1], got {threshold}")
    if max_parts < 1:
        raise ConfigError(f"max_parts must be >= 1, got {max_parts}")
    solid = mesh.trimesh()
    hull = _hull(solid, path)
    hull_part = (np.asarray(hull.vertices), np.asarray(hull.faces))
    if mesh.watertight:
        ratio = float(hull.volume) / float(solid.volume)
        if ratio <= near_convex_ratio:
            return Decomposition(
                [hull_part],
                "convex_hull",
                [f"near-convex (hull / mesh volume {ratio:.3f}): collision is the convex hull"],
            )
    if max_parts == 1:
        return Decomposition([hull_part], "convex_hull", ["max_parts=1: the convex hull"])
    import coacd

    coacd.set_log_level("error")
    try:
        raw = coacd.run_coacd(
            coacd.Mesh(np.asarray(solid.vertices), np.asarray(solid.faces)),
            threshold=float(threshold),
            max_convex_hull=int(max_parts),
            seed=int(seed),
        )
    except Exception as exc:  # CoACD raises RuntimeError on meshes it cannot process
        return Decomposition(
            [hull_part],
            "convex_hull",
            [f"CoACD failed ({type(exc).__name__}: {exc}); collision is the convex hull"],
        )
    import trimesh

    min_volume = _MIN_PART_VOLUME_FRACTION * float(hull.volume)
    parts: list[tuple[np.ndarray, np.ndarray]] = []
    dropped = 0
    for part_v, part_f in raw:
        try:
            part = trimesh.Trimesh(np.asarray(part_v), np.asarray(part_f)).convex_hull
            ok = float(part.volume) > min_volume
        except Exception:  # a flat sliver: qhull fails
            ok = False
        if not ok:
            dropped += 1
            continue
        parts.append((np.asarray(part.vertices), np.asarray(part.faces)))
    notes = [f"CoACD threshold {threshold}: {len(parts)} convex parts"]
    if dropped:
        notes.append(f"dropped {dropped} CoACD slivers with no volume")
    if not parts:
        return Decomposition([hull_part], "convex_hull", [*notes, "collision is the convex hull"])
    return Decomposition(parts, "coacd" if len(parts) > 1 else "convex_hull", notes)


def _fmt(values) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.atleast_1d(values))


def mesh_object_mjcf(
    name: str,
    visual_file: str,
    collision_files: list[str],
    props: MassProperties,
    *,
    rgba: tuple[float, float, float, float] = (0.9, 0.6, 0.3, 1.0),
    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001),
) -> str:
    """MJCF text of a mesh object: `<mujoco model=name>` with the meshes as assets (file
    names relative to the MJCF's folder) and one free body `name`: explicit inertial,
    the visual geom (group 2, no contacts) and the collision geoms (group 3)."""
    root = ET.Element("mujoco", model=name)
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    asset = ET.SubElement(root, "asset")
    # The visual mesh may be open: 'shell' inertia never fails on its volume (the body's
    # inertia is explicit anyway).
    ET.SubElement(asset, "mesh", name=f"{name}_visual", file=visual_file, inertia="shell")
    for k, file in enumerate(collision_files):
        ET.SubElement(asset, "mesh", name=f"{name}_collision_{k:03d}", file=file)
    world = ET.SubElement(root, "worldbody")
    body = ET.SubElement(world, "body", name=name)
    ET.SubElement(body, "freejoint", name=f"{name}_root")
    ET.SubElement(
        body,
        "inertial",
        pos=_fmt(props.com_m),
        mass=f"{props.mass_kg:.9g}",
        fullinertia=_fmt(props.fullinertia),
    )
    ET.SubElement(
        body,
        "geom",
        name=f"{name}_visual",
        type="mesh",
        mesh=f"{name}_visual",
        contype="0",
        conaffinity="0",
        group=str(VISUAL_GROUP),
        rgba=_fmt(rgba),
    )
    for k in range(len(collision_files)):
        ET.SubElement(
            body,
            "geom",
            name=f"{name}_collision_{k:03d}",
            type="mesh",
            mesh=f"{name}_collision_{k:03d}",
            group=str(COLLISION_GROUP),
            friction=_fmt(friction),
            rgba="0.5 0.5 0.9 0.4",
        )
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """A plain OBJ (vertices and triangles, 1-based), written atomically."""
    from hoidata.atomic import atomic_open

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64) + 1
    with atomic_open(path, "w") as fh:
        fh.write("# vaic object mesh, metres, object frame\n")
        np.savetxt(fh, v, fmt="v %.9g %.9g %.9g")
        np.savetxt(fh, f, fmt="f %d %d %d")
