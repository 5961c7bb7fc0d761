"""Per-process caches of per-object work: a batch retargets many clips of the same few
objects, and the hull of a mesh, its parsed file and the compiled IK scene do not change
from one clip to the next. Keys are content hashes, so a cache never serves a stale
entry; each holds a few entries only (objects of a batch, not clips). The hulls are also
stored on disk (`convex_shape`), for the next process."""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np

from hoidata.user_cache import (
    module_file,
    package_file,
    prepare_folder,
    user_cache_dir,
    user_cache_unsafe,
)

T = TypeVar("T")

#: Most entries kept per cache (least recently used dropped first).
MAX_ENTRIES = 8

_CACHES: dict[str, OrderedDict] = {}


def array_key(*arrays: np.ndarray | None) -> str:
    """A content hash of arrays (shape, dtype and bytes)."""
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        if a is None:
            h.update(b"none")
            continue
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def cached(kind: str, key, build: Callable[[], T]) -> T:
    """The entry `key` of cache `kind`, built by `build()` on a miss."""
    cache = _CACHES.setdefault(kind, OrderedDict())
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    value = build()
    cache[key] = value
    while len(cache) > MAX_ENTRIES:
        cache.popitem(last=False)
    return value


def clear() -> None:
    """Drop every cached entry."""
    _CACHES.clear()


def convex_shape(vertices: np.ndarray):
    """`ConvexShape.from_vertices(vertices)`, once per distinct vertex array: kept in this
    process, and on disk (`hull_file`), so that a later process reads the hull instead
    of importing scipy.spatial (about 0.15 s) to compute it."""
    return cached("hull", array_key(vertices), lambda: _stored_hull(vertices))


def hull_file(vertices: np.ndarray) -> Path:
    """Where the hull of `vertices` is stored (`hoidata.user_cache`: hulls/<hash>.npz; the
    hash covers the vertices, the code that computes the hull (`hoidata/geometry.py`) and
    SciPy's version, read from its files without importing scipy.spatial)."""
    h = hashlib.blake2b(digest_size=16)
    h.update(array_key(np.asarray(vertices, dtype=np.float64)).encode())
    h.update(module_file("hoidata.geometry") + package_file("scipy", "version.py"))
    return user_cache_dir("hulls") / f"{h.hexdigest()}.npz"


def _stored_hull(vertices: np.ndarray):
    """The hull of `vertices` from its file, or computed (and stored: written to a
    temporary file and renamed; a folder that cannot be written is skipped)."""
    from hoidata.geometry import ConvexShape

    path = hull_file(vertices)
    stored = _read_hull(path) if path.is_file() and not user_cache_unsafe(path) else None
    if stored is not None:
        return stored
    shape = ConvexShape.from_vertices(vertices)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.npz")
    if prepare_folder(path.parent):  # a cache that cannot be written: not stored
        return shape
    try:
        np.savez(
            tmp,
            triangles=shape.triangles,
            plane_normals=shape.plane_normals,
            plane_offsets=shape.plane_offsets,
        )
        tmp.chmod(0o644)
        os.replace(tmp, path)
    except OSError:  # a cache that cannot be written: the hull is not stored
        with contextlib.suppress(OSError):
            tmp.unlink()
    return shape


def _read_hull(path: Path):
    """The hull stored at `path`, or None where the file is not a whole, finite hull
    (truncated, corrupt, of another layout): it is then recomputed and replaced."""
    from hoidata.geometry import ConvexShape

    try:
        with np.load(path, allow_pickle=False) as stored:
            tris, normals, offsets = (
                np.asarray(stored[k]) for k in ("triangles", "plane_normals", "plane_offsets")
            )
    except Exception:  # (zipfile.BadZipFile, EOFError, KeyError, ValueError, OSError...)
        return None
    f = offsets.shape[0] if offsets.ndim == 1 else 0
    if not (
        f > 0
        and tris.shape == (f, 3, 3)
        and normals.shape == (f, 3)
        and all(a.dtype == np.float64 and np.isfinite(a).all() for a in (tris, normals, offsets))
    ):
        return None
    return ConvexShape(triangles=tris, plane_normals=normals, plane_offsets=offsets)
