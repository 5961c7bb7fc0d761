"""Compiled (numba) kernels of `hoidata.kinematics`: forward kinematics and the
tangent-space step of a batch of configurations, one frame after another.

Compiled on first use and cached on disk (`cache=True`): the first call in a fresh
environment compiles for a few seconds, later processes load the cache.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@njit(**_JIT)
def forward_kinematics(q, parent, pos_local, rot_local, body_joint, joint_axis, joint_anchor, ref):
    """Body frames, hinge anchors and axes in the world for qpos (T, 7 + n); bodies in
    tree order (parents first). Same as `KinematicTree.forward`."""
    t_count, nb, nj = q.shape[0], parent.shape[0], joint_axis.shape[0]
    xpos = np.empty((t_count, nb, 3))
    xmat = np.empty((t_count, nb, 3, 3))
    anchor = np.empty((t_count, nj, 3))
    axis = np.empty((t_count, nj, 3))
    rot = np.empty((3, 3))
    jr = np.empty((3, 3))
    for t in range(t_count):
        w, x, y, z = q[t, 3], q[t, 4], q[t, 5], q[t, 6]
        s = 1.0 / np.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w * s, x * s, y * s, z * s
        xpos[t, 0, 0], xpos[t, 0, 1], xpos[t, 0, 2] = q[t, 0], q[t, 1], q[t, 2]
        m = xmat[t, 0]
        m[0, 0] = 1 - 2 * (y * y + z * z)
        m[0, 1] = 2 * (x * y - w * z)
        m[0, 2] = 2 * (x * z + w * y)
        m[1, 0] = 2 * (x * y + w * z)
        m[1, 1] = 1 - 2 * (x * x + z * z)
        m[1, 2] = 2 * (y * z - w * x)
        m[2, 0] = 2 * (x * z - w * y)
        m[2, 1] = 2 * (y * z + w * x)
        m[2, 2] = 1 - 2 * (x * x + y * y)
        for b in range(1, nb):
            p = parent[b]
            pm = xmat[t, p]
            for i in range(3):
                for k in range(3):
                    rot[i, k] = (
                        pm[i, 0] * rot_local[b, 0, k]
                        + pm[i, 1] * rot_local[b, 1, k]
                        + pm[i, 2] * rot_local[b, 2, k]
                    )
                xpos[t, b, i] = xpos[t, p, i] + (
                    pm[i, 0] * pos_local[b, 0]
                    + pm[i, 1] * pos_local[b, 1]
                    + pm[i, 2] * pos_local[b, 2]
                )
            j = body_joint[b]
            if j >= 0:
                la = joint_anchor[j]
                ax = joint_axis[j]
                for i in range(3):
                    anchor[t, j, i] = xpos[t, b, i] + (
                        rot[i, 0] * la[0] + rot[i, 1] * la[1] + rot[i, 2] * la[2]
                    )
                    axis[t, j, i] = rot[i, 0] * ax[0] + rot[i, 1] * ax[1] + rot[i, 2] * ax[2]
                # Rodrigues: c I + s [a]x + (1 - c) a a^T
                angle = q[t, 7 + j] - ref[j]
                c, sn = np.cos(angle), np.sin(angle)
                ux, uy, uz = ax[0], ax[1], ax[2]
                jr[0, 0] = c + (1 - c) * ux * ux
                jr[0, 1] = -sn * uz + (1 - c) * ux * uy
                jr[0, 2] = sn * uy + (1 - c) * ux * uz
                jr[1, 0] = sn * uz + (1 - c) * uy * ux
                jr[1, 1] = c + (1 - c) * uy * uy
                jr[1, 2] = -sn * ux + (1 - c) * uy * uz
                jr[2, 0] = -sn * uy + (1 - c) * uz * ux
                jr[2, 1] = sn * ux + (1 - c) * uz * uy
                jr[2, 2] = c + (1 - c) * uz * uz
                out = xmat[t, b]
                for i in range(3):
                    for k in range(3):
                        out[i, k] = (
                            rot[i, 0] * jr[0, k] + rot[i, 1] * jr[1, k] + rot[i, 2] * jr[2, k]
                        )
                for i in range(3):
                    xpos[t, b, i] = anchor[t, j, i] - (
                        out[i, 0] * la[0] + out[i, 1] * la[1] + out[i, 2] * la[2]
                    )
            else:
                xmat[t, b] = rot
    return xpos, xmat, anchor, axis


@njit(**_JIT)
def integrate(q, dq):
    """qpos (T, 7 + n) moved along tangent steps dq (T, nv): the root rotation on the left
    in the world frame, the quaternion normalized with w >= 0."""
    out = q.copy()
    for t in range(q.shape[0]):
        out[t, 0] += dq[t, 0]
        out[t, 1] += dq[t, 1]
        out[t, 2] += dq[t, 2]
        vx, vy, vz = dq[t, 3], dq[t, 4], dq[t, 5]
        angle = np.sqrt(vx * vx + vy * vy + vz * vz)
        if angle > 1e-12:
            s = np.sin(0.5 * angle) / angle
            ew, ex, ey, ez = np.cos(0.5 * angle), vx * s, vy * s, vz * s
        else:
            ew, ex, ey, ez = 1.0, 0.0, 0.0, 0.0
        w, x, y, z = q[t, 3], q[t, 4], q[t, 5], q[t, 6]
        n = np.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / n, x / n, y / n, z / n
        rw = ew * w - ex * x - ey * y - ez * z
        rx = ew * x + ex * w + ey * z - ez * y
        ry = ew * y - ex * z + ey * w + ez * x
        rz = ew * z + ex * y - ey * x + ez * w
        n = np.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
        if rw < 0:
            n = -n
        out[t, 3], out[t, 4], out[t, 5], out[t, 6] = rw / n, rx / n, ry / n, rz / n
        for j in range(7, q.shape[1]):
            out[t, j] += dq[t, j - 1]
    return out
