"""Batched rotations in torch (wxyz quaternions, body to world): the torch counterpart of
`hoidata.rotations`, for the object templates and the simulation's observations, rewards
and terminations.

Every function takes tensors with any leading batch shape (broadcast where two are given)
and works on any device and dtype, differentiably. Quaternions are not renormalized unless
the function says so (`quat_normalize`).
"""

from __future__ import annotations

import torch
from torch import Tensor


def small_matmul(a: Tensor, b: Tensor) -> Tensor:
    """`a @ b` for small matrices (both at least 2-D, batch dims broadcast): inside a
    `torch.compile` graph a broadcast product and a sum, which the compiler fuses into its
    kernels (on the CPU one BLAS call for a batch of 3x3 products costs 10-20 us at a few
    envs, more than its arithmetic); eager, `a @ b`."""
    if torch.compiler.is_compiling():
        return (a[..., :, :, None] * b[..., None, :, :]).sum(-2)
    return a @ b


def quat_conj(q: Tensor) -> Tensor:
    """The inverse of unit quaternions q (..., 4) wxyz."""
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product a b (..., 4) wxyz: rotate by b, then by a."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quat_normalize(q: Tensor) -> Tensor:
    """q (..., 4) scaled to unit norm."""
    return q / q.norm(dim=-1, keepdim=True)


def _rotate(w: Tensor, u: Tensor, v: Tensor, sign: float) -> Tensor:
    """v rotated by the quaternion (w, sign * u): v + w t + sign u x t, t = sign 2 u x v."""
    if u.shape != v.shape:
        u, v = torch.broadcast_tensors(u, v)
        w = w.expand(u.shape[:-1] + (1,))
    t = (2.0 * sign) * torch.cross(u, v, dim=-1)
    return v + w * t + sign * torch.cross(u, t, dim=-1)


def quat_apply(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors v (..., 3) by q (..., 4) wxyz (broadcasting)."""
    return _rotate(q[..., :1], q[..., 1:], v, 1.0)


def quat_apply_inverse(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors v (..., 3) by the inverse of q (..., 4): world to body axes."""
    return _rotate(q[..., :1], q[..., 1:], v, -1.0)


def yaw_quat(q: Tensor) -> Tensor:
    """The heading part of q (..., 4): the rotation about world z by the yaw of q's x axis."""
    w, x, y, z = q.unbind(-1)
    yaw = torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    zero = torch.zeros_like(yaw)
    return torch.stack([torch.cos(0.5 * yaw), zero, zero, torch.sin(0.5 * yaw)], dim=-1)


def quat_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrices (..., 3, 3) of unit quaternions q (..., 4)."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        dim=-2,
    )


def quat_to_rot6d(q: Tensor) -> Tensor:
    """(..., 6): the first two columns of q's rotation matrix, [R[:, 0], R[:, 1]]
    (the continuous 6D representation of Zhou et al. 2019)."""
    w, x, y, z = q.unbind(-1)
    c0 = torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], -1)
    c1 = torch.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], -1)
    return torch.cat([c0, c1], dim=-1)


def projected_gravity(q: Tensor) -> Tensor:
    """The world's down direction [0, 0, -1] in the frame of q (..., 4), (..., 3)."""
    down = torch.zeros(q.shape[:-1] + (3,), dtype=q.dtype, device=q.device)
    down[..., 2] = -1.0
    return quat_apply_inverse(q, down)


def tilt_angle(a: Tensor, b: Tensor) -> Tensor:
    """Angle (...,) between the gravity directions in the frames a and b (..., 4): the
    roll/pitch difference, yaw ignored; atan2(|g_a x g_b|, g_a . g_b), with the norm clamped
    at 1e-12 so that the gradient is finite where the angle is zero."""
    ga, gb = projected_gravity(a), projected_gravity(b)
    c = torch.cross(ga, gb, dim=-1)
    cross = torch.sqrt(torch.clamp((c * c).sum(-1), min=1e-24))
    return torch.atan2(cross, (ga * gb).sum(-1))
