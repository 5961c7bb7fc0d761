"""`SimState`: the batched simulation state every backend provides, as torch tensors.

Observations, rewards, terminations and resets (`sim.task`) are written once on this
state; the CPU backend (`sim.cpu_backend`) fills it from numpy (zero-copy where it can),
the GPU backend (`sim.warp_backend`) from MuJoCo Warp arrays on the device. Shapes: N envs,
nq / nv the scene's qpos / qvel sizes, J = 29 robot joints (model order), B bodies (MuJoCo
order without the world body; `backend.body_names`). Frames follow docs/conventions.md:
world z up, metres, seconds, quaternions wxyz (body to world).
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor


@dataclasses.dataclass(frozen=True)
class SimState:
    """One snapshot of N environments after a policy step (or a reset)."""

    qpos: Tensor
    """(N, nq) MuJoCo qpos: root pos, root quat wxyz, 29 joints, then the object's free joint."""
    qvel: Tensor
    """(N, nv) MuJoCo qvel: root linear velocity (world), root angular velocity (body), joints, object."""
    joint_pos: Tensor
    """(N, J) joint positions, rad."""
    joint_vel: Tensor
    """(N, J) joint velocities, rad/s."""
    joint_targets: Tensor
    """(N, J) the PD targets held during the last step, rad."""
    joint_torque: Tensor
    """(N, J) actuator torques of the last physics substep, N m (clipped to the effort limits)."""
    body_pos_w: Tensor
    """(N, B, 3) body frame origins, world, m."""
    body_quat_w: Tensor
    """(N, B, 4) body orientations, world, wxyz."""
    body_lin_vel_w: Tensor
    """(N, B, 3) linear velocities of the body frame origins, world, m/s."""
    body_ang_vel_w: Tensor
    """(N, B, 3) body angular velocities, world axes, rad/s."""
    contact_force_w: Tensor
    """(N, B, 3) net contact force on each body, world, N."""
    time_s: Tensor
    """(N,) simulated time since each env's reset, s."""


@dataclasses.dataclass(frozen=True)
class StateLayout:
    """Where each `SimState` field lies in a packed (N, width) state tensor
    (`Backend.packed_state`): one tensor instead of twelve, so that a compiled step takes
    one input and slices it inside its graph."""

    slots: tuple[tuple[str, int, int, tuple[int, ...], int | None], ...]
    """Per field: (name, first column, end column, per-env shape, last-axis prefix): the
    field is `data[:, first:end].reshape(N, *shape)`, and then `[..., :prefix]` where a
    prefix is given (e.g. the angular half of MuJoCo's cvel)."""
    width: int
    """Columns of the packed tensor."""

    def unpack(self, data: Tensor) -> SimState:
        """The `SimState` of packed `data` (N, width): views into it (a backend's layout
        may compute some fields from others, `fields`)."""
        return SimState(**self.fields(data))

    def fields(self, data: Tensor) -> dict[str, Tensor]:
        """{slot name: (N, *shape) view of `data`} for every slot."""
        n = data.shape[0]
        out = {}
        for name, start, stop, shape, prefix in self.slots:
            x = data[:, start:stop].reshape(n, *shape)
            out[name] = x if prefix is None else x[..., :prefix]
        return out

    def pack(self, state: SimState) -> Tensor:
        """`state` packed into one (N, width) tensor (a copy; the inverse of `unpack` for
        a layout without prefixes, `of`)."""
        n = state.qpos.shape[0]
        parts = [getattr(state, name).reshape(n, -1) for name, *_ in self.slots]
        return torch.cat(parts, 1)

    @classmethod
    def of(cls, state: SimState) -> StateLayout:
        """The layout packing `state`'s fields one after another, in field order."""
        slots, start = [], 0
        n = state.qpos.shape[0]
        for f in dataclasses.fields(SimState):
            x = getattr(state, f.name)
            size = x.numel() // n if n else 0
            slots.append((f.name, start, start + size, tuple(x.shape[1:]), None))
            start += size
        return cls(slots=tuple(slots), width=start)
