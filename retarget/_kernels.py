"""Compiled (numba) kernels of the batched solver (`retarget.solver`).

Per Gauss-Newton iteration: forward kinematics of all frames, and the normal equations
of every residual row accumulated straight into the upper band of the clip's banded
system. A row's Jacobian is sparse: the root's six columns and the hinges that move its
body, so each row costs (6 + depth)^2 instead of nv^2, and no (T, R, nv) arrays are
built. The rows are those of `hoidata.kinematics.KinematicTree.point_jacobian` and
`angular_jacobian` (the tests check that they agree).

The pipeline calls them through `retarget.kernels`, compiled ahead of time once per
environment (`hoidata.aot`), so that its processes never import numba. Here they are
numba's JIT functions (`cache=True`: compiled on first use, cached on disk), which run
where the ahead-of-time build is not available or a call's arguments do not match its
signature.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


@njit(**_JIT)
def _columns(idx, body1, body2, chain, chain_len):
    """The nonzero columns of a row on body1 (and body2 >= 0) into idx; their count."""
    for k in range(6):
        idx[k] = k
    cnt = 6
    n1 = chain_len[body1]
    for k in range(n1):
        idx[cnt] = 6 + chain[body1, k]
        cnt += 1
    if body2 >= 0:
        for k in range(chain_len[body2]):
            c = 6 + chain[body2, k]
            dup = False
            for x in range(6, 6 + n1):
                if idx[x] == c:
                    dup = True
                    break
            if not dup:
                idx[cnt] = c
                cnt += 1
    return cnt


@njit(**_JIT)
def _point_row(row, t, body, p, n0, n1, n2, sign, xpos, anchor, axis, chain, chain_len):
    """Adds sign * n^T J(p) of the point p fixed to `body` in frame t to the dense row."""
    rx, ry, rz = p[0] - xpos[t, 0, 0], p[1] - xpos[t, 0, 1], p[2] - xpos[t, 0, 2]
    row[0] += sign * n0
    row[1] += sign * n1
    row[2] += sign * n2
    # d p / d root_rot_w: columns e_k x rel, so n . (e_k x rel) = (rel x n)_k
    row[3] += sign * (ry * n2 - rz * n1)
    row[4] += sign * (rz * n0 - rx * n2)
    row[5] += sign * (rx * n1 - ry * n0)
    for k in range(chain_len[body]):
        j = chain[body, k]
        dx, dy, dz = p[0] - anchor[t, j, 0], p[1] - anchor[t, j, 1], p[2] - anchor[t, j, 2]
        ax, ay, az = axis[t, j, 0], axis[t, j, 1], axis[t, j, 2]
        cx = ay * dz - az * dy
        cy = az * dx - ax * dz
        cz = ax * dy - ay * dx
        row[6 + j] += sign * (n0 * cx + n1 * cy + n2 * cz)


@njit(**_JIT)
def _add_row(hess, grad, t, row, idx, cnt, err, w):
    """hess[t] (upper triangle) += w row row^T and grad[t] += w err row over the row's
    columns idx[:cnt]; clears the row."""
    h = hess[t]
    for x in range(cnt):
        a = idx[x]
        va = w * row[a]
        grad[t, a] += va * err
        for y in range(x, cnt):
            b = idx[y]
            if a <= b:
                h[a, b] += va * row[b]
            else:
                h[b, a] += va * row[b]
    for x in range(cnt):
        row[idx[x]] = 0.0


@njit(**_JIT)
def accumulate_point_tasks(
    hess, grad, xpos, xmat, anchor, axis, chain, chain_len, task_body, task_local, target, weight
):
    """Point tasks: per frame t and task k, the three rows of target - p with cost
    weight[t, k] per metre."""
    t_count, nv = grad.shape
    jac = np.zeros((3, nv))
    idx = np.empty(nv, dtype=np.int64)
    p = np.empty(3)
    e = np.empty(3)
    for t in range(t_count):
        h = hess[t]
        for k in range(task_body.shape[0]):
            b = task_body[k]
            w = weight[t, k] * weight[t, k]
            if w == 0.0:
                continue
            loc = task_local[k]
            for i in range(3):
                p[i] = xpos[t, b, i] + (
                    xmat[t, b, i, 0] * loc[0]
                    + xmat[t, b, i, 1] * loc[1]
                    + xmat[t, b, i, 2] * loc[2]
                )
                e[i] = target[t, k, i] - p[i]
            rx, ry, rz = p[0] - xpos[t, 0, 0], p[1] - xpos[t, 0, 1], p[2] - xpos[t, 0, 2]
            # columns: root translation (identity), root rotation (-[rel]x), the hinges
            jac[0, 0], jac[1, 1], jac[2, 2] = 1.0, 1.0, 1.0
            jac[0, 3], jac[0, 4], jac[0, 5] = 0.0, rz, -ry
            jac[1, 3], jac[1, 4], jac[1, 5] = -rz, 0.0, rx
            jac[2, 3], jac[2, 4], jac[2, 5] = ry, -rx, 0.0
            cnt = _columns(idx, b, -1, chain, chain_len)
            for x in range(6, cnt):
                j = idx[x] - 6
                dx, dy, dz = p[0] - anchor[t, j, 0], p[1] - anchor[t, j, 1], p[2] - anchor[t, j, 2]
                ax, ay, az = axis[t, j, 0], axis[t, j, 1], axis[t, j, 2]
                jac[0, x] = ay * dz - az * dy
                jac[1, x] = az * dx - ax * dz
                jac[2, x] = ax * dy - ay * dx
            # idx is ascending: the upper triangle is y >= x
            for x in range(cnt):
                a = idx[x]
                j0, j1, j2 = w * jac[0, x], w * jac[1, x], w * jac[2, x]
                grad[t, a] += j0 * e[0] + j1 * e[1] + j2 * e[2]
                for y in range(x, cnt):
                    h[a, idx[y]] += j0 * jac[0, y] + j1 * jac[1, y] + j2 * jac[2, y]
            for x in range(cnt):
                jac[0, x] = jac[1, x] = jac[2, x] = 0.0


@njit(**_JIT)
def accumulate_orientation_tasks(hess, grad, axis, chain, chain_len, task_body, err, weight):
    """Orientation tasks: the three rows of the rotation error err (T, O, 3) of each
    body's world angular velocity, cost weight[t, k] per radian."""
    t_count, nv = grad.shape
    row = np.zeros(nv)
    idx = np.empty(nv, dtype=np.int64)
    for t in range(t_count):
        for k in range(task_body.shape[0]):
            b = task_body[k]
            w = weight[t, k] * weight[t, k]
            for c in range(3):
                row[3 + c] = 1.0
                cnt = _columns(idx, b, -1, chain, chain_len)
                for x in range(6, cnt):
                    row[idx[x]] = axis[t, idx[x] - 6, c]
                _add_row(hess, grad, t, row, idx, cnt, err[t, k, c], w)


@njit(**_JIT)
def accumulate_contact_rows(
    hess, grad, xpos, anchor, axis, chain, chain_len, frame, body1, p1, body2, p2, normal, err, w
):
    """Penalty rows: normal . (J(p1 on body1) - J(p2 on body2)) (no second point where
    body2 < 0), residual err, weight w."""
    nv = grad.shape[1]
    row = np.zeros(nv)
    idx = np.empty(2 * nv, dtype=np.int64)
    for r in range(frame.shape[0]):
        t = frame[r]
        n = normal[r]
        _point_row(
            row, t, body1[r], p1[r], n[0], n[1], n[2], 1.0, xpos, anchor, axis, chain, chain_len
        )
        if body2[r] >= 0:
            _point_row(
                row,
                t,
                body2[r],
                p2[r],
                n[0],
                n[1],
                n[2],
                -1.0,
                xpos,
                anchor,
                axis,
                chain,
                chain_len,
            )
        cnt = _columns(idx, body1[r], body2[r], chain, chain_len)
        _add_row(hess, grad, t, row, idx, cnt, err[r], w[r])


@njit(**_JIT)
def geom_segments(xpos, xmat, body, a_local, b_local):
    """(T, G, 3) world ends a and b of the collision geoms' axes."""
    t_count, g_count = xpos.shape[0], body.shape[0]
    a_w = np.empty((t_count, g_count, 3))
    b_w = np.empty((t_count, g_count, 3))
    for t in range(t_count):
        for g in range(g_count):
            m = xmat[t, body[g]]
            for i in range(3):
                o = xpos[t, body[g], i]
                a_w[t, g, i] = (
                    o + m[i, 0] * a_local[g, 0] + m[i, 1] * a_local[g, 1] + m[i, 2] * a_local[g, 2]
                )
                b_w[t, g, i] = (
                    o + m[i, 0] * b_local[g, 0] + m[i, 1] * b_local[g, 1] + m[i, 2] * b_local[g, 2]
                )
    return a_w, b_w


@njit(**_JIT)
def floor_rows(hess, grad, xpos, anchor, axis, chain, chain_len, a_w, b_w, body, radius, weight):
    """The floor penalty: the lower end of each geom's axis, one radius above z = 0.
    A plane: no chattering normals, no zero-residual band."""
    t_count, g_count = a_w.shape[0], a_w.shape[1]
    nv = grad.shape[1]
    row = np.zeros(nv)
    idx = np.empty(nv, dtype=np.int64)
    for t in range(t_count):
        for g in range(g_count):
            low = a_w[t, g] if a_w[t, g, 2] < b_w[t, g, 2] else b_w[t, g]
            gap = low[2] - radius[g]
            if gap < 0.0:
                _point_row(
                    row, t, body[g], low, 0.0, 0.0, 1.0, 1.0, xpos, anchor, axis, chain, chain_len
                )
                cnt = _columns(idx, body[g], -1, chain, chain_len)
                _add_row(hess, grad, t, row, idx, cnt, -gap, weight)


@njit(**_JIT)
def object_rows(
    hess,
    grad,
    xpos,
    anchor,
    axis,
    chain,
    chain_len,
    a_w,
    b_w,
    body,
    radius,
    half,
    obj_pos,
    obj_rot,
    normals,
    offsets,
    center_o,
    radius_o,
    margin,
    reach,
    weight,
    band_weight,
):
    """The object penalty on three samples of each geom's axis (its ends and middle)
    near the object, by the hull's face planes: the distance is the largest plane
    distance less the radius, the normal that plane's. Rows within `reach` of the
    surface enter; those outside the margin with zero residual and `band_weight`."""
    t_count, g_count = a_w.shape[0], a_w.shape[1]
    nv = grad.shape[1]
    row = np.zeros(nv)
    idx = np.empty(nv, dtype=np.int64)
    p = np.empty(3)
    po = np.empty(3)
    cw = np.empty(3)
    for t in range(t_count):
        rot = obj_rot[t]
        for i in range(3):
            cw[i] = (
                obj_pos[t, i]
                + rot[i, 0] * center_o[0]
                + rot[i, 1] * center_o[1]
                + rot[i, 2] * center_o[2]
            )
        for g in range(g_count):
            d2 = 0.0
            for i in range(3):
                d = 0.5 * (a_w[t, g, i] + b_w[t, g, i]) - cw[i]
                d2 += d * d
            if np.sqrt(d2) >= radius_o + half[g] + radius[g] + reach:
                continue
            for s in range(3):
                frac = 0.5 * s
                for i in range(3):
                    p[i] = a_w[t, g, i] + frac * (b_w[t, g, i] - a_w[t, g, i])
                for i in range(3):
                    po[i] = (
                        rot[0, i] * (p[0] - obj_pos[t, 0])
                        + rot[1, i] * (p[1] - obj_pos[t, 1])
                        + rot[2, i] * (p[2] - obj_pos[t, 2])
                    )
                best, arg = -np.inf, 0
                for f in range(normals.shape[0]):
                    dist = (
                        normals[f, 0] * po[0]
                        + normals[f, 1] * po[1]
                        + normals[f, 2] * po[2]
                        + offsets[f]
                    )
                    if dist > best:
                        best, arg = dist, f
                sdist = best - radius[g]
                if not sdist < reach:
                    continue
                no = normals[arg]
                n0 = rot[0, 0] * no[0] + rot[0, 1] * no[1] + rot[0, 2] * no[2]
                n1 = rot[1, 0] * no[0] + rot[1, 1] * no[1] + rot[1, 2] * no[2]
                n2 = rot[2, 0] * no[0] + rot[2, 1] * no[1] + rot[2, 2] * no[2]
                err = max(0.0, margin - sdist)
                _point_row(
                    row, t, body[g], p, n0, n1, n2, 1.0, xpos, anchor, axis, chain, chain_len
                )
                cnt = _columns(idx, body[g], -1, chain, chain_len)
                _add_row(hess, grad, t, row, idx, cnt, err, weight if err > 0 else band_weight)


@njit(**_JIT)
def _clamp01(x):
    return min(1.0, max(0.0, x))


@njit(**_JIT)
def _safe_div(num, den):
    return num / (den if abs(den) > 1e-12 else 1.0)


@njit(**_JIT)
def self_rows(
    hess,
    grad,
    xpos,
    anchor,
    axis,
    chain,
    chain_len,
    a_w,
    b_w,
    body,
    radius,
    half,
    pairs,
    margin,
    reach,
    weight,
    band_weight,
):
    """The self penalty on MuJoCo's collision pairs: bounding spheres first, then the
    closest points of the two axes (`hoidata.segments.closest_points_segments`). Returns
    the deepest overlap of a pair (0 when none overlaps)."""
    t_count, g_count = a_w.shape[0], a_w.shape[1]
    k_count = pairs.shape[0]
    nv = grad.shape[1]
    row = np.zeros(nv)
    idx = np.empty(2 * nv, dtype=np.int64)
    c1 = np.empty(3)
    c2 = np.empty(3)
    lim2 = np.empty(k_count)
    for k in range(k_count):
        gi, gj = pairs[k, 0], pairs[k, 1]
        lim = radius[gi] + half[gi] + radius[gj] + half[gj] + reach
        lim2[k] = lim * lim
    mid = np.empty((g_count, 3))
    deepest = 0.0
    for t in range(t_count):
        for g in range(g_count):
            for i in range(3):
                mid[g, i] = 0.5 * (a_w[t, g, i] + b_w[t, g, i])
        for k in range(k_count):
            gi, gj = pairs[k, 0], pairs[k, 1]
            dx = mid[gi, 0] - mid[gj, 0]
            dy = mid[gi, 1] - mid[gj, 1]
            dz = mid[gi, 2] - mid[gj, 2]
            if not dx * dx + dy * dy + dz * dz < lim2[k]:
                continue
            p1, q1, p2, q2 = a_w[t, gi], b_w[t, gi], a_w[t, gj], b_w[t, gj]
            a = e = f = c = bb = 0.0
            for i in range(3):
                d1, dd2, r = q1[i] - p1[i], q2[i] - p2[i], p1[i] - p2[i]
                a += d1 * d1
                e += dd2 * dd2
                f += dd2 * r
                c += d1 * r
                bb += d1 * dd2
            if a <= 1e-12:
                s = 0.0
                u = 0.0 if e <= 1e-12 else _clamp01(_safe_div(f, e))
            elif e <= 1e-12:
                s = _clamp01(_safe_div(-c, a))
                u = 0.0
            else:
                denom = a * e - bb * bb
                s = _clamp01(_safe_div(bb * f - c * e, denom)) if denom > 1e-12 else 0.0
                u = _safe_div(bb * s + f, e)
                if u < 0.0:
                    s = _clamp01(_safe_div(-c, a))
                elif u > 1.0:
                    s = _clamp01(_safe_div(bb - c, a))
                u = _clamp01(u)
            dist2 = 0.0
            for i in range(3):
                c1[i] = p1[i] + (q1[i] - p1[i]) * s
                c2[i] = p2[i] + (q2[i] - p2[i]) * u
                dist2 += (c1[i] - c2[i]) ** 2
            dist = np.sqrt(dist2)
            gap = dist - radius[gi] - radius[gj]
            if not gap < reach:
                continue
            if -gap > deepest:
                deepest = -gap
            inv = 1.0 / max(dist, 1e-9)
            n0, n1, n2 = (c1[0] - c2[0]) * inv, (c1[1] - c2[1]) * inv, (c1[2] - c2[2]) * inv
            err = max(0.0, margin - gap)
            _point_row(row, t, body[gi], c1, n0, n1, n2, 1.0, xpos, anchor, axis, chain, chain_len)
            _point_row(row, t, body[gj], c2, n0, n1, n2, -1.0, xpos, anchor, axis, chain, chain_len)
            cnt = _columns(idx, body[gi], body[gj], chain, chain_len)
            _add_row(hess, grad, t, row, idx, cnt, err, weight if err > 0 else band_weight)
    return deepest


@njit(**_JIT)
def assemble_band(ab, hess, diag):
    """ab (u + 1, T nv) upper band, holding the smoothness term, += the per-frame blocks
    hess (T, nv, nv) (upper triangles) and diag (T, nv) on the main diagonal."""
    t_count, nv = diag.shape
    u = ab.shape[0] - 1
    for t in range(t_count):
        base = t * nv
        h = hess[t]
        for b in range(nv):
            col = base + b
            ab[u, col] += h[b, b] + diag[t, b]
            for a in range(b):
                ab[u + a - b, col] += h[a, b]


@njit(**_JIT)
def _log3(m, out):
    """Rotation vector of the 3x3 rotation m into out: `hoidata.kinematics.mat_log`."""
    cos = min(1.0, max(-1.0, (m[0, 0] + m[1, 1] + m[2, 2] - 1.0) * 0.5))
    angle = np.arccos(cos)
    wx, wy, wz = m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]
    sin = np.sin(angle)
    scale = 0.5 + angle * angle / 12.0 if sin < 1e-6 else angle / (2.0 * sin)
    out[0], out[1], out[2] = wx * scale, wy * scale, wz * scale
    if angle > np.pi - 1e-3:
        # The antisymmetric part vanishes: the axis from the symmetric part.
        best, col = -1.0, 0
        for c in range(3):
            norm = 0.0
            for r in range(3):
                v = 0.5 * (m[r, c] + m[c, r]) - (cos if r == c else 0.0)
                norm += v * v
            if norm > best:
                best, col = norm, c
        ax = np.empty(3)
        for r in range(3):
            ax[r] = 0.5 * (m[r, col] + m[col, r]) - (cos if r == col else 0.0)
        norm = np.sqrt(ax[0] ** 2 + ax[1] ** 2 + ax[2] ** 2)
        dot = ax[0] * wx + ax[1] * wy + ax[2] * wz
        sign = -1.0 if dot < 0 else 1.0
        for r in range(3):
            out[r] = ax[r] / norm * angle * sign


@njit(**_JIT)
def orientation_errors(target_mat, xmat, task_body):
    """(T, O, 3) log(target R^T) of each orientation task (target_mat (O, T, 3, 3))."""
    o_count, t_count = target_mat.shape[0], target_mat.shape[1]
    err = np.empty((t_count, o_count, 3))
    m = np.empty((3, 3))
    for t in range(t_count):
        for k in range(o_count):
            a, r = target_mat[k, t], xmat[t, task_body[k]]
            for i in range(3):
                for j in range(3):
                    m[i, j] = a[i, 0] * r[j, 0] + a[i, 1] * r[j, 1] + a[i, 2] * r[j, 2]
            _log3(m, err[t, k])
    return err


@njit(**_JIT)
def tangent_velocity(q):
    """(T - 1, nv) differences of consecutive frames in the tangent space (the root
    rotation's as log(R[t + 1] R[t]^T))."""
    t_count, nq = q.shape
    vel = np.empty((max(t_count - 1, 0), nq - 1))
    rot = np.empty((t_count, 3, 3))
    for t in range(t_count):
        w, x, y, z = q[t, 3], q[t, 4], q[t, 5], q[t, 6]
        s = 1.0 / np.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w * s, x * s, y * s, z * s
        r = rot[t]
        r[0, 0], r[0, 1], r[0, 2] = (
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
        )
        r[1, 0], r[1, 1], r[1, 2] = (
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
        )
        r[2, 0], r[2, 1], r[2, 2] = (
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        )
    m = np.empty((3, 3))
    for t in range(t_count - 1):
        for i in range(3):
            vel[t, i] = q[t + 1, i] - q[t, i]
        a, b = rot[t + 1], rot[t]
        for i in range(3):
            for j in range(3):
                m[i, j] = a[i, 0] * b[j, 0] + a[i, 1] * b[j, 1] + a[i, 2] * b[j, 2]
        _log3(m, vel[t, 3:6])
        for j in range(7, nq):
            vel[t, j - 1] = q[t + 1, j] - q[t, j]
    return vel
