"""Generic .npy/.npz clips with a skeleton spec: round trips, conversions and bad input."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from hoidata.clip import REQUIRED_ROLES
from hoidata.errors import ClipError, ConfigError
from hoidata.generic import ObjectSpec, SkeletonSpec, read_generic, read_skeleton_spec
from hoidata.readers import ClipOptions, load_clip

#: A standing body in vaic's world (z up, metres), x forward, y left.
BODY_W: dict[str, tuple[float, float, float]] = {
    "Pelvis": (0.0, 0.0, 0.95),
    "L_Hip": (0.0, 0.1, 0.9),
    "R_Hip": (0.0, -0.1, 0.9),
    "L_Knee": (0.02, 0.1, 0.5),
    "R_Knee": (0.02, -0.1, 0.5),
    "L_Ankle": (0.0, 0.1, 0.08),
    "R_Ankle": (0.0, -0.1, 0.08),
    "L_Toe": (0.12, 0.1, 0.02),
    "R_Toe": (0.12, -0.1, 0.02),
    "Neck": (0.0, 0.0, 1.5),
    "L_Shoulder": (0.0, 0.18, 1.45),
    "R_Shoulder": (0.0, -0.18, 1.45),
    "L_Elbow": (0.0, 0.2, 1.17),
    "R_Elbow": (0.0, -0.2, 1.17),
    "L_Wrist": (0.0, 0.22, 0.92),
    "R_Wrist": (0.0, -0.22, 0.92),
    "Head": (0.0, 0.0, 1.65),
}
JOINT_NAMES = tuple(BODY_W)
ROLES = {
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
    "head": "Head",
    "neck": "Neck",
}
T = 3
S45 = np.sqrt(0.5)


def joints_w() -> np.ndarray:
    """(T, J, 3) world positions: the body walking 0.1 m forward per frame."""
    base = np.array(list(BODY_W.values()))
    return np.stack([base + [0.1 * k, 0.0, 0.0] for k in range(T)])


def y_up_cm(points_w: np.ndarray) -> np.ndarray:
    """World (z up, m) -> a y-up source in cm: (x, y, z)_w = (x, -z, y)_src / 100."""
    x, y, z = np.moveaxis(points_w, -1, 0)
    return np.stack([x, z, -y], axis=-1) * 100.0


def spec_dict(**changes) -> dict:
    spec = {
        "joint_names": list(JOINT_NAMES),
        "fps": 30,
        "up_axis": "z",
        "units": "m",
        "roles": dict(ROLES),
        "subject": "sub7",
        "subject_height_m": 1.7,
    }
    spec.update(changes)
    return spec


def write_spec(folder: Path, spec: dict, name: str = "skeleton.yaml") -> Path:
    path = folder / name
    if name.endswith(".json"):
        path.write_text(json.dumps(spec))
    else:
        path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def where(path: Path, field: str) -> str:
    """Regex for the start of a ClipError message naming file and field."""
    return f"{re.escape(path.name)}: field '{re.escape(field)}': "


# -- round trips -----------------------------------------------------------------------


def test_npz_round_trip_z_up_metres_with_wxyz_object(tmp_path: Path) -> None:
    quat = np.tile([S45, 0.0, 0.0, S45], (T, 1))  # 90 deg yaw, wxyz
    obj_pos = np.array([[0.5, 0.2, 0.8]] * T)
    np.savez(tmp_path / "take_01.npz", joint_pos=joints_w(), object_pos=obj_pos, object_quat=quat)
    spec = read_skeleton_spec(write_spec(tmp_path, spec_dict(object={"name": "box"})))
    clip = read_generic(tmp_path / "take_01.npz", spec)
    assert clip.name == "take_01"
    assert clip.source == str(tmp_path / "take_01.npz")
    assert clip.source_format == "generic"
    assert clip.fps == 30.0
    assert clip.joint_names == JOINT_NAMES
    assert clip.subject == "sub7" and clip.subject_height_m == 1.7
    np.testing.assert_allclose(clip.joint_pos_w, joints_w())
    (obj,) = clip.objects
    assert obj.name == "box" and not obj.has_mesh
    np.testing.assert_allclose(obj.pos_w, obj_pos)
    np.testing.assert_allclose(obj.quat_wxyz, quat)


def test_y_up_cm_with_xyzw_object_matches_hand_computed_values(tmp_path: Path) -> None:
    src = y_up_cm(joints_w())
    # Hand check of the fixture: L_Hip (0, 0.1, 0.9) m z-up is (0, 90, -10) cm y-up.
    np.testing.assert_allclose(src[0, JOINT_NAMES.index("L_Hip")], [0.0, 90.0, -10.0])
    obj_pos = np.array([[50.0, 80.0, -100.0]] * T)  # cm, y up
    # 90 deg about the source's up axis (y), stored xyzw; frame 2: 90 deg about source x.
    obj_quat_xyzw = np.array([[0.0, S45, 0.0, S45], [0.0, S45, 0.0, S45], [S45, 0.0, 0.0, S45]])
    np.savez(tmp_path / "c.npz", joints=src, obj_p=obj_pos, obj_q=obj_quat_xyzw)
    spec = spec_dict(
        up_axis="y",
        units="cm",
        joints_key="joints",
        object={"name": "chair", "pos_key": "obj_p", "quat_key": "obj_q", "quat_order": "xyzw"},
    )
    clip = read_generic(tmp_path / "c.npz", read_skeleton_spec(write_spec(tmp_path, spec)))
    np.testing.assert_allclose(clip.joint_pos_w, joints_w(), atol=1e-12)
    np.testing.assert_allclose(clip.joint_pos_w[0, 1], [0.0, 0.1, 0.9], atol=1e-12)
    obj = clip.objects[0]
    # (50, 80, -100) cm y-up -> (0.5, 1.0, 0.8) m z-up.
    np.testing.assert_allclose(obj.pos_w, [[0.5, 1.0, 0.8]] * T, atol=1e-12)
    # About source y (up) -> about world z; about source x -> about world x.
    np.testing.assert_allclose(obj.quat_wxyz[0], [S45, 0.0, 0.0, S45], atol=1e-12)
    np.testing.assert_allclose(obj.quat_wxyz[2], [S45, S45, 0.0, 0.0], atol=1e-12)


def test_npy_with_json_spec(tmp_path: Path) -> None:
    np.save(tmp_path / "walk.npy", joints_w().astype(np.float32))
    spec = read_skeleton_spec(write_spec(tmp_path, spec_dict(fps=50.0), "walk.json"))
    clip = read_generic(tmp_path / "walk.npy", spec)
    assert clip.fps == 50.0 and clip.objects == ()
    np.testing.assert_allclose(clip.joint_pos_w, joints_w(), atol=1e-6)


def test_overrides_win_over_the_spec(tmp_path: Path) -> None:
    np.save(tmp_path / "a.npy", joints_w() * 1000.0)
    spec = read_skeleton_spec(write_spec(tmp_path, spec_dict()))  # says metres, 30 fps
    clip = read_generic(tmp_path / "a.npy", spec, units="mm", fps=120.0)
    assert clip.fps == 120.0
    np.testing.assert_allclose(clip.joint_pos_w, joints_w())
    with pytest.raises(ConfigError, match="valid units: m, cm, mm, in"):
        read_generic(tmp_path / "a.npy", spec, units="ft")


def test_wrong_units_are_caught_by_the_height_check(tmp_path: Path) -> None:
    np.save(tmp_path / "a.npy", joints_w() * 100.0)  # cm, but the spec says m
    spec = read_skeleton_spec(write_spec(tmp_path, spec_dict()))
    with pytest.raises(
        ClipError, match=r"a\.npy: field 'joint_pos_w': .*set the input's unit to 'cm'"
    ):
        read_generic(tmp_path / "a.npy", spec)


def test_spec_built_in_code_is_validated() -> None:
    spec = SkeletonSpec(JOINT_NAMES, 30.0, "z", "m", ROLES, object=ObjectSpec("box"))
    assert spec.roles == ROLES and spec.object.quat_key == "object_quat"
    with pytest.raises(ClipError, match="field 'units': unknown length unit 'ft'"):
        SkeletonSpec(JOINT_NAMES, 30.0, "z", "ft", ROLES)


# -- bad specs -------------------------------------------------------------------------


def _without(key: str) -> dict:
    spec = spec_dict()
    del spec[key]
    return spec


def _roles(**changes) -> dict:
    roles = dict(ROLES)
    for k, v in changes.items():
        if v is None:
            del roles[k]
        else:
            roles[k] = v
    return spec_dict(roles=roles)


BAD_SPECS = [
    (_without("fps"), "fps", "missing required field"),
    (_without("roles"), "roles", "missing required field"),
    (_without("units"), "units", "missing required field"),
    (spec_dict(fps="thirty"), "fps", "expected a number, got str 'thirty'"),
    (spec_dict(fps=True), "fps", "expected a number, got bool"),
    (spec_dict(fps=0), "fps", "expected a positive frame rate, got 0.0"),
    (spec_dict(fps=-25), "fps", "expected a positive frame rate"),
    (spec_dict(joint_names="Pelvis"), "joint_names", "expected a list of names, got str"),
    (spec_dict(joint_names=[*JOINT_NAMES[:3], 7, *JOINT_NAMES[3:]]), "joint_names[3]", "expected a string, got int"),
    (spec_dict(joint_names=[*JOINT_NAMES, "L_Hip"]), "joint_names", "repeated: L_Hip"),
    (spec_dict(roles=["pelvis"]), "roles", "expected a mapping of role -> joint name, got list"),
    (_roles(left_foot="L_Ankle"), "roles.left_foot", "unknown role 'left_foot'; valid roles: pelvis, left_hip"),
    (_roles(head="Skull"), "roles.head", "names joint 'Skull', which is not in joint_names; joints: Pelvis, L_Hip"),
    (_roles(head=None), "roles", "must map roles head to joints"),
    (_roles(head=3), "roles.head", "expected a string, got int"),
    (spec_dict(units="feet"), "units", "unknown length unit 'feet'; valid units: m, cm, mm, in"),
    (spec_dict(units=1), "units", "expected a string"),
    (spec_dict(up_axis="x"), "up_axis", "unknown up axis 'x'; valid up axes: z, y"),
    (spec_dict(framerate=30), "framerate", "unknown key(s) 'framerate'; valid keys: joint_names, fps"),
    (spec_dict(joints_key=5), "joints_key", "expected a string"),
    (spec_dict(subject=3), "subject", "expected a string, got int 3"),
    (spec_dict(subject_height_m=175), "subject_height_m", "within [0.5, 2.6], got 175"),
    (spec_dict(object="box"), "object", "expected a mapping with a 'name'"),
    (spec_dict(object={"pos_key": "p"}), "object.name", "missing required field"),
    (spec_dict(object={"name": "box", "mesh": "box.obj"}), "object.mesh", "unknown key(s) 'mesh'; valid keys: name, pos_key"),
    (spec_dict(object={"name": "box", "quat_order": "zyxw"}), "object.quat_order", "valid orders: wxyz, xyzw"),
    (spec_dict(object={"name": "box", "quat_key": "object_pos"}), "object.quat_key", "both 'object_pos'"),
]  # fmt: skip


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
@pytest.mark.parametrize(("spec", "field", "message"), BAD_SPECS)
def test_bad_spec_names_file_and_field(
    tmp_path: Path, suffix: str, spec: dict, field: str, message: str
) -> None:
    path = write_spec(tmp_path, spec, f"body.skeleton{suffix}")
    with pytest.raises(ClipError, match=where(path, field) + ".*" + re.escape(message)) as info:
        read_skeleton_spec(path)
    assert info.value.path == str(path) and info.value.field == field


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("joint_names: [a, b\nfps: 30\n", "not a valid YAML/JSON skeleton spec"),
        ("- a\n- b\n", "expected a mapping of spec fields at the top level, got list"),
        ("# nothing\n", "the skeleton spec is empty"),
    ],
)
def test_unparsable_spec(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "skeleton.yml"
    path.write_text(text)
    with pytest.raises(ClipError, match=re.escape(f"{path}: {message}")):
        read_skeleton_spec(path)


def test_missing_spec_file(tmp_path: Path) -> None:
    with pytest.raises(ClipError, match="nope.yaml: skeleton spec file not found"):
        read_skeleton_spec(tmp_path / "nope.yaml")


# -- bad data --------------------------------------------------------------------------


@pytest.fixture
def box_spec(tmp_path: Path) -> SkeletonSpec:
    return read_skeleton_spec(write_spec(tmp_path, spec_dict(object={"name": "box"})))


def _arrays(**changes) -> dict[str, np.ndarray]:
    arrays = {
        "joint_pos": joints_w(),
        "object_pos": np.zeros((T, 3)),
        "object_quat": np.tile([1.0, 0.0, 0.0, 0.0], (T, 1)),
    }
    for k, v in changes.items():
        if v is None:
            del arrays[k]
        else:
            arrays[k] = v
    return arrays


BAD_ARRAYS = [
    (_arrays(joint_pos=joints_w()[:, :16]), "joint_pos", r"expected shape (T, 17, 3), got (3, 16, 3)"),
    (_arrays(joint_pos=joints_w()[..., :2]), "joint_pos", r"expected shape (T, 17, 3), got (3, 17, 2)"),
    (_arrays(joint_pos=joints_w().reshape(T, -1)), "joint_pos", r"expected shape (T, 17, 3), got (3, 51)"),
    (_arrays(joint_pos=np.full((T, 17, 3), "a")), "joint_pos", "expected a real-valued numeric array, got dtype <U1"),
    (_arrays(object_pos=np.zeros((T - 1, 3))), "object_pos", "expected shape (3, 3), got (2, 3) (one row per frame"),
    (_arrays(object_quat=np.zeros((T, 3))), "object_quat", "expected shape (3, 4), got (3, 3)"),
    (_arrays(object_quat=np.zeros((T + 1, 4))), "object_quat", "expected shape (3, 4), got (4, 4)"),
    (_arrays(joint_pos=None, joints=joints_w()), "joint_pos", "holds no joint positions under 'joint_pos'; its keys: joints, object_pos"),
    (_arrays(object_quat=None), "object_quat", "holds no object orientations under 'object_quat'"),
]  # fmt: skip


@pytest.mark.parametrize(("arrays", "field", "message"), BAD_ARRAYS)
def test_bad_arrays_name_file_and_key(
    tmp_path: Path, box_spec: SkeletonSpec, arrays: dict, field: str, message: str
) -> None:
    path = tmp_path / "clip.npz"
    np.savez(path, **arrays)
    with pytest.raises(ClipError, match=where(path, field) + ".*" + re.escape(message)):
        read_generic(path, box_spec)


def test_truncated_npz(tmp_path: Path, box_spec: SkeletonSpec) -> None:
    path = tmp_path / "cut.npz"
    np.savez_compressed(path, **_arrays())
    data = path.read_bytes()
    for cut in (len(data) // 2, 40):
        path.write_bytes(data[:cut])
        with pytest.raises(ClipError, match=r"cut\.npz: not a readable \.npy/\.npz file"):
            read_generic(path, box_spec)


def test_corrupt_member_of_npz(tmp_path: Path, box_spec: SkeletonSpec) -> None:
    path = tmp_path / "bad.npz"
    np.savez_compressed(path, **_arrays())
    data = bytearray(path.read_bytes())
    start = data.index(b"joint_pos.npy") + 40  # inside the compressed member
    data[start : start + 64] = bytes(64)
    path.write_bytes(bytes(data))
    with pytest.raises(ClipError, match=r"bad\.npz: not a readable"):
        read_generic(path, box_spec)


def test_pickled_arrays_are_refused(tmp_path: Path, box_spec: SkeletonSpec) -> None:
    path = tmp_path / "pickled.npz"
    obj = np.empty((T, 17, 3), dtype=object)
    obj[...] = 1.0
    np.savez(path, **_arrays(joint_pos=obj))
    with pytest.raises(ClipError, match=r"pickled\.npz: not a readable .*allow_pickle"):
        read_generic(path, box_spec)


def test_not_numpy_at_all(tmp_path: Path, box_spec: SkeletonSpec) -> None:
    path = tmp_path / "text.npy"
    path.write_text("joint_pos = [1, 2, 3]\n")
    with pytest.raises(ClipError, match=r"text\.npy: not a readable"):
        read_generic(path, box_spec)


def test_npy_cannot_carry_a_declared_object(tmp_path: Path, box_spec: SkeletonSpec) -> None:
    np.save(tmp_path / "a.npy", joints_w())
    with pytest.raises(ClipError, match=r"a\.npy: the spec declares object 'box'"):
        read_generic(tmp_path / "a.npy", box_spec)


def test_npy_shape_mismatch(tmp_path: Path) -> None:
    np.save(tmp_path / "a.npy", joints_w()[:, :10])
    spec = read_skeleton_spec(write_spec(tmp_path, spec_dict()))
    with pytest.raises(
        ClipError, match=r"a\.npy: field 'joint_pos': expected shape \(T, 17, 3\), got \(3, 10, 3\)"
    ):
        read_generic(tmp_path / "a.npy", spec)


def test_non_finite_and_too_short_data_fail_validation(tmp_path: Path) -> None:
    spec = read_skeleton_spec(write_spec(tmp_path, spec_dict()))
    bad = joints_w()
    bad[1, 4, 2] = np.nan
    np.save(tmp_path / "nan.npy", bad)
    with pytest.raises(ClipError, match=r"nan\.npy: field 'joint_pos_w': .*frames 1"):
        read_generic(tmp_path / "nan.npy", spec)
    np.save(tmp_path / "one.npy", joints_w()[:1])
    with pytest.raises(
        ClipError, match=r"one\.npy: field 'joint_pos_w': expected at least 2 frames"
    ):
        read_generic(tmp_path / "one.npy", spec)


# -- through the readers ---------------------------------------------------------------

BOX_OBJ = """v -0.1 -0.1 -0.1
v 0.1 -0.1 -0.1
v 0.1 0.1 -0.1
v -0.1 0.1 -0.1
v -0.1 -0.1 0.1
v 0.1 -0.1 0.1
v 0.1 0.1 0.1
v -0.1 0.1 0.1
f 1 3 2
f 1 4 3
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 2 3 7
f 2 7 6
f 3 4 8
f 3 8 7
f 4 1 5
f 4 5 8
"""


def test_load_clip_finds_the_spec_beside_the_file(tmp_path: Path) -> None:
    write_spec(tmp_path, spec_dict(up_axis="y", units="cm", object={"name": "box"}))
    quat_src = np.tile([S45, 0.0, S45, 0.0], (T, 1))  # 90 deg about source y, wxyz
    np.savez(
        tmp_path / "sub7_box_1.npz",
        joint_pos=y_up_cm(joints_w()),
        object_pos=np.tile([10.0, 20.0, 30.0], (T, 1)),
        object_quat=quat_src,
    )
    clip = load_clip(tmp_path / "sub7_box_1.npz", ClipOptions(require_mesh=False))
    assert clip.source_format == "generic" and clip.name == "sub7_box_1"
    np.testing.assert_allclose(clip.joint_pos_w, joints_w(), atol=1e-12)
    np.testing.assert_allclose(clip.objects[0].pos_w[0], [0.1, -0.3, 0.2], atol=1e-12)
    np.testing.assert_allclose(clip.objects[0].quat_wxyz[0], [S45, 0.0, 0.0, S45], atol=1e-12)
    assert not clip.objects[0].has_mesh

    (tmp_path / "box.obj").write_text(BOX_OBJ)
    clip = load_clip(tmp_path / "sub7_box_1.npz")
    assert clip.objects[0].has_mesh and clip.objects[0].mesh_vertices.shape == (8, 3)


def _write_box_take(folder: Path) -> None:
    """A generic take (take.npz and its spec) carrying an object 'box' at rest."""
    write_spec(folder, spec_dict(object={"name": "box"}))
    np.savez(
        folder / "take.npz",
        joint_pos=joints_w(),
        object_pos=np.tile([0.5, 0.0, 0.5], (T, 1)),
        object_quat=np.tile([1.0, 0.0, 0.0, 0.0], (T, 1)),
    )


@pytest.mark.parametrize(
    ("scale", "flatten", "message"),
    [(100.0, False, "20 m across"), (1000.0, False, "rescale the mesh"), (1.0, True, "flat")],
)
def test_object_mesh_in_other_units_or_flat_is_a_clear_error(
    tmp_path: Path, scale: float, flatten: bool, message: str
) -> None:
    """A mesh in cm or mm (once retargeted silently, the robot inside a 100 m box) or a
    flat one (once an 'unexpected ValueError' from MuJoCo) is a MeshError naming it."""
    from hoidata.errors import MeshError

    _write_box_take(tmp_path)
    lines = []
    for line in BOX_OBJ.splitlines():
        if line.startswith("v "):
            x, y, z = (float(c) * scale for c in line.split()[1:])
            line = f"v {x} {y} {0.0 if flatten else z}"
        lines.append(line)
    mesh = tmp_path / "box.obj"
    mesh.write_text("\n".join(lines) + "\n")
    with pytest.raises(MeshError, match=re.escape(str(mesh)) + ".*" + message):
        load_clip(tmp_path / "take.npz")


def test_load_clip_prefers_the_clip_specific_spec(tmp_path: Path) -> None:
    write_spec(tmp_path, spec_dict(units="cm"))
    write_spec(tmp_path, spec_dict(units="mm", fps=25), "run.skeleton.yaml")
    np.save(tmp_path / "run.npy", joints_w() * 1000.0)
    clip = load_clip(tmp_path / "run.npy")
    assert clip.fps == 25.0
    np.testing.assert_allclose(clip.joint_pos_w, joints_w())


def test_docs_example_spec_is_valid(tmp_path: Path) -> None:
    doc = (Path(__file__).resolve().parents[1] / "docs" / "skeleton_spec.md").read_text()
    blocks = re.findall(r"```yaml\n(.*?)```", doc, flags=re.DOTALL)
    assert blocks, "docs/skeleton_spec.md has no yaml example"
    path = tmp_path / "skeleton.yaml"
    path.write_text(blocks[0])
    spec = read_skeleton_spec(path)
    assert set(REQUIRED_ROLES) <= set(spec.roles)
    assert len(spec.joint_names) == 52 and spec.object is not None


OMOMO_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "omomo"


@pytest.mark.slow
@pytest.mark.skipif(
    not (OMOMO_DIR / "sub3_largebox_003.pt").is_file(), reason="no shared OMOMO data"
)
def test_real_omomo_clip_through_the_docs_spec(tmp_path: Path) -> None:
    """The real OMOMO clip, re-expressed as y-up cm with xyzw object quaternions (the docs
    example spec), reads back as the OMOMO reader reads it."""
    from hoidata.omomo import read_omomo
    from hoidata.rotations import quat_conj, quat_mul, wxyz_to_xyzw

    ref = read_omomo(OMOMO_DIR / "sub3_largebox_003.pt")
    obj = ref.objects[0]
    a = np.array([S45, S45, 0.0, 0.0])  # y up -> z up: +90 deg about x
    quat_src = quat_mul(quat_mul(quat_conj(a), obj.quat_wxyz), a)
    npz = tmp_path / "sub3_largebox_003.npz"
    np.savez(
        npz,
        joint_pos=y_up_cm(ref.joint_pos_w),
        object_pos=y_up_cm(obj.pos_w),
        object_quat=wxyz_to_xyzw(quat_src),
    )
    doc = (Path(__file__).resolve().parents[1] / "docs" / "skeleton_spec.md").read_text()
    (tmp_path / "skeleton.yaml").write_text(re.findall(r"```yaml\n(.*?)```", doc, re.DOTALL)[0])
    clip = load_clip(npz, ClipOptions(objects_dir=OMOMO_DIR))
    np.testing.assert_allclose(clip.joint_pos_w, ref.joint_pos_w, atol=1e-9)
    np.testing.assert_allclose(clip.objects[0].pos_w, obj.pos_w, atol=1e-9)
    dots = np.abs(np.sum(clip.objects[0].quat_wxyz * obj.quat_wxyz, axis=-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)
    assert clip.objects[0].has_mesh and clip.subject == "sub3" and clip.subject_height_m == 1.94
    assert dict(clip.roles) == dict(ref.roles)


def test_a_mesh_changed_on_disk_is_checked_again(tmp_path: Path) -> None:
    """The size check runs once per mesh as read (`load_mesh`'s cache: path, size and
    time): the same file gives the same read-only vertex array again, and the file
    rewritten flat is read anew and refused."""
    from hoidata.errors import MeshError

    _write_box_take(tmp_path)
    mesh = tmp_path / "box.obj"
    mesh.write_text(BOX_OBJ)
    first = load_clip(tmp_path / "take.npz").objects[0].mesh_vertices
    assert load_clip(tmp_path / "take.npz").objects[0].mesh_vertices is first
    flat = [
        f"v {line.split()[1]} {line.split()[2]} 0.000" if line.startswith("v ") else line
        for line in BOX_OBJ.splitlines()
    ]
    mesh.write_text("\n".join(flat) + "\n# rewritten\n")
    with pytest.raises(MeshError, match="flat"):
        load_clip(tmp_path / "take.npz")
