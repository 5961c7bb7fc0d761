"""The quality report on hand-made motions of the real G1 whose metrics are known."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from rich.console import Console

from hoidata.clip import REQUIRED_ROLES, HOIClip, ObjectTrack
from hoidata.errors import ClipError, MotionError
from hoidata.motion import RobotMotion
from hoidata.robot import geom_lowest_z
from hoidata.rotations import quat_from_axis_angle
from hoidata.scene import build_scene
from retarget.quality import (
    QUALITY_TARGETS,
    QualityReport,
    check_targets,
    compute_quality,
    human_wrist_object_distance,
    joint_jerk,
    quality_table,
)

os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[2] / "shared" / "menagerie")
)

BOX_SIZE_M = 0.3
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
FAR = np.array([5.0, 5.0, BOX_SIZE_M / 2])


@pytest.fixture(scope="module")
def scene():
    box = trimesh.creation.box(extents=[BOX_SIZE_M] * 3)
    return build_scene(object_vertices=box.vertices, object_faces=box.faces)


@pytest.fixture(scope="module")
def rest(scene):
    """qpos0, its floor clearance and the hands' geometry once lowered onto the floor."""
    model = scene.model
    data = scene.new_data()
    scene.set_object_pose(data, FAR, IDENTITY)
    mujoco.mj_kinematics(model, data)
    clearance = min(
        mujoco.mj_geomDistance(model, data, int(g), scene.floor_geom_id, 1.0, None)
        for g in scene.robot_geom_ids
    )
    data.qpos[2] -= clearance
    mujoco.mj_kinematics(model, data)
    hand = model.geom("left_hand_collision").id
    palms = np.stack([data.site("left_palm").xpos, data.site("right_palm").xpos])
    return {
        "qpos0": model.qpos0.copy(),
        "clearance": float(clearance),
        "left_hand_xpos": data.geom_xpos[hand].copy(),
        "left_hand_low_z": float(geom_lowest_z(model, data, np.array([hand]))[0]),
        "palms": palms,
    }


def standing(rest, frames: int) -> np.ndarray:
    qpos = np.tile(rest["qpos0"], (frames, 1))
    qpos[:, 2] -= rest["clearance"]  # lowest collision point exactly on the floor
    return qpos


def make_motion(scene, qpos, fps=30.0, object_pos=None, object_quat=None) -> RobotMotion:
    model = scene.model
    data = scene.new_data()
    body_ids = [model.body(n).id for n in scene.robot.body_names]
    pos, quat = [], []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pos.append(data.xpos[body_ids].copy())
        quat.append(data.xquat[body_ids].copy())
    t = len(qpos)
    extra = {}
    if object_pos is not None:
        object_quat = IDENTITY if object_quat is None else object_quat
        extra = {
            "object_name": "box",
            "object_pos_w": np.broadcast_to(object_pos, (t, 3)).astype(float).copy(),
            "object_quat_w": np.broadcast_to(object_quat, (t, 4)).astype(float).copy(),
        }
    return RobotMotion(
        fps=fps,
        qpos=np.asarray(qpos, dtype=float),
        joint_names=scene.robot.joint_names,
        body_names=scene.robot.body_names,
        body_pos_w=np.array(pos),
        body_quat_w=np.array(quat),
        **extra,
    )


# -- ground and feet ------------------------------------------------------------------
def test_lowered_robot_penetrates_the_ground_by_that_depth(scene, rest):
    qpos = standing(rest, 4)
    qpos[2:, 2] -= 0.03
    report = compute_quality(scene, make_motion(scene, qpos))
    assert report.ground_penetration_max_m == pytest.approx(0.03, abs=1e-3)
    assert report.ground_penetration_frames_over_1cm == pytest.approx(0.5)


def test_standing_still_has_no_drag_and_no_slip(scene, rest):
    report = compute_quality(scene, make_motion(scene, standing(rest, 20)))
    assert report.ground_penetration_max_m < 1e-4
    assert report.foot_drag_share == 0.0
    assert report.stance_slip_mps == pytest.approx(0.0, abs=1e-9)
    assert report.both_feet_airborne_share == 0.0
    assert report.self_penetration_max_m == 0.0
    assert report.joint_jerk_mean_radps3 == pytest.approx(0.0, abs=1e-9)
    assert report.joint_limit_violation_max_rad == 0.0
    assert report.joint_limit_violation_frames == 0
    assert report.hand_object_penetration_max_m is None
    assert report.contact_kept is None and report.contact_frames is None
    assert report.keypoint_error_mean_m is None


def test_sliding_feet_drag_at_the_sliding_speed(scene, rest):
    fps, speed = 30.0, 0.5
    qpos = standing(rest, 30)
    qpos[:, 0] += speed * np.arange(30) / fps
    qpos[:, 1] -= 0.3 * speed * np.arange(30) / fps  # not only along x
    report = compute_quality(scene, make_motion(scene, qpos, fps=fps))
    assert report.foot_drag_share == 1.0
    assert report.stance_slip_mps == pytest.approx(speed * math.hypot(1.0, 0.3), rel=1e-6)
    assert report.both_feet_airborne_share == 0.0


def test_raised_robot_floats(scene, rest):
    qpos = standing(rest, 6)
    qpos[3:, 2] += 0.2
    report = compute_quality(scene, make_motion(scene, qpos))
    assert report.both_feet_airborne_share == pytest.approx(0.5)
    qpos[:, 2] += 0.2
    report = compute_quality(scene, make_motion(scene, qpos))
    assert report.both_feet_airborne_share == 1.0
    assert math.isnan(report.foot_drag_share) and math.isnan(report.stance_slip_mps)
    assert report.to_dict()["foot_drag_share"] is None


# -- the object -----------------------------------------------------------------------
def test_box_overlapping_a_hand_gives_that_penetration(scene, rest):
    depth = 0.03
    center = rest["left_hand_xpos"].copy()
    center[2] = (
        rest["left_hand_low_z"] + depth - BOX_SIZE_M / 2
    )  # top face `depth` above the hand's bottom
    motion = make_motion(scene, standing(rest, 3), object_pos=center)
    report = compute_quality(scene, motion)
    assert report.hand_object_penetration_max_m == pytest.approx(depth, abs=1e-3)
    assert report.hand_object_penetration_frames_over_1cm == 1.0
    # The robot-object contacts do not count as self-penetration.
    assert report.self_penetration_max_m == 0.0


def test_contact_kept_with_the_box_at_the_hands_or_far_away(scene, rest):
    frames = 5
    human = np.zeros((frames, 2))  # every frame is a contact frame
    at_hands = make_motion(scene, standing(rest, frames), object_pos=rest["palms"].mean(axis=0))
    report = compute_quality(scene, at_hands, human_wrist_dist_m=human)
    assert report.contact_kept == 1.0
    assert report.contact_frames == frames
    far = make_motion(scene, standing(rest, frames), object_pos=FAR)
    report = compute_quality(scene, far, human_wrist_dist_m=human)
    assert report.contact_kept == 0.0
    assert report.hand_object_penetration_max_m == 0.0
    # Without contact frames the share is undefined: NaN, null in JSON.
    report = compute_quality(scene, far, human_wrist_dist_m=np.full((frames, 2), 0.5))
    assert report.contact_frames == 0 and math.isnan(report.contact_kept)
    assert report.to_dict()["contact_kept"] is None
    assert math.isnan(QualityReport.from_dict(report.to_dict()).contact_kept)
    assert "contact_kept" not in check_targets(report)


def test_contact_is_counted_per_hand_one_handed_holds_included(scene, rest):
    # Wrist distances: frame 1 is a one-handed hold (left), frame 4 no contact at all.
    human = np.array([[0.0, 0.0], [0.05, 0.2], [0.1, 0.1], [-0.01, 0.02], [0.3, 0.3]])
    motion = make_motion(scene, standing(rest, 5), object_pos=FAR)
    report = compute_quality(scene, motion, human_wrist_dist_m=human)
    assert report.contact_frames == 4
    assert report.contact_kept == 0.0
    assert report.contact_kept_left == 0.0 and report.contact_kept_right == 0.0
    # The box at the hands: every (hand, frame) the human holds is kept.
    at_hands = make_motion(scene, standing(rest, 5), object_pos=rest["palms"].mean(axis=0))
    report = compute_quality(scene, at_hands, human_wrist_dist_m=human)
    assert report.contact_kept == 1.0


def test_hand_distances_use_the_tighter_hand_threshold(scene, rest):
    # From the whole hand (finger joints reach the surface): on the object within 2 cm.
    hand = np.array([[0.015, 0.5], [0.03, 0.5]])
    motion = make_motion(scene, standing(rest, 2), object_pos=FAR)
    report = compute_quality(scene, motion, human_hand_dist_m=hand)
    assert report.contact_frames == 1
    assert math.isnan(report.contact_kept_right) and report.contact_kept_left == 0.0
    assert math.isnan(QualityReport.from_dict(report.to_dict()).contact_kept_right)
    with pytest.raises(ValueError, match="not both"):
        compute_quality(scene, motion, human_hand_dist_m=hand, human_wrist_dist_m=hand)


def test_hand_joints_of_smplh(omomo_clip):
    from retarget.hands import hand_joint_indices, human_hand_object_distance

    left = [omomo_clip.joint_names[k] for k in hand_joint_indices(omomo_clip, "left")]
    assert "L_Wrist" in left and "L_Thumb3" in left and len(left) == 16
    assert all(n.startswith("L_") for n in left)
    dist = human_hand_object_distance(omomo_clip)
    # The fingers reach the box while it is carried: closer than the wrist joint.
    wrist = human_wrist_object_distance(omomo_clip)
    assert (dist <= wrist + 1e-12).all() and (dist <= 0.02).sum(axis=0).min() > 100


def test_motion_with_an_object_needs_a_scene_with_one(scene, rest):
    bare = build_scene()
    motion = make_motion(scene, standing(rest, 2), object_pos=FAR)
    with pytest.raises(MotionError, match="scene has none"):
        compute_quality(bare, motion)


# -- joints ---------------------------------------------------------------------------
def test_joint_past_its_limit_gives_that_violation(scene, rest):
    qpos = standing(rest, 5)
    j = scene.robot.joint_names.index("left_knee_joint")
    lo, hi = scene.robot.joint_range[j]
    qpos[1, 7 + j] = hi + 0.1
    qpos[3, 7 + j] = lo - 0.05
    report = compute_quality(scene, make_motion(scene, qpos))
    assert report.joint_limit_violation_max_rad == pytest.approx(0.1, abs=1e-9)
    assert report.joint_limit_violation_frames == 2


@pytest.mark.parametrize("fps", [30.0, 60.0, 120.0])
def test_cubic_trajectory_has_jerk_six_a(scene, rest, fps):
    a = 0.2
    t = np.arange(int(fps) + 1) / fps
    qpos = standing(rest, len(t))
    qpos[:, 7:] += a * t[:, None] ** 3
    report = compute_quality(scene, make_motion(scene, qpos, fps=fps))
    assert report.joint_jerk_mean_radps3 == pytest.approx(6 * a, rel=1e-6)


def test_jerk_of_a_short_motion_is_undefined():
    assert math.isnan(joint_jerk(np.zeros((3, 2)), 30.0))
    assert joint_jerk(np.zeros((4, 2)), 30.0) == 0.0


# -- the report -----------------------------------------------------------------------
def test_keypoint_error_and_json_round_trip(scene, rest):
    motion = make_motion(scene, standing(rest, 4), object_pos=FAR)
    errors = np.array([[0.01, 0.03], [0.02, 0.02], [0.0, 0.05], [0.01, 0.0]])
    report = compute_quality(
        scene, motion, human_wrist_dist_m=np.zeros((4, 2)), keypoint_error_m=errors
    )
    assert report.keypoint_error_mean_m == pytest.approx(errors.mean())
    assert report.keypoint_error_max_m == pytest.approx(0.05)
    text = json.dumps(report.to_dict(), allow_nan=False)
    assert QualityReport.from_dict(json.loads(text)) == report


def test_bad_input_shapes_are_refused(scene, rest):
    motion = make_motion(scene, standing(rest, 4), object_pos=FAR)
    with pytest.raises(ValueError, match="human_wrist_dist_m"):
        compute_quality(scene, motion, human_wrist_dist_m=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="keypoint_error_m"):
        compute_quality(scene, motion, keypoint_error_m=np.zeros(4))


def test_targets_and_table(scene, rest):
    report = compute_quality(scene, make_motion(scene, standing(rest, 10)))
    checks = check_targets(report)
    assert set(checks) <= set(QUALITY_TARGETS)
    assert checks == {
        "ground_penetration_max_m": True,
        "foot_drag_share": True,
        "stance_slip_mps": True,
        "self_penetration_max_m": True,
    }
    lowered = standing(rest, 10)
    lowered[:, 2] -= 0.02
    bad = compute_quality(scene, make_motion(scene, lowered))
    assert check_targets(bad)["ground_penetration_max_m"] is False

    table = quality_table([("good", report), ("deep", bad), ("broken", "file not found")])
    console = Console(record=True, width=250)
    console.print(table)
    text = console.export_text()
    assert "good" in text and "broken" in text and "file not found" in text
    assert "2.00" in text  # the lowered clip's 2 cm ground penetration
    assert "missed: ground" in text and "ok" in text


def test_distances_are_mj_geom_distance_on_every_pair(scene, rest):
    """The report prunes pairs by bounding spheres, takes the spheres' and capsules'
    distances to the floor in closed form and calls mj_geomDistance on the rest with the
    poses of its first pass: its metrics equal those of mj_geomDistance on every robot
    geom against the floor and the object in every frame, recomputed here frame by frame."""
    from retarget.quality import ROBOT_CONTACT_M, hand_columns

    frames = 60
    phase = np.linspace(0.0, 6.0, frames)
    qpos = standing(rest, frames)
    qpos[:, 2] -= np.linspace(-0.02, 0.03, frames)  # from 2 cm up to 3 cm into the floor
    qpos[:, 7:] += 0.2 * np.sin(phase)[:, None]
    # the box between the palms, moving through them
    object_pos = rest["palms"].mean(axis=0) + np.outer(np.sin(phase), [0.0, 0.15, 0.03])
    motion = make_motion(scene, qpos, object_pos=object_pos)
    report = compute_quality(scene, motion, human_wrist_dist_m=np.zeros((frames, 2)), physics=False)
    model, data = scene.model, scene.new_data()
    floor_d = np.empty((frames, len(scene.robot_geom_ids)))
    obj_d = np.empty_like(floor_d)
    for t in range(frames):
        data.qpos[:] = qpos[t]
        scene.set_object_pose(data, object_pos[t], IDENTITY)
        mujoco.mj_kinematics(model, data)
        for k, g in enumerate(scene.robot_geom_ids):
            floor_d[t, k] = mujoco.mj_geomDistance(
                model, data, int(g), scene.floor_geom_id, 0.05, None
            )
            obj_d[t, k] = mujoco.mj_geomDistance(
                model, data, int(g), scene.object_geom_id, 0.05, None
            )
    ground = np.maximum(0.0, -floor_d.min(axis=1))
    assert ground.max() > 0.02  # the motion goes into the floor, and out of it
    assert report.ground_penetration_max_m == pytest.approx(ground.max(), abs=1e-12)
    assert report.ground_penetration_frames_over_1cm == pytest.approx(np.mean(ground > 0.01))
    obj = np.maximum(0.0, -obj_d.min(axis=1))
    assert obj.max() > 0.01
    assert report.hand_object_penetration_max_m == pytest.approx(obj.max(), abs=1e-12)
    kept = [
        np.mean(obj_d[:, hand_columns(scene, s)].min(axis=1) <= ROBOT_CONTACT_M)
        for s in ("left", "right")
    ]
    assert 0.0 < min(kept) < 1.0  # contact made and lost
    assert [report.contact_kept_left, report.contact_kept_right] == pytest.approx(kept)


@settings(max_examples=60, deadline=None)
@given(
    quat=arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > 0.1),
    pos=arrays(np.float64, 3, elements=st.floats(-0.3, 0.3)),
    tilt=st.one_of(st.just(0.0), st.floats(-0.4, 0.4)),
    size=st.tuples(st.floats(0.01, 0.1), st.floats(0.0, 0.2)),
    distmax=st.sampled_from([0.01, 0.05, 1.0]),
)
def test_plane_distances_in_closed_form_are_mj_geom_distance(quat, pos, tilt, size, distmax):
    """A sphere's and a capsule's distance to a tilted plane, in closed form
    (`_plane_distances`), equals mj_geomDistance's for any pose, size and distmax."""
    from retarget.quality import _plane_distances

    radius, half = size
    xml = f"""<mujoco><worldbody>
      <geom name="plane" type="plane" size="5 5 0.1" euler="{tilt} {0.5 * tilt} 0"/>
      <body mocap="true"><geom type="sphere" size="{radius}"/></body>
      <body mocap="true"><geom type="capsule" size="{radius} {half + 1e-3}"/></body>
    </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    data.mocap_pos[:] = pos
    data.mocap_pos[1, 2] += 0.05
    data.mocap_quat[:] = quat / np.linalg.norm(quat)
    mujoco.mj_kinematics(model, data)
    ids = np.array([1, 2])
    xpos, xmat = data.geom_xpos[None], data.geom_xmat[None]
    cols, dist = _plane_distances(
        model, xpos[:, ids], xmat[:, ids], ids, 0, xpos[:, 0], xmat[:, 0], distmax
    )
    expected = [mujoco.mj_geomDistance(model, data, int(g), 0, distmax, None) for g in ids]
    assert list(cols) == [0, 1]
    if tilt == 0.0:  # the floor: MuJoCo's value exactly
        assert list(dist[0]) == expected
    assert dist[0] == pytest.approx(expected, abs=1e-12)


# -- the human side -------------------------------------------------------------------
def stick_figure(frames: int) -> tuple[tuple[str, ...], np.ndarray]:
    """A 1.9 m-ish human standing with arms spread, one joint per role."""
    base = {
        "pelvis": (0.0, 0.0, 1.0),
        "left_hip": (0.0, 0.1, 0.95),
        "right_hip": (0.0, -0.1, 0.95),
        "left_knee": (0.0, 0.1, 0.5),
        "right_knee": (0.0, -0.1, 0.5),
        "left_ankle": (0.0, 0.1, 0.08),
        "right_ankle": (0.0, -0.1, 0.08),
        "left_toe": (0.12, 0.1, 0.02),
        "right_toe": (0.12, -0.1, 0.02),
        "left_shoulder": (0.0, 0.2, 1.45),
        "right_shoulder": (0.0, -0.2, 1.45),
        "left_elbow": (0.0, 0.45, 1.45),
        "right_elbow": (0.0, -0.45, 1.45),
        "left_wrist": (0.0, 0.7, 1.45),
        "right_wrist": (0.0, -0.7, 1.45),
        "head": (0.0, 0.0, 1.65),
    }
    names = tuple(REQUIRED_ROLES)
    pos = np.array([base[n] for n in names])
    return names, np.tile(pos, (frames, 1, 1))


def test_human_wrist_distance_uses_the_object_pose():
    names, joints = stick_figure(2)
    box = trimesh.creation.box(extents=[0.4, 0.2, 0.1])  # long along the object's x
    wrist = joints[0, names.index("left_wrist")]
    # Yawed 90 degrees, the box's long side runs along world y: half-length 0.2.
    yaw = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.array(np.pi / 2))
    pos = np.stack([wrist + [0.0, 0.25, 0.0], wrist + [0.0, 0.18, 0.0]])
    track = ObjectTrack(
        name="box",
        pos_w=pos,
        quat_wxyz=np.tile(yaw, (2, 1)),
        mesh_vertices=np.asarray(box.vertices),
        mesh_faces=np.asarray(box.faces),
    )
    clip = HOIClip(
        name="stick",
        fps=30.0,
        joint_names=names,
        joint_pos_w=joints,
        roles={n: n for n in names},
        objects=(track,),
    )
    dist = human_wrist_object_distance(clip)
    assert dist.shape == (2, 2)
    np.testing.assert_allclose(dist[:, 0], [0.05, -0.02], atol=1e-9)
    np.testing.assert_allclose(dist[:, 1], [1.45, 1.38], atol=1e-9)

    bare = clip.replace(objects=())
    with pytest.raises(ClipError, match="object"):
        human_wrist_object_distance(bare)


def test_distance_calls_skipped_by_bounding_spheres_would_return_distmax(omomo_retarget):
    """The report calls mj_geomDistance only for pairs within reach of each other's
    bounding spheres (`quality._near_frames`, a plane such as the floor by its plane): on
    every frame of the shared clip, every pair it skips returns exactly distmax when
    called, and about half are skipped."""
    from retarget.quality import _near_frames

    scene, motion = omomo_retarget.scene, omomo_retarget.motion
    model = scene.model
    data = scene.new_data()
    robot = np.asarray(scene.robot_geom_ids, dtype=int)
    floor, obj = int(scene.floor_geom_id), int(scene.object_geom_id)
    reach = 0.05
    t_count = motion.num_frames
    geom_xpos, geom_xmat = np.empty((t_count, model.ngeom, 3)), np.empty((t_count, model.ngeom, 9))
    for t in range(t_count):
        data.qpos[:] = motion.qpos[t]
        scene.set_object_pose(data, motion.object_pos_w[t], motion.object_quat_w[t])
        mujoco.mj_kinematics(model, data)
        geom_xpos[t], geom_xmat[t] = data.geom_xpos, data.geom_xmat
    rb = model.geom_rbound[robot]
    near = {
        other: _near_frames(
            model, geom_xpos[:, other], geom_xmat[:, other], geom_xpos[:, robot], rb, other, reach
        )
        for other in (floor, obj)
    }
    skipped = total = 0
    for t in range(t_count):
        data.geom_xpos[:], data.geom_xmat[:] = geom_xpos[t], geom_xmat[t]
        # the floor, a plane, by its plane
        above = (geom_xpos[t, robot] - geom_xpos[t, floor]) @ geom_xmat[t, floor].reshape(3, 3)[
            :, 2
        ]
        assert np.array_equal(near[floor][t], above - rb < reach)
        for other, kept in near.items():
            for k, g in enumerate(robot):
                total += 1
                if not kept[t, k]:
                    skipped += 1
                    assert mujoco.mj_geomDistance(model, data, int(g), other, reach, None) == reach
    assert 0.3 < skipped / total < 0.9
