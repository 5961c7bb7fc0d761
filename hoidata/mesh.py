"""Object meshes: read OBJ/STL/PLY files into (vertices, faces) in the object's frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hoidata.errors import MeshError

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb")


def load_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int32) of a triangle mesh file."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise MeshError("mesh file not found", path=path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(
            f"unsupported mesh format '{path.suffix}'; expected one of {', '.join(MESH_SUFFIXES)}",
            path=path,
        )
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types on malformed files
        raise MeshError(
            f"could not parse the mesh ({type(exc).__name__}: {exc})", path=path
        ) from None
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int32)
    if len(vertices) < 4 or len(faces) < 4:
        raise MeshError(
            f"expected a triangle mesh with at least 4 vertices and 4 faces, got {len(vertices)} and {len(faces)}",
            path=path,
        )
    if not np.isfinite(vertices).all():
        raise MeshError("mesh vertices hold NaN or inf", path=path)
    return vertices, faces


def find_object_mesh(objects_dir: str | Path, object_name: str) -> Path:
    """The mesh of `object_name` in a folder: `<name>.<ext>` or `<name>/<name>.<ext>`."""
    root = Path(objects_dir)
    if not root.is_dir():
        raise MeshError("objects folder not found", path=root)
    candidates = []
    for suffix in MESH_SUFFIXES:
        candidates += [
            root / f"{object_name}{suffix}",
            root / object_name / f"{object_name}{suffix}",
        ]
    for c in candidates:
        if c.is_file():
            return c
    available = sorted({p.stem for s in MESH_SUFFIXES for p in root.glob(f"**/*{s}")})
    raise MeshError(
        f"no mesh for object '{object_name}' (looked for {object_name}.obj/.stl/.ply, also in a "
        f"'{object_name}/' subfolder); meshes there: {', '.join(available) or 'none'}",
        path=root,
    )
