"""Batched forward kinematics and point Jacobians of a floating-base tree.

Over T frames at once (forward kinematics and integration compiled with numba in
`hoidata._kernels`, the Jacobians in numpy), from a MuJoCo model's kinematic data (body
offsets, hinge axes and anchors). It agrees with `mujoco.mj_kinematics` (tested) for a
free-joint root and 1-DoF hinge joints.

Tangent space of a configuration (nv = 6 + n): [d_root_pos_w (3), d_root_rot_w (3),
d_joints (n)], where the root rotation is perturbed on the left in the world frame:
R <- exp(d_root_rot_w) R.
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np

from hoidata.errors import RobotError
from hoidata.kernels import KERNELS as _kernels
from hoidata.rotations import quat_to_mat


def axis_angle_to_mat(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about unit axes (..., 3) by angles (...)."""
    axis = np.asarray(axis, dtype=np.float64)
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle)[..., None, None], np.sin(angle)[..., None, None]
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    k = np.stack(
        [np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2
    )
    outer = axis[..., :, None] * axis[..., None, :]
    eye = np.broadcast_to(np.eye(3), k.shape)
    return c * eye + s * k + (1 - c) * outer


def rotvec_to_mat(rotvec: np.ndarray) -> np.ndarray:
    """exp of rotation vectors (..., 3) as matrices (..., 3, 3)."""
    v = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(v, axis=-1)
    axis = v / np.where(angle > 1e-12, angle, 1.0)[..., None]
    axis = np.where((angle > 1e-12)[..., None], axis, np.array([1.0, 0.0, 0.0]))
    return axis_angle_to_mat(axis, angle)


def mat_log(mat: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) of rotation matrices (..., 3, 3), angle in [0, pi]."""
    m = np.asarray(mat, dtype=np.float64)
    cos = np.clip((np.trace(m, axis1=-2, axis2=-1) - 1.0) * 0.5, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1
    )
    sin = np.sin(angle)
    small = sin < 1e-6
    scale = np.where(small, 0.5 + angle**2 / 12.0, angle / (2.0 * np.where(small, 1.0, sin)))
    out = w * scale[..., None]
    # Near pi the antisymmetric part vanishes: take the axis from the symmetric part.
    near_pi = angle > np.pi - 1e-3
    if np.any(near_pi):
        sym = (m[near_pi] + np.swapaxes(m[near_pi], -1, -2)) * 0.5 - np.eye(3) * cos[near_pi][
            ..., None, None
        ]
        col = np.argmax(np.linalg.norm(sym, axis=-2), axis=-1)
        axis = sym[np.arange(len(col)), :, col]
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        sign = np.sign(np.sum(axis * w[near_pi], -1))
        sign = np.where(sign == 0, 1.0, sign)
        out[near_pi] = axis * (angle[near_pi] * sign)[..., None]
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class KinematicTree:
    """The robot's bodies (world excluded) in MuJoCo order, parents before children."""

    body_ids: np.ndarray
    """(B,) MuJoCo body ids."""
    parent: np.ndarray
    """(B,) index of each body's parent in this tree, -1 for the root."""
    pos_local: np.ndarray
    """(B, 3) body frame offset in the parent frame."""
    rot_local: np.ndarray
    """(B, 3, 3) body frame rotation in the parent frame."""
    body_joint: np.ndarray
    """(B,) index of the body's hinge joint, -1 for none (and for the root)."""
    joint_axis: np.ndarray
    """(n, 3) hinge axes in their body frames."""
    joint_anchor: np.ndarray
    """(n, 3) hinge anchors in their body frames."""
    joint_ref: np.ndarray
    """(n,) reference angles (qpos0): a hinge rotates by q - ref."""
    joint_body: np.ndarray
    """(n,) body index of each joint."""
    body_ancestor_joints: np.ndarray
    """(B, n) True where joint j moves body b."""

    @functools.cached_property
    def levels(self) -> list[np.ndarray]:
        """Bodies grouped by depth below the root (root excluded), shallowest first: each
        group's parents are all in earlier groups, so a group is one batched step."""
        depth = np.zeros(len(self.parent), dtype=int)
        for k in range(1, len(self.parent)):
            depth[k] = depth[self.parent[k]] + 1
        return [np.nonzero(depth == d)[0] for d in range(1, int(depth.max()) + 1)]

    @property
    def num_joints(self) -> int:
        return len(self.joint_axis)

    @property
    def nv(self) -> int:
        return 6 + self.num_joints

    @classmethod
    def from_model(cls, model: mujoco.MjModel, body_names: tuple[str, ...]) -> KinematicTree:
        """The tree of the named bodies (the robot within a larger scene)."""
        ids = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in body_names])
        if (ids < 0).any():
            raise RobotError(
                f"unknown bodies: {[n for n, i in zip(body_names, ids, strict=True) if i < 0]}"
            )
        index = {int(b): k for k, b in enumerate(ids)}
        parent = np.array([index.get(int(model.body_parentid[b]), -1) for b in ids])
        if parent[0] != -1 or (parent[1:] < 0).any():
            raise RobotError("expected one root body followed by its descendants")
        root = int(ids[0])
        if model.body_jntnum[root] != 1 or int(model.jnt_type[model.body_jntadr[root]]) != int(
            mujoco.mjtJoint.mjJNT_FREE
        ):
            raise RobotError(f"the root body '{body_names[0]}' must have exactly one free joint")
        joints, body_joint = [], np.full(len(ids), -1)
        for k, b in enumerate(ids[1:], start=1):
            num = int(model.body_jntnum[b])
            if num > 1:
                raise RobotError(
                    f"body '{body_names[k]}' has {num} joints; at most one hinge per body"
                )
            if num == 1:
                j = int(model.body_jntadr[b])
                if int(model.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_HINGE):
                    raise RobotError(f"joint '{model.joint(j).name}' is not a hinge")
                body_joint[k] = len(joints)
                joints.append(j)
        joints = np.array(joints, dtype=int)
        if len(joints) and not np.array_equal(
            model.jnt_qposadr[joints], 7 + np.arange(len(joints))
        ):
            raise RobotError(
                "expected the hinge joints right after the free joint in qpos, in body order"
            )
        ancestors = np.zeros((len(ids), len(joints)), dtype=bool)
        for k in range(1, len(ids)):
            ancestors[k] = ancestors[parent[k]]
            if body_joint[k] >= 0:
                ancestors[k, body_joint[k]] = True
        return cls(
            body_ids=ids,
            parent=parent,
            pos_local=model.body_pos[ids].copy(),
            rot_local=quat_to_mat(model.body_quat[ids]),
            body_joint=body_joint,
            joint_axis=model.jnt_axis[joints].copy(),
            joint_anchor=model.jnt_pos[joints].copy(),
            joint_ref=model.qpos0[model.jnt_qposadr[joints]].copy(),
            joint_body=np.array([index[int(model.jnt_bodyid[j])] for j in joints], dtype=int),
            body_ancestor_joints=ancestors,
        )

    def forward(self, qpos: np.ndarray) -> Kinematics:
        """Body frames, joint anchors and axes in the world for qpos (T, 7 + n)."""
        q = np.ascontiguousarray(qpos, dtype=np.float64)
        return Kinematics(
            *_kernels.forward_kinematics(
                q,
                self.parent,
                self.pos_local,
                self.rot_local,
                self.body_joint,
                self.joint_axis,
                self.joint_anchor,
                self.joint_ref,
            )
        )

    def forward_numpy(self, qpos: np.ndarray) -> Kinematics:
        """`forward` in numpy, batched over frames and one tree level at a time (the
        reference the compiled kernel is tested against)."""
        q = np.asarray(qpos, dtype=np.float64)
        t = q.shape[0]
        nb = len(self.body_ids)
        xpos = np.empty((t, nb, 3))
        xmat = np.empty((t, nb, 3, 3))
        anchor = np.empty((t, self.num_joints, 3))
        axis = np.empty((t, self.num_joints, 3))
        xpos[:, 0] = q[:, 0:3]
        quat = q[:, 3:7] / np.linalg.norm(q[:, 3:7], axis=-1, keepdims=True)
        xmat[:, 0] = quat_to_mat(quat)
        joint_rot = axis_angle_to_mat(
            np.broadcast_to(self.joint_axis, (t, self.num_joints, 3)), q[:, 7:] - self.joint_ref
        )
        for level in self.levels:
            par = self.parent[level]
            rot = xmat[:, par] @ self.rot_local[level]
            pos = xpos[:, par] + np.einsum("tbij,bj->tbi", xmat[:, par], self.pos_local[level])
            joint = self.body_joint[level]
            moved = np.nonzero(joint >= 0)[0]
            if len(moved):
                j = joint[moved]
                r = rot[:, moved]
                anchor_w = pos[:, moved] + np.einsum("tbij,bj->tbi", r, self.joint_anchor[j])
                axis[:, j] = np.einsum("tbij,bj->tbi", r, self.joint_axis[j])
                r = r @ joint_rot[:, j]
                pos[:, moved] = anchor_w - np.einsum("tbij,bj->tbi", r, self.joint_anchor[j])
                rot[:, moved] = r
                anchor[:, j] = anchor_w
            xpos[:, level] = pos
            xmat[:, level] = rot
        return Kinematics(xpos=xpos, xmat=xmat, joint_anchor_w=anchor, joint_axis_w=axis)

    def point_jacobian(
        self, kin: Kinematics, point_w: np.ndarray, point_body: np.ndarray
    ) -> np.ndarray:
        """(T, P, 3, nv) Jacobians of world points (T, P, 3) fixed to bodies (P,)."""
        t, p_count = point_w.shape[:2]
        jac = np.zeros((t, p_count, 3, self.nv))
        jac[:, :, 0, 0] = jac[:, :, 1, 1] = jac[:, :, 2, 2] = 1.0
        rel = point_w - kin.xpos[:, 0:1]
        # d p / d root_rot_w = [e_k] x rel -> columns of -[rel]_x
        jac[:, :, :, 3:6] = -_skew(rel)
        mask = self.body_ancestor_joints[point_body]  # (P, n)
        cols = np.cross(
            kin.joint_axis_w[:, None, :, :],
            point_w[:, :, None, :] - kin.joint_anchor_w[:, None, :, :],
        )  # (T, P, n, 3)
        jac[:, :, :, 6:] = np.swapaxes(cols * mask[None, :, :, None], -1, -2)
        return jac

    def angular_jacobian(self, kin: Kinematics, body: int) -> np.ndarray:
        """(T, 3, nv) Jacobian of a body's world angular velocity."""
        t = kin.xpos.shape[0]
        jac = np.zeros((t, 3, self.nv))
        jac[:, :, 3:6] = np.eye(3)
        for j in np.nonzero(self.body_ancestor_joints[body])[0]:
            jac[:, :, 6 + j] = kin.joint_axis_w[:, j]
        return jac

    def integrate(self, qpos: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """qpos (T, 7 + n) moved along tangent steps dq (T, nv)."""
        return _kernels.integrate(
            np.ascontiguousarray(qpos, dtype=np.float64), np.ascontiguousarray(dq, dtype=np.float64)
        )

    def integrate_numpy(self, qpos: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """`integrate` in numpy (the reference of the compiled kernel)."""
        out = np.array(qpos, dtype=np.float64, copy=True)
        out[:, 0:3] += dq[:, 0:3]
        rot = rotvec_to_mat(dq[:, 3:6]) @ quat_to_mat(out[:, 3:7])
        from hoidata.rotations import mat_to_quat

        out[:, 3:7] = mat_to_quat(rot)
        out[:, 7:] += dq[:, 6:]
        return out


@dataclasses.dataclass(frozen=True)
class Kinematics:
    """World frames of one configuration batch (T frames)."""

    xpos: np.ndarray
    """(T, B, 3) body origins."""
    xmat: np.ndarray
    """(T, B, 3, 3) body rotations."""
    joint_anchor_w: np.ndarray
    """(T, n, 3) hinge anchors."""
    joint_axis_w: np.ndarray
    """(T, n, 3) hinge axes."""

    def points_w(self, body: np.ndarray, local: np.ndarray) -> np.ndarray:
        """(T, P, 3) world positions of points `local` (P, 3) on bodies `body` (P,)."""
        return self.xpos[:, body] + np.einsum("tpij,pj->tpi", self.xmat[:, body], local)


def _skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    return np.stack(
        [np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2
    )
