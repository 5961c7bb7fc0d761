"""BVH: parsing, forward kinematics against hand-computed positions, units, roles, errors."""

from __future__ import annotations

import functools
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hoidata.bvh import (
    BVHFile,
    forward_kinematics,
    match_roles,
    normalize_joint_name,
    parse_bvh,
    read_bvh,
)
from hoidata.clip import REQUIRED_ROLES, HOIClip
from hoidata.errors import ClipError
from hoidata.generic import read_skeleton_spec
from hoidata.readers import ClipOptions, load_clip

#: A CMU-style skeleton, y up, centimetres: (name, parent, offset, End Site offset).
SKELETON: list[tuple[str, str | None, tuple[float, float, float], tuple[float, float, float] | None]] = [
    ("Hips", None, (0, 0, 0), None),
    ("LeftUpLeg", "Hips", (10, -5, 0), None),
    ("LeftLeg", "LeftUpLeg", (0, -42, 0), None),
    ("LeftFoot", "LeftLeg", (0, -42, 0), None),
    ("LeftToeBase", "LeftFoot", (0, -6, 12), (0, 0, 5)),
    ("RightUpLeg", "Hips", (-10, -5, 0), None),
    ("RightLeg", "RightUpLeg", (0, -42, 0), None),
    ("RightFoot", "RightLeg", (0, -42, 0), None),
    ("RightToeBase", "RightFoot", (0, -6, 12), (0, 0, 5)),
    ("Spine", "Hips", (0, 10, 0), None),
    ("Neck", "Spine", (0, 40, 0), None),
    ("Head", "Neck", (0, 15, 0), (0, 15, 0)),
    ("LeftArm", "Spine", (18, 38, 0), None),
    ("LeftForeArm", "LeftArm", (28, 0, 0), None),
    ("LeftHand", "LeftForeArm", (25, 0, 0), (10, 0, 0)),
    ("RightArm", "Spine", (-18, 38, 0), None),
    ("RightForeArm", "RightArm", (-28, 0, 0), None),
    ("RightHand", "RightForeArm", (-25, 0, 0), (-10, 0, 0)),
]  # fmt: skip
NAMES = [j[0] for j in SKELETON]
NUM_CHANNELS = 6 + 3 * (len(SKELETON) - 1)
#: Three frames: rest; translated and turned 90 deg about y; Z 90 + X 90 on the hips
#: (so the channel order matters) with the left thigh turned 90 deg about its x.
FRAMES: list[dict] = [
    {"pos": (0, 95, 0)},
    {"pos": (5, 90, -3), "Hips": {"Y": 90}},
    {"pos": (0, 95, 0), "Hips": {"Z": 90, "X": 90}, "LeftUpLeg": {"X": 90}},
]
ROT_ORDER = "ZYX"  # CMU's CHANNELS order


def _joint_lines(k: int, depth: int, names: dict[str, str], scale: float) -> list[str]:
    name, _, offset, end = SKELETON[k]
    offset = tuple(o * scale for o in offset)
    end = None if end is None else tuple(o * scale for o in end)
    pad = "  " * depth
    keyword = "ROOT" if depth == 0 else "JOINT"
    rot = " ".join(f"{a}rotation" for a in ROT_ORDER)
    channels = (
        f"CHANNELS 6 Xposition Yposition Zposition {rot}" if depth == 0 else f"CHANNELS 3 {rot}"
    )
    lines = [f"{pad}{keyword} {names.get(name, name)}", f"{pad}{{", f"{pad}  OFFSET {' '.join(map(str, offset))}", f"{pad}  {channels}"]  # fmt: skip
    for c, child in enumerate(SKELETON):
        if child[1] == name:
            lines += _joint_lines(c, depth + 1, names, scale)
    if end is not None:
        lines += [f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {' '.join(map(str, end))}", f"{pad}  }}"]  # fmt: skip
    return lines + [f"{pad}}}"]


def _frame_line(frame: dict, scale: float) -> str:
    values = [v * scale for v in frame["pos"]]
    for name in NAMES:
        angles = frame.get(name, {})
        values += [angles.get(a, 0.0) for a in ROT_ORDER]
    return " ".join(f"{v:.12g}" for v in values)


def bvh_text(
    names: dict[str, str] | None = None, scale: float = 1.0, frames: list[dict] = FRAMES
) -> str:
    """The test skeleton as BVH text; `scale` multiplies lengths (0.01: metres)."""
    lines = ["HIERARCHY", *_joint_lines(0, 0, names or {}, scale)]
    lines += ["MOTION", f"Frames: {len(frames)}", "Frame Time: 0.0333333"]
    lines += [_frame_line(f, scale) for f in frames]
    return "\n".join(lines) + "\n"


def write(tmp_path: Path, text: str, name: str = "walk.bvh") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def world(p_src_cm: tuple[float, float, float]) -> np.ndarray:
    """y-up cm -> z-up m: (x, y, z) -> (x, -z, y) / 100."""
    x, y, z = p_src_cm
    return np.array([x, -z, y]) / 100.0


#: Hand-computed source (y up, cm) positions, see FRAMES.
#: Frame 1: Ry(90) maps (x, y, z) -> (z, y, -x). Frame 2: Rz(90) Rx(90) maps
#: (x, y, z) -> (z, x, y); the thigh's extra Rx(90) maps the shin (0, -42, 0) to
#: (0, 0, -42), which the hips turn into (-42, 0, 0).
EXPECTED_SRC = {
    (0, "Hips"): (0, 95, 0),
    (0, "LeftUpLeg"): (10, 90, 0),
    (0, "LeftToeBase"): (10, 0, 12),
    (0, "Head"): (0, 160, 0),
    (0, "LeftHand"): (71, 143, 0),
    (0, "RightHand"): (-71, 143, 0),
    (1, "Hips"): (5, 90, -3),
    (1, "LeftUpLeg"): (5, 85, -13),
    (1, "LeftLeg"): (5, 43, -13),
    (1, "Head"): (5, 155, -3),
    (2, "LeftUpLeg"): (0, 105, -5),
    (2, "LeftLeg"): (-42, 105, -5),
    (2, "Spine"): (0, 95, 10),
    (2, "Head"): (0, 95, 65),
    (2, "LeftArm"): (0, 113, 48),
}


def check_expected(clip: HOIClip, rename: dict[str, str] | None = None) -> None:
    """The clip's joints (named as in SKELETON, or renamed) sit where EXPECTED_SRC says."""
    rename = rename or {}
    for (frame, joint), p_src in EXPECTED_SRC.items():
        got = clip.joint_pos_w[frame, clip.joint_index(rename.get(joint, joint))]
        np.testing.assert_allclose(got, world(p_src), atol=1e-9, err_msg=f"frame {frame} {joint}")


# -- parsing and FK --------------------------------------------------------------------


def test_parse_structure(tmp_path: Path) -> None:
    bvh = parse_bvh(write(tmp_path, bvh_text()))
    assert bvh.joint_names == tuple(NAMES)  # End Sites are not joints
    assert len(bvh.end_sites) == 5
    assert bvh.num_channels == NUM_CHANNELS and bvh.motion.shape == (3, NUM_CHANNELS)
    assert bvh.joints[0].channels == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")  # fmt: skip
    assert bvh.joints[2].parent == 1 and bvh.joints[2].first_column == 9
    np.testing.assert_allclose(bvh.joints[4].offset, [0, -6, 12])
    assert bvh.frame_time_s == pytest.approx(0.0333333)


def test_read_bvh_matches_hand_computed_positions(tmp_path: Path) -> None:
    clip = read_bvh(write(tmp_path, bvh_text()))
    assert clip.source_format == "bvh" and clip.name == "walk" and clip.objects == ()
    assert clip.fps == pytest.approx(30.0, rel=1e-5)
    assert clip.joint_pos_w.shape == (3, len(NAMES), 3)
    check_expected(clip)


def test_rotation_channel_order_is_the_listed_order(tmp_path: Path) -> None:
    def fk(order: str) -> np.ndarray:
        text = (
            "HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n"
            f" CHANNELS 2 {order[0]}rotation {order[1]}rotation\n"
            " JOINT b\n {\n  OFFSET 1 0 0\n  CHANNELS 0\n  End Site\n  {\n   OFFSET 1 0 0\n  }\n }\n}\n"
            "MOTION\nFrames: 1\nFrame Time: 0.01\n90 90\n"
        )
        bvh = parse_bvh(write(tmp_path, text, f"{order}.bvh"))
        return forward_kinematics(bvh.joints, bvh.motion)[0, 1]

    # Rx(90) @ Rz(90) takes x to y, then y to z; Rz(90) @ Rx(90) keeps x, then turns it to y.
    np.testing.assert_allclose(fk("XZ"), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(fk("ZX"), [0, 1, 0], atol=1e-12)


def test_position_channels_replace_the_offset_in_any_order(tmp_path: Path) -> None:
    text = (
        "HIERARCHY\nROOT a\n{\n OFFSET 7 8 9\n CHANNELS 4 Yrotation Zposition Xposition Yposition\n"
        " End Site\n {\n  OFFSET 0 0 1\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.5\n"
        "0 3 1 2\n90 0 0 0\n"
    )
    bvh = parse_bvh(write(tmp_path, text))
    pos = forward_kinematics(bvh.joints, bvh.motion)
    np.testing.assert_allclose(pos[:, 0], [[1, 2, 3], [0, 0, 0]])


@functools.cache
def _skeleton() -> BVHFile:
    """The test skeleton, parsed once for the property test."""
    with tempfile.TemporaryDirectory() as tmp:
        return parse_bvh(write(Path(tmp), bvh_text()))


@settings(max_examples=60, deadline=None)
@given(
    arrays(
        np.float64,
        st.tuples(st.integers(1, 4), st.just(NUM_CHANNELS)),
        elements=st.floats(-720, 720, allow_nan=False),
    )
)
def test_fk_preserves_bone_lengths(motion: np.ndarray) -> None:
    bvh = _skeleton()
    pos = forward_kinematics(bvh.joints, motion)
    np.testing.assert_allclose(pos[:, 0], motion[:, :3])  # the root goes where it is told
    for j, joint in enumerate(bvh.joints[1:], start=1):
        bone = np.linalg.norm(pos[:, j] - pos[:, joint.parent], axis=-1)
        np.testing.assert_allclose(bone, np.linalg.norm(joint.offset), rtol=1e-9, atol=1e-9)


# -- units and fps ---------------------------------------------------------------------


@pytest.mark.parametrize("scale", [0.01, 1.0, 10.0])  # metres, centimetres, millimetres
def test_auto_units(tmp_path: Path, scale: float) -> None:
    clip = read_bvh(write(tmp_path, bvh_text(scale=scale)))
    check_expected(clip)


def test_explicit_units_are_honoured(tmp_path: Path) -> None:
    path = write(tmp_path, bvh_text())
    check_expected(read_bvh(path, units="cm"))
    np.testing.assert_allclose(
        read_bvh(write(tmp_path, bvh_text(scale=1 / 2.54), "in.bvh"), units="in").joint_pos_w,
        read_bvh(path).joint_pos_w,
        atol=1e-9,
    )
    with pytest.raises(
        ClipError, match=r"walk\.bvh: field 'joint_pos_w': .*set the input's unit to 'cm'"
    ):
        read_bvh(path, units="m")


def test_units_cannot_be_guessed(tmp_path: Path) -> None:
    with pytest.raises(
        ClipError, match=r"tiny\.bvh: field 'units': cannot guess the length unit.*--units"
    ):
        read_bvh(write(tmp_path, bvh_text(scale=0.001), "tiny.bvh"))


def test_fps_override_and_z_up(tmp_path: Path) -> None:
    path = write(tmp_path, bvh_text())
    assert read_bvh(path, fps=60.0).fps == 60.0
    # Read as z up, the source axes are kept: the head of frame 0 is at source (0, 160, 0).
    clip = read_bvh(path, up_axis="z", units="cm")
    np.testing.assert_allclose(clip.joint_pos_w[0, NAMES.index("Head")], [0, 1.6, 0], atol=1e-12)


# -- roles -----------------------------------------------------------------------------


def test_cmu_roles() -> None:
    roles = match_roles(NAMES + ["LHipJoint", "LeftShoulder", "Spine1", "LeftFingerBase"])
    assert roles["pelvis"] == "Hips"
    assert roles["left_shoulder"] == "LeftArm"  # not the clavicle 'LeftShoulder'
    assert roles["left_hip"] == "LeftUpLeg" and roles["left_toe"] == "LeftToeBase"
    assert roles["right_wrist"] == "RightHand" and roles["left_hand"] == "LeftFingerBase"
    assert roles["spine"] == "Spine1"
    assert set(REQUIRED_ROLES) <= set(roles)


ASF_NAMES = [
    "root", "lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes", "rhipjoint", "rfemur", "rtibia",
    "rfoot", "rtoes", "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head",
    "lclavicle", "lhumerus", "lradius", "lwrist", "lhand", "lfingers", "rclavicle", "rhumerus",
    "rradius", "rwrist", "rhand", "rfingers",
]  # fmt: skip


def test_asf_style_cmu_roles_and_no_joint_plays_two_roles() -> None:
    roles = match_roles(ASF_NAMES)
    assert roles["pelvis"] == "root" and roles["left_hip"] == "lfemur"
    assert roles["left_knee"] == "ltibia" and roles["left_ankle"] == "lfoot"
    assert roles["left_toe"] == "ltoes" and roles["right_shoulder"] == "rhumerus"
    assert roles["left_elbow"] == "lradius" and roles["left_wrist"] == "lwrist"
    assert roles["left_hand"] == "lhand" and roles["spine"] == "thorax"
    assert roles["neck"] == "lowerneck"
    # DAZ / Poser: 'lHand' is the wrist, and then it cannot be the hand as well.
    daz = match_roles(["hip", "lThigh", "lShin", "lFoot", "lShldr", "lForeArm", "lHand", "chest"])
    assert daz["pelvis"] == "hip" and daz["left_hip"] == "lThigh" and daz["left_knee"] == "lShin"
    assert daz["left_shoulder"] == "lShldr" and daz["left_wrist"] == "lHand"
    assert "left_hand" not in daz and "left_toe" not in daz


def test_offset_may_be_left_out(tmp_path: Path) -> None:
    text = "HIERARCHY\nROOT Hips\n{\n  CHANNELS 3 Xposition Yposition Zposition\n  End Site {\n    OFFSET 0 1 0\n  }\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n1 2 3\n"
    bvh = parse_bvh(write(tmp_path, text))
    np.testing.assert_allclose(bvh.joints[0].offset, [0, 0, 0])
    np.testing.assert_allclose(forward_kinematics(bvh.joints, bvh.motion), [[[1, 2, 3]]])


def test_mixamo_and_lafan1_names(tmp_path: Path) -> None:
    mixamo = {n: f"mixamorig:{n}" for n in NAMES}
    clip = read_bvh(write(tmp_path, bvh_text(names=mixamo), "mixamo.bvh"))
    assert clip.roles["left_elbow"] == "mixamorig:LeftForeArm"
    check_expected(clip, mixamo)

    lafan = {"LeftToeBase": "LeftToe", "RightToeBase": "RightToe"}
    clip = read_bvh(write(tmp_path, bvh_text(names=lafan), "lafan.bvh"))
    assert clip.roles["left_toe"] == "LeftToe" and clip.roles["right_toe"] == "RightToe"
    assert normalize_joint_name("mixamorig_LeftHand") == "lefthand"
    assert normalize_joint_name("Char01:HIPS") == "hips"


def _renamed() -> dict[str, str]:
    return {n: f"J{k}" for k, n in enumerate(NAMES)}


def test_unknown_names_ask_for_a_spec(tmp_path: Path) -> None:
    path = write(tmp_path, bvh_text(names=_renamed()), "odd.bvh")
    with pytest.raises(
        ClipError, match=r"odd\.bvh: field 'roles': .*pelvis, left_hip.*J0, J1, J2.*--spec"
    ) as info:
        read_bvh(path)
    assert "head" in str(info.value) and "'roles' mapping" in str(info.value)


def _bvh_spec(tmp_path: Path, roles: dict[str, str]) -> Path:
    spec = {
        "joint_names": list(_renamed().values()),
        "fps": 30,
        "up_axis": "y",
        "units": "cm",
        "roles": roles,
        "subject": "s1",
    }
    path = tmp_path / "odd.skeleton.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def _spec_roles() -> dict[str, str]:
    by_name = match_roles(NAMES)
    renamed = _renamed()
    return {role: renamed[name] for role, name in by_name.items()}


def test_spec_roles_for_unknown_names(tmp_path: Path) -> None:
    bvh_path = write(tmp_path, bvh_text(names=_renamed()), "odd.bvh")
    spec = read_skeleton_spec(_bvh_spec(tmp_path, _spec_roles()))
    clip = read_bvh(bvh_path, spec=spec)
    assert clip.roles["pelvis"] == "J0" and clip.subject == "s1"
    check_expected(clip, _renamed())
    via_readers = load_clip(bvh_path, ClipOptions(spec=tmp_path / "odd.skeleton.yaml"))
    np.testing.assert_allclose(via_readers.joint_pos_w, clip.joint_pos_w)


def test_spec_naming_a_joint_the_bvh_lacks(tmp_path: Path) -> None:
    spec = read_skeleton_spec(_bvh_spec(tmp_path, _spec_roles()))
    path = write(tmp_path, bvh_text(), "walk.bvh")  # CMU names, not J0..
    with pytest.raises(
        ClipError,
        match=r"walk\.bvh: field 'roles\.pelvis': the skeleton spec .*odd\.skeleton\.yaml maps role 'pelvis' to joint 'J0'.*joints: Hips",
    ):
        read_bvh(path, spec=spec)


def test_load_clip_reads_bvh(tmp_path: Path) -> None:
    clip = load_clip(write(tmp_path, bvh_text()), ClipOptions(require_mesh=False))
    assert clip.source_format == "bvh"
    check_expected(clip)
    clip = load_clip(
        write(tmp_path, bvh_text(scale=0.01), "m.bvh"), ClipOptions(units="m", fps=10.0)
    )
    assert clip.fps == 10.0
    check_expected(clip)


# -- malformed files -------------------------------------------------------------------


def _lines() -> list[str]:
    return bvh_text().splitlines()


def _motion_line() -> int:
    """0-based index of the MOTION line."""
    return _lines().index("MOTION")


def _malformed(case: str) -> tuple[str, str]:
    """(text, expected message regex) of a broken file."""
    lines = _lines()
    m = _motion_line()
    last = len(lines)  # 1-based number of the last frame line
    if case == "cut_mid_frame":
        lines[-1] = lines[-1][: len(lines[-1]) // 2].rsplit(" ", 1)[0]
        return "\n".join(
            lines
        ), rf"line {last}: expected {NUM_CHANNELS} values \(one per channel\), got \d+"
    if case == "cut_frame_line":
        return "\n".join(lines[:-1]), rf"line {last - 1}: the file ends after 2 of 3 frames"
    if case == "not_a_number":
        tokens = lines[m + 4].split()
        lines[m + 4] = " ".join([tokens[0], "abc", *tokens[2:]])
        return "\n".join(lines), rf"line {m + 5}: 'abc' is not a number"
    if case == "no_frame_time":
        del lines[m + 2]
        return "\n".join(lines), rf"line {m + 3}: expected 'Frame Time: <number>'"
    if case == "bad_frame_time":
        lines[m + 2] = "Frame Time: fast"
        return "\n".join(lines), rf"line {m + 3}: expected a number after 'Frame Time:', got 'fast'"
    if case == "no_frames":
        lines[m + 1] = "Frames 3x"
        return "\n".join(lines), rf"line {m + 2}: expected 'Frames: <number>'"
    if case == "extra_frame":
        return "\n".join(
            [*lines, lines[-1]]
        ), rf"line {last + 1}: more frame lines than 'Frames: 3'"
    if case == "cut_hierarchy":
        return "\n".join(lines[:20]), r"line 20: the file ends inside the HIERARCHY block"
    if case == "bad_offset":
        lines[3] = "  OFFSET 0 zero 0"
        return "\n".join(lines), r"line 4: expected an OFFSET y value, got 'zero' \(not a number\)"
    if case == "bad_channel":
        lines[4] = lines[4].replace("Zrotation", "Wrotation")
        return "\n".join(lines), r"line 5: unknown channel 'Wrotation'; valid channels: Xposition"
    if case == "no_motion":
        return "\n".join(lines[:m]), rf"line {m}: the file ends without a MOTION block"
    if case == "not_bvh":
        return "hello world\n", r"line 1: expected 'HIERARCHY', got 'hello'"
    raise AssertionError(case)


MALFORMED = [
    "cut_mid_frame",
    "cut_frame_line",
    "not_a_number",
    "no_frame_time",
    "bad_frame_time",
    "no_frames",
    "extra_frame",
    "cut_hierarchy",
    "bad_offset",
    "bad_channel",
    "no_motion",
    "not_bvh",
]


@pytest.mark.parametrize("case", MALFORMED)
def test_malformed_files_give_the_line(tmp_path: Path, case: str) -> None:
    text, message = _malformed(case)
    path = write(tmp_path, text, "broken.bvh")
    with pytest.raises(ClipError, match=rf"broken\.bvh: field '(HIERARCHY|MOTION)': {message}"):
        read_bvh(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ClipError, match=re.escape(f"{tmp_path / 'none.bvh'}: file not found")):
        read_bvh(tmp_path / "none.bvh")
