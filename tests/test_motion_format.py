"""The robot motion .npz format: round trips, validation, bad files and atomic saves."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from hoidata.errors import MotionError
from hoidata.motion import MOTION_FORMAT, RobotMotion, is_motion_file

T = 5
JOINTS = ("left_hip", "right_hip", "waist")
BODIES = ("pelvis", "torso")


def _unit(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def make_motion(with_object: bool = True, **overrides) -> RobotMotion:
    rng = np.random.default_rng(0)
    qpos = rng.normal(size=(T, 7 + len(JOINTS)))
    qpos[:, 3:7] /= np.linalg.norm(qpos[:, 3:7], axis=1, keepdims=True)
    fields = dict(
        fps=30.0,
        qpos=qpos,
        joint_names=JOINTS,
        body_names=BODIES,
        body_pos_w=rng.normal(size=(T, len(BODIES), 3)),
        body_quat_w=_unit(rng.normal(size=(T, len(BODIES), 4))),
        robot="menagerie:unitree_g1/g1_mjlab",
        source="/data/sub3_largebox_003.pt",
        settings={"ik": {"iterations": 20, "damping": 1e-3}, "names": ["a", "b"], "flag": True},
        extras={
            "contact": rng.integers(0, 2, size=(T, 2)).astype(bool),
            "phase": rng.uniform(size=T).astype(np.float32),
        },
    )
    if with_object:
        fields.update(
            object_name="largebox",
            object_pos_w=rng.normal(size=(T, 3)),
            object_quat_w=_unit(rng.normal(size=(T, 4))),
            object_mesh_vertices=rng.normal(size=(8, 3)),
            object_mesh_faces=rng.integers(0, 8, size=(12, 3)),
            human_joint_names=("Hips", "Head", "LeftHand", "RightHand"),
            human_joint_pos_w=rng.normal(size=(T, 4, 3)),
        )
    fields.update(overrides)
    return RobotMotion(**fields)


def as_stored(arr: np.ndarray | None, dtype) -> np.ndarray | None:
    """What the file keeps of an array stored with `dtype`, read back as float64."""
    return None if arr is None else np.asarray(arr).astype(dtype).astype(np.float64)


def assert_same_motion(got: RobotMotion, want: RobotMotion) -> None:
    assert got.fps == want.fps
    np.testing.assert_array_equal(got.qpos, want.qpos)  # float64 on disk: exact
    assert got.qpos.dtype == np.float64
    assert got.joint_names == want.joint_names and type(got.joint_names) is tuple
    assert got.body_names == want.body_names and type(got.body_names) is tuple
    np.testing.assert_array_equal(got.body_pos_w, as_stored(want.body_pos_w, np.float32))
    np.testing.assert_array_equal(got.body_quat_w, as_stored(want.body_quat_w, np.float32))
    np.testing.assert_allclose(got.body_pos_w, want.body_pos_w, rtol=1e-6, atol=1e-6)
    assert got.object_name == want.object_name
    for name in ("object_pos_w", "object_quat_w"):
        if getattr(want, name) is None:
            assert getattr(got, name) is None
        else:
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
    if want.object_mesh_vertices is None:
        assert got.object_mesh_vertices is None and got.object_mesh_faces is None
    else:
        np.testing.assert_array_equal(
            got.object_mesh_vertices, as_stored(want.object_mesh_vertices, np.float32)
        )
        np.testing.assert_array_equal(got.object_mesh_faces, want.object_mesh_faces)
        assert np.issubdtype(got.object_mesh_faces.dtype, np.integer)
    assert got.human_joint_names == want.human_joint_names
    if want.human_joint_pos_w is None:
        assert got.human_joint_pos_w is None
    else:
        np.testing.assert_array_equal(
            got.human_joint_pos_w, as_stored(want.human_joint_pos_w, np.float32)
        )
    assert got.robot == want.robot
    assert got.source == want.source
    assert got.settings == want.settings
    assert got.extras.keys() == want.extras.keys()
    for key, value in want.extras.items():
        np.testing.assert_array_equal(got.extras[key], value)
        assert got.extras[key].dtype == np.asarray(value).dtype
    assert got.num_frames == want.num_frames
    assert got.has_object == want.has_object


# -- round trips --------------------------------------------------------------------------


@pytest.mark.parametrize("with_object", [True, False], ids=["object", "no-object"])
def test_save_load_round_trip(tmp_path, with_object):
    motion = make_motion(with_object)
    path = motion.save(tmp_path / "clip.npz")
    assert path == tmp_path / "clip.npz"
    assert os.listdir(tmp_path) == ["clip.npz"]
    assert_same_motion(RobotMotion.load(path), motion)


def test_round_trip_minimal_motion(tmp_path):
    motion = RobotMotion(
        fps=50.0,
        qpos=np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]),
        joint_names=(),
        body_names=("pelvis",),
        body_pos_w=np.zeros((1, 1, 3)),
        body_quat_w=np.tile([1.0, 0.0, 0.0, 0.0], (1, 1, 1)),
    )
    loaded = RobotMotion.load(motion.save(tmp_path / "one.npz"))
    assert_same_motion(loaded, motion)
    assert loaded.settings == {} and loaded.extras == {} and loaded.robot == ""


def test_round_trip_object_without_mesh(tmp_path):
    motion = make_motion(True, object_mesh_vertices=None, object_mesh_faces=None)
    assert_same_motion(RobotMotion.load(motion.save(tmp_path / "m.npz")), motion)


def test_save_overwrites_and_creates_folders(tmp_path):
    target = tmp_path / "a" / "b" / "clip.npz"
    make_motion(False).save(target)
    second = make_motion(True, fps=60.0)
    second.save(target)
    assert RobotMotion.load(target).fps == 60.0
    assert os.listdir(target.parent) == ["clip.npz"]


def test_save_without_npz_suffix_keeps_the_name(tmp_path):
    # np.savez appends '.npz' to bare names; the save must still land on the given path.
    path = make_motion(False).save(tmp_path / "clip.motion")
    assert os.listdir(tmp_path) == ["clip.motion"]
    assert_same_motion(RobotMotion.load(path), make_motion(False))


def test_accessors():
    motion = make_motion(True)
    np.testing.assert_array_equal(motion.root_pos_w, motion.qpos[:, :3])
    np.testing.assert_array_equal(motion.root_quat_wxyz, motion.qpos[:, 3:7])
    np.testing.assert_array_equal(motion.joint_pos, motion.qpos[:, 7:])
    assert motion.num_frames == T and motion.has_object
    assert not make_motion(False).has_object


# -- validation ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"qpos": np.zeros((T, 7 + len(JOINTS) + 1))}, "qpos"),
        ({"qpos": np.zeros((T, 9))}, "qpos"),
        ({"qpos": np.zeros(7 + len(JOINTS))}, "qpos"),
        ({"qpos": np.zeros((0, 7 + len(JOINTS)))}, "qpos"),
        ({"qpos": np.full((T, 7 + len(JOINTS)), np.nan)}, "qpos"),
        ({"fps": 0.0}, "fps"),
        ({"fps": -30.0}, "fps"),
        ({"fps": float("nan")}, "fps"),
        ({"fps": float("inf")}, "fps"),
        ({"body_pos_w": np.zeros((T, len(BODIES) + 1, 3))}, "body_pos_w"),
        ({"body_pos_w": np.zeros((T + 1, len(BODIES), 3))}, "body_pos_w"),
        ({"body_quat_w": np.zeros((T, len(BODIES), 3))}, "body_quat_w"),
        ({"body_names": BODIES + ("extra",)}, "body_pos_w"),
        ({"body_quat_w": np.full((T, len(BODIES), 4), np.inf)}, "body_quat_w"),
        ({"object_pos_w": None}, "object_pos_w"),
        ({"object_pos_w": np.zeros((T + 1, 3))}, "object_pos_w"),
        ({"object_quat_w": None}, "object_quat_w"),
        ({"object_quat_w": np.zeros((T, 3))}, "object_quat_w"),
        ({"human_joint_pos_w": np.zeros((T, 3, 3))}, "human_joint_pos_w"),
        # issue 15: NaN object positions, a zero object quaternion, absurd frame rates
        ({"object_pos_w": np.full((T, 3), np.nan)}, "object_pos_w"),
        ({"object_quat_w": np.zeros((T, 4))}, "object_quat_w"),
        ({"body_quat_w": np.full((T, len(BODIES), 4), 0.9)}, "body_quat_w"),
        ({"qpos": np.zeros((T, 7 + len(JOINTS)))}, "qpos"),
        ({"human_joint_pos_w": np.full((T, 4, 3), np.inf)}, "human_joint_pos_w"),
        ({"object_mesh_vertices": np.full((8, 3), np.nan)}, "object_mesh_vertices"),
        ({"fps": 1e-300}, "fps"),
        ({"fps": 1e300}, "fps"),
        ({"fps": 0.5}, "fps"),
    ],
)
def test_validation_names_the_field(overrides, field):
    with pytest.raises(MotionError) as info:
        make_motion(True, **overrides)
    assert info.value.field == field
    assert f"field '{field}'" in str(info.value)


def test_object_name_without_object_arrays():
    with pytest.raises(MotionError) as info:
        make_motion(False, object_name="largebox")
    assert info.value.field == "object_pos_w"
    assert "object_pos_w" in str(info.value)


def test_validate_names_a_path(tmp_path):
    motion = make_motion(False)
    motion.validate(path=tmp_path / "x.npz")  # valid: no error
    broken = dataclasses.replace(motion, fps=30.0)
    object.__setattr__(broken, "qpos", np.zeros((T, 3)))
    with pytest.raises(MotionError) as info:
        broken.validate(path=tmp_path / "x.npz")
    assert info.value.path == str(tmp_path / "x.npz")
    assert str(tmp_path / "x.npz") in str(info.value)


def test_mesh_vertices_without_faces_is_a_motion_error(tmp_path):
    with pytest.raises(MotionError) as info:
        motion = make_motion(True, object_mesh_faces=None)
        motion.save(tmp_path / "m.npz")
    assert info.value.field == "object_mesh_faces"


# -- bad files ----------------------------------------------------------------------------


def test_load_missing_file(tmp_path):
    with pytest.raises(MotionError, match="not found") as info:
        RobotMotion.load(tmp_path / "nope.npz")
    assert info.value.path == str(tmp_path / "nope.npz")


def test_load_truncated_file(tmp_path):
    path = make_motion(True).save(tmp_path / "clip.npz")
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(MotionError) as info:
        RobotMotion.load(path)
    assert info.value.path == str(path)
    assert str(path) in str(info.value)
    assert os.listdir(tmp_path) == ["clip.npz"]
    assert not is_motion_file(path)


def test_load_empty_and_garbage_files(tmp_path):
    for name, content in [("empty.npz", b""), ("garbage.npz", b"not a zip at all" * 10)]:
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(MotionError) as info:
            RobotMotion.load(path)
        assert str(path) in str(info.value)
        assert not is_motion_file(path)
    assert sorted(os.listdir(tmp_path)) == ["empty.npz", "garbage.npz"]


def test_load_corrupted_file_is_a_motion_error(tmp_path):
    raw = make_motion(True).save(tmp_path / "clip.npz").read_bytes()
    path = tmp_path / "bad.npz"
    for offset in range(40, len(raw) - 22, 23):
        corrupted = bytearray(raw)
        corrupted[offset] ^= 0xFF
        path.write_bytes(bytes(corrupted))
        try:
            RobotMotion.load(path)
        except MotionError as exc:
            assert str(path) in str(exc)


def _rewrite(path, **changes) -> None:
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    for key, value in changes.items():
        if value is None:
            data.pop(key)
        else:
            data[key] = value
    path.unlink()
    np.savez(path, **data)


def test_load_without_format_key(tmp_path):
    path = make_motion(True).save(tmp_path / "clip.npz")
    _rewrite(path, format=None)
    with pytest.raises(MotionError) as info:
        RobotMotion.load(path)
    assert info.value.field == "format" and str(path) in str(info.value)
    assert not is_motion_file(path)


def test_load_wrong_format(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, format=np.array("something.else"), qpos=np.zeros((2, 7)))
    with pytest.raises(MotionError, match="something.else") as info:
        RobotMotion.load(path)
    assert info.value.field == "format"


@pytest.mark.parametrize("key", ["fps", "qpos", "joint_names", "body_pos_w", "object_pos_w"])
def test_load_missing_field(tmp_path, key):
    path = make_motion(True).save(tmp_path / "clip.npz")
    _rewrite(path, **{key: None})
    with pytest.raises(MotionError) as info:
        RobotMotion.load(path)
    assert info.value.field == key
    assert str(path) in str(info.value)


def test_load_wrong_shape_names_file_and_field(tmp_path):
    path = make_motion(True).save(tmp_path / "clip.npz")
    _rewrite(path, body_quat_w=np.zeros((T, len(BODIES), 3), dtype=np.float32))
    with pytest.raises(MotionError) as info:
        RobotMotion.load(path)
    assert info.value.field == "body_quat_w"
    assert info.value.path == str(path)


def test_load_bad_settings_json(tmp_path):
    path = make_motion(True).save(tmp_path / "clip.npz")
    _rewrite(path, settings_json=np.array("{not json"))
    with pytest.raises(MotionError) as info:
        RobotMotion.load(path)
    assert info.value.field == "settings_json"


def test_load_refuses_pickled_object_arrays(tmp_path):
    path = make_motion(True).save(tmp_path / "clip.npz")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["extra/evil"] = np.array([{"a": 1}], dtype=object)
    path.unlink()
    np.savez(path, **data)
    with pytest.raises(MotionError):
        RobotMotion.load(path)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("fps", np.array([30.0, 60.0])),
        ("fps", np.array("fast")),
        ("qpos", np.full((T, 7 + len(JOINTS)), "x")),
        ("joint_names", np.array(3)),
    ],
)
def test_load_malformed_field_is_a_motion_error(tmp_path, key, value):
    path = make_motion(True).save(tmp_path / "clip.npz")
    _rewrite(path, **{key: value})
    with pytest.raises(MotionError) as info:
        RobotMotion.load(path)
    assert info.value.field == key


# -- is_motion_file -----------------------------------------------------------------------


def test_is_motion_file(tmp_path):
    good = make_motion(False).save(tmp_path / "good.npz")
    assert is_motion_file(good)
    assert is_motion_file(str(good))

    renamed = tmp_path / "good.bin"
    renamed.write_bytes(good.read_bytes())
    assert not is_motion_file(renamed)  # by suffix first

    other = tmp_path / "other.npz"
    np.savez(other, format=np.array("not." + MOTION_FORMAT), x=np.zeros(3))
    assert not is_motion_file(other)

    plain = tmp_path / "plain.npz"
    np.savez(plain, x=np.zeros(3))
    assert not is_motion_file(plain)

    text = tmp_path / "text.npz"
    text.write_text("hello")
    assert not is_motion_file(text)

    folder = tmp_path / "folder.npz"
    folder.mkdir()
    assert not is_motion_file(folder)
    assert not is_motion_file(tmp_path / "missing.npz")


# -- atomic save --------------------------------------------------------------------------


def _failing_savez(monkeypatch, written: list):
    import hoidata.motion as motion_module

    real = motion_module.write_npz

    def savez_then_fail(file, *args, **kwds):
        real(file, *args, **kwds)
        written.append(os.fspath(file))
        assert os.path.getsize(file) > 0
        raise RuntimeError("disk full (simulated)")

    monkeypatch.setattr(motion_module, "write_npz", savez_then_fail)


def test_write_npz_is_an_npz_numpy_reads(tmp_path):
    """The fast writer (floats stored, the rest deflated at zlib level 1) writes what
    np.savez_compressed does: the same members, arrays and dtypes, read back by np.load
    and read_npz."""
    import zipfile

    from hoidata.motion import read_npz, write_npz

    rng = np.random.default_rng(0)
    arrays = {
        "format": np.array("vaic.robot_motion"),
        "qpos": rng.normal(size=(7, 36)),
        "object_mesh_faces": rng.integers(0, 100, size=(50, 3)).astype(np.int32),
        "names": np.array(["a", "bc"], dtype=np.str_),
        "extra/flags": rng.random((7, 2)) > 0.5,
    }
    ours, ref = tmp_path / "ours.npz", tmp_path / "ref.npz"
    write_npz(ours, arrays)
    np.savez_compressed(ref, **arrays)
    with np.load(ours, allow_pickle=False) as a, np.load(ref, allow_pickle=False) as b:
        assert a.files == b.files
        for k in b.files:
            assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape
            np.testing.assert_array_equal(a[k], b[k])
    back = read_npz(ours)
    assert set(back) == set(arrays)
    np.testing.assert_array_equal(back["qpos"], arrays["qpos"])
    with zipfile.ZipFile(ours) as z:
        method = {i.filename: i.compress_type for i in z.infolist()}
    assert method["qpos.npy"] == zipfile.ZIP_STORED
    assert method["object_mesh_faces.npy"] == method["names.npy"] == zipfile.ZIP_DEFLATED


def test_save_is_atomic_on_failure(tmp_path, monkeypatch):
    written: list[str] = []
    _failing_savez(monkeypatch, written)
    target = tmp_path / "clip.npz"
    with pytest.raises(RuntimeError, match="simulated"):
        make_motion(True).save(target)
    assert len(written) == 1 and written[0] != str(target)  # it wrote to a temporary file
    assert os.path.dirname(written[0]) == str(tmp_path)  # beside the target
    assert not target.exists()
    assert os.listdir(tmp_path) == []


def test_failed_save_keeps_the_previous_file(tmp_path, monkeypatch):
    target = tmp_path / "clip.npz"
    first = make_motion(False)
    first.save(target)
    before = target.read_bytes()
    _failing_savez(monkeypatch, [])
    with pytest.raises(RuntimeError):
        make_motion(True).save(target)
    assert target.read_bytes() == before
    assert os.listdir(tmp_path) == ["clip.npz"]
    monkeypatch.undo()
    assert_same_motion(RobotMotion.load(target), first)
