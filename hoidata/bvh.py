"""Reader of BVH motion capture files: a parser, forward kinematics and role matching.

A BVH file has a HIERARCHY block (ROOT / JOINT / End Site with OFFSET and CHANNELS) and
a MOTION block (`Frames:`, `Frame Time:` and one line of channel values per frame).
Conventions of this reader:

- A joint's local translation is its OFFSET, with each position channel it has
  (Xposition, ...) replacing that component of the offset; usually only the root has
  position channels and its offset is zero.
- Rotation channels are Euler angles in degrees, applied in the order they are listed
  (intrinsic): for `CHANNELS 3 Zrotation Yrotation Xrotation`, R = Rz @ Ry @ Rx.
- World: R_w[j] = R_w[parent] @ R_local[j], p_w[j] = p_w[parent] + R_w[parent] @ t_local[j].
- End Sites are not joints (they carry no channels); they only help guess the units.

BVH carries only the human, so clips read here have no objects.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from hoidata.clip import MAX_HEIGHT_M, MIN_HEIGHT_M, REQUIRED_ROLES, ROLES, HOIClip
from hoidata.errors import ClipError
from hoidata.frames import UNIT_SCALE_M, points_to_world, unit_scale, up_axis_rotation
from hoidata.generic import SkeletonSpec
from hoidata.limits import FPS_RANGE, MAX_BVH_DEPTH

POSITION_CHANNELS: tuple[str, ...] = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS: tuple[str, ...] = ("Xrotation", "Yrotation", "Zrotation")
CHANNEL_NAMES: tuple[str, ...] = POSITION_CHANNELS + ROTATION_CHANNELS
#: Units tried, in order, when guessing them from the skeleton's size ("auto").
AUTO_UNITS: tuple[str, ...] = ("m", "cm", "mm", "in")


@dataclasses.dataclass(frozen=True)
class BVHJoint:
    """One joint of a BVH hierarchy (End Sites are not joints)."""

    name: str
    """The joint's name as written after ROOT / JOINT."""
    parent: int
    """Index of the parent joint, -1 for the root."""
    offset: np.ndarray
    """(3,) OFFSET from the parent, in the file's units and axes."""
    channels: tuple[str, ...]
    """Channel names in the order of the motion columns (e.g. 'Zrotation')."""
    first_column: int
    """Column of the joint's first channel in the motion table."""


@dataclasses.dataclass(frozen=True)
class BVHFile:
    """A parsed BVH file, in the file's own units and axes."""

    joints: tuple[BVHJoint, ...]
    """Joints in file (depth-first) order; parents come before their children."""
    end_sites: tuple[tuple[int, np.ndarray], ...]
    """(parent joint index, (3,) offset) of each End Site."""
    frame_time_s: float
    """Seconds per frame (`Frame Time:`)."""
    motion: np.ndarray
    """(T, C) channel values, one column per channel; angles in degrees."""

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def num_channels(self) -> int:
        return sum(len(j.channels) for j in self.joints)


# -- parsing ---------------------------------------------------------------------------


@dataclasses.dataclass
class _Tokens:
    """A cursor over the whitespace-separated tokens of the HIERARCHY block."""

    items: list[tuple[str, int]]
    """(token, 1-based line number)."""
    path: Path
    last_line: int
    pos: int = 0

    def error(self, message: str, line: int | None = None) -> ClipError:
        return ClipError(f"line {line or self.line}: {message}", path=self.path, field="HIERARCHY")

    @property
    def line(self) -> int:
        return self.items[self.pos][1] if self.pos < len(self.items) else self.last_line

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def next(self, what: str) -> str:
        if self.pos >= len(self.items):
            raise self.error(f"the file ends inside the HIERARCHY block, expected {what}")
        token = self.items[self.pos][0]
        self.pos += 1
        return token

    def expect(self, literal: str) -> None:
        line = self.line
        token = self.next(f"'{literal}'")
        if token != literal:
            raise self.error(f"expected '{literal}', got '{token}'", line)

    def number(self, what: str) -> float:
        line = self.line
        token = self.next(what)
        try:
            return float(token)
        except ValueError:
            raise self.error(f"expected {what}, got '{token}' (not a number)", line) from None

    def rest_of_line(self, what: str) -> str:
        """The tokens left on the current line (a joint name may hold spaces), up to '{'."""
        line = self.line
        words = []
        while self.pos < len(self.items) and self.items[self.pos][1] == line:
            if self.items[self.pos][0] == "{":
                break
            words.append(self.items[self.pos][0])
            self.pos += 1
        if not words:
            raise self.error(f"expected {what}", line)
        return " ".join(words)


@dataclasses.dataclass
class _Hierarchy:
    joints: list[BVHJoint] = dataclasses.field(default_factory=list)
    end_sites: list[tuple[int, np.ndarray]] = dataclasses.field(default_factory=list)
    num_columns: int = 0


def _parse_offset(tok: _Tokens) -> np.ndarray:
    tok.expect("OFFSET")
    return np.array([tok.number(f"an OFFSET {axis} value") for axis in "xyz"])


def _parse_channels(tok: _Tokens) -> tuple[str, ...]:
    line = tok.line
    tok.expect("CHANNELS")
    count = tok.number("the number of channels")
    if not count.is_integer() or not 0 <= count <= 6:
        raise tok.error(f"expected a channel count from 0 to 6, got {count:g}", line)
    channels = []
    for _ in range(int(count)):
        line = tok.line
        name = tok.next("a channel name")
        if name not in CHANNEL_NAMES:
            raise tok.error(
                f"unknown channel '{name}'; valid channels: {', '.join(CHANNEL_NAMES)}", line
            )
        if name in channels:
            raise tok.error(f"channel '{name}' is listed twice", line)
        channels.append(name)
    return tuple(channels)


def _parse_end_site(tok: _Tokens, parent: int, tree: _Hierarchy) -> None:
    tok.expect("Site")
    tok.expect("{")
    tree.end_sites.append((parent, _parse_offset(tok)))
    tok.expect("}")


def _parse_joint(tok: _Tokens, parent: int, tree: _Hierarchy, depth: int = 0) -> None:
    """Parse one ROOT / JOINT block (its keyword already consumed) and its children."""
    if depth >= MAX_BVH_DEPTH:
        raise tok.error(
            f"the hierarchy nests joints more than {MAX_BVH_DEPTH} deep (a human skeleton is "
            "about 10): not a skeleton vaic reads"
        )
    name = tok.rest_of_line("a joint name")
    tok.expect("{")
    offset = _parse_offset(tok) if tok.peek() == "OFFSET" else np.zeros(3)
    channels = _parse_channels(tok) if tok.peek() == "CHANNELS" else ()
    index = len(tree.joints)
    tree.joints.append(BVHJoint(name, parent, offset, channels, tree.num_columns))
    tree.num_columns += len(channels)
    while True:
        line = tok.line
        token = tok.next(f"'}}' closing joint '{name}'")
        if token == "}":
            return
        if token == "JOINT":
            _parse_joint(tok, index, tree, depth + 1)
        elif token == "End":
            _parse_end_site(tok, index, tree)
        else:
            raise tok.error(
                f"expected JOINT, End Site or '}}' in joint '{name}', got '{token}'", line
            )


def _parse_hierarchy(lines: list[str], path: Path) -> tuple[_Hierarchy, int]:
    """The hierarchy and the index of the MOTION line."""
    motion_at = next((i for i, ln in enumerate(lines) if ln.strip() == "MOTION"), None)
    end = len(lines) if motion_at is None else motion_at
    items = [(t, i + 1) for i, ln in enumerate(lines[:end]) for t in ln.split()]
    tok = _Tokens(items, path, last_line=max(end, 1))
    tok.expect("HIERARCHY")
    tok.expect("ROOT")
    tree = _Hierarchy()
    _parse_joint(tok, -1, tree)
    if tok.peek() is not None:
        raise tok.error(f"expected MOTION after the root joint, got '{tok.peek()}'")
    if motion_at is None:
        raise ClipError(
            f"line {len(lines)}: the file ends without a MOTION block", path=path, field="MOTION"
        )
    return tree, motion_at


def _header_value(lines: list[str], index: int, label: str, path: Path) -> float:
    """The number after `label` (e.g. 'Frame Time:') on line `index` (0-based)."""
    line_no = index + 1
    text = lines[index].strip() if index < len(lines) else ""
    if not re.match(rf"^{re.escape(label)}\s*:", text, flags=re.IGNORECASE):
        got = f"'{text}'" if index < len(lines) else "the end of the file"
        raise ClipError(
            f"line {line_no}: expected '{label}: <number>', got {got}", path=path, field="MOTION"
        )
    value = text.split(":", 1)[1].strip()
    try:
        return float(value)
    except ValueError:
        raise ClipError(
            f"line {line_no}: expected a number after '{label}:', got '{value}'",
            path=path,
            field="MOTION",
        ) from None


def _frame_values(tokens: list[str], line_no: int, path: Path) -> np.ndarray:
    try:
        return np.array(tokens, dtype=np.float64)
    except ValueError:
        bad = next(t for t in tokens if not _is_number(t))
        raise ClipError(
            f"line {line_no}: '{bad}' is not a number", path=path, field="MOTION"
        ) from None


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _parse_motion(
    lines: list[str], motion_at: int, num_channels: int, path: Path
) -> tuple[float, np.ndarray]:
    """(frame time in seconds, (T, C) channel values) of the MOTION block."""
    num_frames = _header_value(lines, motion_at + 1, "Frames", path)
    if not num_frames.is_integer() or num_frames < 0:
        raise ClipError(
            f"line {motion_at + 2}: expected a whole number of frames, got {num_frames:g}",
            path=path,
            field="MOTION",
        )
    frame_time_s = _header_value(lines, motion_at + 2, "Frame Time", path)
    lo, hi = FPS_RANGE
    if not (np.isfinite(frame_time_s) and 1.0 / hi <= frame_time_s <= 1.0 / lo):
        raise ClipError(
            f"line {motion_at + 3}: expected a frame time of {1 / hi:g} to {1 / lo:g} s "
            f"({lo:g}-{hi:g} fps), got {frame_time_s:g}",
            path=path,
            field="MOTION",
        )
    data = [(i + 1, ln.split()) for i, ln in enumerate(lines) if i > motion_at + 2 and ln.strip()]
    n = int(num_frames)
    if len(data) < n:
        last = data[-1][0] if data else motion_at + 3
        raise ClipError(
            f"line {last}: the file ends after {len(data)} of {n} frames (truncated MOTION block?)",
            path=path,
            field="MOTION",
        )
    if len(data) > n:
        raise ClipError(
            f"line {data[n][0]}: more frame lines than 'Frames: {n}' announces",
            path=path,
            field="MOTION",
        )
    motion = np.empty((n, num_channels))
    for k, (line_no, tokens) in enumerate(data):
        if len(tokens) != num_channels:
            raise ClipError(
                f"line {line_no}: expected {num_channels} values (one per channel), got {len(tokens)}",
                path=path,
                field="MOTION",
            )
        motion[k] = _frame_values(tokens, line_no, path)
    return frame_time_s, motion


def parse_bvh(path: str | Path) -> BVHFile:
    """Parse a BVH file; ClipError with the line number on malformed input."""
    path = Path(path)
    if not path.is_file():
        raise ClipError("file not found", path=path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise ClipError(f"cannot read the file: {exc}", path=path) from None
    lines = text.splitlines()
    tree, motion_at = _parse_hierarchy(lines, path)
    frame_time_s, motion = _parse_motion(lines, motion_at, tree.num_columns, path)
    return BVHFile(tuple(tree.joints), tuple(tree.end_sites), frame_time_s, motion)


# -- forward kinematics ----------------------------------------------------------------


def axis_rotation(axis: str, angle_deg: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations by `angle_deg` degrees about 'X', 'Y' or 'Z'."""
    a = np.deg2rad(np.asarray(angle_deg, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    rows = {
        "X": ((one, zero, zero), (zero, c, -s), (zero, s, c)),
        "Y": ((c, zero, s), (zero, one, zero), (-s, zero, c)),
        "Z": ((c, -s, zero), (s, c, zero), (zero, zero, one)),
    }[axis]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def _local_transform(joint: BVHJoint, motion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3, 3) local rotation and (T, 3) local translation of one joint."""
    t = motion.shape[0]
    rot = np.broadcast_to(np.eye(3), (t, 3, 3))
    trans = np.broadcast_to(joint.offset, (t, 3)).copy()
    for k, channel in enumerate(joint.channels):
        values = motion[:, joint.first_column + k]
        axis = "XYZ".index(channel[0])
        if channel in POSITION_CHANNELS:
            trans[:, axis] = values
        else:
            rot = rot @ axis_rotation(channel[0], values)
    return rot, trans


def forward_kinematics(joints: Iterable[BVHJoint], motion: np.ndarray) -> np.ndarray:
    """(T, J, 3) world joint positions from (T, C) channel values, in the file's units and
    axes; vectorized over frames."""
    joints = tuple(joints)
    motion = np.asarray(motion, dtype=np.float64)
    t = motion.shape[0]
    rot_w = np.empty((len(joints), t, 3, 3))
    pos_w = np.empty((t, len(joints), 3))
    for j, joint in enumerate(joints):
        rot, trans = _local_transform(joint, motion)
        if joint.parent < 0:
            rot_w[j] = rot
            pos_w[:, j] = trans
        else:
            parent_rot = rot_w[joint.parent]
            rot_w[j] = parent_rot @ rot
            pos_w[:, j] = pos_w[:, joint.parent] + np.einsum("tij,tj->ti", parent_rot, trans)
    return pos_w


def rest_pose_points(bvh: BVHFile) -> np.ndarray:
    """(J + E, 3) joint and End Site positions of the rest pose (offsets only, root at its
    offset), in the file's units and axes."""
    pos = np.zeros((len(bvh.joints), 3))
    for j, joint in enumerate(bvh.joints):
        pos[j] = joint.offset + (pos[joint.parent] if joint.parent >= 0 else 0.0)
    ends = [pos[parent] + offset for parent, offset in bvh.end_sites]
    return np.concatenate([pos, np.reshape(ends, (-1, 3))], axis=0)


def skeleton_size(bvh: BVHFile) -> float:
    """The rest pose's largest extent along an axis (its height for an upright rest pose,
    about as much as the arm span of a T-pose), in the file's units."""
    pts = rest_pose_points(bvh)
    return float(np.max(pts.max(axis=0) - pts.min(axis=0)))


def guess_units(size: float, path: Path | None = None) -> str:
    """The first unit of AUTO_UNITS in which a skeleton of `size` is a plausible human
    height (MIN_HEIGHT_M to MAX_HEIGHT_M)."""
    for unit in AUTO_UNITS:
        if MIN_HEIGHT_M <= size * UNIT_SCALE_M[unit] <= MAX_HEIGHT_M:
            return unit
    raise ClipError(
        f"cannot guess the length unit: the rest pose is {size:.4g} units tall, not a plausible "
        f"human height ({MIN_HEIGHT_M}-{MAX_HEIGHT_M} m) in any of {', '.join(AUTO_UNITS)}; "
        "pass the unit explicitly (--units)",
        path=path,
        field="units",
    )


# -- roles -----------------------------------------------------------------------------

#: Role -> joint names that play it, most specific first, lowercase, '{side}' standing
#: for 'left'/'right' and '{s}' for 'l'/'r'. Covers CMU (cgspeed's BVH, and the ASF-style
#: lfemur / ltibia / lhumerus names), Mixamo (after the 'mixamorig:' prefix is stripped),
#: LAFAN1, DAZ / Poser (lThigh, lShldr) and SMPL-style names. Note 'LeftArm' is the
#: shoulder joint: CMU's and Mixamo's 'LeftShoulder' is the clavicle.
_SIDED_ALIASES: dict[str, tuple[str, ...]] = {
    "hip": ("{side}upleg", "{side}thigh", "{side}upperleg", "{side}hip", "{s}_hip", "{s}thigh", "{s}hip", "{s}femur"),
    "knee": ("{side}leg", "{side}knee", "{side}lowerleg", "{side}shin", "{s}_knee", "{s}shin", "{s}knee", "{s}tibia"),
    "ankle": ("{side}foot", "{side}ankle", "{s}_ankle", "{s}foot", "{s}ankle"),
    "toe": ("{side}toebase", "{side}toe", "{side}toes", "{side}toe_end", "{s}_toe", "{s}toe", "{s}toes", "{s}_foot"),
    "shoulder": ("{side}arm", "{side}upperarm", "{s}_shoulder", "{s}shldr", "{s}upperarm", "{s}humerus", "{side}shoulder"),
    "elbow": ("{side}forearm", "{side}elbow", "{side}lowerarm", "{s}_elbow", "{s}forearm", "{s}elbow", "{s}radius"),
    "wrist": ("{side}hand", "{side}wrist", "{s}_wrist", "{s}wrist", "{s}hand"),
    "hand": ("{side}handmiddle1", "{side}fingerbase", "{side}handindex1", "{s}_middle1", "{s}_hand", "{s}hand", "{s}fingers"),
}  # fmt: skip
_CENTRE_ALIASES: dict[str, tuple[str, ...]] = {
    "pelvis": ("hips", "pelvis", "hip", "root"),
    "head": ("head",),
    "neck": ("neck", "neck1", "lowerneck"),
    "spine": ("spine2", "chest", "spine1", "thorax", "upperback", "spine"),
}


def _alias_table() -> dict[str, tuple[str, ...]]:
    table = dict(_CENTRE_ALIASES)
    for side, s in (("left", "l"), ("right", "r")):
        for part, names in _SIDED_ALIASES.items():
            table[f"{side}_{part}"] = tuple(n.format(side=side, s=s) for n in names)
    return table


#: Role -> accepted joint names (normalized, see `normalize_joint_name`).
ROLE_ALIASES: dict[str, tuple[str, ...]] = _alias_table()


def normalize_joint_name(name: str) -> str:
    """Lowercase, without a namespace prefix ('mixamorig:Hips' -> 'hips')."""
    base = name.rsplit(":", 1)[-1].strip().lower()
    if base.startswith("mixamorig") and len(base) > len("mixamorig"):
        base = base[len("mixamorig") :].lstrip("_")
    return base


def match_roles(joint_names: Iterable[str]) -> dict[str, str]:
    """Role -> joint name for every role whose aliases name one of `joint_names`
    (case-insensitive, prefixes stripped). For each role the first alias present wins,
    a joint plays at most one role (required roles are matched first), and of joints
    with the same normalized name the first in file order is used."""
    by_normal: dict[str, str] = {}
    for name in joint_names:
        by_normal.setdefault(normalize_joint_name(name), name)
    roles: dict[str, str] = {}
    for role in ROLES:
        used = set(roles.values())
        for alias in ROLE_ALIASES[role]:
            joint = by_normal.get(alias)
            if joint is not None and joint not in used:
                roles[role] = joint
                break
    return roles


def _roles_from_spec(
    spec: SkeletonSpec, joint_names: tuple[str, ...], path: Path
) -> dict[str, str]:
    for role, joint in spec.roles.items():
        if joint not in joint_names:
            raise ClipError(
                f"the skeleton spec{f' {spec.source}' if spec.source else ''} maps role "
                f"'{role}' to joint '{joint}', "
                f"which the BVH does not have; its joints: {', '.join(joint_names)}",
                path=path,
                field=f"roles.{role}",
            )
    return dict(spec.roles)


def _resolve_roles(
    joint_names: tuple[str, ...], spec: SkeletonSpec | None, path: Path
) -> Mapping[str, str]:
    if spec is not None:
        return _roles_from_spec(spec, joint_names, path)
    roles = match_roles(joint_names)
    missing = [r for r in REQUIRED_ROLES if r not in roles]
    if missing:
        raise ClipError(
            f"cannot tell which joints play roles {', '.join(missing)} (no known joint names "
            f"for them); the BVH's joints: {', '.join(joint_names)}. Pass a skeleton spec "
            "(--spec FILE) with a 'roles' mapping of role -> joint name (docs/skeleton_spec.md)",
            path=path,
            field="roles",
        )
    return roles


# -- reading ---------------------------------------------------------------------------


def read_bvh(
    path: str | Path,
    *,
    units: str = "auto",
    up_axis: str = "y",
    fps: float | None = None,
    spec: SkeletonSpec | None = None,
) -> HOIClip:
    """Read a BVH file into a validated HOIClip (z up, metres, no objects).

    `units` 'auto' guesses the unit from the rest pose's size (AUTO_UNITS, in order); an
    explicit 'm', 'cm', 'mm' or 'in' is used as is. `fps` overrides 1 / Frame Time.
    Roles come from `spec.roles` when a spec is given (its subject and height too), else
    from the joint names (ROLE_ALIASES).
    """
    path = Path(path)
    if units != "auto":
        unit_scale(units)  # ConfigError listing the valid units
    up_axis_rotation(up_axis)  # ConfigError listing the valid up axes
    bvh = parse_bvh(path)
    if not bvh.joints:
        raise ClipError("the hierarchy has no joints", path=path, field="HIERARCHY")
    roles = _resolve_roles(bvh.joint_names, spec, path)
    if units == "auto":
        units = guess_units(skeleton_size(bvh), path)
    joint_pos = forward_kinematics(bvh.joints, bvh.motion)
    return HOIClip(
        name=path.stem,
        fps=float(1.0 / bvh.frame_time_s if fps is None else fps),
        joint_names=bvh.joint_names,
        joint_pos_w=np.ascontiguousarray(points_to_world(joint_pos, up_axis=up_axis, unit=units)),
        roles=roles,
        subject=None if spec is None else spec.subject,
        subject_height_m=None if spec is None else spec.subject_height_m,
        source=str(path),
        source_format="bvh",
    )
