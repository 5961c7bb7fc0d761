"""Object meshes: read OBJ/STL/PLY files into (vertices, faces) in the object's frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hoidata.errors import MeshError

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb")


#: Meshes read in this process: (resolved path, size, mtime) -> (vertices, faces). A
#: batch reads the same few object meshes for every clip.
_MESH_CACHE: dict[tuple[str, int, int], tuple[np.ndarray, np.ndarray]] = {}
_MESH_CACHE_SIZE = 16


def load_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int32) of a triangle mesh file; read once
    per file (by path, size and modification time) in a process. The arrays returned are
    read-only (shared between callers)."""
    path = Path(path)
    if not path.is_file():
        raise MeshError("mesh file not found", path=path)
    stat = path.stat()
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    if key not in _MESH_CACHE:
        vertices, faces = _read_mesh(path)
        vertices.setflags(write=False)
        faces.setflags(write=False)
        if len(_MESH_CACHE) >= _MESH_CACHE_SIZE:
            _MESH_CACHE.pop(next(iter(_MESH_CACHE)))
        _MESH_CACHE[key] = (vertices, faces)
    return _MESH_CACHE[key]


def _read_simple_obj(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """A plain OBJ (only `v` and triangle or polygon `f` records, comments, normals and
    texture coordinates) read with NumPy; None for anything else (groups, materials,
    relative indices, ...), which trimesh then reads."""
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except (OSError, UnicodeDecodeError):
        return None
    fast = _read_triangle_obj(text)
    if fast is not None:
        return fast
    verts: list[str] = []
    faces: list[list[int]] = []
    for line in text.splitlines():
        if line.startswith("v "):
            verts.append(line[2:])
        elif line.startswith("f "):
            try:
                idx = [int(tok.split("/", 1)[0]) for tok in line[2:].split()]
            except ValueError:
                return None
            if len(idx) < 3 or min(idx) < 1:
                return None
            faces += [[idx[0] - 1, idx[k] - 1, idx[k + 1] - 1] for k in range(1, len(idx) - 1)]
        elif line.startswith(("vn ", "vt ", "#")) or not line.strip():
            continue
        else:
            return None
    try:
        v = np.array([row.split()[:3] for row in verts], dtype=np.float64).reshape(-1, 3)
    except ValueError:
        return None
    f = np.array(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) and f.max() >= len(v):
        return None
    return v, f.astype(np.int32)


def _read_triangle_obj(text: str) -> tuple[np.ndarray, np.ndarray] | None:
    """The commonest plain OBJ, read in bulk: `v x y z` and `f a b c` records (one
    triangle of positive indices each, `a/t/n` forms allowed), normals, texture
    coordinates, comments and blank lines; None for anything else (then
    `_read_simple_obj` reads it line by line)."""
    import re

    lines = text.splitlines()
    v_lines = [ln[2:] for ln in lines if ln.startswith("v ")]
    f_lines = [ln[2:] for ln in lines if ln.startswith("f ")]
    if len(v_lines) + len(f_lines) < len(lines) and any(
        ln.strip() and not ln.startswith(("v ", "f ", "vn ", "vt ", "#")) for ln in lines
    ):
        return None
    try:  # (np.fromstring's text mode raises on a token it cannot read)
        v = np.fromstring(" ".join(v_lines), dtype=np.float64, sep=" ")
        f = np.fromstring(re.sub(r"/\S*", "", " ".join(f_lines)), dtype=np.int64, sep=" ")
    except ValueError:
        return None
    if v.size != 3 * len(v_lines) or f.size != 3 * len(f_lines):
        return None
    v = v.reshape(-1, 3)
    f = f.reshape(-1, 3) - 1
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        return None
    return v, f.astype(np.int32)


def _read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    if path.suffix.lower() == ".obj":
        simple = _read_simple_obj(path)
        if simple is not None:
            return _checked(*simple, path)
    return _read_with_trimesh(path)


def _read_with_trimesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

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
    vertices = np.array(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.array(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int32)
    return _checked(vertices, faces, path)


def _checked(vertices: np.ndarray, faces: np.ndarray, path: Path) -> tuple[np.ndarray, np.ndarray]:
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
