"""What every simulation backend shares: the scene's sizes and names.

`CpuBackend` (`sim.cpu_backend`) and `WarpBackend` (`sim.warp_backend`) derive from
`BackendBase` and implement the `Backend` protocol, the whole of what the task
(`sim.task`) uses: no optional members, nothing private read from outside.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

from torch import Tensor

from hoidata.errors import ConfigError
from sim.scene import SimScene
from sim.state import SimState, StateLayout

if TYPE_CHECKING:
    from sim.depth import DepthCameraConfig
    from sim.randomization import DynamicsParams, ModelInfo


class BackendBase:
    """Sizes and names from `self.scene` (a `SimScene`) and `self.body_names`."""

    accepts_torch: bool = False
    """Whether `reset`, `step` and `apply_push` take torch tensors on the backend's device
    (so the task keeps them there) rather than numpy arrays."""
    scene: SimScene
    body_names: tuple[str, ...]
    """The B bodies of the state's body axis: MuJoCo order without the world body."""

    @property
    def num_actions(self) -> int:
        """A = 23."""
        return len(self.scene.action_joint_ids)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The J = 29 actuated joints, model order."""
        return self.scene.joint_names

    @property
    def action_joint_names(self) -> tuple[str, ...]:
        """The A = 23 joints of the action, model order without the wrists."""
        return self.scene.action_joint_names

    @property
    def step_dt_s(self) -> float:
        """Seconds of simulated time per `step` (0.02 s)."""
        return self.scene.policy_dt_s

    _packed_layout: StateLayout | None = None

    def packed_state(self) -> tuple[Tensor, StateLayout]:
        """The state packed in one fresh (N, width) float32 tensor and its layout (the same
        layout on every call): `layout.unpack(data)` is `state()`. This default packs
        `state()`; the CPU backend copies its state buffer instead."""
        return self._pack(self.state())

    def _pack(self, s: SimState) -> tuple[Tensor, StateLayout]:
        if self._packed_layout is None:
            self._packed_layout = StateLayout.of(s)
        return self._packed_layout.pack(s), self._packed_layout

    def body_index(self, name: str) -> int:
        """Index of a body in the B axis (MuJoCo body id - 1)."""
        if name not in self.body_names:
            raise ConfigError(f"no body '{name}'; bodies: {', '.join(self.body_names)}")
        return self.body_names.index(name)


@runtime_checkable
class Backend(Protocol):
    """What `sim.task.TrackingEnv` uses of a simulation backend, and nothing more
    (`CpuBackend`, `WarpBackend`). N envs; arrays are numpy on the host unless
    `accepts_torch` (then torch tensors on the backend's device)."""

    name: str
    """'cpu' or 'warp'."""
    num_envs: int
    scene: SimScene
    body_names: tuple[str, ...]
    accepts_torch: bool
    params: DynamicsParams | None
    """The randomized dynamics of every env (None: the nominal model everywhere)."""

    @property
    def num_actions(self) -> int: ...

    @property
    def joint_names(self) -> tuple[str, ...]: ...

    @property
    def step_dt_s(self) -> float: ...

    @property
    def model_info(self) -> ModelInfo: ...

    def reset(self, env_ids, qpos=None, qvel=None) -> None:
        """Envs `env_ids` (default all) to `qpos` (K, nq) and `qvel` (K, nv) (defaults:
        qpos0, zero velocity), the joint targets at the reset joint positions. No substep
        has run in a reset env: its joint torques, contact forces and contact count read
        zero until its next step."""

    def reset_where(self, mask, qpos, qvel) -> None:
        """`reset` of the envs where `mask` (N,) bool is set, each to its own row of `qpos`
        (N, nq) and `qvel` (N, nv) (finite; the other rows are not read): the task's
        restart of the envs a step finished, without index lists or host syncs."""

    def step(self, actions) -> None: ...

    def state(self) -> SimState: ...

    def packed_state(self) -> tuple[Tensor, StateLayout]: ...

    def apply_push(self, env_ids, delta_lin_vel_w) -> None: ...

    def set_dynamics(self, params: DynamicsParams, env_ids=None) -> None: ...

    def depth_camera(self, cfg: DepthCameraConfig, seed: int) -> DepthCamera: ...

    def close(self) -> None: ...


@runtime_checkable
class DepthCamera(Protocol):
    """A batched depth camera of a backend (`Backend.depth_camera`)."""

    def reset(self, env_ids) -> None:
        """New episodes for envs `env_ids` (torch long): new noise draws, empty buffers."""

    def observe(self) -> Tensor:
        """(N, 1, H, W) float32 normalized depth at the backend's current time."""
