"""Object library: assets and point-cloud templates.

- `library`: `build_object`, `load_object`, `list_objects`, `attach_to_scene`,
  `scene_with_object`, `ObjectAsset` (asset folders: MJCF + template + metadata).
- `mesh_asset`: mesh repair and checks, convex decomposition, mass properties, MJCF.
- `procedural`: the box, cart and skateboard with their randomization ranges.
- `template`: point-cloud templates and their transform into the robot's frame.

The library's names are importable from here; they load on first use, so that
`hoidata.objects.template` stays light.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

_LIBRARY = (
    "ObjectAsset",
    "build_object",
    "load_object",
    "list_objects",
    "find_object",
    "attach_to_scene",
    "scene_with_object",
    "add_floor",
)
_PROCEDURAL = ("PROCEDURAL_KINDS", "make_object", "sample_params", "param_ranges")

__all__ = [*_LIBRARY, *_PROCEDURAL]

if TYPE_CHECKING:  # pragma: no cover
    from hoidata.objects.library import (  # noqa: F401
        ObjectAsset,
        add_floor,
        attach_to_scene,
        build_object,
        find_object,
        list_objects,
        load_object,
        scene_with_object,
    )
    from hoidata.objects.procedural import (  # noqa: F401
        PROCEDURAL_KINDS,
        make_object,
        param_ranges,
        sample_params,
    )


def __getattr__(name: str) -> Any:
    if name in _LIBRARY:
        from hoidata.objects import library

        return getattr(library, name)
    if name in _PROCEDURAL:
        from hoidata.objects import procedural

        return getattr(procedural, name)
    raise AttributeError(f"module 'hoidata.objects' has no attribute {name!r}")
