"""Compiled (numba) kernels of the batched solver (`retarget.solver`).

Per Gauss-Newton iteration: forward kinematics of all frames, and the normal equations
of every residual row accumulated straight into the upper band of the clip's banded
system. A row's Jacobian is sparse: the root's six columns and the hinges that move its
body, so each row costs (6 + depth)^2 instead of nv^2, and no (T, R, nv) arrays are
built. The numpy versions these replace are `hoidata.kinematics.KinematicTree.forward`
and `point_jacobian` (the tests check that they agree).

Compiled on first use and cached on disk (`cache=True`): the first call in a fresh
environment takes a few seconds to compile, later processes load the cache.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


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
def _point_row(row, t, body, p, n, sign, xpos, anchor, axis, chain, chain_len):
    """Adds sign * n^T J(p) of the point p fixed to `body` in frame t to the dense row."""
    rx, ry, rz = p[0] - xpos[t, 0, 0], p[1] - xpos[t, 0, 1], p[2] - xpos[t, 0, 2]
    row[0] += sign * n[0]
    row[1] += sign * n[1]
    row[2] += sign * n[2]
    # d p / d root_rot_w: columns e_k x rel, so n . (e_k x rel) = (rel x n)_k
    row[3] += sign * (ry * n[2] - rz * n[1])
    row[4] += sign * (rz * n[0] - rx * n[2])
    row[5] += sign * (rx * n[1] - ry * n[0])
    for k in range(chain_len[body]):
        j = chain[body, k]
        a = axis[t, j]
        dx, dy, dz = p[0] - anchor[t, j, 0], p[1] - anchor[t, j, 1], p[2] - anchor[t, j, 2]
        cx = a[1] * dz - a[2] * dy
        cy = a[2] * dx - a[0] * dz
        cz = a[0] * dy - a[1] * dx
        row[6 + j] += sign * (n[0] * cx + n[1] * cy + n[2] * cz)


@njit(**_JIT)
def _add_row(ab, grad, t, nv, u, row, body1, body2, chain, chain_len, err, w):
    """ab (upper band) += w row row^T and grad += w err row over the row's nonzero
    columns (the root's six and the two bodies' hinges); clears the row."""
    base = t * nv
    n1, n2 = chain_len[body1], 0 if body2 < 0 else chain_len[body2]
    m = 6 + n1 + n2
    idx = np.empty(m, dtype=np.int64)
    for k in range(6):
        idx[k] = k
    cnt = 6
    for k in range(n1):
        idx[cnt] = 6 + chain[body1, k]
        cnt += 1
    for k in range(n2):
        c = 6 + chain[body2, k]
        dup = False
        for x in range(6, 6 + n1):
            if idx[x] == c:
                dup = True
                break
        if not dup:
            idx[cnt] = c
            cnt += 1
    for x in range(cnt):
        a = idx[x]
        va = w * row[a]
        if va == 0.0:
            continue
        grad[t, a] += va * err
        for y in range(cnt):
            b = idx[y]
            if a <= b:
                ab[u + a - b, base + b] += va * row[b]
    for x in range(cnt):
        row[idx[x]] = 0.0


@njit(**_JIT)
def accumulate_point_tasks(
    ab, grad, xpos, xmat, anchor, axis, chain, chain_len, task_body, task_local, target, weight
):
    """Point tasks: per frame t and task k, the three rows of target - p with cost
    weight[t, k] per metre."""
    t_count, nv = grad.shape
    u = ab.shape[0] - 1
    row = np.zeros(nv)
    p = np.empty(3)
    n = np.zeros(3)
    for t in range(t_count):
        for k in range(task_body.shape[0]):
            b = task_body[k]
            loc = task_local[k]
            for i in range(3):
                p[i] = xpos[t, b, i] + (
                    xmat[t, b, i, 0] * loc[0]
                    + xmat[t, b, i, 1] * loc[1]
                    + xmat[t, b, i, 2] * loc[2]
                )
            w = weight[t, k] * weight[t, k]
            for c in range(3):
                n[0] = n[1] = n[2] = 0.0
                n[c] = 1.0
                _point_row(row, t, b, p, n, 1.0, xpos, anchor, axis, chain, chain_len)
                _add_row(
                    ab, grad, t, nv, u, row, b, -1, chain, chain_len, target[t, k, c] - p[c], w
                )


@njit(**_JIT)
def accumulate_orientation_tasks(ab, grad, axis, chain, chain_len, task_body, err, weight):
    """Orientation tasks: the three rows of the rotation error err (T, O, 3) of each
    body's world angular velocity, cost weight[t, k] per radian."""
    t_count, nv = grad.shape
    u = ab.shape[0] - 1
    row = np.zeros(nv)
    for t in range(t_count):
        for k in range(task_body.shape[0]):
            b = task_body[k]
            w = weight[t, k] * weight[t, k]
            for c in range(3):
                row[3 + c] = 1.0
                for x in range(chain_len[b]):
                    j = chain[b, x]
                    row[6 + j] = axis[t, j, c]
                _add_row(ab, grad, t, nv, u, row, b, -1, chain, chain_len, err[t, k, c], w)


@njit(**_JIT)
def accumulate_contact_rows(
    ab, grad, xpos, anchor, axis, chain, chain_len, frame, body1, p1, body2, p2, normal, err, w
):
    """Penalty rows: normal . (J(p1 on body1) - J(p2 on body2)) (no second point where
    body2 < 0), residual err, weight w."""
    nv = grad.shape[1]
    u = ab.shape[0] - 1
    row = np.zeros(nv)
    for r in range(frame.shape[0]):
        t = frame[r]
        _point_row(row, t, body1[r], p1[r], normal[r], 1.0, xpos, anchor, axis, chain, chain_len)
        if body2[r] >= 0:
            _point_row(
                row, t, body2[r], p2[r], normal[r], -1.0, xpos, anchor, axis, chain, chain_len
            )
        _add_row(ab, grad, t, nv, u, row, body1[r], body2[r], chain, chain_len, err[r], w[r])


@njit(**_JIT)
def add_diagonal(ab, diag):
    """ab's main diagonal (the band's last row) += diag (T, nv) flattened."""
    u = ab.shape[0] - 1
    flat = diag.reshape(-1)
    for i in range(flat.shape[0]):
        ab[u, i] += flat[i]
