"""The typed, validated human-object interaction clip every reader produces.

Conventions (docs/conventions.md): world frame z up, floor at z = 0, metres, seconds,
quaternions wxyz. A clip is validated when it is built (`HOIClip.__post_init__`), so a
clip that exists is a clip that is sound.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from hoidata.errors import ClipError
from hoidata.limits import FPS_RANGE, fps_ok

#: Semantic roles a skeleton maps onto its joints. The retargeter reads joints by role,
#: never by a source's own names.
REQUIRED_ROLES: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_toe",
    "right_toe",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "head",
)
#: Roles a skeleton may map as well: a joint on each hand beyond the wrist (the base of
#: the middle finger, say) lets the retargeter orient the robot's hands on the object.
OPTIONAL_ROLES: tuple[str, ...] = ("left_hand", "right_hand", "neck", "spine")
ROLES: tuple[str, ...] = REQUIRED_ROLES + OPTIONAL_ROLES

#: Quaternions whose norm differs from 1 by more than this are normalized with a warning.
QUAT_NORM_TOLERANCE = 1e-3
#: Plausible body heights in metres; outside it the units are probably wrong.
MIN_HEIGHT_M = 0.5
MAX_POSITION_M = 1e4
"""Farthest a joint may be from the origin, metres (a capture volume is tens of metres)."""
MAX_HEIGHT_M = 2.6


class ClipWarning(UserWarning):
    """Something in a clip was repaired at load (e.g. quaternions normalized)."""


@dataclasses.dataclass(frozen=True)
class ObjectTrack:
    """One rigid object's trajectory and shape."""

    name: str
    """Stable object name (e.g. 'largebox')."""
    pos_w: np.ndarray
    """(T, 3) position of the object frame in the world, metres."""
    quat_wxyz: np.ndarray
    """(T, 4) orientation of the object frame in the world, unit quaternions wxyz."""
    mesh_vertices: np.ndarray | None = None
    """(V, 3) mesh vertices in the object's own frame, metres; None if not yet attached."""
    mesh_faces: np.ndarray | None = None
    """(F, 3) triangle vertex indices."""
    mesh_path: str | None = None
    """File the mesh was read from, if any."""

    def with_mesh(self, vertices: np.ndarray, faces: np.ndarray, path: str | None) -> ObjectTrack:
        return dataclasses.replace(self, mesh_vertices=vertices, mesh_faces=faces, mesh_path=path)

    @property
    def has_mesh(self) -> bool:
        return self.mesh_vertices is not None and self.mesh_faces is not None


@dataclasses.dataclass(frozen=True)
class HOIClip:
    """A human handling objects: joint positions over time plus object tracks."""

    name: str
    """Clip name, used for output file names (e.g. 'sub3_largebox_003')."""
    fps: float
    """Frame rate in frames per second."""
    joint_names: tuple[str, ...]
    """Names of the J human joints, in the order of `joint_pos_w`."""
    joint_pos_w: np.ndarray
    """(T, J, 3) human joint positions in the world frame, metres."""
    roles: Mapping[str, str]
    """Semantic role (see ROLES) -> joint name. Every REQUIRED_ROLES entry is present."""
    objects: tuple[ObjectTrack, ...] = ()
    """The objects of the interaction, each with a (T, ...) track."""
    subject: str | None = None
    """Subject identifier, e.g. 'sub3', used to look up the body height."""
    subject_height_m: float | None = None
    """Body height of the subject in metres, if known."""
    source: str = ""
    """The file the clip was read from."""
    source_format: str = ""
    """Reader that produced the clip: 'omomo', 'generic', 'bvh'."""

    def __post_init__(self) -> None:
        validate(self)

    # -- accessors ---------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        return int(self.joint_pos_w.shape[0])

    @property
    def duration_s(self) -> float:
        return (self.num_frames - 1) / self.fps

    def joint_index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise ClipError(
                f"no joint named '{name}'; the clip has: {', '.join(self.joint_names)}",
                path=self.source or None,
                field="joint_names",
            ) from None

    def role_pos_w(self, role: str) -> np.ndarray:
        """(T, 3) world positions of the joint that plays `role`."""
        if role not in self.roles:
            raise ClipError(
                f"the skeleton maps no joint to role '{role}'; mapped roles: {', '.join(sorted(self.roles))}",
                path=self.source or None,
                field="roles",
            )
        return self.joint_pos_w[:, self.joint_index(self.roles[role])]

    def has_role(self, role: str) -> bool:
        return role in self.roles

    @property
    def object(self) -> ObjectTrack | None:
        """The first object, or None for a clip without objects."""
        return self.objects[0] if self.objects else None

    def estimated_height_m(self) -> float:
        """Body height estimated from the skeleton's bone lengths, independent of pose:
        1.25 x (shin + thigh + pelvis-to-shoulders + shoulders-to-head), median over frames
        and mean of both sides. The factor covers the foot, the hip offset and the skull
        above the head joint (1.91 m for OMOMO's sub3, whose recorded height is 1.94 m)."""

        def bone(a: str, b: str) -> float:
            return float(
                np.median(np.linalg.norm(self.role_pos_w(a) - self.role_pos_w(b), axis=-1))
            )

        legs = 0.5 * sum(
            bone(f"{side}_ankle", f"{side}_knee") + bone(f"{side}_knee", f"{side}_hip")
            for side in ("left", "right")
        )
        shoulders = 0.5 * (self.role_pos_w("left_shoulder") + self.role_pos_w("right_shoulder"))
        trunk = float(np.median(np.linalg.norm(shoulders - self.role_pos_w("pelvis"), axis=-1)))
        neck = float(np.median(np.linalg.norm(self.role_pos_w("head") - shoulders, axis=-1)))
        return 1.25 * (legs + trunk + neck)

    def replace(self, **changes) -> HOIClip:
        return dataclasses.replace(self, **changes)


def _fail(clip: HOIClip, field: str, message: str) -> ClipError:
    return ClipError(message, path=clip.source or None, field=field)


def validate(clip: HOIClip) -> None:
    """Check a clip; raise ClipError naming the file and field at the first problem.

    Repairs (in place, since arrays are owned by the clip): quaternions are normalized,
    with a ClipWarning when any was off by more than QUAT_NORM_TOLERANCE.
    """
    if not fps_ok(clip.fps):
        lo, hi = FPS_RANGE
        raise _fail(clip, "fps", f"expected a frame rate in [{lo:g}, {hi:g}] fps, got {clip.fps!r}")
    pos = clip.joint_pos_w
    if not isinstance(pos, np.ndarray) or pos.ndim != 3 or pos.shape[-1] != 3:
        shape = getattr(pos, "shape", type(pos).__name__)
        raise _fail(clip, "joint_pos_w", f"expected an array of shape (T, J, 3), got {shape}")
    t, j, _ = pos.shape
    if t < 2:
        raise _fail(clip, "joint_pos_w", f"expected at least 2 frames, got {t}")
    if len(clip.joint_names) != j:
        raise _fail(
            clip,
            "joint_names",
            f"expected {j} names (one per joint of joint_pos_w), got {len(clip.joint_names)}",
        )
    if len(set(clip.joint_names)) != len(clip.joint_names):
        dup = sorted({n for n in clip.joint_names if clip.joint_names.count(n) > 1})
        raise _fail(clip, "joint_names", f"joint names must be unique; repeated: {', '.join(dup)}")
    _check_finite(clip, "joint_pos_w", pos)
    reach = float(np.abs(pos).max()) if pos.size else 0.0
    if reach > MAX_POSITION_M:
        raise _fail(
            clip,
            "joint_pos_w",
            f"joint positions reach {reach:.3g} m from the origin (at most {MAX_POSITION_M:g} m "
            "is read): a wrong unit or corrupt values, not a capture",
        )
    missing = [r for r in REQUIRED_ROLES if r not in clip.roles]
    if missing:
        raise _fail(clip, "roles", f"the skeleton must map roles {', '.join(missing)} to joints")
    for role, joint in clip.roles.items():
        if role not in ROLES:
            raise _fail(clip, "roles", f"unknown role '{role}'; valid roles: {', '.join(ROLES)}")
        if joint not in clip.joint_names:
            raise _fail(
                clip,
                f"roles.{role}",
                f"names joint '{joint}', which the clip does not have; joints: {', '.join(clip.joint_names)}",
            )
    for k, obj in enumerate(clip.objects):
        _validate_object(clip, k, obj, t)
    if clip.subject_height_m is not None and not (
        MIN_HEIGHT_M <= clip.subject_height_m <= MAX_HEIGHT_M
    ):
        raise _fail(
            clip,
            "subject_height_m",
            f"expected a body height in metres within [{MIN_HEIGHT_M}, {MAX_HEIGHT_M}], got {clip.subject_height_m}",
        )
    _check_units(clip)


def _check_finite(clip: HOIClip, field: str, arr: np.ndarray) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        frames = np.unique(np.nonzero(bad.reshape(arr.shape[0], -1).any(axis=1))[0])
        shown = ", ".join(str(f) for f in frames[:10]) + (" ..." if len(frames) > 10 else "")
        raise _fail(
            clip,
            field,
            f"expected finite values; {len(frames)} frame(s) hold NaN or inf (frames {shown})",
        )


def _validate_object(clip: HOIClip, k: int, obj: ObjectTrack, t: int) -> None:
    base = f"objects[{k}]"
    if not obj.name:
        raise _fail(clip, f"{base}.name", "expected a non-empty object name")
    if not isinstance(obj.pos_w, np.ndarray) or obj.pos_w.shape != (t, 3):
        raise _fail(
            clip,
            f"{base}.pos_w",
            f"expected shape ({t}, 3), got {getattr(obj.pos_w, 'shape', None)}",
        )
    if not isinstance(obj.quat_wxyz, np.ndarray) or obj.quat_wxyz.shape != (t, 4):
        raise _fail(
            clip,
            f"{base}.quat_wxyz",
            f"expected shape ({t}, 4), got {getattr(obj.quat_wxyz, 'shape', None)}",
        )
    _check_finite(clip, f"{base}.pos_w", obj.pos_w)
    _check_finite(clip, f"{base}.quat_wxyz", obj.quat_wxyz)
    norms = np.linalg.norm(obj.quat_wxyz, axis=-1)
    if (norms < 1e-6).any():
        frame = int(np.argmax(norms < 1e-6))
        raise _fail(clip, f"{base}.quat_wxyz", f"expected unit quaternions; frame {frame} is zero")
    worst = float(np.max(np.abs(norms - 1.0)))
    if worst > QUAT_NORM_TOLERANCE:
        warnings.warn(
            f"{clip.source or clip.name}: {base}.quat_wxyz: quaternion norms deviate from 1 by up "
            f"to {worst:.3g}; normalized",
            ClipWarning,
            stacklevel=4,
        )
    if obj.quat_wxyz.flags.writeable:
        np.divide(obj.quat_wxyz, norms[:, None], out=obj.quat_wxyz)
    if obj.has_mesh:
        v, f = obj.mesh_vertices, obj.mesh_faces
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
            raise _fail(clip, f"{base}.mesh_vertices", f"expected (V >= 4, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
            raise _fail(clip, f"{base}.mesh_faces", f"expected (F >= 4, 3), got {f.shape}")
        if not np.isfinite(v).all():
            raise _fail(clip, f"{base}.mesh_vertices", "expected finite vertices")
        if f.min() < 0 or f.max() >= len(v):
            raise _fail(clip, f"{base}.mesh_faces", f"face indices must lie in [0, {len(v) - 1}]")


def _check_units(clip: HOIClip) -> None:
    height = clip.estimated_height_m()
    if MIN_HEIGHT_M <= height <= MAX_HEIGHT_M:
        return
    hint = ""
    for unit, symbol, factor in (
        ("centimetres", "cm", 100.0),
        ("millimetres", "mm", 1000.0),
        ("inches", "in", 39.37),
    ):
        if MIN_HEIGHT_M <= height / factor <= MAX_HEIGHT_M:
            hint = (
                f"; it looks {height / factor:.2f} m tall if its unit is {unit}: set the input's "
                f"unit to '{symbol}' (the spec's 'units', or --units for BVH and generic files)"
            )
            break
    raise _fail(
        clip,
        "joint_pos_w",
        f"the skeleton is {height:.3g} units tall (head over feet), not a plausible human height "
        f"in metres ({MIN_HEIGHT_M}-{MAX_HEIGHT_M}){hint}",
    )


def find_upward(start: Path, filename: str, levels: int = 3) -> Path | None:
    """The first `filename` in `start`'s folder or up to `levels` folders above it."""
    folder = start if start.is_dir() else start.parent
    for _ in range(levels + 1):
        candidate = folder / filename
        if candidate.is_file():
            return candidate
        if folder.parent == folder:
            break
        folder = folder.parent
    return None
