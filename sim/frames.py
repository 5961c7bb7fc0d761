"""Rotation matrices and root frames shared by one step's observations, rewards and
terminations (`sim.task`), computed once per state instead of once per term.

The task's terms are written as pure functions on quaternions (`sim.observations`,
`sim.rewards`, `sim.terminations`); each rotates its vectors by a quaternion (~10 small
torch ops per call) and many rotate by the same root. Per step the task instead builds one
rotation matrix per root / object / reference frame (`rotation_matrices`: 3 torch ops for
any batch) and changes frames by matrix products. The values are the same up to float
rounding; tests/test_frames.py holds every fused quantity against the per-term function.

Conventions (docs/conventions.md): quaternions wxyz, body to world; R (..., 3, 3) maps body
to world coordinates, so a world row vector v_w (..., 3) is `v_w @ R` in the body frame.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor

from hoidata.rotations_torch import small_matmul

_COEF: dict[tuple[torch.dtype, torch.device], tuple[Tensor, Tensor]] = {}


def _coefficients(dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor]:
    """(C (16, 9), I (9,)): R.flat = I + (q q^T).flat @ C for unit quaternions q (wxyz)."""
    key = (dtype, device)
    if key not in _COEF:
        c = torch.zeros((4, 4, 3, 3), dtype=torch.float64)
        w, x, y, z = range(4)
        # R = I + 2 [[-(yy+zz), xy-wz, xz+wy], [xy+wz, -(xx+zz), yz-wx], [xz-wy, yz+wx, -(xx+yy)]]
        for (a, b), i, j, s in [
            ((y, y), 0, 0, -2),
            ((z, z), 0, 0, -2),
            ((x, y), 0, 1, 2),
            ((w, z), 0, 1, -2),
            ((x, z), 0, 2, 2),
            ((w, y), 0, 2, 2),
            ((x, y), 1, 0, 2),
            ((w, z), 1, 0, 2),
            ((x, x), 1, 1, -2),
            ((z, z), 1, 1, -2),
            ((y, z), 1, 2, 2),
            ((w, x), 1, 2, -2),
            ((x, z), 2, 0, 2),
            ((w, y), 2, 0, -2),
            ((y, z), 2, 1, 2),
            ((w, x), 2, 1, 2),
            ((x, x), 2, 2, -2),
            ((y, y), 2, 2, -2),
        ]:
            c[a, b, i, j] += s
        _COEF[key] = (
            c.reshape(16, 9).to(dtype=dtype, device=device),
            torch.eye(3, dtype=torch.float64).reshape(9).to(dtype=dtype, device=device),
        )
    return _COEF[key]


def rotation_matrices(q: Tensor) -> Tensor:
    """Rotation matrices (..., 3, 3) of unit quaternions q (..., 4) wxyz: the values of
    `hoidata.rotations_torch.quat_to_matrix` from one outer product and one matmul."""
    c, eye = _coefficients(q.dtype, q.device)
    lead = q.shape[:-1]
    flat = q.reshape(-1, 4)
    outer = (flat[:, :, None] * flat[:, None, :]).reshape(-1, 16)
    return (eye + small_matmul(outer, c)).reshape(*lead, 3, 3)


def rot6d_of(rot: Tensor) -> Tensor:
    """(..., 6) [R[:, 0], R[:, 1]] of matrices (..., 3, 3): `quat_to_rot6d` of their quaternion."""
    return rot[..., :, :2].transpose(-1, -2).reshape(*rot.shape[:-2], 6)


def in_frame(rot: Tensor, v_w: Tensor) -> Tensor:
    """World vectors v_w (N, ..., 3) in the frames rot (N, 3, 3) (`quat_apply_inverse`)."""
    n = v_w.shape[0]
    return small_matmul(v_w.reshape(n, -1, 3), rot).reshape(v_w.shape)


def tilt_from_gravity(g_a: Tensor, g_b: Tensor) -> Tensor:
    """`hoidata.rotations_torch.tilt_angle` from the gravity directions (..., 3) in both frames."""
    c = torch.cross(g_a, g_b, dim=-1)
    cross = torch.sqrt(torch.clamp((c * c).sum(-1), min=1e-24))
    return torch.atan2(cross, (g_a * g_b).sum(-1))


@dataclasses.dataclass(frozen=True)
class RootFrame:
    """The robot roots (or reference roots) of N envs and their rotation matrices."""

    pos_w: Tensor
    """(N, 3) root positions, world, m."""
    quat_w: Tensor
    """(N, 4) root orientations, wxyz."""
    rot: Tensor
    """(N, 3, 3) body-to-world rotation matrices of `quat_w`."""

    @classmethod
    def of(cls, pos_w: Tensor, quat_w: Tensor) -> RootFrame:
        return cls(pos_w, quat_w, rotation_matrices(quat_w))

    def points(self, points_w: Tensor) -> Tensor:
        """World points (N, K, 3) in the root frame (`observations.points_b`, unflattened)."""
        return small_matmul(points_w - self.pos_w[:, None], self.rot)

    def axes(self, v_w: Tensor) -> Tensor:
        """World vectors (N, ..., 3) in the root's axes (`quat_apply_inverse`)."""
        return in_frame(self.rot, v_w)

    @property
    def gravity(self) -> Tensor:
        """(N, 3) the world's down direction in the root frame (`projected_gravity`)."""
        return -self.rot[:, 2, :]

    @property
    def heading_xy(self) -> Tensor:
        """(N, 2) the root x axis' world xy, not normalized (`quat_apply(q, e_x)[:, :2]`)."""
        return self.rot[:, :2, 0]
