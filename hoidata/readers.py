"""One entry point to read any supported clip: `load_clip(path, options)`.

The format is chosen by the file's suffix: `.pt` (OMOMO / InterMimic), `.npz` / `.npy`
(generic joint positions with a skeleton spec), `.bvh`. Object meshes and subject
heights are attached here, so every reader returns a clip ready to retarget.
"""

from __future__ import annotations

import dataclasses
import weakref
from pathlib import Path

from hoidata.clip import HOIClip, find_upward
from hoidata.errors import ClipError, MeshError
from hoidata.heights import HEIGHT_FILE_NAME, read_height_dict
from hoidata.mesh import find_object_mesh, load_mesh

CLIP_SUFFIXES: tuple[str, ...] = (".pt", ".npz", ".npy", ".bvh")
SPEC_SUFFIXES: tuple[str, ...] = (".yaml", ".yml", ".json")


@dataclasses.dataclass(frozen=True)
class ClipOptions:
    """How to read clips and what to attach to them."""

    spec: Path | None = None
    """Skeleton spec (YAML/JSON) for generic .npz/.npy files; by default
    `<clip>.skeleton.yaml` beside the file, or `skeleton.yaml` in its folder or above."""
    units: str | None = None
    """Length unit of BVH or generic input (m, cm, mm, in); overrides the spec's."""
    up_axis: str | None = None
    """Up axis of BVH or generic input (z or y); overrides the spec's."""
    fps: float | None = None
    """Frame rate override (OMOMO files carry none: 30 by default)."""
    human_height_m: float | None = None
    """Subject height in metres; overrides height_dict.pkl and the skeleton estimate."""
    object_mesh: Path | None = None
    """Mesh file of the object (OBJ/STL/PLY), for every clip."""
    objects_dir: Path | None = None
    """Folder of object meshes, found by the object's name (`<name>.obj`)."""
    require_mesh: bool = True
    """Fail when a clip has an object but no mesh can be found for it."""


def find_spec(clip_path: Path) -> Path | None:
    """The default skeleton spec of a generic clip file, if one exists."""
    for suffix in SPEC_SUFFIXES:
        beside = clip_path.with_name(f"{clip_path.stem}.skeleton{suffix}")
        if beside.is_file():
            return beside
    for suffix in SPEC_SUFFIXES:
        found = find_upward(clip_path, f"skeleton{suffix}")
        if found is not None:
            return found
    return None


def read_clip_file(path: Path, options: ClipOptions) -> HOIClip:
    """Read a clip by suffix, without meshes or heights attached."""
    suffix = path.suffix.lower()
    if not path.is_file():
        raise ClipError("file not found", path=path)
    if suffix == ".pt":
        from hoidata.omomo import OMOMO_FPS, read_omomo

        return read_omomo(path, fps=OMOMO_FPS if options.fps is None else options.fps)
    if suffix in (".npz", ".npy"):
        from hoidata.generic import read_generic, read_skeleton_spec
        from hoidata.motion import sniff_npz

        sniff_npz(path, error=ClipError)  # unreadable files say so, not "needs a spec"

        spec_path = options.spec or find_spec(path)
        if spec_path is None:
            raise ClipError(
                "a generic joint-position file needs a skeleton spec: pass --spec FILE, or put "
                f"'{path.stem}.skeleton.yaml' beside it or 'skeleton.yaml' in its folder",
                path=path,
            )
        spec = read_skeleton_spec(spec_path)
        return read_generic(
            path, spec, units=options.units, up_axis=options.up_axis, fps=options.fps
        )
    if suffix == ".bvh":
        from hoidata.bvh import read_bvh

        return read_bvh(
            path,
            units=options.units or "auto",
            up_axis=options.up_axis or "y",
            fps=options.fps,
            spec=None if options.spec is None else _read_spec(options.spec),
        )
    raise ClipError(
        f"unsupported clip format '{path.suffix}'; supported: {', '.join(CLIP_SUFFIXES)}", path=path
    )


def _read_spec(path: Path):
    from hoidata.generic import read_skeleton_spec

    return read_skeleton_spec(path)


def attach_height(clip: HOIClip, options: ClipOptions) -> HOIClip:
    """Fill `subject_height_m`: the option, else height_dict.pkl beside or above the file."""
    if options.human_height_m is not None:
        return clip.replace(subject_height_m=float(options.human_height_m))
    if clip.subject_height_m is not None or clip.subject is None or not clip.source:
        return clip
    table_path = find_upward(Path(clip.source), HEIGHT_FILE_NAME)
    if table_path is None:
        return clip
    heights = read_height_dict(table_path)
    if clip.subject in heights:
        return clip.replace(subject_height_m=heights[clip.subject])
    return clip


def attach_meshes(clip: HOIClip, options: ClipOptions) -> HOIClip:
    """Give every object its mesh: --object-mesh, else --objects DIR by name, else a mesh
    named after the object beside the clip file."""
    objects = []
    for obj in clip.objects:
        if obj.has_mesh:
            objects.append(obj)
            continue
        mesh_path: Path | None = None
        if options.object_mesh is not None:
            mesh_path = Path(options.object_mesh)
        elif options.objects_dir is not None:
            mesh_path = find_object_mesh(options.objects_dir, obj.name)
        elif clip.source:
            try:
                mesh_path = find_object_mesh(Path(clip.source).parent, obj.name)
            except MeshError:
                mesh_path = None
        if mesh_path is None:
            if options.require_mesh:
                raise MeshError(
                    f"no mesh for object '{obj.name}': pass --object-mesh FILE or --objects DIR "
                    f"(holding {obj.name}.obj)",
                    path=clip.source or None,
                )
            objects.append(obj)
            continue
        vertices, faces = load_mesh(mesh_path)
        _check_object_size(vertices, mesh_path)
        objects.append(obj.with_mesh(vertices, faces, str(mesh_path)))
    return clip.replace(objects=tuple(objects))


#: Largest extent (metres) of an object a person handles; beyond it the mesh is taken to
#: be in other units.
MAX_OBJECT_EXTENT_M = 10.0


#: Meshes whose size passed `_check_object_size`: id -> a weak reference to the vertices
#: (`load_mesh` returns the same read-only array for every clip of a file).
_SIZE_CHECKED: dict[int, weakref.ref] = {}


def _check_object_size(vertices, mesh_path: Path) -> None:
    """An object mesh must have a volume (MuJoCo collides it by its convex hull) and a
    size in metres. Checked once per vertex array (a batch's clips of one object share
    it)."""
    import numpy as np

    seen = _SIZE_CHECKED.get(id(vertices))
    if seen is not None and seen() is vertices:
        return
    extent = np.ptp(vertices, axis=0)
    if extent.max() > MAX_OBJECT_EXTENT_M:
        raise MeshError(
            f"the object is {extent.max():.4g} m across (over {MAX_OBJECT_EXTENT_M:g} m): "
            "object meshes are in metres; rescale the mesh (cm: by 0.01, mm: by 0.001)",
            path=mesh_path,
        )
    centered = vertices - vertices.mean(axis=0)
    thickness = np.linalg.svd(centered, compute_uv=False)[-1] / np.sqrt(len(vertices))
    if thickness <= 1e-9 * max(extent.max(), 1e-12):
        raise MeshError(
            "the mesh is flat (all its vertices lie in one plane): an object needs a volume, "
            "as it collides by its convex hull",
            path=mesh_path,
        )
    if getattr(getattr(vertices, "flags", None), "writeable", True):
        return  # (only read-only arrays, as `load_mesh` returns, cannot change after it)
    ref = weakref.ref(vertices)
    if len(_SIZE_CHECKED) >= 64:
        for key in [k for k, r in _SIZE_CHECKED.items() if r() is None]:
            del _SIZE_CHECKED[key]
    _SIZE_CHECKED[id(vertices)] = ref


def load_clip(path: str | Path, options: ClipOptions | None = None) -> HOIClip:
    """Read, validate and complete one clip (meshes and subject height attached)."""
    options = options or ClipOptions()
    path = Path(path)
    clip = read_clip_file(path, options)
    clip = attach_height(clip, options)
    return attach_meshes(clip, options)
