"""Physical plausibility of a retargeted motion with pinocchio: joint torques by inverse
dynamics against the motor limits, and the zero-moment point against the feet's support
polygon (definitions and choices in docs/quality.md, "Physical plausibility").

The pinocchio model is built from the same MJCF the retargeter and MuJoCo use
(`pin.buildModelFromMJCF`); `tests/test_physics.py` checks its kinematics and its RNEA
against MuJoCo (`mj_kinematics`, `mj_inverse`).

Conventions: MuJoCo's free joint is qpos = [p_w, quat_wxyz], qvel = [v_w, omega_body];
pinocchio's is q = [p_w, quat_xyzw], v = [R^T v_w, omega_body] (both in the base frame),
with acceleration a = d/dt v = [R^T a_w - omega_body x v_body, alpha_body].
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pinocchio as pin

from hoidata.errors import RobotError
from hoidata.kinematics import mat_log
from hoidata.rotations import quat_to_mat, wxyz_to_xyzw

#: Gravity, m/s^2 (MuJoCo's and pinocchio's default, along -z).
GRAVITY_MPS2 = 9.81
#: Velocities and accelerations come from a cubic polynomial fitted over this span of
#: frames around each frame (a Savitzky-Golay filter, also on the base's rotation).
DERIVATIVE_WINDOW_S = 0.2
#: Degree of that polynomial.
DERIVATIVE_DEGREE = 3
#: Length that makes a foot's moment comparable to its force when two feet share the
#: load (the least-norm split minimises |f|^2 + |m / L|^2 per foot), metres: about half
#: the G1's sole length.
MOMENT_SCALE_M = 0.1
#: The ZMP leaves the support polygon when it is farther than this outside the convex hull
#: of the sole capsules' axis end points, metres: the G1's foot capsules' radius (0.01),
#: by which the sole reaches beyond those points.
ZMP_TOLERANCE_M = 0.01
#: A joint is over its limit in a frame when |tau| exceeds the limit by this fraction.
TORQUE_TOLERANCE = 1e-6
#: Support points over terrain surfaces whose heights differ by more than this lie on
#: several planes (a foot on a step, the other below it; a sole on a slope): the frame's
#: support is checked by `wrench_supported` (a contact-force LP) instead of the
#: single-plane ZMP, metres.
MULTIPLANE_M = 0.01
#: Friction coefficient of that check's contact pyramids (MuJoCo's default sliding
#: friction; the simulator's floor draws its own, docs/randomization.md).
SUPPORT_FRICTION = 1.0


@functools.lru_cache(maxsize=4)
def pinocchio_model(xml_path: str) -> pin.Model:
    """The robot's pinocchio model from its MJCF (cached per file)."""
    return pin.buildModelFromMJCF(str(xml_path))


def to_pinocchio_q(qpos: np.ndarray) -> np.ndarray:
    """(..., nq) MuJoCo qpos (free joint quat wxyz) -> pinocchio q (quat xyzw)."""
    q = np.array(qpos, dtype=np.float64, copy=True)
    q[..., 3:7] = wxyz_to_xyzw(q[..., 3:7])
    return q


def pinocchio_state(
    qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One MuJoCo state (qpos, qvel, qacc; free joint first) as pinocchio's (q, v, a)."""
    rot = quat_to_mat(np.asarray(qpos[3:7], dtype=np.float64))
    v = np.array(qvel, dtype=np.float64, copy=True)
    a = np.array(qacc, dtype=np.float64, copy=True)
    v[:3] = rot.T @ qvel[:3]
    a[:3] = rot.T @ qacc[:3] - np.cross(v[3:6], v[:3])
    return to_pinocchio_q(qpos), v, a


def mujoco_generalized_force(qpos: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Pinocchio generalized forces as MuJoCo's (the free joint's force in world axes)."""
    out = np.array(tau, dtype=np.float64, copy=True)
    out[:3] = quat_to_mat(np.asarray(qpos[3:7], dtype=np.float64)) @ tau[:3]
    return out


def local_polynomial_weights(
    t_count: int, fps: float, window_s: float = DERIVATIVE_WINDOW_S, degree: int = DERIVATIVE_DEGREE
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Windows and weights of a local polynomial fit (Savitzky-Golay): per frame t the
    indices (T, N) of its window (centred, shifted inside the clip at the ends) and the
    weights (T, N) that give the fitted value, first and second time derivative at t.
    N is the window's length in frames (odd, at least degree + 2, at most T)."""
    n = int(round(window_s * fps)) | 1
    n = max(n, degree + 2 + (degree + 2 + 1) % 2)
    n = min(n, t_count if t_count % 2 else t_count - 1)
    n = max(n, 1)
    deg = min(degree, n - 1)
    half = n // 2
    start = np.clip(np.arange(t_count) - half, 0, max(t_count - n, 0))
    index = start[:, None] + np.arange(n)[None, :]
    offset = np.arange(t_count) - start  # where t sits in its window
    w = _window_weights(n, deg, float(fps))[:, offset]  # (3, T, N)
    return index, w[0], w[1], w[2]


@functools.lru_cache(maxsize=16)
def _window_weights(n: int, deg: int, fps: float) -> np.ndarray:
    """(3, n, n) [derivative order, position in the window, sample] weights of a degree
    `deg` fit over n frames at `fps` (`local_polynomial_weights`; cached, read-only)."""
    dt = 1.0 / fps
    weights = np.zeros((3, n, n))
    for p in range(n):
        s = (np.arange(n) - p) * dt
        vander = s[:, None] ** np.arange(deg + 1)[None, :]
        coef = np.linalg.pinv(vander)  # (deg+1, n): sample values -> polynomial coefficients
        for d in range(min(3, deg + 1)):
            weights[d, p] = coef[d] * math.factorial(d)
    weights.flags.writeable = False
    return weights


def motion_derivatives(qpos: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """(T, nv) pinocchio velocities and accelerations of a (T, nq) MuJoCo qpos trajectory
    (free joint first), from local cubic fits over DERIVATIVE_WINDOW_S: the hinges and the
    base position directly, the base rotation in the chart log(R_t^T R) around each frame
    (whose first and second derivatives at t are the body angular velocity and
    acceleration)."""
    qpos = np.asarray(qpos, dtype=np.float64)
    t_count = qpos.shape[0]
    nv = qpos.shape[1] - 1
    if t_count < 3:
        return np.zeros((t_count, nv)), np.zeros((t_count, nv))
    index, _, w1, w2 = local_polynomial_weights(t_count, fps)
    # Hinges and base position: plain fits.
    window = np.concatenate([qpos[:, :3], qpos[:, 7:]], axis=1)[index]  # (T, N, 3 + J)
    d1 = np.einsum("tn,tnk->tk", w1, window)
    d2 = np.einsum("tn,tnk->tk", w2, window)
    rot = quat_to_mat(qpos[:, 3:7])  # (T, 3, 3)
    # Base rotation: rotation vectors of R_t^T R_s over each window.
    rel = np.einsum("tji,tnjk->tnik", rot, rot[index])
    phi = mat_log(rel)  # (T, N, 3)
    omega_b = np.einsum("tn,tnk->tk", w1, phi)
    alpha_b = np.einsum("tn,tnk->tk", w2, phi)
    vel_w, acc_w = d1[:, :3], d2[:, :3]
    vel_b = np.einsum("tji,tj->ti", rot, vel_w)
    acc_b = np.einsum("tji,tj->ti", rot, acc_w) - np.cross(omega_b, vel_b)
    v = np.concatenate([vel_b, omega_b, d1[:, 3:]], axis=1)
    a = np.concatenate([acc_b, alpha_b, d2[:, 3:]], axis=1)
    return v, a


def point_acceleration(pos_w: np.ndarray, fps: float) -> np.ndarray:
    """(T, 3) acceleration of a (T, 3) track by the same local cubic fit."""
    pos_w = np.asarray(pos_w, dtype=np.float64)
    if pos_w.shape[0] < 3:
        return np.zeros_like(pos_w)
    index, _, _, w2 = local_polynomial_weights(pos_w.shape[0], fps)
    return np.einsum("tn,tnk->tk", w2, pos_w[index])


def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3, 3) cross-product matrices of (..., 3) vectors."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _moved_by(model: pin.Model, frames: tuple[str, ...]) -> np.ndarray:
    """(K, nv) which velocity coordinates move each named frame (its joint and their
    ancestors), by name; a name the model lacks raises `RobotError`."""
    out = np.zeros((len(frames), model.nv), dtype=bool)
    for k, name in enumerate(frames):
        if not model.existFrame(name):
            bodies = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
            raise RobotError(
                f"robot model '{model.name}' has no body '{name}'; bodies: {', '.join(bodies)}"
            )
        joint = model.frames[model.getFrameId(name)].parentJoint
        while joint > 0:
            j = model.joints[joint]
            out[k, j.idx_v : j.idx_v + j.nv] = True
            joint = model.parents[joint]
    return out


def _point_jacobian(jac_o: np.ndarray, origin_w: np.ndarray, point_w: np.ndarray) -> np.ndarray:
    """(..., 6, nv) Jacobian (world axes) of the point `point_w` fixed to a frame, from the
    frame's Jacobian at its origin: v_c = v_o + omega x (c - o). Its transpose maps a wrench
    [f, m about c] to generalized forces."""
    shift = -_skew(point_w - origin_w)  # v_c = v_o - (c - o)^ omega
    out = jac_o.copy()
    out[..., :3, :] += shift @ jac_o[..., 3:, :]
    return out


@dataclasses.dataclass(frozen=True)
class Dynamics:
    """Inverse dynamics of a motion. T frames, J actuated joints."""

    joint_torque_nm: np.ndarray
    """(T, J) joint torques that produce the motion with the feet's contact wrenches and
    the object's load at the hands (N m)."""
    zmp_w: np.ndarray
    """(T, 3) zero-moment point of the feet's total contact wrench on the plane of the
    lowest support point (NaN where no foot is in contact or the feet would have to
    pull)."""
    support_normal_force_n: np.ndarray
    """(T,) vertical component of the feet's total contact force (N; <= 0: the motion
    needs the floor to pull, or no foot is in contact)."""
    base_residual: np.ndarray
    """(T, 6) the base rows the feet's wrenches leave unbalanced (0 where a foot is in
    contact; the whole base wrench in airborne frames), pinocchio base frame."""
    contact_force_w: np.ndarray
    """(T, 3) the feet's total contact force (world, N; zero where no foot is in contact)."""
    contact_moment_w: np.ndarray
    """(T, 3) its moment about the world origin (N m)."""


def inverse_dynamics(
    model: pin.Model,
    qpos: np.ndarray,
    fps: float,
    *,
    foot_frames: tuple[str, str],
    foot_points_w: np.ndarray,
    foot_points_on: np.ndarray,
    hand_frames: tuple[str, str] = ("left_wrist_yaw_link", "right_wrist_yaw_link"),
    hand_points_w: np.ndarray | None = None,
    hand_force_w: np.ndarray | None = None,
) -> Dynamics:
    """Joint torques and ZMP of a (T, nq) MuJoCo qpos trajectory.

    foot_points_w (T, F, P, 3): sole points of each foot; foot_points_on (T, F, P): which
    touch the ground. A foot with any point on it takes a contact wrench about the
    centroid of those points. The base wrench the motion needs (the base rows of RNEA,
    less the hands' load) is split between the feet in contact by least norm
    (|f|^2 + |m / MOMENT_SCALE_M|^2 per foot). hand_points_w (T, 2, 3) and hand_force_w
    (T, 2, 3): the force the object exerts on each hand (world, N) and where."""
    data = model.createData()
    q_pin = to_pinocchio_q(qpos)
    v_all, a_all = motion_derivatives(qpos, fps)
    t_count = q_pin.shape[0]
    nv = model.nv
    frames = (*foot_frames, *hand_frames)
    moved = _moved_by(model, frames)  # (K, nv)
    tau = np.empty((t_count, nv))
    jac_world = np.empty((t_count, 6, nv))
    for t in range(t_count):  # pinocchio per frame; everything else vectorized below
        tau[t] = pin.rnea(model, data, q_pin[t], v_all[t], a_all[t])
        jac_world[t] = pin.computeJointJacobians(model, data, q_pin[t])
    # Each frame's Jacobian is the world Jacobian's columns of the joints that move it
    # (pinocchio's WORLD convention: the velocity of the point at the world origin).
    jac = np.where(moved[None, :, None, :], jac_world[:, None], 0.0)  # (T, K, 6, nv)
    origin = np.zeros(3)  # (where those Jacobians are taken)
    n_feet = len(foot_frames)
    if hand_force_w is not None:
        jh = _point_jacobian(jac[:, n_feet:], origin, hand_points_w)
        tau -= np.einsum("thrv,thr->tv", jh[:, :, :3], hand_force_w)
    on = np.asarray(foot_points_on, dtype=bool)
    foot_on = on.any(axis=2)  # (T, F)
    count = np.maximum(on.sum(axis=2, keepdims=True), 1)
    centre = np.sum(np.where(on[..., None], foot_points_w, 0.0), axis=2) / count  # (T, F, 3)
    jf = _point_jacobian(jac[:, :n_feet], origin, centre)  # (T, F, 6, nv)
    blocks = np.swapaxes(jf[..., :6], -1, -2)  # (T, F, 6 base rows, 6 wrench)
    w_inv = np.diag([1.0, 1.0, 1.0] + [MOMENT_SCALE_M**2] * 3)
    bw = blocks @ w_inv * foot_on[:, :, None, None]
    gram = np.einsum("tfij,tfkj->tik", bw, blocks)
    supported = foot_on.any(axis=1)
    gram[~supported] = np.eye(6)
    lam = np.linalg.solve(gram, (tau[:, :6] * supported[:, None])[..., None])[..., 0]
    wrench = np.einsum("tfij,ti->tfj", bw, lam)  # (T, F, 6) about each centre, world axes
    tau -= np.einsum("tfrv,tfr->tv", jf, wrench)
    force = wrench[..., :3].sum(axis=1)
    moment = (wrench[..., 3:] + np.cross(centre, wrench[..., :3])).sum(axis=1)  # about 0
    pz = np.min(np.where(on, foot_points_w[..., 2], np.inf), axis=(1, 2))
    zmp = np.full((t_count, 3), np.nan)
    ok = supported & (force[:, 2] > 1e-6)
    zmp[ok, 0] = (pz[ok] * force[ok, 0] - moment[ok, 1]) / force[ok, 2]
    zmp[ok, 1] = (moment[ok, 0] + pz[ok] * force[ok, 1]) / force[ok, 2]
    zmp[ok, 2] = pz[ok]
    return Dynamics(
        tau[:, 6:],
        zmp,
        np.where(supported, force[:, 2], 0.0),
        tau[:, :6].copy(),
        force,
        moment,
    )


def wrench_supported(
    points_w: np.ndarray,
    normals_w: np.ndarray,
    force_w: np.ndarray,
    moment_w: np.ndarray,
    *,
    friction: float = SUPPORT_FRICTION,
    tolerance_m: float = ZMP_TOLERANCE_M,
) -> bool:
    """Whether contact forces at the support points `points_w` (P, 3), pushing along their
    surface normals `normals_w` (P, 3) within friction pyramids of coefficient `friction`,
    can supply the total wrench `force_w` (3,), `moment_w` (3,) (about the origin). The
    horizontal moment may be off by up to `tolerance_m` times the vertical force (the sole
    reaching past its points, as `ZMP_TOLERANCE_M` for the ZMP). One linear program
    (HiGHS). On one plane with ample friction this is the ZMP in the support polygon; on
    several planes (stairs) the single-plane ZMP has no such meaning."""
    from scipy.optimize import linprog

    p = np.asarray(points_w, dtype=np.float64)
    n = np.asarray(normals_w, dtype=np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    count = len(p)
    dirs = np.concatenate([n, t1, t2])  # (3P, 3): the columns' force directions
    arms = np.concatenate([p, p, p])
    a_force = dirs.T  # (3, 3P)
    a_moment = np.cross(arms, dirs).T  # (3, 3P)
    fz = max(float(force_w[2]), 0.0)
    slack = tolerance_m * fz
    a_eq = np.vstack([a_force, a_moment[2:3]])
    b_eq = np.concatenate([force_w, moment_w[2:3]])
    eye = np.eye(count)
    zero = np.zeros((count, count))
    pyramid = np.vstack(
        [
            np.hstack([-friction * eye, eye, zero]),
            np.hstack([-friction * eye, -eye, zero]),
            np.hstack([-friction * eye, zero, eye]),
            np.hstack([-friction * eye, zero, -eye]),
        ]
    )
    a_ub = np.vstack([pyramid, a_moment[:2], -a_moment[:2]])
    b_ub = np.concatenate([np.zeros(4 * count), moment_w[:2] + slack, -(moment_w[:2] - slack)])
    bounds = [(0.0, None)] * count + [(None, None)] * (2 * count)
    res = linprog(
        np.zeros(3 * count), A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=bounds,
        method="highs",
    )  # fmt: skip
    return bool(res.status == 0)


# -- support polygon ----------------------------------------------------------------------
def distance_outside_hull(points: np.ndarray, on: np.ndarray, query: np.ndarray) -> np.ndarray:
    """(T,) distance (>= 0; 0 inside or on it) of (T, 2) query points outside the convex
    hull of the (T, P, 2) points where `on` (T, P) is set; NaN where none is. Exact: the
    hull per frame by the monotone chain, then the query's distance to its nearest edge
    (`hoidata._kernels.planar_hull_distance`); a segment or a point hull works the same."""
    from hoidata.kernels import KERNELS

    return KERNELS.planar_hull_distance(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(on, dtype=np.int64),
        np.ascontiguousarray(query, dtype=np.float64),
    )


# -- the report's metrics -----------------------------------------------------------------
def plausibility(
    scene,
    motion,
    *,
    sole_points_w: list[np.ndarray],
    sole_near: list[np.ndarray],
    hand_points_w: np.ndarray,
    holding: np.ndarray,
    object_mass_kg: float | None,
    foot_frames: tuple[str, str] = ("left_ankle_roll_link", "right_ankle_roll_link"),
    hand_frames: tuple[str, str] = ("left_wrist_yaw_link", "right_wrist_yaw_link"),
    terrain=None,
) -> dict:
    """The report's torque and ZMP fields (`QualityReport`) of a motion in its scene.

    sole_points_w[f]: (T, G, 2, 3) the lowest points under the ends of foot f's collision
    capsules; sole_near[f]: (T, G) which of them touch the floor. hand_points_w (T, 2, 3):
    where the object's load acts on each hand; holding (T, 2): which hands carry it. The
    object's weight and inertia, m (g - a), are shared equally by the holding hands.
    `terrain` (`hoidata.terrain.Terrain`): frames whose support points stand on surfaces of
    different heights (more than `MULTIPLANE_M` apart: stairs, a slope) are checked by
    `wrench_supported` with the surfaces' normals instead of the single-plane ZMP."""
    from hoidata.motors import joint_effort_limits

    model = pinocchio_model(str(scene.robot.xml_path))
    t_count = motion.num_frames
    fps = float(motion.fps)
    n_pts = max(p.shape[1] * p.shape[2] for p in sole_points_w)
    points = np.zeros((t_count, len(foot_frames), n_pts, 3))
    points_on = np.zeros((t_count, len(foot_frames), n_pts), dtype=bool)
    for f, (pts, near) in enumerate(zip(sole_points_w, sole_near, strict=True)):
        n = pts.shape[1] * pts.shape[2]
        points[:, f, :n] = pts.reshape(t_count, n, 3)
        points_on[:, f, :n] = np.repeat(near, pts.shape[2], axis=1)
    hand_force = None
    if object_mass_kg is not None and motion.object_pos_w is not None and holding.any():
        acc = point_acceleration(motion.object_pos_w, fps)
        load = object_mass_kg * (np.array([0.0, 0.0, -GRAVITY_MPS2]) - acc)  # on the hands
        count = holding.sum(axis=1, keepdims=True)
        share = np.where(holding, 1.0 / np.maximum(count, 1), 0.0)  # (T, 2)
        hand_force = share[:, :, None] * load[:, None, :]
    dyn = inverse_dynamics(
        model,
        motion.qpos,
        fps,
        foot_frames=foot_frames,
        foot_points_w=points,
        foot_points_on=points_on,
        hand_frames=hand_frames,
        hand_points_w=hand_points_w,
        hand_force_w=hand_force,
    )
    limit = joint_effort_limits(scene.model, scene.robot.joint_names)
    ratio = np.abs(dyn.joint_torque_nm) / limit  # (T, J)
    over = ratio > 1.0 + TORQUE_TOLERANCE
    names = scene.robot.joint_names
    supported = points_on.any(axis=(1, 2))
    flat = points.reshape(t_count, -1, 3)[..., :2]
    zmp_xy = np.where(np.isfinite(dyn.zmp_w[:, :2]), dyn.zmp_w[:, :2], 0.0)
    distance = distance_outside_hull(flat, points_on.reshape(t_count, -1), zmp_xy)
    pulls = supported & ~np.isfinite(dyn.zmp_w[:, 0])  # the floor would have to pull
    distance[pulls] = np.nan
    outside = pulls | (np.nan_to_num(distance) > ZMP_TOLERANCE_M)
    multi = np.zeros(t_count, dtype=bool)
    if terrain is not None:
        pts3, on_all = points.reshape(t_count, -1, 3), points_on.reshape(t_count, -1)
        surface, normal = terrain.surface_at(pts3[..., :2])  # (T, P), (T, P, 3)
        lo = np.where(on_all, surface, np.inf).min(axis=1)
        hi = np.where(on_all, surface, -np.inf).max(axis=1)
        multi = supported & (hi - lo > MULTIPLANE_M)
        for t in np.flatnonzero(multi):
            sel = on_all[t]
            outside[t] = not (
                dyn.contact_force_w[t, 2] > 1e-6
                and wrench_supported(
                    pts3[t, sel], normal[t, sel], dyn.contact_force_w[t], dyn.contact_moment_w[t]
                )
            )
        distance[multi] = np.nan  # (no single-plane distance there)
    finite = distance[supported & np.isfinite(distance)]
    return {
        "torque_limit_ratio_max": float(ratio.max()) if ratio.size else math.nan,
        "torque_over_limit_share": float(np.mean(over.any(axis=1))) if t_count else math.nan,
        "torque_limit_ratio_per_joint": {
            n: float(r) for n, r in zip(names, ratio.max(axis=0), strict=True)
        },
        "torque_over_limit_share_per_joint": {
            n: float(s) for n, s in zip(names, over.mean(axis=0), strict=True)
        },
        "zmp_outside_support_share": float(np.mean(outside[supported]))
        if supported.any()
        else math.nan,
        "zmp_outside_support_max_m": float(finite.max()) if finite.size else math.nan,
        "support_multiplane_share": float(np.mean(multi[supported]))
        if supported.any()
        else math.nan,
        "object_load_kg": None if object_mass_kg is None else float(object_mass_kg),
    }
