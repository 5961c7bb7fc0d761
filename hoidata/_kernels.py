"""Compiled (numba) kernels of `hoidata.kinematics`: forward kinematics and the
tangent-space step of a batch of configurations, one frame after another.

The pipeline calls them through `hoidata.kernels`, compiled ahead of time once per
environment (`hoidata.aot`), so that its processes never import numba. Here they are
numba's JIT functions (`cache=True`: compiled on first use, cached on disk), which run
where the ahead-of-time build is not available or a call's arguments do not match its
signature.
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


@njit(**_JIT)
def _closest_on_triangle(p, a, b, c, out):
    """Closest point on triangle (a, b, c) to p, written to out (Ericson, Real-Time
    Collision Detection 5.1.5)."""
    ab0, ab1, ab2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    ac0, ac1, ac2 = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    ap0, ap1, ap2 = p[0] - a[0], p[1] - a[1], p[2] - a[2]
    d1 = ab0 * ap0 + ab1 * ap1 + ab2 * ap2
    d2 = ac0 * ap0 + ac1 * ap1 + ac2 * ap2
    if d1 <= 0.0 and d2 <= 0.0:
        out[0], out[1], out[2] = a[0], a[1], a[2]
        return
    bp0, bp1, bp2 = p[0] - b[0], p[1] - b[1], p[2] - b[2]
    d3 = ab0 * bp0 + ab1 * bp1 + ab2 * bp2
    d4 = ac0 * bp0 + ac1 * bp1 + ac2 * bp2
    if d3 >= 0.0 and d4 <= d3:
        out[0], out[1], out[2] = b[0], b[1], b[2]
        return
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        out[0], out[1], out[2] = a[0] + v * ab0, a[1] + v * ab1, a[2] + v * ab2
        return
    cp0, cp1, cp2 = p[0] - c[0], p[1] - c[1], p[2] - c[2]
    d5 = ab0 * cp0 + ab1 * cp1 + ab2 * cp2
    d6 = ac0 * cp0 + ac1 * cp1 + ac2 * cp2
    if d6 >= 0.0 and d5 <= d6:
        out[0], out[1], out[2] = c[0], c[1], c[2]
        return
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        out[0], out[1], out[2] = a[0] + w * ac0, a[1] + w * ac1, a[2] + w * ac2
        return
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        out[0] = b[0] + w * (c[0] - b[0])
        out[1] = b[1] + w * (c[1] - b[1])
        out[2] = b[2] + w * (c[2] - b[2])
        return
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    out[0] = a[0] + ab0 * v + ac0 * w
    out[1] = a[1] + ab1 * v + ac1 * w
    out[2] = a[2] + ab2 * v + ac2 * w


@njit(**_JIT)
def _plane_distances(nx, ny, nz, offsets, p0, p1, p2, out):
    """out[k] = n_k . p + b_k for planes with normals in columns nx, ny, nz (F,): one
    loop of independent products (vectorized), summed in the order of a row's dot."""
    for k in range(nx.shape[0]):
        out[k] = nx[k] * p0 + ny[k] * p1 + nz[k] * p2 + offsets[k]


@njit(**_JIT)
def _argmax_first(values):
    """(largest value, index of its first occurrence) of values (F,)."""
    best, arg = -1e300, 0
    for k in range(values.shape[0]):
        if values[k] > best:
            best, arg = values[k], k
    return best, arg


@njit(**_JIT)
def _hull_closest(p, tris, normals, nx, ny, nz, offsets, spheres, plane, cp, closest, normal):
    """One point p (3,) against a convex hull (`hull_closest_points`): writes its closest
    surface point and normal into closest (3,) and normal (3,), returns the signed
    distance and the face it lies on (outside: the face of the closest point; inside:
    the nearest face plane). nx, ny, nz: the columns of normals (F, 3); spheres (F, 4):
    each face's bounding sphere (`_face_spheres`); plane (F,) and cp (3,) are scratch
    space."""
    f = tris.shape[0]
    _plane_distances(nx, ny, nz, offsets, p[0], p[1], p[2], plane)
    best_plane, best_face = _argmax_first(plane)
    if best_plane <= 0.0:
        for j in range(3):
            closest[j] = p[j] - best_plane * normals[best_face, j]
            normal[j] = normals[best_face, j]
        return best_plane, best_face
    best, face = 1e300, best_face
    best_r = 1e300  # sqrt(best): the spheres' test, past the first face
    lower = best_plane * best_plane * (1.0 + 1e-12)
    for j in range(f + 1):
        # The face of largest plane distance first: its closest point bounds the rest.
        k = best_face if j == 0 else j - 1
        d = plane[k]
        if d <= 0.0 or d * d >= best:
            continue  # behind this face, or its plane is already farther than the best
        if j > 0:
            # No point of a face is nearer than its bounding sphere: faces whose sphere
            # lies beyond the best distance found (with a rounding allowance) are skipped.
            s0, s1, s2 = p[0] - spheres[k, 0], p[1] - spheres[k, 1], p[2] - spheres[k, 2]
            lim = best_r + spheres[k, 3]
            if s0 * s0 + s1 * s1 + s2 * s2 > lim * lim * (1.0 + 1e-9):
                continue
        _closest_on_triangle(p, tris[k, 0], tris[k, 1], tris[k, 2], cp)
        e0, e1, e2 = p[0] - cp[0], p[1] - cp[1], p[2] - cp[2]
        d2 = e0 * e0 + e1 * e1 + e2 * e2
        if d2 < best:
            best, face = d2, k
            best_r = np.sqrt(best)
            closest[0], closest[1], closest[2] = cp[0], cp[1], cp[2]
        if best <= lower:
            # Every face plane separates the point from the hull, so no point of it is
            # nearer than the largest plane distance: this one is the closest.
            break
    r = np.sqrt(best)
    if r > 1e-9:
        for j in range(3):
            normal[j] = (p[j] - closest[j]) / r
    else:
        for j in range(3):
            normal[j] = normals[best_face, j]
    return r, face


@njit(**_JIT)
def _on_face(p, tris, nx, ny, nz, offsets, k, cp, closest, normal):
    """The signed distance of p (3,) to the hull when its projection onto face k's
    plane, in front of that plane, lies on face k (its closest point written to closest
    (3,) and its normal to normal (3,)), else -1. Exact: every face plane supports the
    hull, so no hull point is nearer than the largest plane distance, which is at least
    this one's; and this face's point is that near (the stopping rule of `_hull_closest`,
    with the same rounding allowance)."""
    d = nx[k] * p[0] + ny[k] * p[1] + nz[k] * p[2] + offsets[k]
    if d <= 0.0:
        return -1.0
    _closest_on_triangle(p, tris[k, 0], tris[k, 1], tris[k, 2], cp)
    e0, e1, e2 = p[0] - cp[0], p[1] - cp[1], p[2] - cp[2]
    d2 = e0 * e0 + e1 * e1 + e2 * e2
    if d2 > d * d * (1.0 + 1e-12):
        return -1.0
    r = np.sqrt(d2)
    if r <= 1e-9:
        return -1.0  # on the surface: the full search picks the normal
    closest[0], closest[1], closest[2] = cp[0], cp[1], cp[2]
    normal[0], normal[1], normal[2] = e0 / r, e1 / r, e2 / r
    return r


@njit(**_JIT)
def _face_spheres(tris):
    """(F, 4) a bounding sphere of each triangle (F, 3, 3): its centroid and the largest
    distance of its corners from it."""
    out = np.empty((tris.shape[0], 4))
    for k in range(tris.shape[0]):
        for j in range(3):
            out[k, j] = (tris[k, 0, j] + tris[k, 1, j] + tris[k, 2, j]) / 3.0
        r2 = 0.0
        for v in range(3):
            e0 = tris[k, v, 0] - out[k, 0]
            e1 = tris[k, v, 1] - out[k, 1]
            e2 = tris[k, v, 2] - out[k, 2]
            r2 = max(r2, e0 * e0 + e1 * e1 + e2 * e2)
        out[k, 3] = np.sqrt(r2)
    return out


@njit(**_JIT)
def _hull(tris, normals, offsets):
    """What a hull query reads, derived once per call: (tris, normals, its columns nx, ny,
    nz, offsets, the faces' bounding spheres)."""
    nx, ny, nz = _columns3(normals)
    return tris, normals, nx, ny, nz, offsets, _face_spheres(tris)


@njit(**_JIT)
def _closest_from(p, hull, face, plane, cp, closest, normal):
    """(signed distance, face) of p (3,) to the hull (`_hull`), its closest point and
    normal written into closest and normal: face `face` alone where p's closest point lies
    on it (`_on_face`; face < 0: no such face), else the full search (`_hull_closest`)."""
    tris, normals, nx, ny, nz, offsets, spheres = hull
    if face >= 0:
        r = _on_face(p, tris, nx, ny, nz, offsets, face, cp, closest, normal)
        if r >= 0.0:
            return r, face
    return _hull_closest(p, tris, normals, nx, ny, nz, offsets, spheres, plane, cp, closest,
                         normal)  # fmt: skip


@njit(**_JIT)
def _columns3(a):
    """The three columns of a (N, 3) as contiguous arrays."""
    n = a.shape[0]
    x, y, z = np.empty(n), np.empty(n), np.empty(n)
    for k in range(n):
        x[k], y[k], z[k] = a[k, 0], a[k, 1], a[k, 2]
    return x, y, z


@njit(**_JIT)
def hull_closest_points(q, tris, normals, offsets):
    """(closest (N, 3), signed distance (N,), normal (N, 3)) of points q (N, 3) against a
    convex hull given by its outward triangles (F, 3, 3) and face planes. Inside (every
    plane distance <= 0) the nearest plane is exact; outside, the closest point lies on
    a face whose plane the point is in front of, so only those faces are searched, the
    one of largest plane distance first; where the closest point lies on the face of the
    point before (neighbouring points: the next joint, the next frame), that face alone
    (`_on_face`)."""
    n, f = q.shape[0], tris.shape[0]
    closest = np.empty((n, 3))
    dist = np.empty(n)
    normal = np.empty((n, 3))
    cp = np.empty(3)
    plane = np.empty(f)
    hull = _hull(tris, normals, offsets)
    face = -1
    for i in range(n):
        # from the face of the point before: where this point's closest point is on it
        # too, no other face need be looked at
        dist[i], face = _closest_from(q[i], hull, face, plane, cp, closest[i], normal[i])
    return closest, dist, normal


@njit(**_JIT)
def _beyond(nx, ny, nz, offsets, p, radius, reach, last, g):
    """Whether some plane (normals in columns nx, ny, nz, offsets) lies at least reach +
    radius from p (3,): as the largest plane distance's test `max - radius >= reach`
    (subtracting the radius keeps the order). Tries plane last[g] first; a plane that
    rules p out is stored there."""
    k = last[g]
    if k >= 0 and nx[k] * p[0] + ny[k] * p[1] + nz[k] * p[2] + offsets[k] - radius >= reach:
        return True
    for k in range(nx.shape[0]):
        if nx[k] * p[0] + ny[k] * p[1] + nz[k] * p[2] + offsets[k] - radius >= reach:
            last[g] = k
            return True
    return False


@njit(**_JIT)
def hull_near_samples(
    a_w, b_w, radius, half, center_o, radius_o, obj_pos, obj_rot, fractions, sel_normals,
    sel_offsets, tris, normals, offsets, reach,
):  # fmt: skip
    """Samples of capsule axes (ends a_w, b_w (T, G, 3) in the world, radii (G,), half
    lengths half (G,)) within `reach` of the surface of a convex object moving with
    obj_pos (T, 3), obj_rot (T, 3, 3), its bounding sphere center_o (3,) (object frame),
    radius_o.

    The candidates, by frame then geom: the capsules whose bounding sphere (about the
    axis's midpoint, half + radius) comes within `reach` of the object's. For each
    fraction along the axis (outer loop) and each candidate in order: the sample's exact
    distance to the hull minus the radius keeps it when under `reach`. The distance comes
    from the face its geom's sample lay on in the candidate before, where the sample's
    closest point is still on that face (`_on_face`), else from the plane bound (the
    largest distance to the planes sel_normals, sel_offsets, a lower bound of the true
    distance: a sample it puts at `reach` or beyond is left out) and the full search
    (`_hull_closest`). Returns (count, frame, geom, point_w (N, 3), clearance (N,),
    normal_w (N, 3), index (N,) of the fraction, slope (N,): normal_w . (b - a)), the first
    `count` rows filled."""
    t_count, g_count = a_w.shape[0], a_w.shape[1]
    near_t = np.empty(t_count * g_count, dtype=np.int64)
    near_g = np.empty(t_count * g_count, dtype=np.int64)
    n = 0
    for t in range(t_count):
        cx = obj_pos[t, 0] + (
            obj_rot[t, 0, 0] * center_o[0]
            + obj_rot[t, 0, 1] * center_o[1]
            + obj_rot[t, 0, 2] * center_o[2]
        )
        cy = obj_pos[t, 1] + (
            obj_rot[t, 1, 0] * center_o[0]
            + obj_rot[t, 1, 1] * center_o[1]
            + obj_rot[t, 1, 2] * center_o[2]
        )
        cz = obj_pos[t, 2] + (
            obj_rot[t, 2, 0] * center_o[0]
            + obj_rot[t, 2, 1] * center_o[1]
            + obj_rot[t, 2, 2] * center_o[2]
        )
        for g in range(g_count):
            dx = 0.5 * (a_w[t, g, 0] + b_w[t, g, 0]) - cx
            dy = 0.5 * (a_w[t, g, 1] + b_w[t, g, 1]) - cy
            dz = 0.5 * (a_w[t, g, 2] + b_w[t, g, 2]) - cz
            if np.sqrt(dx * dx + dy * dy + dz * dz) < radius_o + half[g] + radius[g] + reach:
                near_t[n] = t
                near_g[n] = g
                n += 1
    cap = n * fractions.shape[0]
    frame = np.empty(cap, dtype=np.int64)
    geom = np.empty(cap, dtype=np.int64)
    point_w = np.empty((cap, 3))
    clearance = np.empty(cap)
    normal_w = np.empty((cap, 3))
    index = np.empty(cap, dtype=np.int64)
    slope = np.empty(cap)
    plane = np.empty(tris.shape[0])
    cp = np.empty(3)
    closest = np.empty(3)
    n_o = np.empty(3)
    p_w = np.empty(3)
    p_o = np.empty(3)
    hull = _hull(tris, normals, offsets)
    nx, ny, nz = hull[2], hull[3], hull[4]
    sx, sy, sz = _columns3(sel_normals)
    count = 0
    last_face = np.empty(a_w.shape[1], dtype=np.int64)
    last_out = np.empty(a_w.shape[1], dtype=np.int64)
    for fi in range(fractions.shape[0]):
        frac = fractions[fi]
        last_face[:] = -1
        last_out[:] = -1
        for i in range(n):
            t, g = near_t[i], near_g[i]
            for j in range(3):
                p_w[j] = a_w[t, g, j] + frac * (b_w[t, g, j] - a_w[t, g, j])
            for j in range(3):
                p_o[j] = (
                    obj_rot[t, 0, j] * (p_w[0] - obj_pos[t, 0])
                    + obj_rot[t, 1, j] * (p_w[1] - obj_pos[t, 1])
                    + obj_rot[t, 2, j] * (p_w[2] - obj_pos[t, 2])
                )
            # The face this geom's sample lay on in the frame before (candidates come by
            # frame) first: where the sample's closest point is still on it, that is its
            # distance (`_on_face`), and no other face need be looked at.
            sd = -1.0
            if last_face[g] >= 0:
                sd = _on_face(p_o, tris, nx, ny, nz, offsets, last_face[g], cp, closest, n_o)
            if sd < 0.0:
                # The plane bound: a selected plane this far from the sample rules it out
                # (the plane that did so in the frame before is tried first).
                if _beyond(sx, sy, sz, sel_offsets, p_o, radius[g], reach, last_out, g):
                    continue
                sd, last_face[g] = _closest_from(p_o, hull, -1, plane, cp, closest, n_o)
            sd -= radius[g]
            if sd >= reach:
                continue
            frame[count] = t
            geom[count] = g
            clearance[count] = sd
            index[count] = fi
            s_dot = 0.0
            for j in range(3):
                point_w[count, j] = p_w[j]
                normal_w[count, j] = (
                    obj_rot[t, j, 0] * n_o[0]
                    + obj_rot[t, j, 1] * n_o[1]
                    + obj_rot[t, j, 2] * n_o[2]
                )
                s_dot += normal_w[count, j] * (b_w[t, g, j] - a_w[t, g, j])
            slope[count] = s_dot
            count += 1
    return count, frame, geom, point_w, clearance, normal_w, index, slope


@njit(**_JIT)
def segment_hull_distance(a, d, pos, rot, tris, normals, offsets, steps):
    """(N,) the least signed distance to a convex hull (outward triangles (F, 3, 3), face
    planes) of the points a + s d, s in [0, 1], of N segments (a, d (N, 3) in the world)
    against the hull moved to pos (N, 3), rot (N, 3, 3): the distance is convex in s, so
    golden-section search (`steps` steps) finds it, and the ends are checked as well.
    Each evaluation starts from the face of the one before (`_on_face`)."""
    n, f = a.shape[0], tris.shape[0]
    out = np.empty(n)
    # scratch: plane distances, a closest point on a face, the closest point, its normal,
    # the query in the object's frame
    work = (np.empty(f), np.empty(3), np.empty(3), np.empty(3), np.empty(3))
    hull = _hull(tris, normals, offsets)
    ratio = 0.5 * (np.sqrt(5.0) - 1.0)
    for i in range(n):
        face = -1
        lo, hi = 0.0, 1.0
        x1, x2 = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
        f1, face = _segment_point_distance(a, d, pos, rot, i, x1, hull, work, face)
        f2, face = _segment_point_distance(a, d, pos, rot, i, x2, hull, work, face)
        for _ in range(steps):
            if f1 < f2:  # the minimum lies in [lo, x2]
                hi = x2
                x2, f2 = x1, f1
                x1 = hi - ratio * (hi - lo)
                f1, face = _segment_point_distance(a, d, pos, rot, i, x1, hull, work, face)
            else:
                lo = x1
                x1, f1 = x2, f2
                x2 = lo + ratio * (hi - lo)
                f2, face = _segment_point_distance(a, d, pos, rot, i, x2, hull, work, face)
        e0, face = _segment_point_distance(a, d, pos, rot, i, 0.0, hull, work, face)
        e1, face = _segment_point_distance(a, d, pos, rot, i, 1.0, hull, work, face)
        out[i] = min(min(f1, f2), min(e0, e1))
    return out


@njit(**_JIT)
def _segment_point_distance(a, d, pos, rot, i, s, hull, work, face):
    """(signed hull distance, face) of segment i's point at s (`segment_hull_distance`),
    from face `face` first (`_closest_from`); work: the scratch arrays."""
    plane, cp, closest, normal, p_o = work
    for j in range(3):
        p_o[j] = (
            rot[i, 0, j] * (a[i, 0] + s * d[i, 0] - pos[i, 0])
            + rot[i, 1, j] * (a[i, 1] + s * d[i, 1] - pos[i, 1])
            + rot[i, 2, j] * (a[i, 2] + s * d[i, 2] - pos[i, 2])
        )
    return _closest_from(p_o, hull, face, plane, cp, closest, normal)


@njit(**_JIT)
def _cross2(o0, o1, a0, a1, b0, b1):
    """z of (a - o) x (b - o)."""
    return (a0 - o0) * (b1 - o1) - (a1 - o1) * (b0 - o0)


@njit(**_JIT)
def _segment_distance2(q0, q1, a0, a1, b0, b1):
    """Distance of the point q to the segment a-b, in the plane."""
    d0, d1 = b0 - a0, b1 - a1
    length2 = d0 * d0 + d1 * d1
    s = 0.0
    if length2 > 0.0:
        s = min(max(((q0 - a0) * d0 + (q1 - a1) * d1) / length2, 0.0), 1.0)
    e0, e1 = a0 + s * d0 - q0, a1 + s * d1 - q1
    return np.sqrt(e0 * e0 + e1 * e1)


@njit(**_JIT)
def planar_hull_distance(points, on, query):
    """(T,) distance of the query points (T, 2) outside the convex hull of the points
    (T, P, 2) where `on` (T, P) is nonzero, 0 inside or on it, NaN where none is: per
    frame the hull by Andrew's monotone chain (counter-clockwise; collinear points
    dropped, so that a segment or a point is a hull of two or one), then 0 when the query
    lies on the inner side of every edge, else its least distance to an edge."""
    t_count, p_count = points.shape[0], points.shape[1]
    out = np.empty(t_count)
    xs, ys = np.empty(p_count), np.empty(p_count)
    hx, hy = np.empty(2 * p_count + 1), np.empty(2 * p_count + 1)
    for t in range(t_count):
        m = 0
        for p in range(p_count):  # the frame's points, insertion-sorted by (x, y)
            if on[t, p] == 0:
                continue
            x, y = points[t, p, 0], points[t, p, 1]
            k = m
            while k > 0 and (xs[k - 1] > x or (xs[k - 1] == x and ys[k - 1] > y)):
                xs[k], ys[k] = xs[k - 1], ys[k - 1]
                k -= 1
            xs[k], ys[k] = x, y
            m += 1
        if m == 0:
            out[t] = np.nan
            continue
        h = 0
        for p in range(m):  # lower chain
            while h >= 2 and _cross2(hx[h - 2], hy[h - 2], hx[h - 1], hy[h - 1], xs[p], ys[p]) <= 0:
                h -= 1
            hx[h], hy[h] = xs[p], ys[p]
            h += 1
        lower = h + 1
        for p in range(m - 2, -1, -1):  # upper chain
            while (
                h >= lower
                and _cross2(hx[h - 2], hy[h - 2], hx[h - 1], hy[h - 1], xs[p], ys[p]) <= 0
            ):
                h -= 1
            hx[h], hy[h] = xs[p], ys[p]
            h += 1
        if m > 1:
            h -= 1  # the first point closes the chain
        q0, q1 = query[t, 0], query[t, 1]
        if h == 1:
            out[t] = np.sqrt((hx[0] - q0) ** 2 + (hy[0] - q1) ** 2)
            continue
        inside = h > 2
        best = np.inf
        for e in range(h):
            a0, a1 = hx[e], hy[e]
            b0, b1 = hx[(e + 1) % h], hy[(e + 1) % h]
            if _cross2(a0, a1, b0, b1, q0, q1) < 0.0:
                inside = False
            best = min(best, _segment_distance2(q0, q1, a0, a1, b0, b1))
        out[t] = 0.0 if inside else best
    return out
