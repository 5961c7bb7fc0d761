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
    # Without the swing floor, whose 4 cm ramp over two 30 fps frames is coarser than
    # the comparison (it is checked for its duration below).
    flat = RetargetConfig(swing_clearance_m=0.0)
    slow = build_targets(omomo_clip, flat, **kw)
    fast = build_targets(_upsampled(omomo_clip, 4), flat, **kw)
    for side in ("left_foot", "right_foot"):
        gap = np.linalg.norm(slow.positions[side] - fast.positions[side][::4], axis=-1)
        assert np.percentile(gap, 99) < 0.01, side
    # The swing floor lifts the feet for as long (in seconds) at either rate.
    slow = build_targets(omomo_clip, RetargetConfig(), **kw)
    fast = build_targets(_upsampled(omomo_clip, 4), RetargetConfig(), **kw)
    for side in ("left_foot", "right_foot"):
        lifted = [np.mean(t.positions[side][:, 2] > 0.03 + 0.02) for t in (slow, fast)]
        assert abs(lifted[0] - lifted[1]) < 0.03, side


def _g1_tree():
    from hoidata.kinematics import KinematicTree
    from hoidata.robot import load_robot

    model, info = load_robot()
    tree = KinematicTree.from_model(model, info.body_names)
    rng = np.random.default_rng(7)
    q = np.tile(model.qpos0, (4, 1))
    q[:, 0:3] = rng.normal(size=(4, 3))
    quat = rng.normal(size=(4, 4))
    q[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    q[:, 7:] = rng.uniform(info.joint_range[:, 0], info.joint_range[:, 1], size=(4, 29))
    return tree, q, rng


def _one_point_jacobian(tree, kin, body, point):
    """(T, 3, nv) Jacobian of the world point `point` fixed to `body` in every frame."""
    t_count = kin.xpos.shape[0]
    return tree.point_jacobian(kin, np.broadcast_to(point, (t_count, 1, 3)), np.array([body]))[:, 0]


def _upper(hess):
    return np.triu(hess) + np.swapaxes(np.triu(hess, 1), -1, -2)


def test_normal_equation_kernels_match_dense_jacobians():
    """The compiled sparse accumulation of point, orientation and two-point contact rows
    equals the dense J^T W J and J^T W r of `KinematicTree`'s Jacobians."""
    from hoidata.kinematics import mat_log
    from retarget import _kernels as k
    from retarget.solver import _ancestor_chains

    tree, q, rng = _g1_tree()
    t_count, nv = len(q), tree.nv
    kin = tree.forward(q)
    chain, chain_len = _ancestor_chains(tree)
    common = (kin.xpos, kin.joint_anchor_w, kin.joint_axis_w, chain, chain_len)
    # Point tasks.
    body = np.array([0, 3, 12, 20, 29])
    local = rng.normal(scale=0.05, size=(len(body), 3))
    target = rng.normal(size=(t_count, len(body), 3))
    weight = rng.uniform(0.5, 2.0, size=(t_count, len(body)))
    hess, grad = np.zeros((t_count, nv, nv)), np.zeros((t_count, nv))
    k.accumulate_point_tasks(
        hess, grad, kin.xpos, kin.xmat, *common[1:], body, local, target, weight
    )
    pw = kin.points_w(body, local)
    jac = tree.point_jacobian(kin, pw, body).reshape(t_count, -1, nv)
    w = np.repeat(weight**2, 3, axis=1)
    ref_h = np.einsum("tra,tr,trb->tab", jac, w, jac)
    ref_g = np.einsum("tra,tr->ta", jac, w * (target - pw).reshape(t_count, -1))
    np.testing.assert_allclose(_upper(hess), ref_h, atol=1e-9)
    np.testing.assert_allclose(grad, ref_g, atol=1e-9)
    # Orientation tasks.
    ori_body = np.array([0, 15])
    target_mat = np.stack([kin.xmat[::-1, b] for b in ori_body])
    err = k.orientation_errors(target_mat, kin.xmat, ori_body)
    for i, b in enumerate(ori_body):
        ref = mat_log(target_mat[i] @ np.swapaxes(kin.xmat[:, b], -1, -2))
        np.testing.assert_allclose(err[:, i], ref, atol=1e-9)
    ow = rng.uniform(0.5, 2.0, size=(t_count, 2))
    hess, grad = np.zeros((t_count, nv, nv)), np.zeros((t_count, nv))
    k.accumulate_orientation_tasks(
        hess, grad, kin.joint_axis_w, chain, chain_len, ori_body, err, ow
    )
    jac = np.concatenate([tree.angular_jacobian(kin, int(b)) for b in ori_body], axis=1)
    w = np.repeat(ow**2, 3, axis=1)
    np.testing.assert_allclose(_upper(hess), np.einsum("tra,tr,trb->tab", jac, w, jac), atol=1e-9)
    np.testing.assert_allclose(
        grad, np.einsum("tra,tr->ta", jac, w * err.reshape(t_count, -1)), atol=1e-9
    )
    # Contact rows: one point, and two points on two bodies (shared ancestors).
    n_rows = 12
    frame = rng.integers(0, t_count, n_rows)
    b1, b2 = rng.integers(0, len(tree.parent), n_rows), rng.integers(-1, len(tree.parent), n_rows)
    p1, p2 = rng.normal(size=(n_rows, 3)), rng.normal(size=(n_rows, 3))
    normal = rng.normal(size=(n_rows, 3))
    r, rw = rng.normal(size=n_rows), rng.uniform(0.5, 2.0, n_rows)
    hess, grad = np.zeros((t_count, nv, nv)), np.zeros((t_count, nv))
    k.accumulate_contact_rows(hess, grad, *common, frame, b1, p1, b2, p2, normal, r, rw)
    ref_h, ref_g = np.zeros((t_count, nv, nv)), np.zeros((t_count, nv))
    for i in range(n_rows):
        t = frame[i]
        row = normal[i] @ _one_point_jacobian(tree, kin, b1[i], p1[i])[t]
        if b2[i] >= 0:
            row -= normal[i] @ _one_point_jacobian(tree, kin, b2[i], p2[i])[t]
        ref_h[t] += rw[i] * np.outer(row, row)
        ref_g[t] += rw[i] * r[i] * row
    np.testing.assert_allclose(_upper(hess), ref_h, atol=1e-9)
    np.testing.assert_allclose(grad, ref_g, atol=1e-9)
    # Tangent velocity.
    vel = k.tangent_velocity(q)
    rot = quat_to_mat(q[:, 3:7])
    np.testing.assert_allclose(vel[:, 0:3], np.diff(q[:, 0:3], axis=0), atol=1e-12)
    np.testing.assert_allclose(
        vel[:, 3:6], mat_log(rot[1:] @ np.swapaxes(rot[:-1], -1, -2)), atol=1e-9
    )
    np.testing.assert_allclose(vel[:, 6:], np.diff(q[:, 7:], axis=0), atol=1e-12)


def test_self_rows_kernel_matches_segment_distances():
    """The compiled self penalty: the rows of the geom pairs within reach, from
    `closest_points_segments`, with the band weight outside the margin."""
    from hoidata.segments import closest_points_segments
    from retarget import _kernels as k
    from retarget.solver import _ancestor_chains

    tree, q, rng = _g1_tree()
    t_count, nv = len(q), tree.nv
    kin = tree.forward(q)
    chain, chain_len = _ancestor_chains(tree)
    g_count = 10
    body = rng.integers(1, len(tree.parent), g_count)
    a_loc = rng.normal(scale=0.1, size=(g_count, 3))
    b_loc = a_loc + rng.normal(scale=0.1, size=(g_count, 3))
    b_loc[0] = a_loc[0]  # a sphere
    radius = rng.uniform(0.02, 0.1, g_count)
    half = 0.5 * np.linalg.norm(b_loc - a_loc, axis=-1)
    pairs = np.array([(i, j) for i in range(g_count) for j in range(i + 1, g_count)])
    a_w, b_w = k.geom_segments(kin.xpos, kin.xmat, body, a_loc, b_loc)
    margin, reach, weight, band = 0.004, 0.3, 4.0, 0.4
    hess, grad = np.zeros((t_count, nv, nv)), np.zeros((t_count, nv))
    common = (kin.xpos, kin.joint_anchor_w, kin.joint_axis_w, chain, chain_len)
    k.self_rows(
        hess, grad, *common, a_w, b_w, body, radius, half, pairs, margin, reach, weight, band
    )
    ref_h, ref_g, rows = np.zeros((t_count, nv, nv)), np.zeros((t_count, nv)), 0
    for t in range(t_count):
        for i, j in pairs:
            c1, c2 = closest_points_segments(a_w[t, i], b_w[t, i], a_w[t, j], b_w[t, j])
            dist = np.linalg.norm(c1 - c2)
            gap = dist - radius[i] - radius[j]
            if gap >= reach:
                continue
            rows += 1
            n = (c1 - c2) / max(dist, 1e-9)
            row = n @ (
                _one_point_jacobian(tree, kin, body[i], c1)[t]
                - _one_point_jacobian(tree, kin, body[j], c2)[t]
            )
            err = max(0.0, margin - gap)
            w = weight if err > 0 else band
            ref_h[t] += w * np.outer(row, row)
            ref_g[t] += w * err * row
    assert rows > 5
    np.testing.assert_allclose(_upper(hess), ref_h, atol=1e-8)
    np.testing.assert_allclose(grad, ref_g, atol=1e-8)


def test_capsule_clearance_is_the_least_hull_distance_along_the_axis(omomo_clip):
    """The settle check's capsule distance (`BatchSolver._capsule_clearance`, golden-section
    search of the hull distance along the axis, which is convex) equals the least distance
    of 2001 points along the axis, less the radius, for capsules near the box's edges and
    faces."""
    from retarget.cache import convex_shape
    from retarget.solver import BatchSolver, CollisionGeometry

    shape = convex_shape(omomo_clip.object.mesh_vertices)
    rng = np.random.default_rng(3)
    t_count, g_count = 6, 4
    corner = shape.triangles.reshape(-1, 3)[rng.integers(0, 100, (t_count, g_count))]
    a_w = corner + rng.normal(scale=0.05, size=(t_count, g_count, 3))
    b_w = a_w + rng.normal(scale=0.08, size=(t_count, g_count, 3))
    radius = rng.uniform(0.01, 0.04, g_count)
    solver = BatchSolver.__new__(BatchSolver)
    solver.geometry = CollisionGeometry(
        body=np.zeros(g_count, dtype=int), a_local=np.zeros((g_count, 3)),
        b_local=np.zeros((g_count, 3)), radius=radius, pairs=np.zeros((0, 2), dtype=int),
        names=tuple(f"g{k}" for k in range(g_count)),
    )  # fmt: skip
    # the object at the origin, unrotated: world = object frame
    solver._object = (shape, np.zeros((t_count, 3)), np.tile(np.eye(3), (t_count, 1, 1)))
    solver._segments = (a_w, b_w)
    frames, geoms = np.array([0, 2, 5]), np.array([0, 1, 3])
    got = solver._capsule_clearance(frames[:, None], geoms)
    s = np.linspace(0.0, 1.0, 2001)
    pts = a_w[frames][:, geoms, None] + s[:, None] * (b_w - a_w)[frames][:, geoms, None]
    want = shape.signed_distance(pts).min(axis=-1) - radius[geoms]
    # the search is finer than the sampling: never above it, and within its spacing
    assert np.all(got <= want + 1e-12)
    np.testing.assert_allclose(got, want, atol=5e-5)
    # pairs: frame k with geom k
    np.testing.assert_array_equal(solver._capsule_clearance(frames, geoms), np.diag(got))


def _capsules_across_the_box(shape, seed, t_count, g_count, spread_m, sphere):
    """Random capsules about the hull's vertices (each frame a fresh pose; with `sphere`
    the first geom has no length) and a bare `BatchSolver` holding them and the object
    at the origin, unrotated: (solver, a_w, b_w, radius)."""
    from retarget.config import SolverConfig
    from retarget.solver import BatchSolver, CollisionGeometry

    rng = np.random.default_rng(seed)
    verts = shape.triangles.reshape(-1, 3)
    corner = verts[rng.integers(0, len(verts), (t_count, g_count))]
    if sphere:
        length = np.r_[0.0, rng.uniform(0.02, 0.3, g_count - 1)]
    else:
        length = rng.uniform(0.02, 0.3, g_count)
    direction = rng.normal(size=(t_count, g_count, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    mid = corner + rng.normal(scale=spread_m, size=(t_count, g_count, 3))
    a_w = mid - 0.5 * length[:, None] * direction
    b_w = mid + 0.5 * length[:, None] * direction
    radius = rng.uniform(0.01, 0.04, g_count)
    solver = BatchSolver.__new__(BatchSolver)
    solver.cfg = SolverConfig()
    solver.geometry = CollisionGeometry(
        body=np.zeros(g_count, dtype=int), a_local=np.zeros((g_count, 3)),
        b_local=np.c_[length, np.zeros((g_count, 2))], radius=radius,
        pairs=np.zeros((0, 2), dtype=int), names=tuple(f"g{k}" for k in range(g_count)),
    )  # fmt: skip
    solver._object = (shape, np.zeros((t_count, 3)), np.tile(np.eye(3), (t_count, 1, 1)))
    solver._segments = (a_w, b_w)
    return solver, a_w, b_w, radius


def test_capsule_depth_finds_every_overlap_the_samples_miss(omomo_clip):
    """The settle check's object depth (`BatchSolver._capsule_depth`) from the penalty's
    three axis samples: for random capsules across the box's edges, corners and faces,
    whenever a capsule with a sample within reach overlaps the box by more than
    `settle_depth_m` (2001 points along its axis), the depth found is that overlap; it
    never exceeds the capsule's own."""
    from retarget.cache import convex_shape
    from retarget.solver import _AXIS_SAMPLES

    shape = convex_shape(omomo_clip.object.mesh_vertices)
    t_count, g_count = 200, 6
    solver, a_w, b_w, radius = _capsules_across_the_box(
        shape, 7, t_count, g_count, spread_m=0.03, sphere=True
    )
    cfg = solver.cfg
    reach = cfg.object_margin_m + cfg.penalty_band_m
    # the penalty's samples: those within reach
    rows = []
    for k, frac in enumerate(_AXIS_SAMPLES):
        _, dist, normal = shape.closest_points(a_w + frac * (b_w - a_w))
        clear = dist - radius
        slope = np.einsum("tgi,tgi->tg", normal, b_w - a_w)
        t, g = np.nonzero(clear < reach)
        rows.append((t, g, clear[t, g], np.full(len(t), k), slope[t, g]))
    rows = tuple(np.concatenate(parts) for parts in zip(*rows, strict=True))
    s = np.linspace(0.0, 1.0, 2001)
    pts = a_w[:, :, None] + s[:, None] * (b_w - a_w)[:, :, None]
    exact = shape.signed_distance(pts).min(axis=-1) - radius  # (T, G)
    sampled = np.zeros((t_count, g_count), dtype=bool)
    sampled[rows[0], rows[1]] = True
    deepest = max(0.0, -exact[sampled].min())
    assert deepest > 0.02  # the cases include deep overlaps between samples
    found = solver._capsule_depth(rows)
    np.testing.assert_allclose(found, deepest, atol=5e-5)
    # one capsule at a time: found whenever it is deeper than the settle depth
    for t, g in zip(*np.nonzero(sampled & (exact < -cfg.settle_depth_m)), strict=True):
        mine = (rows[0] == t) & (rows[1] == g)
        one = tuple(part[mine] for part in rows)
        assert solver._capsule_depth(one) >= -exact[t, g] - 5e-5, (t, g)
    for t, g in zip(*np.nonzero(sampled), strict=True):
        mine = (rows[0] == t) & (rows[1] == g)
        # (the search is finer than the 2001 points: within their spacing)
        assert (
            solver._capsule_depth(tuple(part[mine] for part in rows))
            <= max(0.0, -exact[t, g]) + 5e-5
        )


def test_the_solver_settles_what_the_report_checks(omomo_clip, monkeypatch):
    """Each pass of the batched solver goes on past its iterations while a penalty
    overlaps more than `settle_depth_m` or a hand misses the object in its contact
    frames, up to `max_iterations`: the shared clip is settled at 11 coarse and 4 fine
    iterations; with an overlap or a contact distance no solution can meet, the coarse
    pass runs all the iterations it may, naming what is unsettled, and the clip is then
    solved on every frame from the start (`fell_back`), again up to `max_iterations`;
    with `max_iterations` below the iterations nothing is checked. With coarse_stride 1:
    the shared clip settled at 20, the check past `iterations`."""
    import dataclasses

    import retarget.solver as solver_module
    from retarget.config import RetargetConfig
    from retarget.pipeline import retarget_clip

    runs = []
    real = solver_module.BatchSolver.solve

    def solve(self, *args, **kw):
        q = real(self, *args, **kw)
        failures = self.settle_failures
        runs.append(
            (
                self.coarse_iterations_run,
                self.iterations_run,
                self.fell_back,
                None if failures is None else dict(failures),
            )
        )
        return q

    monkeypatch.setattr(solver_module.BatchSolver, "solve", solve)
    base = RetargetConfig()
    batch = base.batch
    assert (batch.coarse_stride, batch.coarse_iterations, batch.fine_iterations) == (2, 11, 4)
    assert (batch.iterations, batch.max_iterations) == (20, 40)
    retarget_clip(omomo_clip, base)
    assert runs[-1] == (11, 4, False, {})
    strict = dataclasses.replace(batch, max_iterations=23, settle_depth_m=-1.0)
    retarget_clip(omomo_clip, dataclasses.replace(base, batch=strict))
    coarse, count, fell_back, failures = runs[-1]
    assert (coarse, count, fell_back) == (23, 23, True) and "object" in failures
    off = dataclasses.replace(batch, max_iterations=22, settle_contact_m=-1.0)
    retarget_clip(omomo_clip, dataclasses.replace(base, batch=off))
    coarse, count, fell_back, failures = runs[-1]
    assert (coarse, count, fell_back) == (22, 22, True)
    assert failures == {"hand0_off": 1.0, "hand1_off": 1.0}
    short = dataclasses.replace(batch, max_iterations=3, settle_depth_m=-1.0)
    retarget_clip(omomo_clip, dataclasses.replace(base, batch=short))
    assert runs[-1] == (11, 4, False, None)  # never fewer than the iterations; no check
    # every frame from the start
    flat = dataclasses.replace(batch, coarse_stride=1)
    retarget_clip(omomo_clip, dataclasses.replace(base, batch=flat))
    assert runs[-1] == (0, 20, False, {})
    strict = dataclasses.replace(flat, max_iterations=22, settle_depth_m=-1.0)
    retarget_clip(omomo_clip, dataclasses.replace(base, batch=strict))
    coarse, count, fell_back, failures = runs[-1]
    assert (coarse, count, fell_back) == (0, 22, False) and "object" in failures


def _first_frames(clip, count: int):
    import dataclasses

    objects = tuple(
        dataclasses.replace(o, pos_w=o.pos_w[:count], quat_wxyz=o.quat_wxyz[:count])
        for o in clip.objects
    )
    return clip.replace(joint_pos_w=clip.joint_pos_w[:count], objects=objects)


def test_coarse_to_fine_meets_the_targets(omomo_clip, monkeypatch):
    """The default, coarse to fine, on the shared clip and its mirror image: every target
    of the report, both hands' contact kept, slip within the suite's 2 cm/s, settled
    after 11 coarse and 4 fine iterations; and every frame from the start
    (`coarse_stride` 1) on the shared clip too. Clips too short for three coarse frames
    (3 frames) are solved on every frame; 4 frames give a coarse pass of frames 0, 2, 3."""
    import dataclasses

    import retarget.solver as solver_module
    from retarget.config import RetargetConfig
    from retarget.pipeline import retarget_clip
    from retarget.quality import check_targets, compute_quality, human_hand_object_distance
    from retarget.variants import mirrored

    seen = []
    real = solver_module.BatchSolver.solve

    def solve(self, q_init, *args, **kw):
        q = real(self, q_init, *args, **kw)
        seen.append((len(q_init), self.coarse_iterations_run, self.iterations_run))
        return q

    monkeypatch.setattr(solver_module.BatchSolver, "solve", solve)
    cfg = RetargetConfig()
    flat = dataclasses.replace(cfg, batch=dataclasses.replace(cfg.batch, coarse_stride=1))
    for clip, c in ((omomo_clip, cfg), (mirrored(omomo_clip), cfg), (omomo_clip, flat)):
        result = retarget_clip(clip, c)
        report = compute_quality(
            result.scene, result.motion, human_hand_dist_m=human_hand_object_distance(clip)
        )
        assert all(check_targets(report).values()), (clip.name, check_targets(report))
        assert min(report.contact_kept_left, report.contact_kept_right) >= 0.98
        assert report.stance_slip_mps <= 0.02
        assert seen[-1][1] == (11 if c is cfg else 0)
    for count, coarse in ((3, 0), (4, 11)):
        result = retarget_clip(_first_frames(omomo_clip, count), cfg)
        assert result.motion.num_frames == count and np.isfinite(result.motion.qpos).all()
        assert seen[-1][:2] == (count, coarse)


def test_object_rows_give_each_sample_its_index_and_slope(omomo_clip):
    """The settle check's inputs from the object penalty (`BatchSolver._object_rows`): the
    compiled and the NumPy paths give the same samples, axis-sample indices and slopes,
    and a slope is the derivative of the clearance along the axis (central differences),
    outside the hull and inside it."""
    from retarget.cache import convex_shape
    from retarget.solver import _AXIS_SAMPLES, _Rows, object_planes

    shape = convex_shape(omomo_clip.object.mesh_vertices)
    solver, a_w, b_w, radius = _capsules_across_the_box(
        shape, 11, 120, 5, spread_m=0.04, sphere=False
    )
    _, pos, rot = solver._object
    planes = object_planes(shape)
    out = []
    for compiled in (True, False):
        solver.compiled_object_rows = compiled
        g = solver.geometry
        half = 0.5 * np.linalg.norm(g.b_local - g.a_local, axis=-1)
        rows = solver._object_rows(None, a_w, b_w, half, _Rows(), shape, planes, pos, rot)
        order = np.lexsort((rows[3], rows[1], rows[0]))
        out.append(tuple(part[order] for part in rows))
    (frame, geom, clear, index, slope), other = out
    assert len(frame) > 200
    for mine, theirs in zip(out[0], other, strict=True):
        np.testing.assert_allclose(mine, theirs, atol=1e-12)
    assert set(np.unique(index)) == {0, 1, 2}
    s = np.array(_AXIS_SAMPLES)[index]
    d = b_w[frame, geom] - a_w[frame, geom]

    def clearance(at):
        return shape.signed_distance(a_w[frame, geom] + at[:, None] * d) - radius[geom]

    np.testing.assert_allclose(clearance(s), clear, atol=1e-12)
    h = 1e-6
    hi, lo = np.minimum(s + h, 1.0), np.maximum(s - h, 0.0)
    numeric = (clearance(hi) - clearance(lo)) / (hi - lo)
    # (where the nearest feature changes within h the difference is one-sided: rare)
    close = np.abs(numeric - slope) < 1e-5
    assert close.mean() > 0.99
    assert (clear + radius[geom] < 0).sum() > 20  # samples inside the hull too


def test_progress_across_the_fall_back(omomo_clip):
    """The progress callback across the coarse pass and the fall-back: never more done
    than its total, never backwards; the fall-back gives exactly the result of
    coarse_stride 1."""
    import dataclasses

    from retarget.config import RetargetConfig
    from retarget.pipeline import retarget_clip

    clip = _first_frames(omomo_clip, 40)
    calls = []
    base = RetargetConfig()
    strict = dataclasses.replace(base.batch, max_iterations=22, settle_depth_m=-1.0)
    coarse = retarget_clip(
        clip, dataclasses.replace(base, batch=strict), progress=lambda d, t: calls.append((d, t))
    )
    assert all(d <= t for d, t in calls)
    assert all(b[0] >= a[0] for a, b in zip(calls, calls[1:], strict=False))
    assert calls[-1][0] == 22 + 22  # the coarse pass, then the solve from the start
    flat = dataclasses.replace(strict, coarse_stride=1)
    every = retarget_clip(clip, dataclasses.replace(base, batch=flat))
    np.testing.assert_array_equal(coarse.motion.qpos, every.motion.qpos)
