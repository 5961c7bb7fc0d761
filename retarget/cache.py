"""Per-process caches of per-object work: a batch retargets many clips of the same few
objects, and the hull of a mesh, its parsed file and the compiled IK scene do not change
from one clip to the next. Keys are content hashes, so a cache never serves a stale
entry; each holds a few entries only (objects of a batch, not clips)."""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Callable
from typing import TypeVar

import numpy as np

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
    """`ConvexShape.from_vertices(vertices)`, once per distinct vertex array."""
    from hoidata.geometry import ConvexShape

    return cached("hull", array_key(vertices), lambda: ConvexShape.from_vertices(vertices))
