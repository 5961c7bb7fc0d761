"""Reader of generic joint-position files (`.npy` / `.npz`) described by a skeleton spec.

A generic clip is a (T, J, 3) array of joint positions plus, in an `.npz`, optional
object arrays. Everything the array itself does not say (joint names, frame rate, up
axis, length unit, which joint plays which role, the object's name and quaternion
order) comes from a skeleton spec file (YAML or JSON, see docs/skeleton_spec.md):

    joint_names: [Pelvis, L_Hip, ...]
    fps: 30
    up_axis: y
    units: cm
    roles: {pelvis: Pelvis, left_hip: L_Hip, ...}
    object: {name: largebox, quat_order: xyzw}

The reader converts everything to vaic's world: z up, metres, quaternions wxyz.
"""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hoidata.clip import MAX_HEIGHT_M, MIN_HEIGHT_M, REQUIRED_ROLES, ROLES, HOIClip, ObjectTrack
from hoidata.errors import ClipError
from hoidata.frames import UNIT_SCALE_M, UP_AXES, points_to_world, unit_scale, up_axis_rotation
from hoidata.rotations import mat_to_quat, quat_conj, quat_mul, xyzw_to_wxyz

#: Quaternion component orders an object track may be stored in.
QUAT_ORDERS: tuple[str, ...] = ("wxyz", "xyzw")
#: Keys of a spec's top level; the first five are required.
SPEC_KEYS: tuple[str, ...] = (
    "joint_names",
    "fps",
    "up_axis",
    "units",
    "roles",
    "joints_key",
    "subject",
    "subject_height_m",
    "object",
)
REQUIRED_SPEC_KEYS: tuple[str, ...] = SPEC_KEYS[:5]
#: Keys of a spec's `object` section; only `name` is required.
OBJECT_SPEC_KEYS: tuple[str, ...] = ("name", "pos_key", "quat_key", "quat_order")


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """Where an `.npz` keeps one object's track, and how."""

    name: str
    """Object name (finds the mesh `<name>.obj`), e.g. 'largebox'."""
    pos_key: str = "object_pos"
    """npz key of the (T, 3) object positions, in the spec's units and axes."""
    quat_key: str = "object_quat"
    """npz key of the (T, 4) object orientations, in the spec's axes."""
    quat_order: str = "wxyz"
    """Component order of the stored quaternions: 'wxyz' (scalar first) or 'xyzw'."""


@dataclasses.dataclass(frozen=True)
class SkeletonSpec:
    """What a generic joint-position file does not say about itself.

    Validated when built: a spec that exists is consistent (roles cover REQUIRED_ROLES
    and name listed joints, units and up axis are known, joint names are unique).
    """

    joint_names: tuple[str, ...]
    """Names of the J joints, in the order of the array's second axis."""
    fps: float
    """Frame rate of the file in frames per second (> 0)."""
    up_axis: str
    """The source's up axis: 'z' or 'y' (see hoidata.frames.UP_AXES)."""
    units: str
    """The source's length unit: 'm', 'cm', 'mm' or 'in' (hoidata.frames.UNIT_SCALE_M)."""
    roles: Mapping[str, str]
    """Role (hoidata.clip.ROLES) -> joint name; must cover hoidata.clip.REQUIRED_ROLES."""
    joints_key: str = "joint_pos"
    """npz key of the (T, J, 3) joint positions (unused for `.npy` files)."""
    subject: str | None = None
    """Subject identifier, used to look the body height up in height_dict.pkl."""
    subject_height_m: float | None = None
    """Body height of the subject in metres, if known."""
    object: ObjectSpec | None = None
    """The object tracked in the `.npz`, if any."""
    source: str | None = None
    """The spec file this spec was read from (named in error messages)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        object.__setattr__(self, "roles", dict(self.roles))
        validate_spec(self)


def _spec_error(spec_path: str | Path | None, field: str | None, message: str) -> ClipError:
    return ClipError(message, path=spec_path, field=field)


def validate_spec(spec: SkeletonSpec) -> None:
    """Check a spec's values; ClipError naming the spec file and the field otherwise."""
    src = spec.source
    if not spec.joint_names:
        raise _spec_error(src, "joint_names", "expected at least one joint name")
    dup = sorted({n for n in spec.joint_names if spec.joint_names.count(n) > 1})
    if dup:
        raise _spec_error(
            src, "joint_names", f"joint names must be unique; repeated: {', '.join(dup)}"
        )
    if not math.isfinite(spec.fps) or spec.fps <= 0:
        raise _spec_error(src, "fps", f"expected a positive frame rate, got {spec.fps!r}")
    if spec.up_axis not in UP_AXES:
        raise _spec_error(
            src, "up_axis", f"unknown up axis '{spec.up_axis}'; valid up axes: {', '.join(UP_AXES)}"
        )
    if spec.units not in UNIT_SCALE_M:
        raise _spec_error(
            src,
            "units",
            f"unknown length unit '{spec.units}'; valid units: {', '.join(UNIT_SCALE_M)}",
        )
    _validate_roles(spec)
    if spec.subject_height_m is not None and not (
        MIN_HEIGHT_M <= spec.subject_height_m <= MAX_HEIGHT_M
    ):
        raise _spec_error(
            src,
            "subject_height_m",
            f"expected a body height in metres within [{MIN_HEIGHT_M}, {MAX_HEIGHT_M}], "
            f"got {spec.subject_height_m}",
        )
    if spec.object is not None:
        _validate_object_spec(spec.object, src)


def _validate_roles(spec: SkeletonSpec) -> None:
    src = spec.source
    for role, joint in spec.roles.items():
        if role not in ROLES:
            raise _spec_error(
                src, f"roles.{role}", f"unknown role '{role}'; valid roles: {', '.join(ROLES)}"
            )
        if joint not in spec.joint_names:
            raise _spec_error(
                src,
                f"roles.{role}",
                f"names joint '{joint}', which is not in joint_names; joints: "
                f"{', '.join(spec.joint_names)}",
            )
    missing = [r for r in REQUIRED_ROLES if r not in spec.roles]
    if missing:
        raise _spec_error(src, "roles", f"the spec must map roles {', '.join(missing)} to joints")


def _validate_object_spec(obj: ObjectSpec, src: str | None) -> None:
    if not obj.name:
        raise _spec_error(src, "object.name", "expected a non-empty object name")
    if obj.quat_order not in QUAT_ORDERS:
        raise _spec_error(
            src,
            "object.quat_order",
            f"unknown quaternion order '{obj.quat_order}'; valid orders: {', '.join(QUAT_ORDERS)}",
        )
    if obj.pos_key == obj.quat_key:
        raise _spec_error(src, "object.quat_key", f"pos_key and quat_key are both '{obj.pos_key}'")


# -- reading the spec file -------------------------------------------------------------


def _type_name(value: Any) -> str:
    return "null" if value is None else type(value).__name__


def _get_str(raw: Mapping[str, Any], key: str, src: Path, field: str) -> str:
    value = raw[key]
    if not isinstance(value, str):
        raise _spec_error(
            src, field, f"expected a string, got {_type_name(value)} {value!r} (quote it in YAML)"
        )
    return value


def _get_number(raw: Mapping[str, Any], key: str, src: Path) -> float:
    value = raw[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _spec_error(src, key, f"expected a number, got {_type_name(value)} {value!r}")
    return float(value)


def _get_joint_names(raw: Mapping[str, Any], src: Path) -> tuple[str, ...]:
    value = raw["joint_names"]
    if not isinstance(value, list):
        raise _spec_error(src, "joint_names", f"expected a list of names, got {_type_name(value)}")
    for k, name in enumerate(value):
        if not isinstance(name, str):
            raise _spec_error(
                src,
                f"joint_names[{k}]",
                f"expected a string, got {_type_name(name)} {name!r} (quote it in YAML)",
            )
    return tuple(value)


def _get_roles(raw: Mapping[str, Any], src: Path) -> dict[str, str]:
    value = raw["roles"]
    if not isinstance(value, dict):
        raise _spec_error(
            src, "roles", f"expected a mapping of role -> joint name, got {_type_name(value)}"
        )
    roles: dict[str, str] = {}
    for role in value:
        if not isinstance(role, str):
            raise _spec_error(src, "roles", f"expected role names as keys, got {role!r}")
        roles[role] = _get_str(value, role, src, f"roles.{role}")
    return roles


def _check_keys(raw: Mapping[str, Any], valid: tuple[str, ...], src: Path, prefix: str) -> None:
    unknown = [str(k) for k in raw if k not in valid]
    if unknown:
        raise _spec_error(
            src,
            f"{prefix}{unknown[0]}",
            f"unknown key(s) {', '.join(repr(k) for k in unknown)}; valid keys: {', '.join(valid)}",
        )


def _get_object(raw: Mapping[str, Any], src: Path) -> ObjectSpec | None:
    value = raw.get("object")
    if value is None:
        return None
    if not isinstance(value, dict):
        raise _spec_error(
            src, "object", f"expected a mapping with a 'name', got {_type_name(value)} {value!r}"
        )
    _check_keys(value, OBJECT_SPEC_KEYS, src, "object.")
    if "name" not in value:
        raise _spec_error(src, "object.name", "missing required field (the object's name)")
    fields = {k: _get_str(value, k, src, f"object.{k}") for k in OBJECT_SPEC_KEYS if k in value}
    return ObjectSpec(**fields)


def _load_spec_mapping(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ClipError("skeleton spec file not found", path=path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ClipError(f"cannot read the skeleton spec: {exc}", path=path) from None
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            raw = yaml.safe_load(text)
        else:
            raw = json.loads(text)
    except (yaml.YAMLError, json.JSONDecodeError) as exc:
        msg = " ".join(str(exc).split())
        raise ClipError(f"not a valid YAML/JSON skeleton spec: {msg}", path=path) from None
    if raw is None:
        raise ClipError("the skeleton spec is empty; see docs/skeleton_spec.md", path=path)
    if not isinstance(raw, dict):
        raise ClipError(
            f"expected a mapping of spec fields at the top level, got {_type_name(raw)}", path=path
        )
    return raw


def read_skeleton_spec(path: str | Path) -> SkeletonSpec:
    """Read and validate a skeleton spec (YAML for .yaml/.yml, JSON otherwise)."""
    path = Path(path)
    raw = _load_spec_mapping(path)
    _check_keys(raw, SPEC_KEYS, path, "")
    for key in REQUIRED_SPEC_KEYS:
        if key not in raw:
            raise _spec_error(
                path, key, f"missing required field (required: {', '.join(REQUIRED_SPEC_KEYS)})"
            )
    subject = None if raw.get("subject") is None else _get_str(raw, "subject", path, "subject")
    height = raw.get("subject_height_m")
    joints_key = _get_str(raw, "joints_key", path, "joints_key") if "joints_key" in raw else None
    return SkeletonSpec(
        joint_names=_get_joint_names(raw, path),
        fps=_get_number(raw, "fps", path),
        up_axis=_get_str(raw, "up_axis", path, "up_axis"),
        units=_get_str(raw, "units", path, "units"),
        roles=_get_roles(raw, path),
        joints_key="joint_pos" if joints_key is None else joints_key,
        subject=subject,
        subject_height_m=None if height is None else _get_number(raw, "subject_height_m", path),
        object=_get_object(raw, path),
        source=str(path),
    )


# -- reading the arrays ----------------------------------------------------------------


def _unreadable(path: Path, exc: BaseException) -> ClipError:
    msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return ClipError(f"not a readable .npy/.npz file (truncated or corrupt?): {msg}", path=path)


_LOAD_ERRORS = (zipfile.BadZipFile, zlib.error, ValueError, EOFError, OSError, KeyError)


@dataclasses.dataclass(frozen=True)
class _Loaded:
    """The arrays read from one file."""

    arrays: dict[str, np.ndarray]
    """Key -> array; an .npy's single array is under the spec's joints_key."""
    archive_keys: tuple[str, ...] | None
    """Every key of an .npz (for error messages); None for an .npy."""


def _load_arrays(path: Path, keys: tuple[str, ...]) -> _Loaded:
    """The arrays under `keys` of an .npz (absent keys left out), or an .npy's array under
    keys[0]. Never unpickles; a truncated or corrupt file gives a ClipError."""
    try:
        loaded = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise ClipError("file not found", path=path) from None
    except _LOAD_ERRORS as exc:
        raise _unreadable(path, exc) from None
    if isinstance(loaded, np.ndarray):
        return _Loaded({keys[0]: loaded}, None)
    with loaded as archive:
        available = tuple(sorted(archive.files))
        try:
            arrays = {k: np.asarray(archive[k]) for k in keys if k in available}
        except _LOAD_ERRORS as exc:
            raise _unreadable(path, exc) from None
    return _Loaded(arrays, available)


def _as_float(arr: np.ndarray, path: Path, field: str) -> np.ndarray:
    if arr.dtype.kind not in "iuf":
        raise ClipError(
            f"expected a real-valued numeric array, got dtype {arr.dtype}", path=path, field=field
        )
    return np.asarray(arr, dtype=np.float64)


def _shape_str(shape: tuple[int | str, ...]) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _check_shape(
    arr: np.ndarray, expected: tuple[int | str, ...], path: Path, field: str, hint: str = ""
) -> None:
    ok = arr.ndim == len(expected) and all(
        isinstance(e, str) or e == s for e, s in zip(expected, arr.shape, strict=True)
    )
    if not ok:
        raise ClipError(
            f"expected shape {_shape_str(expected)}, got {_shape_str(arr.shape)}{hint}",
            path=path,
            field=field,
        )


def _require_key(loaded: _Loaded, key: str, path: Path, what: str) -> np.ndarray:
    if key in loaded.arrays:
        return loaded.arrays[key]
    keys = ", ".join(loaded.archive_keys or ()) or "none"
    raise ClipError(
        f"the archive holds no {what} under '{key}'; its keys: {keys}", path=path, field=key
    )


def _quats_to_world(quat: np.ndarray, order: str, up_axis: str) -> np.ndarray:
    """(T, 4) source quaternions of the given order -> world wxyz (q_w = a * q * a^-1)."""
    q_wxyz = xyzw_to_wxyz(quat) if order == "xyzw" else np.array(quat, dtype=np.float64)
    if up_axis == "z":
        return np.ascontiguousarray(q_wxyz, dtype=np.float64)
    a = mat_to_quat(up_axis_rotation(up_axis))
    return np.ascontiguousarray(quat_mul(quat_mul(a, q_wxyz), quat_conj(a)))


def _read_object(
    loaded: _Loaded, obj: ObjectSpec, t: int, path: Path, up_axis: str, units: str
) -> ObjectTrack:
    pos = _as_float(_require_key(loaded, obj.pos_key, path, "object positions"), path, obj.pos_key)
    quat = _as_float(
        _require_key(loaded, obj.quat_key, path, "object orientations"), path, obj.quat_key
    )
    hint = f" (one row per frame of the {t}-frame joint positions)"
    _check_shape(pos, (t, 3), path, obj.pos_key, hint)
    _check_shape(quat, (t, 4), path, obj.quat_key, hint)
    return ObjectTrack(
        name=obj.name,
        pos_w=np.ascontiguousarray(points_to_world(pos, up_axis=up_axis, unit=units)),
        quat_wxyz=_quats_to_world(quat, obj.quat_order, up_axis),
    )


def read_generic(
    path: str | Path,
    spec: SkeletonSpec,
    *,
    units: str | None = None,
    up_axis: str | None = None,
    fps: float | None = None,
) -> HOIClip:
    """Read a generic `.npy` / `.npz` clip described by `spec` into a validated HOIClip.

    `units`, `up_axis` and `fps` override the spec's. Joint and object positions are
    converted to z up and metres, object orientations to world wxyz quaternions. No
    object mesh is attached (hoidata.readers.attach_meshes does that).
    """
    path = Path(path)
    units = units or spec.units
    up_axis = up_axis or spec.up_axis
    unit_scale(units)  # ConfigError listing the valid units
    up_axis_rotation(up_axis)  # ConfigError listing the valid up axes
    keys = (spec.joints_key,) + (
        () if spec.object is None else (spec.object.pos_key, spec.object.quat_key)
    )
    loaded = _load_arrays(path, keys)
    if loaded.archive_keys is None and spec.object is not None:
        raise ClipError(
            f"the spec declares object '{spec.object.name}' but a .npy file holds only joint "
            "positions; store the joints and the object's arrays in one .npz",
            path=path,
        )
    field = spec.joints_key if loaded.archive_keys is not None else "joint_pos"
    joints = _as_float(_require_key(loaded, spec.joints_key, path, "joint positions"), path, field)
    hint = f" (T frames, one entry per spec joint name ({len(spec.joint_names)}), x y z)"
    _check_shape(joints, ("T", len(spec.joint_names), 3), path, field, hint)
    t = joints.shape[0]
    objects = ()
    if spec.object is not None:
        objects = (_read_object(loaded, spec.object, t, path, up_axis, units),)
    return HOIClip(
        name=path.stem,
        fps=float(spec.fps if fps is None else fps),
        joint_names=spec.joint_names,
        joint_pos_w=np.ascontiguousarray(points_to_world(joints, up_axis=up_axis, unit=units)),
        roles=dict(spec.roles),
        objects=objects,
        subject=spec.subject,
        subject_height_m=spec.subject_height_m,
        source=str(path),
        source_format="generic",
    )
