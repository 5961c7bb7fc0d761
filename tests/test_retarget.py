"""Retargeting the shared OMOMO clip: contact, floor, limits, object, outputs.

The checks use MuJoCo's distances on the robot's collision geoms directly, independent
of the quality report's code."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hoidata.geometry import ConvexShape
from hoidata.rotations import quat_apply, quat_conj, quat_to_mat

pytestmark = pytest.mark.slow


def _human_wrist_dist(clip):
    shape = ConvexShape.from_vertices(clip.object.mesh_vertices)
    inv = quat_conj(clip.object.quat_wxyz)
    return np.stack(
        [
            shape.signed_distance(
                quat_apply(inv, clip.role_pos_w(f"{s}_wrist") - clip.object.pos_w)
            )
            for s in ("left", "right")
        ],
        axis=1,
    )


def _per_frame_distances(result):
    scene, motion = result.scene, result.motion
    model = scene.model
    data = mujoco.MjData(model)
    hands = {
        side: [
            int(g)
            for g in scene.robot_geom_ids
            if model.body(model.geom_bodyid[g]).name.startswith(f"{side}_wrist")
        ]
        for side in ("left", "right")
    }
    out = []
    for t in range(motion.num_frames):
        data.qpos[:] = motion.qpos[t]
        scene.set_object_pose(data, motion.object_pos_w[t], motion.object_quat_w[t])
        mujoco.mj_kinematics(model, data)
        floor = min(
            mujoco.mj_geomDistance(model, data, int(g), scene.floor_geom_id, 1.0, None)
            for g in scene.robot_geom_ids
        )
        hand = [
            min(
                mujoco.mj_geomDistance(model, data, g, scene.object_geom_id, 1.0, None)
                for g in hands[s]
            )
            for s in ("left", "right")
        ]
        out.append((floor, *hand))
    return np.array(out)


@pytest.fixture(scope="module")
def distances(omomo_retarget):
    return _per_frame_distances(omomo_retarget)


def test_hands_stay_on_the_box(omomo_clip, distances):
    human = _human_wrist_dist(omomo_clip)
    contact = (human < 0.10).all(axis=1)
    assert contact.sum() > 100, "the clip carries the box for most of its frames"
    robot_on_box = (distances[contact, 1:] <= 0.02).all(axis=1)
    assert robot_on_box.mean() >= 0.90
    # Away from contact the hands are not glued to the box.
    far = (human > 0.3).all(axis=1)
    assert far.any() and (distances[far, 1:] > 0.05).all()


def test_nothing_under_the_floor(distances):
    assert distances[:, 0].min() >= -0.02  # the bound
    assert distances[:, 0].min() >= -0.005  # what the floor pass guarantees


def test_joint_limits_hold(omomo_retarget):
    motion, info = omomo_retarget.motion, omomo_retarget.scene.robot
    q = motion.joint_pos
    assert (q >= info.joint_range[:, 0] - 1e-6).all() and (q <= info.joint_range[:, 1] + 1e-6).all()


def test_motion_layout(omomo_retarget):
    motion = omomo_retarget.motion
    model = omomo_retarget.scene.model
    assert motion.qpos.shape == (196, 36)
    assert motion.joint_names == tuple(model.joint(j).name for j in range(1, 30))
    assert motion.body_names[0] == "pelvis" and len(motion.body_names) == 30
    np.testing.assert_allclose(np.linalg.norm(motion.qpos[:, 3:7], axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(motion.body_pos_w[:, 0], motion.qpos[:, :3], atol=1e-6)
    assert motion.object_name == "largebox"


def test_object_keeps_its_size_and_rests_on_the_floor(omomo_clip, omomo_retarget):
    motion = omomo_retarget.motion
    np.testing.assert_array_equal(motion.object_mesh_vertices, omomo_clip.object.mesh_vertices)
    verts = motion.object_mesh_vertices
    lowest = np.array(
        [
            (quat_to_mat(motion.object_quat_w[t]) @ verts.T)[2].min() + motion.object_pos_w[t, 2]
            for t in (0, -1)
        ]
    )
    human_lowest = np.array(
        [
            (quat_to_mat(omomo_clip.object.quat_wxyz[t]) @ verts.T)[2].min()
            + omomo_clip.object.pos_w[t, 2]
            for t in (0, -1)
        ]
    )
    # Resting where the human's box rests (on the floor, within the mocap's few mm).
    np.testing.assert_allclose(lowest, human_lowest, atol=1e-3)
    assert np.abs(lowest).max() < 0.01
    # While carried it is lifted well off the floor.
    z = motion.object_pos_w[:, 2]
    assert z.max() - z[0] > 0.3
    # A resting box does not move: the first 20 frames (before the pick-up) are still.
    assert np.ptp(motion.object_pos_w[:20], axis=0).max() < 0.01


def test_feet_are_on_the_floor_in_stance(omomo_retarget, distances):
    scene, motion, targets = omomo_retarget.scene, omomo_retarget.motion, omomo_retarget.targets
    model = scene.model
    data = mujoco.MjData(model)
    for k, side in enumerate(("left", "right")):
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_ankle_roll_link")
        geoms = [int(g) for g in scene.robot_geom_ids if model.geom_bodyid[g] == body]
        stance = np.nonzero(targets.stance[:, k])[0]
        assert len(stance) > 50
        gaps = []
        for t in stance:
            data.qpos[:] = motion.qpos[t]
            mujoco.mj_kinematics(model, data)
            gaps.append(
                min(
                    mujoco.mj_geomDistance(model, data, g, scene.floor_geom_id, 1.0, None)
                    for g in geoms
                )
            )
        gaps = np.array(gaps)
        # Neither floating nor sinking: within 1 cm of the floor in 95% of stance frames.
        assert np.mean(np.abs(gaps) <= 0.01) >= 0.95


def test_scale_is_the_height_ratio(omomo_clip, omomo_retarget):
    expected = omomo_retarget.scene.robot.standing_height_m / omomo_clip.subject_height_m
    assert omomo_retarget.targets.scale == pytest.approx(expected)
    assert 0.6 < expected < 0.75


def _upsampled(clip, factor: int):
    """The clip at `factor` times its frame rate, joints and object linearly interpolated."""
    import dataclasses

    from hoidata.resample import _slerp, quat_continuous

    t = clip.num_frames
    s = np.linspace(0, t - 1, (t - 1) * factor + 1)
    i0 = np.minimum(np.floor(s).astype(int), t - 2)
    a = s - i0
    obj = clip.object
    return clip.replace(
        fps=clip.fps * factor,
        joint_pos_w=clip.joint_pos_w[i0] * (1 - a)[:, None, None]
        + clip.joint_pos_w[i0 + 1] * a[:, None, None],
        objects=(
            dataclasses.replace(
                obj,
                pos_w=obj.pos_w[i0] * (1 - a)[:, None] + obj.pos_w[i0 + 1] * a[:, None],
                quat_wxyz=_slerp(quat_continuous(obj.quat_wxyz), i0, i0 + 1, a),
            ),
        ),
    )


def test_smoothing_does_not_depend_on_the_frame_rate(omomo_clip):
    """The same motion captured at 120 fps is retargeted as smoothly as at 30 fps (the
    temporal smoothing once weakened with fps^4: 13 times the jerk at 120 fps)."""
    import dataclasses

    from retarget.pipeline import retarget_clip
    from retarget.quality import compute_quality

    obj = omomo_clip.object
    clip = omomo_clip.replace(
        joint_pos_w=omomo_clip.joint_pos_w[40:120],
        objects=(
            dataclasses.replace(obj, pos_w=obj.pos_w[40:120], quat_wxyz=obj.quat_wxyz[40:120]),
        ),
    )
    jerk = {}
    for factor in (1, 4):
        result = retarget_clip(_upsampled(clip, factor))
        jerk[factor] = compute_quality(result.scene, result.motion).joint_jerk_mean_radps3
    assert jerk[4] < 1.5 * jerk[1], jerk


def test_stance_timing_does_not_depend_on_the_frame_rate(omomo_clip):
    """Stance runs and the lock's blend last as long at 120 fps as at 30 fps."""
    from retarget.config import RetargetConfig
    from retarget.targets import build_targets

    kw = dict(robot_height_m=1.33, sole_offset_m=0.03, hand_radius_m=0.03)
    slow = build_targets(omomo_clip, RetargetConfig(), **kw)
    fast = build_targets(_upsampled(omomo_clip, 4), RetargetConfig(), **kw)
    for side in ("left_foot", "right_foot"):
        gap = np.linalg.norm(slow.positions[side] - fast.positions[side][::4], axis=-1)
        assert np.percentile(gap, 99) < 0.01, side
