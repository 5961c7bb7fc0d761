"""Rotations, always quaternions in wxyz order (scalar first) inside vaic.

xyzw appears only in the named converters `xyzw_to_wxyz` / `wxyz_to_xyzw`, used at I/O
boundaries. All functions are batched over leading dimensions.
"""

from __future__ import annotations

import numpy as np


def xyzw_to_wxyz(quat_xyzw: np.ndarray) -> np.ndarray:
    """Reorder (..., 4) quaternions from xyzw (scalar last) to wxyz."""
    q = np.asarray(quat_xyzw)
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def wxyz_to_xyzw(quat_wxyz: np.ndarray) -> np.ndarray:
    """Reorder (..., 4) quaternions from wxyz to xyzw (scalar last)."""
    q = np.asarray(quat_wxyz)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def quat_normalize(quat_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4)."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_mul(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> np.ndarray:
    """Hamilton product a * b, batched."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a_wxyz, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b_wxyz, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(quat_wxyz: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    q = np.array(quat_wxyz, dtype=np.float64, copy=True)
    q[..., 1:] *= -1.0
    return q


def quat_to_mat(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from unit quaternions (..., 4)."""
    w, x, y, z = np.moveaxis(quat_normalize(quat_wxyz), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def mat_to_quat(mat: np.ndarray) -> np.ndarray:
    """Unit quaternions wxyz (..., 4) with w >= 0 from rotation matrices (..., 3, 3).

    Vectorized Shepperd method: per matrix, the largest of the four candidate
    denominators is used, so it is stable for every rotation."""
    m = np.asarray(mat, dtype=np.float64)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([tr, m00, m11, m22], axis=-1)
    which = np.argmax(cand, axis=-1)
    s0 = np.sqrt(np.maximum(tr + 1.0, 1e-12)) * 2
    s1 = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 1e-12)) * 2
    s2 = np.sqrt(np.maximum(1.0 + m11 - m00 - m22, 1e-12)) * 2
    s3 = np.sqrt(np.maximum(1.0 + m22 - m00 - m11, 1e-12)) * 2
    q0 = np.stack(
        [
            0.25 * s0,
            (m[..., 2, 1] - m[..., 1, 2]) / s0,
            (m[..., 0, 2] - m[..., 2, 0]) / s0,
            (m[..., 1, 0] - m[..., 0, 1]) / s0,
        ],
        -1,
    )
    q1 = np.stack(
        [
            (m[..., 2, 1] - m[..., 1, 2]) / s1,
            0.25 * s1,
            (m[..., 0, 1] + m[..., 1, 0]) / s1,
            (m[..., 0, 2] + m[..., 2, 0]) / s1,
        ],
        -1,
    )
    q2 = np.stack(
        [
            (m[..., 0, 2] - m[..., 2, 0]) / s2,
            (m[..., 0, 1] + m[..., 1, 0]) / s2,
            0.25 * s2,
            (m[..., 1, 2] + m[..., 2, 1]) / s2,
        ],
        -1,
    )
    q3 = np.stack(
        [
            (m[..., 1, 0] - m[..., 0, 1]) / s3,
            (m[..., 0, 2] + m[..., 2, 0]) / s3,
            (m[..., 1, 2] + m[..., 2, 1]) / s3,
            0.25 * s3,
        ],
        -1,
    )
    out = np.choose(which[..., None], [q0, q1, q2, q3])
    out = quat_normalize(out)
    return out * np.where(out[..., :1] < 0, -1.0, 1.0)


def quat_apply(quat_wxyz: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """Rotate vectors (..., 3) by quaternions (..., 4) (broadcasting)."""
    q = quat_normalize(quat_wxyz)
    w = q[..., :1]
    u = q[..., 1:]
    v = np.asarray(vec, dtype=np.float64)
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_from_axis_angle(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Quaternions wxyz from unit axes (..., 3) and angles (...) in radians."""
    axis = np.asarray(axis, dtype=np.float64)
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def quat_from_yaw(yaw_rad: np.ndarray) -> np.ndarray:
    """Quaternions wxyz of rotations by yaw about world z."""
    yaw = np.asarray(yaw_rad, dtype=np.float64)
    return quat_from_axis_angle(np.broadcast_to([0.0, 0.0, 1.0], (*yaw.shape, 3)), yaw)


def yaw_of_quat(quat_wxyz: np.ndarray) -> np.ndarray:
    """Heading angle (rad) about z of the rotated x axis."""
    x_axis = quat_apply(quat_wxyz, np.array([1.0, 0.0, 0.0]))
    return np.arctan2(x_axis[..., 1], x_axis[..., 0])


def quat_log(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) (axis * angle, angle in [0, pi]) of unit quaternions."""
    q = quat_normalize(quat_wxyz)
    q = q * np.where(q[..., :1] < 0, -1.0, 1.0)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-12), 2.0)
    return v * scale


def quat_angle_between(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad) between two rotations."""
    d = np.abs(np.sum(quat_normalize(a_wxyz) * quat_normalize(b_wxyz), axis=-1))
    return 2.0 * np.arccos(np.clip(d, -1.0, 1.0))


def quat_slerp(a_wxyz: np.ndarray, b_wxyz: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical interpolation between a and b at fractions t (broadcast), shortest path."""
    a = quat_normalize(a_wxyz)
    b = quat_normalize(b_wxyz)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-8
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / np.where(small, 1.0, sin_theta))
    wb = np.where(small, t, np.sin(t * theta) / np.where(small, 1.0, sin_theta))
    return quat_normalize(wa * a + wb * b)


def frame_from_axes(x_hint: np.ndarray, z_hint: np.ndarray) -> np.ndarray:
    """Right-handed rotation matrices (..., 3, 3) whose z axis is z_hint and whose x axis
    is x_hint made orthogonal to it (Gram-Schmidt); columns are the frame's axes."""
    z = np.asarray(z_hint, dtype=np.float64)
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    x = np.asarray(x_hint, dtype=np.float64)
    x = x - np.sum(x * z, axis=-1, keepdims=True) * z
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)
