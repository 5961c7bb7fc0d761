"""The object library: build, load and list object assets, and put them into a scene.

An asset is a folder `<out>/<name>/` holding

- `<name>.xml`: MJCF `<mujoco model="<name>">`, one free body `<name>` with explicit
  inertials, visual geoms (group 2, no contacts) and collision geoms (group 3);
- the meshes it names (mesh objects: `<name>_visual.obj`, `<name>_collision_NNN.obj`);
- `template.npy`: the point-cloud template (N, 3) float64 on its surface, object frame;
- `object.json`: name, kind, source, mass, inertia, bounding box, collision parts,
  template size and seed, repairs and warnings, procedural parameters.

A folder is built under a hidden temporary name and renamed into place when complete
(every file inside is itself written atomically), so a failed build never leaves a
partial asset and an existing asset is replaced only by a complete one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import shutil
import tempfile
import uuid
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from hoidata.atomic import atomic_open
from hoidata.errors import ConfigError, InputError, MeshError
from hoidata.objects import mesh_asset
from hoidata.objects.procedural import MASS_FIELD, PROCEDURAL_KINDS, param_ranges
from hoidata.scene import add_floor

FORMAT_VERSION = 1
META_FILE = "object.json"
TEMPLATE_FILE = "template.npy"
_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


@dataclasses.dataclass(frozen=True)
class ObjectAsset:
    """An object asset folder and its metadata (`object.json`)."""

    name: str
    folder: Path
    kind: str
    """'mesh' or a procedural kind ('box', 'cart', 'skateboard')."""
    source: str
    """The mesh file it was built from, or 'procedural:<kind>'."""
    mass_kg: float
    """Total mass of all its bodies."""
    density_kg_m3: float | None
    """The density its mass comes from; None when the mass was given or it is procedural."""
    com_m: tuple[float, float, float]
    """Centre of mass of the root body, object frame."""
    inertia_kg_m2: tuple[tuple[float, float, float], ...]
    """(3, 3) inertia of the root body about its centre of mass, object-frame axes."""
    bbox_min_m: tuple[float, float, float]
    bbox_max_m: tuple[float, float, float]
    rest_height_m: float
    """Height of the object frame's origin above the floor when the object stands upright
    on its lowest point (mesh objects: -bbox_min_m z; an uneven base may then settle a
    little tilted)."""
    num_collision_parts: int
    template_points: int
    template_seed: int
    repairs: tuple[str, ...]
    warnings: tuple[str, ...]
    params: Mapping[str, float] | None
    """Procedural parameters (None for mesh objects)."""
    meta: Mapping[str, Any]
    """The whole `object.json`."""

    @property
    def xml_path(self) -> Path:
        return self.folder / self.meta.get("files", {}).get("mjcf", f"{self.name}.xml")

    @property
    def template_path(self) -> Path:
        return self.folder / TEMPLATE_FILE

    @property
    def meta_path(self) -> Path:
        return self.folder / META_FILE

    def template(self) -> np.ndarray:
        """The point-cloud template (N, 3) float64, object frame."""
        from hoidata.objects.template import load_template

        return load_template(self.template_path)

    def spec(self) -> mujoco.MjSpec:
        """A fresh MjSpec of the object alone (mesh files by absolute path)."""
        try:
            spec = mujoco.MjSpec.from_file(str(self.xml_path))
        except Exception as exc:  # mujoco raises ValueError with the parser's message
            raise MeshError(
                f"MuJoCo could not parse the object: {exc}", path=self.xml_path
            ) from None
        for mesh in spec.meshes:
            if mesh.file and not Path(mesh.file).is_absolute():
                mesh.file = str((self.folder / mesh.file).resolve())
        return spec

    def compile(self) -> mujoco.MjModel:
        """The object alone, compiled."""
        try:
            return self.spec().compile()
        except ValueError as exc:
            raise MeshError(
                f"MuJoCo could not compile the object: {exc}", path=self.xml_path
            ) from None


def _tuple3(values) -> tuple[float, float, float]:
    a = [float(x) for x in values]
    return (a[0], a[1], a[2])


def _asset_from_meta(folder: Path, meta: Mapping[str, Any]) -> ObjectAsset:
    where = folder / META_FILE
    try:
        template = meta["template"]
        return ObjectAsset(
            name=str(meta["name"]),
            folder=folder,
            kind=str(meta["kind"]),
            source=str(meta["source"]),
            mass_kg=float(meta["mass_kg"]),
            density_kg_m3=None if meta["density_kg_m3"] is None else float(meta["density_kg_m3"]),
            com_m=_tuple3(meta["com_m"]),
            inertia_kg_m2=tuple(_tuple3(row) for row in meta["inertia_kg_m2"]),
            bbox_min_m=_tuple3(meta["bbox_min_m"]),
            bbox_max_m=_tuple3(meta["bbox_max_m"]),
            rest_height_m=float(meta["rest_height_m"]),
            num_collision_parts=int(meta["num_collision_parts"]),
            template_points=int(template["num_points"]),
            template_seed=int(template["seed"]),
            repairs=tuple(meta.get("repairs", ())),
            warnings=tuple(meta.get("warnings", ())),
            params=meta.get("params"),
            meta=meta,
        )
    except KeyError as exc:
        raise InputError(
            "missing entry in the object metadata", path=where, field=str(exc.args[0])
        ) from None
    except (TypeError, ValueError, IndexError) as exc:
        raise InputError(f"malformed object metadata ({exc})", path=where) from None


def load_object(folder: str | Path) -> ObjectAsset:
    """The asset in a folder (or the folder of a given `object.json` / MJCF file)."""
    folder = Path(folder)
    if folder.is_file():
        folder = folder.parent
    meta_path = folder / META_FILE
    if not meta_path.is_file():
        raise InputError(f"not an object asset folder (no {META_FILE})", path=folder)
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"could not read the object metadata ({exc})", path=meta_path) from None
    if not isinstance(meta, dict):
        raise InputError("expected a JSON object", path=meta_path)
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise InputError(
            f"unsupported object format version {version!r}; expected {FORMAT_VERSION}",
            path=meta_path,
            field="format_version",
        )
    asset = _asset_from_meta(folder, meta)
    for path in (asset.xml_path, asset.template_path):
        if not path.is_file():
            raise InputError("file of the object asset is missing", path=path)
    return asset


def list_objects(directory: str | Path) -> list[ObjectAsset]:
    """The assets in a library folder (its subfolders holding an `object.json`), by name.
    Hidden folders (builds in progress) are skipped."""
    directory = Path(directory)
    if not directory.is_dir():
        raise InputError("objects folder not found", path=directory)
    return [
        load_object(child)
        for child in sorted(directory.iterdir())
        if child.is_dir() and not child.name.startswith(".") and (child / META_FILE).is_file()
    ]


def find_object(directory: str | Path, name_or_folder: str | Path) -> ObjectAsset:
    """An asset by folder path, or by name inside a library folder."""
    direct = Path(name_or_folder)
    if (direct / META_FILE).is_file() or direct.suffix in (".json", ".xml"):
        return load_object(direct)
    candidate = Path(directory) / str(name_or_folder)
    if (candidate / META_FILE).is_file():
        return load_object(candidate)
    names = []
    if Path(directory).is_dir():
        names = [a.name for a in list_objects(directory)]
    raise InputError(
        f"no object '{name_or_folder}'; objects there: {', '.join(names) or 'none'}",
        path=directory,
    )


def is_procedural(source: str | Path) -> bool:
    """True when `source` names a procedural kind (and is not an existing file)."""
    return str(source) in PROCEDURAL_KINDS and not Path(source).is_file()


def default_name(source: str | Path, seed: int = 0) -> str:
    """The stable name of an object: the mesh file's stem (characters other than
    letters, digits, '_', '-' and '.' replaced by '_'), or `<kind>_<seed>` (3 digits)."""
    if is_procedural(source):
        return f"{source}_{seed:03d}"
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(source).stem).strip("_.")
    return stem or "object"


def _check_name(name: str) -> str:
    if not _NAME_RE.match(name):
        raise ConfigError(
            f"invalid object name {name!r}: use letters, digits, '_', '-' and '.', not "
            "starting with '.' or '-'"
        )
    return name


@contextlib.contextmanager
def _staged_folder(out_dir: Path, name: str) -> Iterator[Path]:
    """A hidden temporary folder in `out_dir`, renamed to `out_dir/name` on success."""
    out_dir.mkdir(parents=True, exist_ok=True)
    final = out_dir / name
    if final.exists() and (
        not final.is_dir() or (any(final.iterdir()) and not (final / META_FILE).is_file())
    ):
        raise ConfigError(f"{final} exists and is not an object asset; not replacing it")
    staging = Path(tempfile.mkdtemp(prefix=f".{name}.", suffix=".tmp", dir=out_dir))
    try:
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(staging, 0o777 & ~mask)
        yield staging
        if final.exists():
            old = out_dir / f".{name}.old-{uuid.uuid4().hex[:8]}"
            os.rename(final, old)
            os.rename(staging, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(staging, final)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)


def _write_json(path: Path, meta: Mapping[str, Any]) -> None:
    with atomic_open(path, "w") as fh:
        json.dump(meta, fh, indent=2)
        fh.write("\n")


def _write_text(path: Path, text: str) -> None:
    with atomic_open(path, "w") as fh:
        fh.write(text)


def _check_compiles(xml_path: Path) -> mujoco.MjModel:
    try:
        return mujoco.MjModel.from_xml_path(str(xml_path))
    except Exception as exc:
        raise MeshError(f"MuJoCo rejected the object's MJCF: {exc}", path=xml_path) from None


def _body_summary(model: mujoco.MjModel) -> tuple[list[dict], list[dict]]:
    bodies = [
        {"name": model.body(b).name, "mass_kg": float(model.body_mass[b])}
        for b in range(1, model.nbody)
    ]
    joint_types = {0: "free", 1: "ball", 2: "slide", 3: "hinge"}
    joints = [
        {
            "name": model.joint(j).name,
            "type": joint_types.get(int(model.jnt_type[j]), str(int(model.jnt_type[j]))),
            "damping": float(model.dof_damping[model.jnt_dofadr[j]]),
            "armature": float(model.dof_armature[model.jnt_dofadr[j]]),
            "frictionloss": float(model.dof_frictionloss[model.jnt_dofadr[j]]),
        }
        for j in range(model.njnt)
    ]
    return bodies, joints


def _root_inertia(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(com (3,), inertia (3, 3) about the com) of body 1, in its frame's axes."""
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, model.body_iquat[1])
    rot = rot.reshape(3, 3)
    inertia = rot @ np.diag(model.body_inertia[1]) @ rot.T
    return np.asarray(model.body_ipos[1], dtype=np.float64), inertia


def _template(vertices: np.ndarray, faces: np.ndarray, num_points: int, seed: int) -> np.ndarray:
    from hoidata.objects.template import sample_template

    return sample_template(vertices, faces, num_points=num_points, seed=seed)


def build_object(
    source: str | Path,
    out_dir: str | Path,
    *,
    name: str | None = None,
    mass_kg: float | None = None,
    density: float = 1000.0,
    template_points: int = 256,
    seed: int = 0,
    coacd_threshold: float = mesh_asset.DEFAULT_COACD_THRESHOLD,
    max_parts: int = mesh_asset.DEFAULT_MAX_PARTS,
    params: Mapping[str, float] | None = None,
    randomize: bool = True,
) -> ObjectAsset:
    """Build an object asset folder `out_dir/<name>/` from a mesh file or a procedural
    kind ('box', 'cart', 'skateboard'), replacing an existing asset of that name.

    Mesh objects: repaired and checked (`mesh_asset.repair_mesh`), mass from `mass_kg`
    or else `density` (kg/m^3), collision by CoACD (`coacd_threshold`, at most
    `max_parts` parts, seeded by `seed`) or the convex hull for a near-convex mesh.
    Procedural objects: parameters drawn in their ranges from `seed` (or the nominal
    ones with `randomize=False`), `params` set fields explicitly, `mass_kg` sets the
    main mass (box mass, cart body, skateboard deck); `density` is not used.
    The template has `template_points` points, sampled with `seed`.
    """
    if (
        isinstance(template_points, bool)
        or not isinstance(template_points, int)
        or template_points < 1
    ):
        raise ConfigError(f"template_points must be an integer >= 1, got {template_points!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    if mass_kg is not None and (not np.isfinite(mass_kg) or mass_kg <= 0):
        raise ConfigError(f"mass_kg must be a positive number, got {mass_kg}")
    out_dir = Path(out_dir)
    name = _check_name(name if name is not None else default_name(source, seed))
    if is_procedural(source):
        return _build_procedural(
            str(source), out_dir, name, mass_kg, template_points, seed, params, randomize
        )
    if params:
        raise ConfigError("params apply to procedural objects only (box, cart, skateboard)")
    path = Path(source)
    if not path.is_file():
        raise MeshError(
            f"mesh file not found (and not a procedural object: {', '.join(PROCEDURAL_KINDS)})",
            path=path,
        )
    return _build_mesh(
        path, out_dir, name, mass_kg, density, template_points, seed, coacd_threshold, max_parts
    )


def _build_mesh(
    path: Path,
    out_dir: Path,
    name: str,
    mass_kg: float | None,
    density: float,
    template_points: int,
    seed: int,
    coacd_threshold: float,
    max_parts: int,
) -> ObjectAsset:
    repaired = mesh_asset.load_repaired_mesh(path)
    props = mesh_asset.mass_properties(repaired, mass_kg=mass_kg, density=density, path=path)
    decomposition = mesh_asset.convex_decomposition(
        repaired, threshold=coacd_threshold, max_parts=max_parts, seed=seed, path=path
    )
    template = _template(repaired.vertices, repaired.faces, template_points, seed)
    visual_file = f"{name}_visual.obj"
    collision_files = [f"{name}_collision_{k:03d}.obj" for k in range(len(decomposition.parts))]
    xml = mesh_asset.mesh_object_mjcf(name, visual_file, collision_files, props)
    lo = repaired.vertices.min(axis=0)
    hi = repaired.vertices.max(axis=0)
    meta = {
        "format_version": FORMAT_VERSION,
        "name": name,
        "kind": "mesh",
        "source": str(path.resolve()),
        "mass_kg": props.mass_kg,
        "density_kg_m3": None if mass_kg is not None else props.density_kg_m3,
        "effective_density_kg_m3": props.density_kg_m3,
        "volume_m3": props.volume_m3,
        "mass_source": repaired.mass_source,
        "watertight": repaired.watertight,
        "com_m": props.com_m.tolist(),
        "inertia_kg_m2": props.inertia_kg_m2.tolist(),
        "bbox_min_m": lo.tolist(),
        "bbox_max_m": hi.tolist(),
        "rest_height_m": float(-lo[2]),
        "num_collision_parts": len(collision_files),
        "collision_method": decomposition.method,
        "coacd_threshold": coacd_threshold,
        "max_parts": max_parts,
        "template": {"file": TEMPLATE_FILE, "num_points": template_points, "seed": seed},
        "files": {"mjcf": f"{name}.xml", "visual": visual_file, "collision": collision_files},
        "num_vertices": len(repaired.vertices),
        "num_faces": len(repaired.faces),
        "repairs": repaired.repairs,
        "warnings": repaired.warnings,
        "notes": decomposition.notes,
        "params": None,
        "seed": seed,
    }
    from hoidata.objects.template import save_template

    with _staged_folder(out_dir, name) as stage:
        mesh_asset.write_obj(stage / visual_file, repaired.vertices, repaired.faces)
        for file, (v, f) in zip(collision_files, decomposition.parts, strict=True):
            mesh_asset.write_obj(stage / file, v, f)
        _write_text(stage / f"{name}.xml", xml)
        model = _check_compiles(stage / f"{name}.xml")
        meta["bodies"], meta["joints"] = _body_summary(model)
        save_template(stage / TEMPLATE_FILE, template)
        _write_json(stage / META_FILE, meta)
    return load_object(out_dir / name)


def _build_procedural(
    kind: str,
    out_dir: Path,
    name: str,
    mass_kg: float | None,
    template_points: int,
    seed: int,
    params: Mapping[str, float] | None,
    randomize: bool,
) -> ObjectAsset:
    from hoidata.objects.procedural import MAKERS, sample_params

    overrides = dict(params or {})
    if mass_kg is not None:
        overrides[MASS_FIELD[kind]] = float(mass_kg)
    p = sample_params(kind, np.random.default_rng(seed) if randomize else None, **overrides)
    ranges = param_ranges(kind)
    warnings = [
        f"{kind} parameter {key}={value:g} is outside its randomization range "
        f"{ranges[key][0]:g}-{ranges[key][1]:g}"
        for key, value in overrides.items()
        if not ranges[key][0] <= value <= ranges[key][1]
    ]
    obj = MAKERS[kind](p, name=name)
    template = _template(obj.vertices, obj.faces, template_points, seed)
    xml = obj.xml
    model = obj.spec.compile()
    com, inertia = _root_inertia(model)
    lo, hi = obj.vertices.min(axis=0), obj.vertices.max(axis=0)
    bodies, joints = _body_summary(model)
    meta = {
        "format_version": FORMAT_VERSION,
        "name": name,
        "kind": kind,
        "source": f"procedural:{kind}",
        "mass_kg": float(sum(b["mass_kg"] for b in bodies)),
        "density_kg_m3": None,
        "com_m": com.tolist(),
        "inertia_kg_m2": inertia.tolist(),
        "bbox_min_m": lo.tolist(),
        "bbox_max_m": hi.tolist(),
        "rest_height_m": obj.rest_height_m,
        "num_collision_parts": int(np.sum(model.geom_group == mesh_asset.COLLISION_GROUP)),
        "collision_method": "primitives",
        "template": {"file": TEMPLATE_FILE, "num_points": template_points, "seed": seed},
        "files": {"mjcf": f"{name}.xml", "visual": None, "collision": []},
        "repairs": [],
        "warnings": warnings,
        "notes": [],
        "params": dataclasses.asdict(p),
        "param_ranges": {k: list(v) for k, v in param_ranges(kind).items()},
        "randomized": randomize,
        "seed": seed,
        "bodies": bodies,
        "joints": joints,
    }
    from hoidata.objects.template import save_template

    with _staged_folder(out_dir, name) as stage:
        _write_text(stage / f"{name}.xml", xml)
        _check_compiles(stage / f"{name}.xml")
        save_template(stage / TEMPLATE_FILE, template)
        _write_json(stage / META_FILE, meta)
    return load_object(out_dir / name)


_NAMED_LISTS = (
    "bodies",
    "joints",
    "geoms",
    "sites",
    "frames",
    "cameras",
    "lights",
    "meshes",
    "materials",
    "textures",
    "excludes",
    "pairs",
)
_REFERENCES = {"geoms": ("meshname", "material"), "excludes": ("bodyname1", "bodyname2")}


def _strip_prefix(spec: mujoco.MjSpec, prefix: str) -> None:
    """Drop a temporary attach prefix from the names of an attached object and from
    the references between them (geom -> mesh/material, contact exclusions)."""
    for attr in _NAMED_LISTS:
        for element in getattr(spec, attr, ()):
            if element.name.startswith(prefix):
                element.name = element.name[len(prefix) :]
            for ref in _REFERENCES.get(attr, ()):
                value = getattr(element, ref)
                if value.startswith(prefix):
                    setattr(element, ref, value[len(prefix) :])


def attach_to_scene(
    spec: mujoco.MjSpec,
    asset: ObjectAsset | str | Path,
    pos: Sequence[float] = (0.0, 0.0, 0.0),
    quat: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
    *,
    prefix: str = "",
    mocap: bool = False,
) -> mujoco.MjsBody:
    """Add an object asset into `spec` (e.g. the robot's, `hoidata.robot.robot_spec`) at
    `pos` (world, m) and `quat` (wxyz). Returns the object's root body in `spec`, named
    `prefix + asset.name`; its free joint is `prefix + <name>_root`. `prefix` tells two
    copies of one object apart. With `mocap=True` the free joint is dropped and the root
    body is a mocap body (driven by `data.mocap_pos/quat`).
    """
    if not isinstance(asset, ObjectAsset):
        asset = load_object(asset)
    pos = np.asarray(pos, dtype=np.float64)
    quat = np.asarray(quat, dtype=np.float64)
    if pos.shape != (3,) or not np.isfinite(pos).all():
        raise ConfigError(f"pos must be 3 finite numbers (m), got {pos.tolist()}")
    if quat.shape != (4,) or not np.isfinite(quat).all() or np.linalg.norm(quat) < 1e-9:
        raise ConfigError(f"quat must be a non-zero wxyz quaternion, got {quat.tolist()}")
    root_name = prefix + asset.name
    if spec.body(root_name) is not None:
        raise ConfigError(f"the scene already has a body '{root_name}'; pass a different prefix")
    child = asset.spec()
    root = child.body(asset.name)
    if root is None:
        raise MeshError(f"the MJCF has no body '{asset.name}'", path=asset.xml_path)
    if mocap:
        for joint in list(root.joints):
            if joint.type == mujoco.mjtJoint.mjJNT_FREE:
                child.delete(joint)
        root.mocap = True
    frame = spec.worldbody.add_frame(pos=pos.tolist(), quat=(quat / np.linalg.norm(quat)).tolist())
    if prefix:
        spec.attach(child, frame=frame, prefix=prefix)
    else:
        # MuJoCo warns on an empty attach prefix; the object's names carry its name and
        # are unique already: attach under a temporary prefix, then drop it.
        temporary = f"vaic{uuid.uuid4().hex[:8]}:"
        spec.attach(child, frame=frame, prefix=temporary)
        _strip_prefix(spec, temporary)
    body = spec.body(root_name)
    if body is None:  # pragma: no cover - attach always adds the root body
        raise MeshError(f"could not attach '{asset.name}' to the scene", path=asset.xml_path)
    return body


def scene_with_object(
    asset: ObjectAsset | str | Path,
    pos: Sequence[float] | None = None,
    quat: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
    *,
    robot=None,
    floor: bool = True,
    mocap: bool = False,
) -> mujoco.MjSpec:
    """The robot's MjSpec (`robot`: a `hoidata.robot.RobotSource`, default the G1) with
    a floor and the object, by default 1 m in front of the robot resting on the floor."""
    from hoidata.robot import RobotSource, robot_spec

    if not isinstance(asset, ObjectAsset):
        asset = load_object(asset)
    spec = robot_spec(robot if robot is not None else RobotSource())
    if floor:
        add_floor(spec)
    if pos is None:
        pos = (1.0, 0.0, asset.rest_height_m + 0.002)
    attach_to_scene(spec, asset, pos, quat, mocap=mocap)
    return spec
