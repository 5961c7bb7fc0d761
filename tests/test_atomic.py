"""Atomic writes: the target appears only when the whole write succeeded."""

from __future__ import annotations

import os

import numpy as np
import pytest

from hoidata.atomic import atomic_open, atomic_path


class Boom(Exception):
    pass


def test_atomic_open_writes_on_success(tmp_path):
    target = tmp_path / "out.txt"
    with atomic_open(target) as fh:
        fh.write("hello\n")
        fh.flush()
        # Not yet under the final name while the block runs.
        assert not target.exists()
        assert fh.name != str(target)
        assert os.path.dirname(fh.name) == str(tmp_path)
    assert target.read_text() == "hello\n"
    assert os.listdir(tmp_path) == ["out.txt"]


def test_atomic_open_binary_and_encoding(tmp_path):
    with atomic_open(tmp_path / "b.bin", "wb") as fh:
        fh.write(b"\x00\xff")
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\xff"
    with atomic_open(tmp_path / "u.txt", encoding="utf-16") as fh:
        fh.write("høyde")
    assert (tmp_path / "u.txt").read_text(encoding="utf-16") == "høyde"


def test_atomic_open_exception_leaves_nothing(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(Boom), atomic_open(target) as fh:
        fh.write("half of it")
        fh.flush()
        raise Boom
    assert not target.exists()
    assert os.listdir(tmp_path) == []


def test_atomic_open_exception_keeps_previous_content(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(Boom), atomic_open(target) as fh:
        fh.write("new")
        raise Boom
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["out.txt"]


def test_atomic_open_replaces_on_success(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old content that is longer")
    with atomic_open(target) as fh:
        fh.write("new")
    assert target.read_text() == "new"
    assert os.listdir(tmp_path) == ["out.txt"]


def test_atomic_open_creates_parent_folders(tmp_path):
    target = tmp_path / "a" / "b" / "out.txt"
    with atomic_open(str(target)) as fh:
        fh.write("x")
    assert target.read_text() == "x"


def test_atomic_open_keyboard_interrupt_leaves_nothing(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(KeyboardInterrupt), atomic_open(target) as fh:
        fh.write("x")
        raise KeyboardInterrupt
    assert os.listdir(tmp_path) == []


def test_atomic_path_suffix_and_cleanup(tmp_path):
    target = tmp_path / "arrays.npz"
    with atomic_path(target, suffix=".npz") as tmp:
        assert tmp.parent == tmp_path and tmp.name.endswith(".npz") and tmp != target
        np.savez(tmp, x=np.arange(3))
        assert sorted(os.listdir(tmp_path)) == [tmp.name]  # savez added no second suffix
    assert os.listdir(tmp_path) == ["arrays.npz"]
    with np.load(target) as z:
        np.testing.assert_array_equal(z["x"], [0, 1, 2])


def test_atomic_path_exception_leaves_nothing(tmp_path):
    target = tmp_path / "arrays.npz"
    with pytest.raises(Boom), atomic_path(target, suffix=".npz") as tmp:
        np.savez(tmp, x=np.arange(3))
        assert tmp.exists()
        raise Boom
    assert os.listdir(tmp_path) == []


def test_atomic_path_writer_that_never_creates_the_file(tmp_path):
    # A writer that removes its temporary file and fails must not raise a second error.
    target = tmp_path / "out.txt"
    with pytest.raises(Boom), atomic_path(target) as tmp:
        tmp.unlink()
        raise Boom
    assert os.listdir(tmp_path) == []


def test_unwritable_places_are_output_errors_naming_them(tmp_path):
    """A file where the folder should be, or a folder where the file should be, is an
    OutputError naming the path (once a bare FileExistsError / IsADirectoryError)."""
    from hoidata.errors import OutputError

    blocker = tmp_path / "taken"
    blocker.write_text("a file")
    with pytest.raises(OutputError, match=f"{blocker}: the output folder is a file"):
        with atomic_open(blocker / "out.txt") as fh:
            fh.write("x")
    with pytest.raises(OutputError, match=f"{blocker}.*cannot create the output folder"):
        with atomic_open(blocker / "sub" / "out.txt") as fh:
            fh.write("x")
    folder = tmp_path / "out.txt"
    folder.mkdir()
    with pytest.raises(OutputError, match=f"{folder}: cannot write here"):
        with atomic_open(folder) as fh:
            fh.write("x")
    assert sorted(os.listdir(tmp_path)) == ["out.txt", "taken"]  # no temporary left
