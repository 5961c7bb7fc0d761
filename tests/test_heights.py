"""Subject heights: the restricted unpickler reads numbers and refuses everything else."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hoidata.errors import ClipError
from hoidata.heights import HEIGHT_FILE_NAME, read_height_dict

OMOMO_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "omomo"


def write_pickle(path: Path, obj, protocol: int = pickle.HIGHEST_PROTOCOL) -> Path:
    path.write_bytes(pickle.dumps(obj, protocol=protocol))
    return path


# -- good files ---------------------------------------------------------------------------


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_dict_of_floats(tmp_path, protocol):
    heights = {"sub1": 1.66, "sub2": 1.84, "sub10": 1.65, "tall": 2, "tiny": 0.5}
    got = read_height_dict(write_pickle(tmp_path / HEIGHT_FILE_NAME, heights, protocol))
    assert got == {k: float(v) for k, v in heights.items()}
    assert all(type(v) is float for v in got.values())
    assert list(got) == list(heights)


@pytest.mark.parametrize("protocol", [3, 4, 5])
@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.float16, np.int64, np.int32])
def test_dict_of_numpy_scalars(tmp_path, protocol, dtype):
    heights = {"sub3": dtype(1.9411 if np.dtype(dtype).kind == "f" else 2), "sub4": dtype(1)}
    got = read_height_dict(write_pickle(tmp_path / "h.pkl", heights, protocol))
    assert got == {k: float(v) for k, v in heights.items()}
    assert all(type(v) is float for v in got.values())


def test_big_endian_scalar(tmp_path):
    value = np.array(1.75, dtype=">f4")[()]
    got = read_height_dict(write_pickle(tmp_path / "h.pkl", {"a": value}))
    assert got == {"a": 1.75}


@pytest.mark.parametrize("protocol", [0, 1, 2])
def test_dict_of_numpy_scalars_old_protocols(tmp_path, protocol):
    heights = {"sub3": np.float32(1.9411)}
    got = read_height_dict(write_pickle(tmp_path / "h.pkl", heights, protocol))
    assert got == {"sub3": float(np.float32(1.9411))}


@settings(max_examples=50, deadline=None)
@given(
    st.dictionaries(
        st.text(min_size=1, max_size=12),
        st.floats(0.1, 3.0) | st.floats(0.1, 3.0).map(np.float32),
        max_size=20,
    )
)
def test_random_height_dicts_round_trip(tmp_path_factory, heights):
    path = write_pickle(tmp_path_factory.mktemp("h") / "h.pkl", heights)
    assert read_height_dict(path) == {k: float(v) for k, v in heights.items()}


def test_real_omomo_height_dict():
    path = OMOMO_DIR / HEIGHT_FILE_NAME
    heights = read_height_dict(path)
    assert heights["sub3"] == pytest.approx(1.9411, abs=1e-4)
    assert set(heights) >= {f"sub{i}" for i in range(1, 18)}
    assert all(1.4 < h < 2.1 for h in heights.values())


# -- refused files ------------------------------------------------------------------------


class _Evil:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"echo pwned > {self.marker}",))


class _EvilEval:
    def __reduce__(self):
        return (eval, ("__import__('os').getcwd()",))


@pytest.mark.parametrize("nest", ["top", "value"])
def test_malicious_pickle_is_refused(tmp_path, nest):
    marker = tmp_path / "pwned.txt"
    payload = _Evil(marker)
    obj = payload if nest == "top" else {"sub1": 1.7, "sub2": payload}
    path = write_pickle(tmp_path / "h.pkl", obj)
    assert b"system" in path.read_bytes()  # the payload is really there
    with pytest.raises(ClipError, match="refusing to load global") as info:
        read_height_dict(path)
    assert info.value.path == str(path)
    assert not marker.exists()
    assert sorted(os.listdir(tmp_path)) == ["h.pkl"]


def test_eval_payload_is_refused(tmp_path):
    path = write_pickle(tmp_path / "h.pkl", {"sub1": _EvilEval()})
    with pytest.raises(ClipError, match="builtins.eval"):
        read_height_dict(path)


@pytest.mark.parametrize(
    "data",
    [
        # An object dtype through the admitted numpy.dtype.
        pytest.param(b"\x80\x02cnumpy\ndtype\nX\x01\x00\x00\x00O\x85R.", id="object-dtype"),
        pytest.param(b"\x80\x02cbuiltins\ngetattr\n.", id="getattr"),
        pytest.param(b"\x80\x02csubprocess\ncall\n.", id="subprocess"),
        pytest.param(pickle.dumps({"a": np.array([1.7, 1.8])}), id="ndarray"),
        pytest.param(pickle.dumps({"a": np.str_("1.7")}), id="str-scalar"),
        pytest.param(pickle.dumps({"a": np.complex64(1.7)}), id="complex-scalar"),
        pytest.param(pickle.dumps({np.str_("sub1"): 1.7}), id="np-str-key"),
    ],
)
def test_other_globals_are_refused(tmp_path, data):
    path = tmp_path / "h.pkl"
    path.write_bytes(data)
    with pytest.raises(ClipError) as info:
        read_height_dict(path)
    assert info.value.path == str(path)


@pytest.mark.parametrize(
    "obj",
    [
        pytest.param([1.7, 1.8], id="list"),
        pytest.param((("sub1", 1.7),), id="tuple-of-pairs"),
        pytest.param(1.7, id="number"),
        pytest.param("sub1", id="string"),
        pytest.param(None, id="none"),
    ],
)
def test_not_a_dict(tmp_path, obj):
    path = write_pickle(tmp_path / "h.pkl", obj)
    with pytest.raises(ClipError, match="expected a dict") as info:
        read_height_dict(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize(
    ("value", "match"),
    [
        pytest.param(-1.7, "positive", id="negative"),
        pytest.param(0.0, "positive", id="zero"),
        pytest.param(np.float32(-1.0), "positive", id="negative-float32"),
        pytest.param(float("nan"), "positive", id="nan"),
        pytest.param(float("inf"), "positive", id="inf"),
        pytest.param(None, "expected a number", id="none"),
        pytest.param([1.7], "expected a number", id="list"),
        pytest.param({"h": 1.7}, "expected a number", id="dict"),
        pytest.param("tall", "expected a number", id="word"),
    ],
)
def test_bad_height_names_the_subject(tmp_path, value, match):
    path = write_pickle(tmp_path / "h.pkl", {"sub1": 1.7, "sub2": value})
    with pytest.raises(ClipError, match=match) as info:
        read_height_dict(path)
    assert info.value.field == "sub2"
    assert info.value.path == str(path)


@pytest.mark.parametrize("key", [3, 1.5, None, ("sub", 1), b"sub1"])
def test_non_string_key(tmp_path, key):
    path = write_pickle(tmp_path / "h.pkl", {"sub1": 1.7, key: 1.8})
    with pytest.raises(ClipError, match="string keys"):
        read_height_dict(path)


def test_missing_truncated_and_garbage_files(tmp_path):
    with pytest.raises(ClipError, match="not found"):
        read_height_dict(tmp_path / "missing.pkl")
    good = pickle.dumps({"sub1": np.float32(1.7), "sub2": np.float32(1.8)}, protocol=4)
    for name, data in [
        ("empty.pkl", b""),
        ("truncated.pkl", good[: len(good) // 2]),
        ("garbage.pkl", b"\x00\x01not a pickle"),
        ("text.pkl", b"sub1: 1.7\n"),
    ]:
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(ClipError) as info:
            read_height_dict(path)
        assert info.value.path == str(path)
