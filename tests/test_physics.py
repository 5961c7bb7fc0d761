"""Physical plausibility (retarget.physics): pinocchio's G1 against MuJoCo's, the
derivatives, the ZMP and the torques on motions whose dynamics are known, and the
report's fields on the shared clip."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import trimesh

from hoidata.errors import RobotError
from hoidata.motion import RobotMotion
from hoidata.motors import joint_effort_limits
from hoidata.robot import load_robot
from hoidata.scene import build_scene
from retarget.physics import (
    GRAVITY_MPS2,
    ZMP_TOLERANCE_M,
    distance_outside_hull,
    inverse_dynamics,
    local_polynomial_weights,
    motion_derivatives,
    mujoco_generalized_force,
    pinocchio_model,
    pinocchio_state,
    to_pinocchio_q,
    wrench_supported,
)
from retarget.quality import QualityReport, compute_quality

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def g1():
    model, info = load_robot()
    return model, info, pinocchio_model(str(info.xml_path))


def random_state(model, info, rng):
    q = model.qpos0.copy()
    q[:3] = rng.normal(size=3)
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    q[7:] = rng.uniform(info.joint_range[:, 0], info.joint_range[:, 1])
    return q, rng.normal(size=model.nv), 3.0 * rng.normal(size=model.nv)


def test_pinocchio_kinematics_match_mujoco(g1):
    model, info, pmodel = g1
    data, pdata = mujoco.MjData(model), pmodel.createData()
    rng = np.random.default_rng(0)
    body_frames = [pmodel.getFrameId(model.body(b).name) for b in range(1, model.nbody)]
    for _ in range(20):
        q, _, _ = random_state(model, info, rng)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pin.framesForwardKinematics(pmodel, pdata, to_pinocchio_q(q))
        for b, fid in zip(range(1, model.nbody), body_frames, strict=True):
            np.testing.assert_allclose(pdata.oMf[fid].translation, data.xpos[b], atol=1e-6)
            np.testing.assert_allclose(
                pdata.oMf[fid].rotation, data.xmat[b].reshape(3, 3), atol=1e-6
            )


def test_rnea_matches_mj_inverse(g1):
    model, info, pmodel = g1
    model = mujoco.MjModel.from_xml_path(str(info.xml_path))  # a copy to change flags on
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT  # no constraint forces
    data, pdata = mujoco.MjData(model), pmodel.createData()
    rng = np.random.default_rng(1)
    for _ in range(20):
        qpos, qvel, qacc = random_state(model, info, rng)
        data.qpos[:], data.qvel[:], data.qacc[:] = qpos, qvel, qacc
        mujoco.mj_inverse(model, data)
        q, v, a = pinocchio_state(qpos, qvel, qacc)
        tau = mujoco_generalized_force(qpos, pin.rnea(pmodel, pdata, q, v, a))
        scale = max(1.0, np.abs(data.qfrc_inverse).max())
        np.testing.assert_allclose(tau, data.qfrc_inverse, atol=1e-9 * scale)


@pytest.mark.parametrize("fps", [30.0, 120.0])
@pytest.mark.parametrize("t_count", [4, 7, 40])
def test_local_fit_is_exact_for_cubics(fps, t_count):
    _, w0, w1, w2 = local_polynomial_weights(t_count, fps)
    index, *_ = local_polynomial_weights(t_count, fps)
    t = np.arange(t_count) / fps
    c = np.array([0.3, -1.2, 2.5, 4.0 if t_count >= 5 else 0.0])
    x = c[0] + c[1] * t + c[2] * t**2 + c[3] * t**3
    np.testing.assert_allclose(np.sum(w0 * x[index], axis=1), x, atol=1e-9)
    np.testing.assert_allclose(
        np.sum(w1 * x[index], axis=1), c[1] + 2 * c[2] * t + 3 * c[3] * t**2, atol=1e-6
    )
    np.testing.assert_allclose(np.sum(w2 * x[index], axis=1), 2 * c[2] + 6 * c[3] * t, atol=1e-5)


def test_derivatives_of_a_mujoco_trajectory(g1):
    """A free flight with a constant world acceleration, a constant body angular
    velocity and quadratic joints: pinocchio's v and a at every frame, ends included."""
    model, info, _ = g1
    fps, frames = 30.0, 25
    rng = np.random.default_rng(2)
    q0, _, _ = random_state(model, info, rng)
    v0, acc = rng.normal(size=3), rng.normal(size=3)
    omega = rng.normal(size=3)
    qd0, qdd = 0.5 * rng.normal(size=29), rng.normal(size=29)
    t = np.arange(frames) / fps
    qpos = np.empty((frames, model.nq))
    for k, tk in enumerate(t):
        q = q0.copy()
        dq = np.zeros(model.nv)
        dq[3:6] = omega * tk  # body-frame rotation, constant rate
        mujoco.mj_integratePos(model, q, dq, 1.0)
        q[:3] = q0[:3] + v0 * tk + 0.5 * acc * tk**2
        q[7:] = q0[7:] + qd0 * tk + 0.5 * qdd * tk**2
        qpos[k] = q
    v, a = motion_derivatives(qpos, fps)
    for k, tk in enumerate(t):
        qvel = np.concatenate([v0 + acc * tk, omega, qd0 + qdd * tk])
        qacc = np.concatenate([acc, np.zeros(3), qdd])
        _, v_ref, a_ref = pinocchio_state(qpos[k], qvel, qacc)
        np.testing.assert_allclose(v[k], v_ref, atol=1e-6)
        np.testing.assert_allclose(a[k], a_ref, atol=1e-4)


def test_frame_jacobians_from_the_world_jacobian(g1):
    """What `inverse_dynamics` takes as each frame's Jacobian (the columns of the world
    Jacobian of `computeJointJacobians` for the joints that move the frame, shifted from
    the world origin to the frame) is pinocchio's own LOCAL_WORLD_ALIGNED frame Jacobian."""
    from retarget.physics import _moved_by, _point_jacobian

    model, info, pmodel = g1
    pdata = pmodel.createData()
    names = ("left_ankle_roll_link", "right_ankle_roll_link", "right_wrist_yaw_link")
    moved = _moved_by(pmodel, names)
    rng = np.random.default_rng(4)
    for _ in range(10):
        q, _, _ = random_state(model, info, rng)
        q_pin = to_pinocchio_q(q)
        world = pin.computeJointJacobians(pmodel, pdata, q_pin).copy()
        pin.updateFramePlacements(pmodel, pdata)
        for k, name in enumerate(names):
            fid = pmodel.getFrameId(name)
            want = pin.getFrameJacobian(pmodel, pdata, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            origin = pdata.oMf[fid].translation
            got = _point_jacobian(np.where(moved[k], world, 0.0), np.zeros(3), origin)
            np.testing.assert_allclose(got, want, atol=1e-12)
    with pytest.raises(RobotError, match="no body 'left_hand_palm'"):
        _moved_by(pmodel, ("left_hand_palm",))


def test_distance_outside_hull():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], dtype=float)
    points = np.stack([square] * 5)
    on = np.ones((5, 5), dtype=bool)
    query = np.array([[0.5, 0.5], [1.0, 0.5], [2.0, 0.5], [2.0, 2.0], [0.5, -0.3]])
    expected = [0.0, 0.0, 1.0, math.sqrt(2.0), 0.3]
    np.testing.assert_allclose(distance_outside_hull(points, on, query), expected, atol=1e-12)
    # Only two points on: the segment; one: the point; none: undefined.
    on2 = np.zeros((3, 5), dtype=bool)
    on2[0, :2] = True  # (0,0)-(1,0)
    on2[1, 2] = True  # (1,1)
    d = distance_outside_hull(points[:3], on2, np.array([[0.5, 0.2], [1.0, 1.5], [0, 0]]))
    np.testing.assert_allclose(d[:2], [0.2, 0.5], atol=1e-12)
    assert math.isnan(d[2])
    # Repeated and collinear points: a point, a segment; a query on an edge is inside.
    line = np.array([[[0, 0], [0, 0], [0, 0]], [[0, 0], [1, 1], [2, 2]], [[0, 0], [1, 0], [0, 1]]])
    d = distance_outside_hull(
        line.astype(float),
        np.ones((3, 3), dtype=bool),
        np.array([[3.0, 4.0], [3.0, 3.0], [0.5, 0.5]]),
    )
    np.testing.assert_allclose(d, [5.0, math.sqrt(2.0), 0.0], atol=1e-12)


def test_distance_outside_hull_against_scipy_hulls():
    """Random point sets (some points off) against scipy's hull: zero inside it, the
    distance to its nearest edge outside."""
    from scipy.spatial import ConvexHull, Delaunay

    rng = np.random.default_rng(3)
    t_count, p_count = 400, 10
    points = rng.normal(size=(t_count, p_count, 2)) * rng.uniform(0.05, 0.3, (t_count, 1, 1))
    on = rng.random((t_count, p_count)) < 0.7
    on[:, :3] = True  # at least three points, in general position
    query = rng.normal(size=(t_count, 2)) * 0.3
    got = distance_outside_hull(points, on, query)
    inside = 0
    for t in range(t_count):
        pts = points[t, on[t]]
        hull = ConvexHull(pts)
        if Delaunay(pts).find_simplex(query[t]) >= 0:
            expected = 0.0
            inside += 1
        else:
            a, b = pts[hull.simplices[:, 0]], pts[hull.simplices[:, 1]]
            ab = b - a
            s = np.clip(np.sum((query[t] - a) * ab, axis=1) / np.sum(ab * ab, axis=1), 0, 1)
            expected = np.linalg.norm(a + s[:, None] * ab - query[t], axis=1).min()
        assert got[t] == pytest.approx(expected, abs=1e-12), t
    assert 40 < inside < t_count - 40  # both sides tried


def _wrench_at(point: np.ndarray, force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The wrench (force, moment about the origin) of `force` acting at `point`."""
    return force, np.cross(point, force)


def test_wrench_supported_is_the_zmp_in_the_polygon_on_one_plane():
    """On one plane, with ample friction, the contact-force LP says what the ZMP says: a
    wrench is supported exactly when its ZMP is inside the hull (plus the tolerance)."""
    sole = np.array([[0, 0, 0], [0.2, 0, 0], [0.2, 0.1, 0], [0, 0.1, 0]], dtype=float)
    points = np.concatenate([sole, sole + [0.0, 0.25, 0.0]])  # two feet side by side
    up = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    rng = np.random.default_rng(0)
    force = np.array([20.0, -10.0, 400.0])
    for _ in range(60):
        zmp = np.array([rng.uniform(-0.15, 0.35), rng.uniform(-0.15, 0.5), 0.0])
        # (a force through the ZMP: its moment about the ZMP has no horizontal part)
        f, m = _wrench_at(zmp, force)
        gap = max(-0.0 - zmp[0], zmp[0] - 0.2, -0.0 - zmp[1], zmp[1] - 0.35, 0.0)
        if abs(gap - ZMP_TOLERANCE_M) < 0.002:
            continue  # (too close to the boundary to call)
        assert wrench_supported(points, up, f, m) == (gap <= ZMP_TOLERANCE_M), zmp
    # the floor cannot pull
    f, m = _wrench_at(np.array([0.1, 0.05, 0.0]), np.array([0.0, 0.0, -100.0]))
    assert not wrench_supported(points, up, f, m)


def test_wrench_supported_on_two_levels_and_with_friction():
    """A foot on the floor, the other on a 15 cm step: a body whose weight falls between
    them is supported, one whose weight falls beyond both is not; a push along the floor
    beyond what friction holds is not."""
    sole = np.array([[0, 0, 0], [0.2, 0, 0], [0.2, 0.1, 0], [0, 0.1, 0]], dtype=float)
    points = np.concatenate([sole, sole + [0.3, -0.3, 0.15]])
    up = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    weight = np.array([0.0, 0.0, 350.0])
    com_between = np.array([0.25, -0.1, 0.8])
    assert wrench_supported(points, up, *_wrench_at(com_between, weight))
    com_beyond = np.array([0.9, 0.4, 0.8])
    assert not wrench_supported(points, up, *_wrench_at(com_beyond, weight))
    # a low push along x (its line meets the floor inside the support): friction decides
    low = np.array([0.25, -0.1, 0.075])
    shove = np.array([500.0, 0.0, 350.0])  # |f_x| > mu f_z with mu = 1
    assert not wrench_supported(points, up, *_wrench_at(low, shove))
    assert wrench_supported(points, up, *_wrench_at(low, shove), friction=1.5)


# -- known dynamics on the real G1 ---------------------------------------------------------
@pytest.fixture(scope="module")
def scene():
    box = trimesh.creation.box(extents=[0.3, 0.3, 0.3])
    return build_scene(object_vertices=box.vertices, object_faces=box.faces)


def standing(scene, frames: int) -> np.ndarray:
    model = scene.model
    data = scene.new_data()
    scene.set_object_pose(data, np.array([5.0, 5.0, 0.15]), IDENTITY)
    mujoco.mj_kinematics(model, data)
    clearance = min(
        mujoco.mj_geomDistance(model, data, int(g), scene.floor_geom_id, 1.0, None)
        for g in scene.robot_geom_ids
    )
    qpos = np.tile(model.qpos0, (frames, 1))
    qpos[:, 2] -= clearance
    return qpos


def make_motion(scene, qpos, fps=30.0, object_pos=None) -> RobotMotion:
    t = len(qpos)
    nb = len(scene.robot.body_names)
    extra = {}
    if object_pos is not None:
        extra = {
            "object_name": "box",
            "object_pos_w": np.broadcast_to(object_pos, (t, 3)).astype(float).copy(),
            "object_quat_w": np.tile(IDENTITY, (t, 1)),
        }
    return RobotMotion(
        fps=fps,
        qpos=np.asarray(qpos, dtype=float),
        joint_names=scene.robot.joint_names,
        body_names=scene.robot.body_names,
        body_pos_w=np.zeros((t, nb, 3)),
        body_quat_w=np.tile(IDENTITY, (t, nb, 1)),
        **extra,
    )


def sole_points(scene, qpos):
    """(T, 2, 14, 3) the sole points of both feet (all on the floor when standing)."""
    model, data = scene.model, scene.new_data()
    out = []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        feet = []
        for side in ("left", "right"):
            body = model.body(f"{side}_ankle_roll_link").id
            pts = []
            for g in scene.robot_geom_ids[model.geom_bodyid[scene.robot_geom_ids] == body]:
                axis = data.geom_xmat[g].reshape(3, 3)[:, 2] * model.geom_size[g, 1]
                for end in (data.geom_xpos[g] - axis, data.geom_xpos[g] + axis):
                    pts.append(end - [0, 0, model.geom_size[g, 0]])
            feet.append(pts)
        out.append(feet)
    return np.array(out)


def feet_dynamics(pmodel, qpos, fps, pts, on, **hands):
    """`inverse_dynamics` with the G1's ankle-roll links as the feet, sole points `pts`
    (T, 2, P, 3) in contact where `on` (T, 2, P); `hands`: the held object's keywords."""
    return inverse_dynamics(
        pmodel,
        qpos,
        fps,
        foot_frames=("left_ankle_roll_link", "right_ankle_roll_link"),
        foot_points_w=pts,
        foot_points_on=on,
        **hands,
    )


def test_standing_still_zmp_is_under_the_com_and_the_torques_hold(scene, g1):
    _, _, pmodel = g1
    qpos = standing(scene, 20)
    report = compute_quality(scene, make_motion(scene, qpos))
    assert report.zmp_outside_support_share == 0.0
    assert report.zmp_outside_support_max_m == 0.0
    assert 0.0 < report.torque_limit_ratio_max < 1.0
    assert report.torque_over_limit_share == 0.0
    assert report.object_load_kg is None
    assert set(report.torque_limit_ratio_per_joint) == set(scene.robot.joint_names)
    pts = sole_points(scene, qpos)
    dyn = feet_dynamics(pmodel, qpos, 30.0, pts, np.ones(pts.shape[:3], dtype=bool))
    pdata = pmodel.createData()
    com = pin.centerOfMass(pmodel, pdata, to_pinocchio_q(qpos[0]))
    mass = pin.computeTotalMass(pmodel)
    np.testing.assert_allclose(dyn.zmp_w[:, :2], np.tile(com[:2], (20, 1)), atol=1e-9)
    np.testing.assert_allclose(dyn.support_normal_force_n, mass * GRAVITY_MPS2, rtol=1e-9)
    np.testing.assert_allclose(dyn.base_residual, 0.0, atol=1e-8)


@pytest.mark.parametrize("accel", [(3.0, 0.0), (0.0, -6.0), (-4.0, 1.0)])
def test_accelerating_body_moves_the_zmp_by_the_linear_pendulum(scene, g1, accel):
    """The standing robot translated with a constant horizontal acceleration a (no
    rotation): the ZMP is com - (z_com - z_floor) a / g exactly, and leaves the feet
    when that is farther than the sole."""
    _, _, pmodel = g1
    fps, frames = 30.0, 15
    qpos = standing(scene, frames)
    t = np.arange(frames) / fps
    qpos[:, :2] += 0.5 * np.outer(t**2, accel)
    pts = sole_points(scene, qpos)
    dyn = feet_dynamics(pmodel, qpos, fps, pts, np.ones(pts.shape[:3], dtype=bool))
    pdata = pmodel.createData()
    com = np.array([pin.centerOfMass(pmodel, pdata, q) for q in to_pinocchio_q(qpos)])
    height = com[:, 2] - pts[..., 2].min()
    expected = com[:, :2] - height[:, None] * np.asarray(accel) / GRAVITY_MPS2
    np.testing.assert_allclose(dyn.zmp_w[:, :2], expected, atol=1e-6)
    report = compute_quality(scene, make_motion(scene, qpos, fps))
    # 0.6 m * 3 / 9.81 = 18 cm ahead of or behind the com (the soles reach 8-14 cm), or
    # 37 cm sideways (the feet span 16 cm on either side).
    assert report.zmp_outside_support_share == 1.0
    assert report.zmp_outside_support_max_m > 0.05


def test_a_held_object_adds_its_weight_at_the_hands(scene, g1):
    _, _, pmodel = g1
    qpos = standing(scene, 10)
    qpos[:, 7:] = 0.0
    data = scene.new_data()
    data.qpos[:] = qpos[0]
    mujoco.mj_kinematics(scene.model, data)
    hands = np.stack([data.body(f"{s}_wrist_yaw_link").xpos for s in ("left", "right")])
    pts = sole_points(scene, qpos)
    on = np.ones(pts.shape[:3], dtype=bool)
    load = np.zeros((10, 2, 3))
    load[..., 2] = -0.5 * 4.0 * GRAVITY_MPS2  # 4 kg shared by both hands
    free = feet_dynamics(pmodel, qpos, 30.0, pts, on)
    held = feet_dynamics(
        pmodel, qpos, 30.0, pts, on, hand_points_w=np.tile(hands, (10, 1, 1)), hand_force_w=load
    )
    gain = held.support_normal_force_n - free.support_normal_force_n
    np.testing.assert_allclose(gain, 4.0 * GRAVITY_MPS2, rtol=1e-9)
    names = list(scene.robot.joint_names)
    elbow = names.index("left_elbow_joint")
    assert abs(held.joint_torque_nm[0, elbow] - free.joint_torque_nm[0, elbow]) > 0.1

    # Through the report: a box at the palms, off the floor, held by both hands.
    palms = np.stack([data.site(f"{s}_palm").xpos for s in ("left", "right")]).mean(axis=0)
    motion = make_motion(scene, qpos, object_pos=palms)
    light = compute_quality(scene, motion, object_mass_kg=0.0)
    heavy = compute_quality(scene, motion, object_mass_kg=20.0)
    assert heavy.object_load_kg == 20.0
    shoulder = "left_shoulder_pitch_joint"
    assert (
        heavy.torque_limit_ratio_per_joint[shoulder]
        > light.torque_limit_ratio_per_joint[shoulder] + 0.1
    )


def test_effort_limits_of_the_g1_and_of_an_mjcf_that_has_them(g1):
    model, info, _ = g1
    limits = dict(zip(info.joint_names, joint_effort_limits(model, info.joint_names), strict=True))
    assert limits["left_hip_pitch_joint"] == 88.0
    assert limits["left_knee_joint"] == 139.0
    assert limits["left_ankle_pitch_joint"] == 50.0  # two 5020 motors
    assert limits["right_wrist_yaw_joint"] == 5.0
    xml = """<mujoco><worldbody><body><freejoint/><geom size="0.1"/>
      <body><joint name="a" axis="0 0 1" actuatorfrcrange="-7 7"/><geom size="0.1"/></body>
      <body><joint name="b" axis="0 0 1"/><geom size="0.1"/></body>
      <body><joint name="c" axis="0 0 1"/><geom size="0.1"/></body>
    </body></worldbody><actuator><motor joint="b" gear="3" forcerange="-2 2"/></actuator></mujoco>"""
    small = mujoco.MjModel.from_xml_string(xml)
    np.testing.assert_allclose(joint_effort_limits(small, ["a", "b"]), [7.0, 6.0])
    with pytest.raises(RobotError, match="no torque limit for joint 'c'"):
        joint_effort_limits(small, ["c"])


# -- the shared clip -----------------------------------------------------------------------
def test_the_shared_clip_has_torque_and_zmp_metrics(omomo_report, omomo_retarget):
    r = omomo_report
    names = omomo_retarget.scene.robot.joint_names
    assert set(r.torque_limit_ratio_per_joint) == set(names)
    assert r.torque_limit_ratio_max == max(r.torque_limit_ratio_per_joint.values())
    assert 0.0 <= r.torque_over_limit_share <= 1.0
    assert max(r.torque_over_limit_share_per_joint.values()) <= r.torque_over_limit_share
    assert 0.0 <= r.zmp_outside_support_share <= 1.0
    assert r.object_load_kg == 1.5
    # Standing and carrying a box needs tens of N m at the knees and hips, not thousands.
    assert 0.05 < r.torque_limit_ratio_per_joint["left_knee_joint"] < 2.0
    round_trip = QualityReport.from_dict(r.to_dict())
    assert round_trip.torque_limit_ratio_per_joint == pytest.approx(r.torque_limit_ratio_per_joint)
    assert round_trip.zmp_outside_support_share == r.zmp_outside_support_share


def test_reports_without_the_physics_fields_still_read():
    old = {f.name: 0 for f in dataclasses.fields(QualityReport) if f.default is dataclasses.MISSING}
    old.update(contact_kept=None, contact_frames=None)
    report = QualityReport.from_dict(old)
    assert report.torque_limit_ratio_max is None and report.zmp_outside_support_share is None


def test_single_support_torques_match_mujoco_jacobians(scene, g1):
    """Standing on the left foot (the right one lifted), statically: the joint torques
    are MuJoCo's inverse dynamics less J^T w, with the foot wrench w solved from the base
    rows through MuJoCo's own Jacobian at the sole centroid (an independent
    computation of the contact part)."""
    _, info, pmodel = g1
    names = list(scene.robot.joint_names)
    qpos = standing(scene, 6)
    qpos[:, 7 + names.index("right_hip_pitch_joint")] = -0.4
    qpos[:, 7 + names.index("right_knee_joint")] = 0.8
    pts = sole_points(scene, qpos)
    on = np.zeros(pts.shape[:3], dtype=bool)
    on[:, 0] = True  # the left foot only
    dyn = feet_dynamics(pmodel, qpos, 30.0, pts, on)
    model = mujoco.MjModel.from_xml_path(str(info.xml_path))
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    data = mujoco.MjData(model)
    data.qpos[:] = qpos[0]
    mujoco.mj_inverse(model, data)
    centre = pts[0, 0].mean(axis=0)
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_jac(model, data, jacp, jacr, centre, model.body("left_ankle_roll_link").id)
    jac = np.vstack([jacp, jacr])  # (6, nv): wrench [f, m about centre] -> qfrc
    wrench = np.linalg.solve(jac[:, :6].T, data.qfrc_inverse[:6])
    expected = data.qfrc_inverse[6:] - (jac.T @ wrench)[6:]
    np.testing.assert_allclose(dyn.joint_torque_nm[0], expected, atol=1e-8)
    assert wrench[2] == pytest.approx(pin.computeTotalMass(pmodel) * GRAVITY_MPS2, rel=1e-9)
