"""Reader of OMOMO sequences in the InterMimic `.pt` layout.

One float tensor (T, 591) per file, z up, metres (see ../shared/data/README.md):
columns 0:3 pelvis position, 3:7 pelvis orientation (xyzw), 162:318 the 52 SMPL-H joint
positions, 318:321 object position, 321:325 object orientation (xyzw), 325:591 contact
fields (unused: contact is derived from geometry). File names are
`<subject>_<object>_<take>.pt`, e.g. `sub3_largebox_003.pt`.
"""

from __future__ import annotations

import io
import math
import pickle
import re
import zipfile
from pathlib import Path

import numpy as np

from hoidata.clip import HOIClip, ObjectTrack
from hoidata.errors import ClipError
from hoidata.limits import MAX_CLIP_TENSOR_BYTES
from hoidata.rotations import xyzw_to_wxyz

OMOMO_FPS = 30.0
OMOMO_NUM_COLUMNS = 591

SMPLH_JOINT_NAMES: tuple[str, ...] = (
    "Pelvis", "L_Hip", "L_Knee", "L_Ankle", "L_Toe", "R_Hip", "R_Knee", "R_Ankle", "R_Toe",
    "Torso", "Spine", "Chest", "Neck", "Head", "L_Thorax", "L_Shoulder", "L_Elbow", "L_Wrist",
    "L_Index1", "L_Index2", "L_Index3", "L_Middle1", "L_Middle2", "L_Middle3", "L_Pinky1",
    "L_Pinky2", "L_Pinky3", "L_Ring1", "L_Ring2", "L_Ring3", "L_Thumb1", "L_Thumb2", "L_Thumb3",
    "R_Thorax", "R_Shoulder", "R_Elbow", "R_Wrist", "R_Index1", "R_Index2", "R_Index3",
    "R_Middle1", "R_Middle2", "R_Middle3", "R_Pinky1", "R_Pinky2", "R_Pinky3", "R_Ring1",
    "R_Ring2", "R_Ring3", "R_Thumb1", "R_Thumb2", "R_Thumb3",
)  # fmt: skip

SMPLH_ROLES: dict[str, str] = {
    "pelvis": "Pelvis",
    "left_hip": "L_Hip",
    "right_hip": "R_Hip",
    "left_knee": "L_Knee",
    "right_knee": "R_Knee",
    "left_ankle": "L_Ankle",
    "right_ankle": "R_Ankle",
    "left_toe": "L_Toe",
    "right_toe": "R_Toe",
    "left_shoulder": "L_Shoulder",
    "right_shoulder": "R_Shoulder",
    "left_elbow": "L_Elbow",
    "right_elbow": "R_Elbow",
    "left_wrist": "L_Wrist",
    "right_wrist": "R_Wrist",
    "left_hand": "L_Middle1",
    "right_hand": "R_Middle1",
    "head": "Head",
    "neck": "Neck",
    "spine": "Chest",
}

_NAME_RE = re.compile(r"^(?P<subject>sub\d+)_(?P<object>[A-Za-z][A-Za-z0-9]*?)(?:_\d+)?$")

COL_JOINTS = slice(162, 318)
COL_OBJECT_POS = slice(318, 321)
COL_OBJECT_QUAT_XYZW = slice(321, 325)


def parse_omomo_name(stem: str) -> tuple[str | None, str | None]:
    """(subject, object name) from a file stem like 'sub3_largebox_003'."""
    m = _NAME_RE.match(stem)
    if not m:
        return None, None
    return m.group("subject"), m.group("object")


_ITEMSIZE = {
    "DoubleStorage": 8, "FloatStorage": 4, "HalfStorage": 2, "BFloat16Storage": 2,
    "LongStorage": 8, "IntStorage": 4, "ShortStorage": 2, "CharStorage": 1, "ByteStorage": 1,
    "BoolStorage": 1, "UntypedStorage": 1,
}  # fmt: skip


class _Stub:
    """Stands for whatever a scanned pickle builds: calls and state are recorded, never run."""

    def __init__(self, *args, **kwargs):
        self.args = args

    def __setstate__(self, state):
        pass


class _SizeScanner(pickle.Unpickler):
    """Reads a torch zip archive's data.pkl without running it: storages and tensors are
    recorded as declared (persistent ids and `_rebuild_tensor_v2` arguments)."""

    def __init__(self, data: bytes):
        super().__init__(io.BytesIO(data))
        self.storages: dict[str, tuple[int, int]] = {}
        self.tensors: list[tuple[str, int, tuple, tuple]] = []

    def find_class(self, module, name):
        if (module, name) in (
            ("torch._utils", "_rebuild_tensor_v2"),
            ("torch._utils", "_rebuild_tensor"),
        ):
            scanner = self

            def rebuild(storage, offset, size, stride, *rest):
                scanner.tensors.append((storage, int(offset), tuple(size), tuple(stride)))
                return _Stub()

            return rebuild
        if module == "torch" and name.endswith("Storage"):
            return name
        return _Stub

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) >= 5 and pid[0] == "storage"):
            raise pickle.UnpicklingError("unexpected persistent id")
        kind, key, numel = pid[1], str(pid[2]), int(pid[4])
        itemsize = _ITEMSIZE.get(kind if isinstance(kind, str) else "", 4)
        self.storages[key] = (numel, itemsize)
        return key


def check_declared_sizes(path: Path, max_bytes: int = MAX_CLIP_TENSOR_BYTES) -> None:
    """Refuse a torch zip archive whose tensors declare more data than the archive holds or
    than `max_bytes`, before torch allocates any of it. Nothing of the pickle is run."""
    try:
        with zipfile.ZipFile(path) as z:
            pkl = next(
                (n for n in z.namelist() if n.endswith("/data.pkl") or n == "data.pkl"), None
            )
            if pkl is None:
                return  # not a torch archive: torch.load says so
            prefix = pkl[: -len("data.pkl")]
            records = {i.filename: i.file_size for i in z.infolist()}
            scan = _SizeScanner(z.read(pkl))
            scan.load()
    except (zipfile.BadZipFile, OSError, EOFError):
        return  # torch.load reports an unreadable file
    except Exception as exc:  # noqa: BLE001 - a malformed pickle: refused with the reason
        raise ClipError(
            f"not a readable torch tensor file: its data.pkl does not parse ({type(exc).__name__})",
            path=path,
        ) from None
    for key, (numel, itemsize) in scan.storages.items():
        nbytes = numel * itemsize
        held = records.get(f"{prefix}data/{key}", 0)
        if nbytes > max_bytes or nbytes > held:
            raise ClipError(
                f"declares a tensor storage of {nbytes:,} bytes but holds {held:,} "
                f"(limit {max_bytes:,}): a truncated or crafted file, not read",
                path=path,
            )
    for key, offset, size, stride in scan.tensors:
        numel = scan.storages.get(key, (0, 1))[0] if isinstance(key, str) else 0
        if any(int(d) < 0 for d in size) or len(size) != len(stride):
            raise ClipError(f"declares a tensor of shape {size}", path=path)
        last = offset + sum((int(d) - 1) * int(st) for d, st in zip(size, stride, strict=True))
        if math.prod(size) and last >= numel:
            raise ClipError(
                f"declares a tensor of shape {size} over a storage of {numel:,} values: a "
                "truncated or crafted file, not read",
                path=path,
            )


def _load_tensor(path: Path) -> np.ndarray:
    """The (T, 591) table of a `.pt` file as float64: read without torch where the file is
    a plain zip archive of tensors (`hoidata.torchfile`), else by `torch.load` with
    `weights_only=True`. Either way nothing but plain tensors is ever unpickled."""
    from hoidata.torchfile import RefusedTorchFile, UnsupportedTorchFile, read_torch_file

    if not path.is_file():
        raise ClipError("file not found", path=path)
    try:
        data = read_torch_file(path)
    except RefusedTorchFile as exc:
        raise ClipError(
            f"refused to load: the file holds more than tensors (global {exc}); "
            "only plain tensors are read, never arbitrary pickled objects",
            path=path,
        ) from None
    except UnsupportedTorchFile:
        data = _load_with_torch(path)
    if isinstance(data, dict):
        tensors = [v for v in data.values() if isinstance(v, np.ndarray) and v.ndim == 2]
        if len(tensors) != 1:
            raise ClipError(
                f"expected one (T, {OMOMO_NUM_COLUMNS}) tensor, got a dict with keys {sorted(map(str, data))}",
                path=path,
            )
        data = tensors[0]
    if not isinstance(data, np.ndarray):
        raise ClipError(
            f"expected a tensor of shape (T, {OMOMO_NUM_COLUMNS}), got {type(data).__name__}",
            path=path,
        )
    if data.ndim != 2 or data.shape[1] != OMOMO_NUM_COLUMNS:
        raise ClipError(
            f"expected a tensor of shape (T, {OMOMO_NUM_COLUMNS}), got {tuple(data.shape)}",
            path=path,
        )
    if data.dtype.kind not in "fiu":
        raise ClipError(f"expected a numeric tensor, got dtype {data.dtype}", path=path)
    return data.astype(np.float64)


def _load_with_torch(path: Path):
    """`torch.load(weights_only=True)`, tensors converted to NumPy."""
    import torch

    check_declared_sizes(path)
    try:
        data = torch.load(str(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ClipError("file not found", path=path) from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ClipError(
            f"not a readable torch tensor file (truncated or not a .pt file?): {msg}", path=path
        ) from None
    except Exception as exc:  # weights_only refusal: pickle.UnpicklingError and friends
        raise ClipError(
            f"refused to load: the file holds more than tensors ({type(exc).__name__}); "
            "only plain tensors are read, never arbitrary pickled objects",
            path=path,
        ) from None

    def convert(value):
        if isinstance(value, torch.Tensor):
            return value.detach().to(torch.float64).numpy()
        if isinstance(value, dict):
            return {k: convert(v) for k, v in value.items()}
        return value

    return convert(data)


def read_omomo(
    path: str | Path,
    *,
    fps: float = OMOMO_FPS,
    subject_height_m: float | None = None,
    object_name: str | None = None,
) -> HOIClip:
    """Read one OMOMO `.pt` sequence into a validated HOIClip (no mesh attached yet).

    The subject and object names come from the file name; pass `object_name` when the
    file name does not follow `<subject>_<object>_<take>`.
    """
    path = Path(path)
    table = _load_tensor(path)
    subject, parsed_object = parse_omomo_name(path.stem)
    name = object_name or parsed_object
    if name is None:
        raise ClipError(
            "cannot tell the object from the file name (expected '<subject>_<object>_<take>.pt', "
            "e.g. 'sub3_largebox_003.pt'); pass the object name explicitly",
            path=path,
        )
    joints = table[:, COL_JOINTS].reshape(len(table), len(SMPLH_JOINT_NAMES), 3)
    obj = ObjectTrack(
        name=name,
        pos_w=np.ascontiguousarray(table[:, COL_OBJECT_POS]),
        quat_wxyz=np.ascontiguousarray(xyzw_to_wxyz(table[:, COL_OBJECT_QUAT_XYZW])),
    )
    return HOIClip(
        name=path.stem,
        fps=float(fps),
        joint_names=SMPLH_JOINT_NAMES,
        joint_pos_w=np.ascontiguousarray(joints),
        roles=dict(SMPLH_ROLES),
        objects=(obj,),
        subject=subject,
        subject_height_m=subject_height_m,
        source=str(path),
        source_format="omomo",
    )
