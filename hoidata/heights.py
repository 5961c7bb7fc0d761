"""Subject body heights from a `height_dict.pkl`, read with a restricted unpickler.

The file is a pickle, and unpickling runs code: this reader admits only what a dict of
names to numbers needs (dicts, strings, ints, floats and numeric NumPy scalars) and
refuses every other global.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from hoidata.errors import ClipError

HEIGHT_FILE_NAME = "height_dict.pkl"


def _numeric_dtype(*args):
    dt = np.dtype(*args)
    if dt.kind not in "biuf":
        raise pickle.UnpicklingError(f"dtype {dt} is not numeric")
    return dt


def _numeric_scalar(dtype, data=None):
    if not isinstance(dtype, np.dtype) or dtype.kind not in "biuf":
        raise pickle.UnpicklingError("only numeric scalars are admitted")
    if not isinstance(data, bytes) or len(data) != dtype.itemsize:
        raise pickle.UnpicklingError("malformed numeric scalar")
    return np.frombuffer(data, dtype=dtype)[0]


def _latin1_bytes(text, encoding="latin1"):
    # Pickle protocols 0-2 store a scalar's raw bytes as _codecs.encode(str, 'latin1').
    if not isinstance(text, str) or encoding != "latin1":
        raise pickle.UnpicklingError("only latin1-encoded bytes are admitted")
    return text.encode("latin1")


_ADMITTED = {
    ("_codecs", "encode"): _latin1_bytes,
    ("numpy", "dtype"): _numeric_dtype,
    ("numpy.core.multiarray", "scalar"): _numeric_scalar,
    ("numpy._core.multiarray", "scalar"): _numeric_scalar,
}


class _HeightUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        try:
            return _ADMITTED[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(
                f"refusing to load global {module}.{name}: a height file holds only a dict of names to numbers"
            ) from None


def read_height_dict(path: str | Path) -> dict[str, float]:
    """Read {subject name: height in metres} from a pickled dict, safely."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = _HeightUnpickler(fh).load()
    except FileNotFoundError:
        raise ClipError("file not found", path=path) from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError) as exc:
        raise ClipError(f"not a pickled dict of names to heights ({exc})", path=path) from None
    if not isinstance(data, dict):
        raise ClipError(
            f"expected a dict of names to heights, got {type(data).__name__}", path=path
        )
    out: dict[str, float] = {}
    for key, value in data.items():
        if not isinstance(key, str):
            raise ClipError(f"expected string keys, got {key!r}", path=path)
        try:
            height = float(value)
        except (TypeError, ValueError):
            raise ClipError(f"expected a number, got {value!r}", path=path, field=key) from None
        if not np.isfinite(height) or height <= 0:
            raise ClipError(
                f"expected a positive height in metres, got {height}", path=path, field=key
            )
        out[key] = height
    return out
