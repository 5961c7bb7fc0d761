"""Writing `.npz` files fast: `np.savez_compressed`'s layout (a zip archive of one
`<name>.npy` member per array, read by `np.load` and `hoidata.motion.read_npz`), written
by a small zip writer of our own instead of `zipfile`, so that a member deflated once is
not deflated again.

A batch writes the same object mesh into every motion of a clip of that object: its
faces, 330 kB of int32 for OMOMO's large box, took 7 ms of zlib a clip. Deflated payloads
of at least `REUSE_MIN_BYTES` are kept (`_DEFLATED`, by the BLAKE2 digest of the member's
bytes and the level; the last `REUSE_COUNT`) and written again as they are.

The archive: local headers, the members, a central directory and its end record (APPNOTE
6.3.x, section 4.3), times 1980-01-01 as `zipfile`'s defaults, unix permissions 0600,
UTF-8 names flagged as such. A member or archive of 4 GiB or more gets the ZIP64 extra
fields and end records (4.5.3, 4.3.14-15), as `zipfile` writes them.
"""

from __future__ import annotations

import hashlib
import io
import struct
import zlib
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import numpy as np

#: Deflated payloads of at least this many bytes are kept for reuse.
REUSE_MIN_BYTES = 1 << 16
#: How many of them are kept (an object's faces each; a batch holds a few objects).
REUSE_COUNT = 8
_DEFLATED: OrderedDict[tuple[bytes, int], bytes] = OrderedDict()

#: Sizes and offsets from this on need ZIP64 records (a module constant so that a test can
#: lower it).
ZIP64_LIMIT = 0xFFFFFFFF
#: Members from this count on need them too.
ZIP64_COUNT_LIMIT = 0xFFFF
_FULL32, _FULL16 = 0xFFFFFFFF, 0xFFFF  # a field's "see the ZIP64 record" value
_DOS_DATE = (0 << 9) | (1 << 5) | 1  # 1980-01-01
_DOS_TIME = 0
_STORED, _DEFLATE = 0, 8
_UNIX_0600 = 0o600 << 16  # external attributes, as zipfile writes them


def _npy_bytes(value: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, value, allow_pickle=False)
    return buffer.getvalue()


def _deflate(data: bytes, level: int) -> bytes:
    """Raw deflate of `data` (the zip member's payload), from `_DEFLATED` where the same
    bytes were deflated before at this level."""
    if len(data) < REUSE_MIN_BYTES:
        compressor = zlib.compressobj(level, zlib.DEFLATED, -15)
        return compressor.compress(data) + compressor.flush()
    key = (hashlib.blake2b(data, digest_size=20).digest(), level)
    found = _DEFLATED.get(key)
    if found is None:
        compressor = zlib.compressobj(level, zlib.DEFLATED, -15)
        found = compressor.compress(data) + compressor.flush()
        _DEFLATED[key] = found
        while len(_DEFLATED) > REUSE_COUNT:
            _DEFLATED.popitem(last=False)
    else:
        _DEFLATED.move_to_end(key)
    return found


def write_npz(
    path: str | Path,
    arrays: dict[str, np.ndarray],
    *,
    deflate_level: int,
    deflate: Callable[[np.ndarray], bool] | None = None,
) -> None:
    """Write `arrays` as an `.npz` at `path` (a plain write: callers that need it atomic
    write a temporary file and rename it). `deflate(value) -> bool` says which members are
    deflated at zlib level `deflate_level` (None: all); the others are stored."""
    central: list[bytes] = []
    offset = 0
    with open(path, "wb") as fh:
        for name, value in arrays.items():
            value = np.asanyarray(value)
            data = _npy_bytes(value)
            method = _DEFLATE if deflate is None or deflate(value) else _STORED
            payload = _deflate(data, deflate_level) if method == _DEFLATE else data
            crc = zlib.crc32(data)
            member = f"{name}.npy".encode()
            flags = 0 if member.isascii() else 0x800  # UTF-8 name
            size, packed = len(data), len(payload)
            big = size >= ZIP64_LIMIT or packed >= ZIP64_LIMIT
            local_extra = struct.pack("<HHQQ", 0x0001, 16, size, packed) if big else b""
            version = 45 if big or offset >= ZIP64_LIMIT else 20
            # the fields the local header and the central directory's entry share
            shared = (version, flags, method, _DOS_TIME, _DOS_DATE, crc,
                      _FULL32 if big else packed, _FULL32 if big else size, len(member))  # fmt: skip
            fh.write(struct.pack("<IHHHHHIIIHH", 0x04034B50, *shared, len(local_extra)))
            fh.write(member)
            fh.write(local_extra)
            fh.write(payload)
            far = offset >= ZIP64_LIMIT
            fields = ([size, packed] if big else []) + ([offset] if far else [])
            extra = (
                struct.pack(f"<HH{len(fields)}Q", 0x0001, 8 * len(fields), *fields)
                if fields
                else b""
            )
            central.append(
                struct.pack(
                    "<IHHHHHHIIIHHHHHII",
                    0x02014B50,
                    (3 << 8) | version,  # made by: unix
                    *shared,
                    len(extra),
                    0,  # comment length
                    0,  # disk
                    0,  # internal attributes
                    _UNIX_0600,
                    _FULL32 if far else offset,
                )
                + member
                + extra
            )
            offset += 30 + len(member) + len(local_extra) + packed
        directory = b"".join(central)
        fh.write(directory)
        count, at, length = len(central), offset, len(directory)
        if count >= ZIP64_COUNT_LIMIT or at >= ZIP64_LIMIT or length >= ZIP64_LIMIT:
            end64 = at + length  # where the ZIP64 end record starts
            fh.write(
                struct.pack("<IQHHIIQQQQ", 0x06064B50, 44, 45, 45, 0, 0, count, count, length, at)
            )
            fh.write(struct.pack("<IIQI", 0x07064B50, 0, end64, 1))
            count = _FULL16 if count >= ZIP64_COUNT_LIMIT else count
            at = _FULL32 if at >= ZIP64_LIMIT else at
            length = _FULL32 if length >= ZIP64_LIMIT else length
        fh.write(struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, count, count, length, at, 0))
