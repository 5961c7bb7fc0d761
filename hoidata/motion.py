"""The robot motion format: a retargeted motion of the robot with its object.

One `.npz` per clip (see docs/formats.md). Arrays are in the world frame, z up, metres,
quaternions wxyz. `qpos` follows MuJoCo: root position (3), root quaternion wxyz (4),
then the hinge joints in model order.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from hoidata.atomic import atomic_path
from hoidata.errors import MotionError
from hoidata.limits import FPS_RANGE, fps_ok

MOTION_FORMAT = "vaic.robot_motion"
MOTION_FORMAT_VERSION = 1
QUAT_NORM_TOL = 1e-3
"""How far from 1 a stored quaternion's norm may be (float32 storage: ~1e-7)."""


@dataclasses.dataclass(frozen=True)
class RobotMotion:
    """A robot's motion over T frames, with the object it handles."""

    fps: float
    """Frame rate, frames per second."""
    qpos: np.ndarray
    """(T, 7 + n) MuJoCo generalized positions: root pos, root quat wxyz, joints."""
    joint_names: tuple[str, ...]
    """The n hinge joint names, in model order (the columns qpos[:, 7:])."""
    body_names: tuple[str, ...]
    """The B robot body names, in MuJoCo body order (world excluded)."""
    body_pos_w: np.ndarray
    """(T, B, 3) body frame positions in the world."""
    body_quat_w: np.ndarray
    """(T, B, 4) body frame orientations in the world, wxyz."""
    object_name: str | None = None
    """Name of the object, or None for a motion without an object."""
    object_pos_w: np.ndarray | None = None
    """(T, 3) object frame position in the world."""
    object_quat_w: np.ndarray | None = None
    """(T, 4) object frame orientation in the world, wxyz."""
    object_mesh_vertices: np.ndarray | None = None
    """(V, 3) object mesh vertices in the object frame (real size)."""
    object_mesh_faces: np.ndarray | None = None
    """(F, 3) object mesh triangles."""
    human_joint_names: tuple[str, ...] = ()
    """Names of the source skeleton's joints."""
    human_joint_pos_w: np.ndarray | None = None
    """(T, J, 3) the source skeleton as it was recorded (not scaled)."""
    robot: str = ""
    """Robot model identifier, e.g. 'menagerie:unitree_g1/g1_mjlab' or an MJCF path."""
    source: str = ""
    """The clip file the motion came from."""
    settings: dict[str, Any] = dataclasses.field(default_factory=dict)
    """The settings it was produced with (JSON-serializable)."""
    extras: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    """Further per-frame arrays by name (e.g. contact labels), saved as `extra/<name>`."""

    def __post_init__(self) -> None:
        self.validate()

    @property
    def num_frames(self) -> int:
        return int(self.qpos.shape[0])

    @property
    def has_object(self) -> bool:
        return self.object_name is not None

    @property
    def root_pos_w(self) -> np.ndarray:
        return self.qpos[:, 0:3]

    @property
    def root_quat_wxyz(self) -> np.ndarray:
        return self.qpos[:, 3:7]

    @property
    def joint_pos(self) -> np.ndarray:
        return self.qpos[:, 7:]

    def validate(self, path: str | Path | None = None) -> None:
        def fail(field: str, msg: str) -> MotionError:
            return MotionError(msg, path=path, field=field)

        lo, hi = FPS_RANGE
        if not fps_ok(self.fps):
            raise fail("fps", f"expected a frame rate in [{lo:g}, {hi:g}] fps, got {self.fps}")
        if self.qpos.ndim != 2 or self.qpos.shape[1] != 7 + len(self.joint_names):
            raise fail(
                "qpos",
                f"expected shape (T, {7 + len(self.joint_names)}) for {len(self.joint_names)} joints, got {self.qpos.shape}",
            )
        t = self.qpos.shape[0]
        if t < 1:
            raise fail("qpos", "expected at least one frame")
        b = len(self.body_names)
        for name, arr, shape in (
            ("body_pos_w", self.body_pos_w, (t, b, 3)),
            ("body_quat_w", self.body_quat_w, (t, b, 4)),
        ):
            if arr.shape != shape:
                raise fail(name, f"expected shape {shape}, got {arr.shape}")
        if self.object_name is not None:
            for name, shape in (("object_pos_w", (t, 3)), ("object_quat_w", (t, 4))):
                arr = getattr(self, name)
                if arr is None or arr.shape != shape:
                    raise fail(
                        name, f"expected shape {shape}, got {None if arr is None else arr.shape}"
                    )
        for name in (
            "qpos",
            "body_pos_w",
            "body_quat_w",
            "object_pos_w",
            "object_quat_w",
            "object_mesh_vertices",
            "human_joint_pos_w",
        ):
            arr = getattr(self, name)
            if arr is not None and not np.isfinite(arr).all():
                bad = np.argwhere(~np.isfinite(arr))[0].tolist()
                raise fail(name, f"expected finite values, got {arr[tuple(bad)]} at index {bad}")
        for name, quats in (
            ("qpos", self.qpos[:, 3:7]),
            ("body_quat_w", self.body_quat_w),
            ("object_quat_w", self.object_quat_w),
        ):
            if quats is None or not quats.size:
                continue
            err = np.abs(np.linalg.norm(quats, axis=-1) - 1.0)
            if (err > QUAT_NORM_TOL).any():
                bad = np.argwhere(err > QUAT_NORM_TOL)[0].tolist()
                what = "root quaternion qpos[:, 3:7]" if name == "qpos" else "quaternions"
                raise fail(
                    name,
                    f"expected unit {what} (wxyz), got norm "
                    f"{np.linalg.norm(quats[tuple(bad)]):.6g} at index {bad}",
                )
        has_v = self.object_mesh_vertices is not None
        has_f = self.object_mesh_faces is not None
        if has_v != has_f:
            missing = "object_mesh_faces" if has_v else "object_mesh_vertices"
            raise fail(missing, "the object mesh needs both vertices and faces")
        if has_v:
            v, f = self.object_mesh_vertices, self.object_mesh_faces
            if v.ndim != 2 or v.shape[1] != 3:
                raise fail("object_mesh_vertices", f"expected shape (V, 3), got {v.shape}")
            if f.ndim != 2 or f.shape[1] != 3 or (f.size and (f.min() < 0 or f.max() >= len(v))):
                raise fail("object_mesh_faces", f"expected (F, 3) indices into {len(v)} vertices")
        if self.human_joint_pos_w is not None and self.human_joint_pos_w.shape != (
            t,
            len(self.human_joint_names),
            3,
        ):
            raise fail(
                "human_joint_pos_w",
                f"expected shape ({t}, {len(self.human_joint_names)}, 3), got {self.human_joint_pos_w.shape}",
            )

    # -- I/O ---------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the motion as `.npz`, atomically."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {
            "format": np.array(MOTION_FORMAT),
            "format_version": np.array(MOTION_FORMAT_VERSION),
            "fps": np.array(float(self.fps)),
            "qpos": self.qpos.astype(np.float64),
            "joint_names": np.array(self.joint_names, dtype=np.str_),
            "body_names": np.array(self.body_names, dtype=np.str_),
            "body_pos_w": self.body_pos_w.astype(np.float32),
            "body_quat_w": self.body_quat_w.astype(np.float32),
            "robot": np.array(self.robot),
            "source": np.array(self.source),
            "settings_json": np.array(json.dumps(self.settings, sort_keys=True)),
        }
        if self.object_name is not None:
            arrays["object_name"] = np.array(self.object_name)
            arrays["object_pos_w"] = self.object_pos_w.astype(np.float64)
            arrays["object_quat_w"] = self.object_quat_w.astype(np.float64)
            if self.object_mesh_vertices is not None:
                arrays["object_mesh_vertices"] = self.object_mesh_vertices.astype(np.float32)
                arrays["object_mesh_faces"] = self.object_mesh_faces.astype(np.int32)
        if self.human_joint_pos_w is not None:
            arrays["human_joint_names"] = np.array(self.human_joint_names, dtype=np.str_)
            arrays["human_joint_pos_w"] = self.human_joint_pos_w.astype(np.float32)
        for key, value in self.extras.items():
            arrays[f"extra/{key}"] = np.asarray(value)
        with atomic_path(path, suffix=".npz") as tmp:
            write_npz(tmp, arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> RobotMotion:
        """Read a motion `.npz`; a MotionError names the file and field on bad input."""
        path = Path(path)
        data = read_npz(path)
        if str(data.get("format", "")) != MOTION_FORMAT:
            raise MotionError(
                f"not a vaic robot motion (expected format '{MOTION_FORMAT}', got '{data.get('format', 'none')}')",
                path=path,
                field="format",
            )

        def field(key: str, convert, *, required: bool = True):
            if key not in data:
                if required:
                    raise MotionError("missing", path=path, field=key)
                return None
            try:
                return convert(data[key])
            except (TypeError, ValueError) as exc:
                raise MotionError(
                    f"has the wrong type or shape ({data[key].dtype}, {data[key].shape}): {exc}",
                    path=path,
                    field=key,
                ) from None

        def floats(a: np.ndarray) -> np.ndarray:
            if a.dtype.kind not in "biuf":
                raise TypeError("expected numbers")
            return a.astype(np.float64)

        def ints(a: np.ndarray) -> np.ndarray:
            if a.dtype.kind not in "biu":
                raise TypeError("expected integers")
            return a.astype(np.int64)

        def names(a: np.ndarray) -> tuple[str, ...]:
            if a.ndim != 1:
                raise TypeError("expected a 1-D array of names")
            return tuple(str(x) for x in a)

        def scalar(a: np.ndarray) -> float:
            if a.shape != () or a.dtype.kind not in "biuf":
                raise TypeError("expected a number")
            return float(a)

        settings = field("settings_json", lambda a: json.loads(str(a)), required=False) or {}
        has_obj = "object_name" in data
        try:
            motion = cls(
                fps=field("fps", scalar),
                qpos=field("qpos", floats),
                joint_names=field("joint_names", names),
                body_names=field("body_names", names),
                body_pos_w=field("body_pos_w", floats),
                body_quat_w=field("body_quat_w", floats),
                object_name=str(data["object_name"]) if has_obj else None,
                object_pos_w=field("object_pos_w", floats) if has_obj else None,
                object_quat_w=field("object_quat_w", floats) if has_obj else None,
                object_mesh_vertices=field("object_mesh_vertices", floats, required=False),
                object_mesh_faces=field("object_mesh_faces", ints, required=False),
                human_joint_names=field("human_joint_names", names, required=False) or (),
                human_joint_pos_w=field("human_joint_pos_w", floats, required=False),
                robot=str(data.get("robot", "")),
                source=str(data.get("source", "")),
                settings=settings,
                extras={k[len("extra/") :]: v for k, v in data.items() if k.startswith("extra/")},
            )
        except MotionError as exc:
            raise MotionError(exc.detail, path=path, field=exc.field) from None
        return motion


#: zlib level of the motion files' deflated members: level 1 writes them 2.5x faster than
#: numpy's default (6) for a file 1.4 % larger (docs/retargeting.md).
NPZ_COMPRESS_LEVEL = 1


def write_npz(path: str | Path, arrays: dict[str, np.ndarray], level: int = NPZ_COMPRESS_LEVEL):
    """An `.npz` of `arrays` in `np.savez_compressed`'s layout (one `<name>.npy` member per
    array, read by `np.load` and `read_npz`; `hoidata.npz`). Floating-point arrays are
    stored as they are: deflate shrinks a motion's poses and mesh vertices by 7-15 % only,
    for most of the writing time. The rest (integer mesh faces, names, settings) is
    deflated at `level`, a large member that was deflated before (the same object's faces
    in the batch's next motion) from `hoidata.npz`'s store of deflated payloads."""
    from hoidata.npz import write_npz as write

    write(path, arrays, deflate_level=level, deflate=lambda v: v.dtype.kind not in "fc")


NPZ_MAGIC = b"PK\x03\x04"
NPY_MAGIC = b"\x93NUMPY"


def sniff_npz(path: str | Path, error=MotionError) -> None:
    """Refuse, naming the file, what is not an .npz/.npy file from its first bytes (random
    bytes, a pickle, a text file) or a zip that cannot be opened (truncated)."""
    import zipfile

    path = Path(path)
    if not path.is_file():
        raise error("file not found", path=path)
    with open(path, "rb") as fh:
        head = fh.read(8)
    if head.startswith(NPY_MAGIC):
        return
    if not head.startswith(NPZ_MAGIC):
        raise error(
            "not an .npz file: it does not start like one (a zip archive of .npy arrays)"
            + ("; it is empty" if not head else ""),
            path=path,
        )
    try:
        with zipfile.ZipFile(path) as z:
            z.namelist()
    except Exception as exc:  # noqa: BLE001 - zipfile raises many types on a bad archive
        raise error(
            f"not a readable .npz file (truncated or corrupted?): {type(exc).__name__}: {exc}",
            path=path,
        ) from None


def read_npz(path: str | Path) -> dict[str, np.ndarray]:
    """All arrays of an `.npz` (never unpickling); MotionError naming the file otherwise."""
    path = Path(path)
    sniff_npz(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except ValueError as exc:
        if "allow_pickle" not in str(exc):
            raise MotionError(
                f"not a readable .npz file (truncated or corrupted?): ValueError: {exc}", path=path
            ) from None
        raise MotionError(
            "holds pickled Python objects, which vaic never loads (not a file vaic wrote?)",
            path=path,
        ) from None
    except Exception as exc:  # zipfile, zlib, OSError, ...
        raise MotionError(
            f"not a readable .npz file (truncated or corrupted?): {type(exc).__name__}: {exc}",
            path=path,
        ) from None


def is_motion_file(path: str | Path) -> bool:
    """Whether `path` looks like a vaic motion file (by content, cheaply)."""
    path = Path(path)
    if path.suffix != ".npz" or not path.is_file():
        return False
    try:
        with np.load(path, allow_pickle=False) as z:
            return "format" in z.files and str(z["format"]) == MOTION_FORMAT
    except Exception:
        return False
