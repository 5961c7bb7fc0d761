"""Read plain tensors from a PyTorch `.pt` file (the zip format of `torch.save`) without
importing torch: importing torch alone takes longer than retargeting a clip.

The file's `data.pkl` is a pickle, and unpickling runs code. This reader admits only
what a file of plain tensors needs — `torch._utils._rebuild_tensor_v2`, the typed
storage classes, `collections.OrderedDict` (empty: the tensor's backward hooks) — and
maps them to NumPy; every other global is refused, as `torch.load(weights_only=True)`
does. Storages are read from the archive's `data/<key>` records, little-endian.
Anything else (legacy non-zip files, big-endian archives, quantized or sparse tensors)
raises `UnsupportedTorchFile`, and the caller falls back to torch itself.
"""

from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path

import numpy as np

#: torch storage class name -> NumPy dtype.
_STORAGE_DTYPES: dict[str, np.dtype] = {
    "DoubleStorage": np.dtype("<f8"),
    "FloatStorage": np.dtype("<f4"),
    "HalfStorage": np.dtype("<f2"),
    "LongStorage": np.dtype("<i8"),
    "IntStorage": np.dtype("<i4"),
    "ShortStorage": np.dtype("<i2"),
    "CharStorage": np.dtype("i1"),
    "ByteStorage": np.dtype("u1"),
    "BoolStorage": np.dtype("?"),
}


class UnsupportedTorchFile(Exception):
    """The file is not a zip archive of plain tensors this reader understands."""


class RefusedTorchFile(Exception):
    """The file holds more than plain tensors (a global this reader does not admit)."""


class _StorageType:
    def __init__(self, name: str):
        self.dtype = _STORAGE_DTYPES[name]


def _ordered_dict(*args):
    if args:
        raise pickle.UnpicklingError("only an empty OrderedDict is admitted")
    return {}


class _Unpickler(pickle.Unpickler):
    def __init__(self, data: bytes, archive: zipfile.ZipFile, prefix: str):
        super().__init__(io.BytesIO(data))
        self._archive = archive
        self._prefix = prefix
        self._storages: dict[str, np.ndarray] = {}

    def find_class(self, module: str, name: str):
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return _rebuild_tensor
        if module == "torch" and name in _STORAGE_DTYPES:
            return _StorageType(name)
        if (module, name) == ("collections", "OrderedDict"):
            return _ordered_dict
        raise RefusedTorchFile(f"{module}.{name}")

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"):
            raise UnsupportedTorchFile(f"unexpected persistent id {pid!r}")
        _, storage_type, key, _location, numel = pid
        if not isinstance(storage_type, _StorageType):
            raise UnsupportedTorchFile("untyped storage")
        if key not in self._storages:
            raw = self._archive.read(f"{self._prefix}data/{key}")
            arr = np.frombuffer(raw, dtype=storage_type.dtype)
            if arr.size < int(numel):
                raise UnsupportedTorchFile(f"storage {key} holds {arr.size} of {numel} elements")
            self._storages[key] = arr
        return self._storages[key]


def _rebuild_tensor(storage, offset, size, stride, requires_grad=False, hooks=None, *extra):
    if not isinstance(storage, np.ndarray):
        raise UnsupportedTorchFile("tensor without a storage")
    size, stride, offset = tuple(map(int, size)), tuple(map(int, stride)), int(offset)
    if any(s < 0 for s in stride) or offset < 0:
        raise UnsupportedTorchFile("negative strides or offset")
    last = offset + sum((n - 1) * s for n, s in zip(size, stride, strict=True)) if all(size) else 0
    if last >= storage.size and all(size):
        raise UnsupportedTorchFile("tensor reaches past its storage")
    item = storage.itemsize
    view = np.lib.stride_tricks.as_strided(
        storage[offset:], shape=size, strides=tuple(s * item for s in stride), writeable=False
    )
    return np.array(view)  # own, contiguous copy


def read_torch_file(path: str | Path):
    """The object saved in a `.pt` zip archive, with every tensor as a NumPy array.

    Raises FileNotFoundError, UnsupportedTorchFile (not understood here: use torch) or
    RefusedTorchFile (holds globals other than plain tensors)."""
    path = Path(path)
    try:
        archive = zipfile.ZipFile(path)
    except zipfile.BadZipFile as exc:
        raise UnsupportedTorchFile(f"not a zip archive: {exc}") from None
    with archive:
        names = archive.namelist()
        pkl = [n for n in names if n.endswith("data.pkl")]
        if len(pkl) != 1:
            raise UnsupportedTorchFile("expected one data.pkl record")
        prefix = pkl[0][: -len("data.pkl")]
        order = f"{prefix}byteorder"
        if order in names and archive.read(order).strip() != b"little":
            raise UnsupportedTorchFile("big-endian archive")
        try:
            return _Unpickler(archive.read(pkl[0]), archive, prefix).load()
        except (RefusedTorchFile, UnsupportedTorchFile):
            raise
        except (
            pickle.UnpicklingError, EOFError, ValueError, TypeError, KeyError, OSError,
            zipfile.BadZipFile,
        ) as exc:  # fmt: skip
            raise UnsupportedTorchFile(f"{type(exc).__name__}: {exc}") from None
