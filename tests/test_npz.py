"""`hoidata.npz.write_npz`: archives that `zipfile` and `np.load` read back exactly (CRCs
checked), deflated payloads reused only for the same bytes, and the ZIP64 records of
large archives (the limits lowered, so that small arrays need them)."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

import hoidata.npz as npz


def _arrays(rng, n: int = 20_000):
    return {
        "format": np.array("vaic.robot_motion"),
        "qpos": rng.normal(size=(50, 36)),
        "object_mesh_faces": rng.integers(0, 9000, size=(n, 3)).astype(np.int32),
        "names": np.array(["pelvis", "tórso"], dtype=np.str_),
        "extra/flags": rng.random((50, 2)) > 0.5,
        "extra/nämé": np.arange(5),
    }


def _write(path, arrays):
    npz.write_npz(path, arrays, deflate_level=1, deflate=lambda v: v.dtype.kind not in "fc")


def _check(path, arrays):
    with zipfile.ZipFile(path) as z:
        assert z.testzip() is None  # every member's CRC
        infos = {i.filename: i for i in z.infolist()}
        assert list(infos) == [f"{k}.npy" for k in arrays]
        for k, v in arrays.items():
            info = infos[f"{k}.npy"]
            stored = v.dtype.kind in "fc"
            assert info.compress_type == (zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED)
            assert info.date_time == (1980, 1, 1, 0, 0, 0) and info.external_attr >> 16 == 0o600
    with np.load(path, allow_pickle=False) as back:
        assert back.files == list(arrays)
        for k, v in arrays.items():
            assert back[k].dtype == v.dtype
            np.testing.assert_array_equal(back[k], v)


def test_archives_read_back_exactly(tmp_path):
    arrays = _arrays(np.random.default_rng(0))
    _write(tmp_path / "a.npz", arrays)
    _check(tmp_path / "a.npz", arrays)
    _write(tmp_path / "empty.npz", {})
    with zipfile.ZipFile(tmp_path / "empty.npz") as z:
        assert z.namelist() == []


def test_large_deflated_members_are_deflated_once(tmp_path, monkeypatch):
    """The same large bytes (an object's faces in each motion of a batch) are deflated
    once and written again as they were; other bytes of the same size are not mistaken
    for them; small members are deflated each time."""
    rng = np.random.default_rng(1)
    arrays = _arrays(rng)
    calls = []
    real = npz.zlib.compressobj

    def counting(*args):
        compressor = real(*args)
        return _Counted(compressor, calls)

    monkeypatch.setattr(npz, "_DEFLATED", type(npz._DEFLATED)())
    monkeypatch.setattr(npz.zlib, "compressobj", counting)
    _write(tmp_path / "a.npz", arrays)
    first = sorted(calls)
    assert max(first) >= npz.REUSE_MIN_BYTES  # the faces
    calls.clear()
    _write(tmp_path / "b.npz", arrays)
    assert max(calls) < npz.REUSE_MIN_BYTES  # the faces came from the store
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    other = dict(arrays, object_mesh_faces=arrays["object_mesh_faces"][::-1].copy())
    calls.clear()
    _write(tmp_path / "c.npz", other)
    assert max(calls) >= npz.REUSE_MIN_BYTES
    _check(tmp_path / "c.npz", other)


class _Counted:
    def __init__(self, compressor, calls):
        self._c, self._calls = compressor, calls

    def compress(self, data):
        self._calls.append(len(data))
        return self._c.compress(data)

    def flush(self):
        return self._c.flush()


@pytest.mark.parametrize("limit, count_limit", [(4000, 0xFFFF), (10**9, 3), (1, 1)])
def test_zip64_records_where_sizes_offsets_or_counts_need_them(
    tmp_path, monkeypatch, limit, count_limit
):
    """With the limits lowered: members at or over the size limit get ZIP64 sizes,
    members past the offset limit ZIP64 offsets, and the archive its ZIP64 end records;
    zipfile and np.load read it all back."""
    monkeypatch.setattr(npz, "ZIP64_LIMIT", limit)
    monkeypatch.setattr(npz, "ZIP64_COUNT_LIMIT", count_limit)
    arrays = _arrays(np.random.default_rng(2), n=3000)
    _write(tmp_path / "z.npz", arrays)
    _check(tmp_path / "z.npz", arrays)
    with open(tmp_path / "z.npz", "rb") as fh:
        data = fh.read()
    assert (b"PK\x06\x06" in data) == (limit < len(data) or count_limit <= len(arrays))
